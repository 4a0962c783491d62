"""`cagenet cage`: the caging set and pin configurations of a polygon or of the object in an image."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

from app.cli.common import (
    IMAGE_MAGIC,
    add_image_options,
    int_at_least,
    non_negative,
    positive_int,
    read_bytes,
    shape_points,
    writable_target,
)
from app.errors import InvalidInputError


def register(sub: Any) -> None:
    cage = sub.add_parser("cage", help="caging set and pin configurations of a polygon (mm)")
    cage.add_argument("shape", help='SHAPE.json ({"points": [[x_mm, y_mm], ...]}) or an image of the object')
    cage.add_argument("--pin-radius", type=non_negative, default=0.0, metavar="MM")
    cage.add_argument(
        "--grid",
        type=positive_int,
        nargs=3,
        metavar=("NX", "NY", "NT"),
        help="configuration grid (default: 81 81 180, refined in x/y for thin objects)",
    )
    cage.add_argument(
        "--tolerance",
        type=non_negative,
        default=None,
        metavar="MM",
        help="persistence tolerance delta (default: dx + dy of the grid)",
    )
    cage.add_argument(
        "--method",
        choices=["analytic", "learned", "both"],
        default="analytic",
        help="analytic: exact, from the polygon; learned: predicted by the model; both (default: analytic)",
    )
    cage.add_argument(
        "--model-version", default=None, metavar="V", help="model version (default: the default)"
    )
    cage.add_argument(
        "--store", default=None, metavar="PATH", help="model store (default: $CAGENET_STORE or ./model_store)"
    )
    cage.add_argument(
        "--clearance",
        type=non_negative,
        default=2.0,
        metavar="MM",
        help="gap between pins and object at the start opening",
    )
    cage.add_argument(
        "--stroke",
        type=non_negative,
        default=150.0,
        metavar="MM",
        help="the gripper's largest pin-centre separation",
    )
    cage.add_argument(
        "--verify",
        choices=["none", "physics"],
        default="none",
        help="physics: squeeze the suggested starts and samples in a rigid-body engine (pymunk)",
    )
    cage.add_argument(
        "--verify-samples", type=int_at_least(0), default=20, metavar="N", help="samples inside and outside"
    )
    cage.add_argument("--json", action="store_true", help="print the result document as one JSON object")
    cage.add_argument("--plot", metavar="OUT.png", help="write the caging-set picture")
    add_image_options(cage)
    # calibration (issue 10): instead of --mm-per-px; None tells an explicit --mm-per-px apart
    cage.add_argument(
        "--calibration", metavar="NAME", help="stored calibration (cagenet calibrate), not with --mm-per-px"
    )
    cage.set_defaults(run=run, mm_per_px=None)


def run(args: argparse.Namespace) -> int:
    from app.core.vision import Polarity
    from app.core.vision.decode import DEFAULT_MAX_BYTES
    from app.pipeline import CageRequest, run_cage
    from app.report import summary_lines

    data = read_bytes(args.shape, DEFAULT_MAX_BYTES)
    plot_target = writable_target(args.plot) if args.plot else None
    if plot_target is not None and args.method == "learned":
        raise InvalidInputError("--plot draws the exact caging set: use --method analytic or both")
    source: dict[str, object]
    if args.calibration is not None:  # calibration: replaces --mm-per-px
        from app.cli.calibrate import load_calibration

        if args.mm_per_px is not None:
            raise InvalidInputError("give --calibration or --mm-per-px, not both")
        source = {"calibration": load_calibration(args, args.calibration)}
    else:
        source = {}
    if data.startswith(IMAGE_MAGIC):
        mask = read_bytes(args.mask, DEFAULT_MAX_BYTES) if args.mask else None
        source |= {
            "image": data,
            "mask": mask,
            "mm_per_px": 1.0 if args.mm_per_px is None else args.mm_per_px,
            "roi": tuple(args.roi) if args.roi else None,
            "polarity": Polarity(args.polarity),
            "grabcut": args.grabcut,
        }
    else:
        source |= {"polygon_mm": shape_points(data, args.shape)}
    request = CageRequest(
        method=args.method,
        pin_radius_mm=args.pin_radius,
        grid_shape=tuple(args.grid) if args.grid else None,
        tolerance_mm=args.tolerance,
        clearance_mm=args.clearance,
        stroke_mm=args.stroke,
        model_version=args.model_version,
        verify=args.verify,
        verify_samples=args.verify_samples,
        **source,  # type: ignore[arg-type]
    )
    outcome = run_cage(request, _store_predictors(args))
    doc = outcome.document
    if args.method == "learned":
        _emit(args, doc, summary=[_learned_line(doc)])
        return 0
    lines = summary_lines(doc)
    if args.calibration is not None:  # calibration: the poses in the robot base frame
        from app.cli.calibrate import robot_lines

        lines[-1:-1] = robot_lines(doc)
    if args.method == "both":
        lines.append(_learned_line(doc))
    lines += [f"warning: {w}" for w in doc.get("warnings", [])]
    if "verification" in doc:
        lines.append(_verification_line(doc["verification"]))
    if plot_target is not None:
        from app.plotting import save_caging_plot

        assert outcome.result is not None
        save_caging_plot(outcome.result, outcome.pins, plot_target)
        lines.append(f"plot written to {plot_target}")
    _emit(args, doc, lines)
    return 0


def _verification_line(v: dict[str, Any]) -> str:
    def pct(rate: float | None) -> str:
        return "-" if rate is None else f"{100 * rate:.0f} %"

    starts = "all end at X0" if v["starts_ok"] else "NOT all end at X0"
    return (
        f"physics ({v['mode']} start, pymunk): suggested starts {starts}; "
        f"{pct(v['inside_x0_rate'])} of {v['n_inside']} starts inside the section end at X0, "
        f"{pct(v['outside_not_x0_rate'])} of {v['n_outside']} outside do not; {v['time_s']:.2f} s"
        + (" (time budget ran out)" if v.get("truncated") else "")
    )


def _store_predictors(args: argparse.Namespace) -> Any:
    def load(version: str | None) -> Any:
        from app.cli.learn import store_from
        from app.training import load_predictor

        started = time.perf_counter()
        stored = load_predictor(store_from(args), version)
        return stored, 1e3 * (time.perf_counter() - started)

    return load


def _learned_line(doc: dict[str, Any]) -> str:
    cs = doc["caging_set"]["learned"]
    sc = cs["stable_config"]
    top = doc["similarities"]["top"][0] if doc["similarities"]["top"] else None
    line = (
        f"learned ({doc['model_version']}): X0 = ({sc['x_mm']:.2f} mm, {sc['y_mm']:.2f} mm, "
        f"{math.degrees(sc['theta_rad']):.1f} deg), section area {cs['area']:.3f} mm rad"
    )
    if top is not None:
        line += f"; most similar {top['task']} ({top['view']}, Sv {top['score']:.3f})"
    if "agreement" in doc:
        line += f"; IoU with the exact set {doc['agreement']['iou']:.3f}"
    return line


def _emit(args: argparse.Namespace, doc: dict[str, Any], summary: list[str]) -> None:
    if args.json:
        json.dump(doc, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print("\n".join(summary))
