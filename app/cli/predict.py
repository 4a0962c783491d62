"""`cagenet predict`: ask a running service (SPEC §7) for the caging set of an image or a polygon.

The robot-side twin of `cagenet cage`: the same input files, computed by the server at ``--url``
through ``app.client`` (httpx only: no numeric core is loaded here).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from app.cli.common import (
    IMAGE_MAGIC,
    add_image_options,
    non_negative,
    positive,
    read_bytes,
    shape_points,
    writable_target,
)
from app.errors import CagenetError

DEFAULT_URL = "http://127.0.0.1:8000"
MAX_INPUT_BYTES = 64 * 1024 * 1024  # the server has its own, smaller limit and says so (413)


def register(sub: Any) -> None:
    predict = sub.add_parser(
        "predict", help="caging set of an image or polygon, computed by a running service"
    )
    predict.add_argument(
        "shape", help='an image of the object, or SHAPE.json ({"points": [[x_mm, y_mm], ...]})'
    )
    predict.add_argument(
        "--url",
        default=os.environ.get("CAGENET_URL", DEFAULT_URL),
        help=f"the service (default: $CAGENET_URL or {DEFAULT_URL})",
    )
    predict.add_argument(
        "--method",
        choices=["analytic", "learned", "both"],
        default="both",
        help="which caging sets the service computes (default: both)",
    )
    predict.add_argument("--pin-radius", type=non_negative, default=None, metavar="MM")
    predict.add_argument("--model-version", default=None, metavar="V", help="default: the service's default")
    predict.add_argument(
        "--token",
        default=os.environ.get("CAGENET_API_TOKEN"),
        metavar="T",
        help="bearer token (default: $CAGENET_API_TOKEN); predictions need none unless a proxy asks",
    )
    predict.add_argument("--timeout", type=positive, default=60.0, metavar="S", help="seconds (default 60)")
    predict.add_argument("--json", action="store_true", help="print the result document as one JSON object")
    predict.add_argument("--plot", metavar="OUT.png", help="also fetch the caging-set picture")
    add_image_options(predict)
    predict.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from app.client import CagenetAPIError, CagenetClient, CagenetClientError, CagenetConnectionError

    data = read_bytes(args.shape, MAX_INPUT_BYTES)
    if len(data) > MAX_INPUT_BYTES:
        raise CagenetError(f"{args.shape} has more than {MAX_INPUT_BYTES:,} bytes")
    plot_target = writable_target(args.plot) if args.plot else None
    if plot_target is not None and args.method == "learned":
        raise CagenetError("--plot draws the exact caging set: use --method analytic or both")
    options: dict[str, Any] = {"method": args.method}
    if args.pin_radius is not None:
        options["pin_radius_mm"] = args.pin_radius
    if args.model_version is not None:
        options["model_version"] = args.model_version
    try:
        with CagenetClient(args.url, token=args.token, timeout=args.timeout) as client:
            if data.startswith(IMAGE_MAGIC):
                if args.mask:
                    options["mask"] = read_bytes(args.mask, MAX_INPUT_BYTES)
                if args.roi:
                    options["roi"] = tuple(args.roi)
                if args.polarity != "auto":
                    options["polarity"] = args.polarity
                if args.grabcut:
                    options["grabcut"] = True
                doc = client.cage_image(
                    data, mm_per_px=args.mm_per_px, filename=Path(args.shape).name, **options
                )
            else:
                doc = client.cage_polygon(shape_points(data, args.shape), **options)
            png = client.plot_png(doc["id"]) if plot_target is not None else None
    except CagenetConnectionError as error:
        raise CagenetError(f"{error} (is `cagenet serve` running there?)") from None
    except CagenetAPIError as error:
        raise CagenetError(f"the service answered {error.status} {error.title}: {error.detail}") from None
    except CagenetClientError as error:
        raise CagenetError(str(error)) from None
    if plot_target is not None and png is not None:
        plot_target.write_bytes(png)
    if args.json:
        json.dump(doc, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    lines = summary_lines(doc, args.url)
    if plot_target is not None:
        lines.append(f"plot written to {plot_target}")
    print("\n".join(lines))
    return 0


def _config(c: dict[str, Any] | None) -> str:
    if not c or c.get("x_mm") is None:
        return "-"
    return f"({c['x_mm']:.2f} mm, {c['y_mm']:.2f} mm, {math.degrees(c['theta_rad']):.1f} deg)"


def summary_lines(doc: dict[str, Any], url: str) -> list[str]:
    """A few lines for the terminal from a result document (plain dicts: no core needed)."""
    version = doc.get("model_version")
    lines = [
        f"result {doc['id']} (method {doc.get('method')}"
        + (f", model {version})" if version else ")")
        + f": {url.rstrip('/')}/v1/cages/{doc['id']}"
    ]
    image = doc.get("object", {}).get("image")
    if image:
        lines.append(
            f"object: {image['area_mm2']:.1f} mm^2 at ({image['centroid_px'][0]:.1f}, "
            f"{image['centroid_px'][1]:.1f}) px, {image['mm_per_px']:g} mm/px"
        )
    for method in ("analytic", "learned"):
        cs = doc.get("caging_set", {}).get(method)
        if cs is None:
            continue
        if cs["status"] != "caged":
            lines.append(f"{method}: no cage: {cs.get('reason')}")
            continue
        line = f"{method}: caged, X0 = {_config(cs.get('stable_config'))}"
        if cs.get("area") is not None:
            line += f", section area {cs['area']:.3f} mm rad"
        lines.append(line)
    agreement = doc.get("agreement")
    if agreement and agreement.get("iou") is not None:
        lines.append(f"learned vs exact: IoU {agreement['iou']:.3f}")
    for pc in doc.get("pin_configurations", []):
        opening = pc.get("start_opening_mm", {})
        lines.append(
            f"{pc.get('kind', 'pins'):>8}: X = {_config(pc.get('config'))}, start opening "
            f"{opening.get('x_pair', math.nan):.1f} x {opening.get('y_pair', math.nan):.1f} mm, "
            f"squeeze: {pc.get('squeeze', {}).get('outcome', '?')}"
        )
    total = doc.get("timings_ms", {}).get("total")
    if total is not None:
        lines.append(f"server time {total:.1f} ms")
    return lines
