"""The `cagenet` command. Bad input exits 2 with one line on stderr and writes nothing."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from app import __version__
from app.errors import CagenetError, InvalidInputError

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # one line, like every other input error
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


IMAGE_MAGIC = (b"\x89PNG", b"\xff\xd8\xff", b"BM", b"II*\x00", b"MM\x00*")


def _read_bytes(path: str, limit: int) -> bytes:
    """At most ``limit + 1`` bytes: enough to tell that a file is over the limit without reading it all."""
    try:
        with Path(path).open("rb") as f:
            return f.read(limit + 1)
    except OSError as exc:
        raise InvalidInputError(f"cannot read {path}: {exc.strerror or exc}") from None


def _shape_points(data: bytes, path: str) -> Any:
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        detail = f"{exc.msg} at line {exc.lineno}" if isinstance(exc, json.JSONDecodeError) else "not UTF-8"
        raise InvalidInputError(f"{path} is not JSON ({detail}) and not a PNG/JPEG/BMP/TIFF image") from None
    if not isinstance(doc, dict) or "points" not in doc:
        raise InvalidInputError(f'{path} must be a JSON object {{"points": [[x_mm, y_mm], ...]}}')
    return doc["points"]


def _image_silhouette(args: argparse.Namespace, data: bytes) -> Any:
    from app.core.vision import Polarity
    from app.core.vision.decode import DEFAULT_MAX_BYTES
    from app.core.vision.pipeline import image_silhouette

    mask = _read_bytes(args.mask, DEFAULT_MAX_BYTES) if args.mask else None
    return image_silhouette(
        data,
        args.mm_per_px,
        roi=tuple(args.roi) if args.roi else None,
        mask_data=mask,
        polarity=Polarity(args.polarity),
        grabcut=args.grabcut,
    )


def _int_at_least(minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, got {v}")
        return v

    return parse


_positive_int = _int_at_least(1)
_non_negative_int = _int_at_least(0)


def _non_negative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return v


def _positive(text: str) -> float:
    v = _non_negative(text)
    if v == 0:
        raise argparse.ArgumentTypeError("expected a number > 0")
    return v


def _writable_target(path: str) -> Path:
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise InvalidInputError(f"cannot write {path}: folder {parent} does not exist")
    return target


def _cmd_cage(args: argparse.Namespace) -> int:
    from app.core.caging import caging_set
    from app.core.pins import pin_configurations
    from app.core.vision.decode import DEFAULT_MAX_BYTES
    from app.report import caging_document, silhouette_document, summary_lines

    data = _read_bytes(args.shape, DEFAULT_MAX_BYTES)
    plot_target = _writable_target(args.plot) if args.plot else None
    found = None
    if data.startswith(IMAGE_MAGIC):
        found = _image_silhouette(args, data)
        points = found.silhouette.polygon_mm
    else:
        points = _shape_points(data, args.shape)
    result = caging_set(
        points,
        pin_radius=args.pin_radius,
        grid_shape=tuple(args.grid) if args.grid else None,
        tolerance_mm=args.tolerance,
    )
    started = time.perf_counter()
    pins = pin_configurations(result, clearance_mm=args.clearance, stroke_mm=args.stroke)
    extra = {"pins": 1e3 * (time.perf_counter() - started)}
    if found is not None:
        extra = {f"image_{k}": v for k, v in found.timings_ms.items() if k != "total"} | extra
    doc = caging_document(result, pins, extra, args.mm_per_px if found is not None else None)
    if found is not None:
        doc["object"]["image"] = silhouette_document(found)
    if plot_target is not None:
        from app.plotting import save_caging_plot

        save_caging_plot(result, pins, plot_target)
    if args.json:
        json.dump(doc, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print("\n".join(summary_lines(doc)))
        if plot_target is not None:
            print(f"plot written to {plot_target}")
    return 0


def _cmd_segment(args: argparse.Namespace) -> int:
    from app.core.vision.decode import DEFAULT_MAX_BYTES
    from app.report import silhouette_document

    data = _read_bytes(args.image, DEFAULT_MAX_BYTES)
    plot_target = _writable_target(args.plot) if args.plot else None
    found = _image_silhouette(args, data)
    doc = silhouette_document(found)
    if plot_target is not None:
        from app.plotting import render_overlay_png, write_atomic

        sil = found.silhouette
        write_atomic(plot_target, render_overlay_png(found.image.rgb, sil.contour_px, sil.bbox_px))
    if args.json:
        json.dump(doc, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    sil = found.silhouette
    x, y, w, h = sil.bbox_px
    print(
        f"{found.segmentation.method}: {len(sil.polygon_mm)} vertices, "
        f"image {sil.image_size[0]} x {sil.image_size[1]} px"
    )
    print(f"area {sil.area_px:.1f} px = {sil.area_mm2:.2f} mm^2 ({sil.area_fraction:.2%} of the image)")
    print(
        f"centroid ({sil.centroid_px[0]:.2f}, {sil.centroid_px[1]:.2f}) px, "
        f"alpha {math.degrees(sil.alpha_rad):.2f} deg"
    )
    print(f"bounding box x {x}, y {y}, w {w}, h {h} px")
    print("time " + ", ".join(f"{k} {v:.1f} ms" for k, v in found.timings_ms.items()))
    if plot_target is not None:
        print(f"overlay written to {plot_target}")
    return 0


def _add_image_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mm-per-px", type=_positive, default=1.0, metavar="S", help="image scale (default 1)")
    p.add_argument(
        "--roi",
        type=_non_negative_int,
        nargs=4,
        metavar=("X", "Y", "W", "H"),
        help="look for the object only inside this rectangle (px)",
    )
    p.add_argument("--mask", metavar="MASK.png", help="a binary mask of the object: skips segmentation")
    p.add_argument(
        "--polarity",
        choices=["auto", "dark", "light"],
        default="auto",
        help="the object is darker or lighter than the background, when known",
    )
    p.add_argument("--grabcut", action="store_true", help="refine the mask with GrabCut (slower)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cagenet", description=__doc__)
    parser.add_argument("--version", action="version", version=f"cagenet {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    cage = sub.add_parser("cage", help="caging set and pin configurations of a polygon (mm)")
    cage.add_argument("shape", help='SHAPE.json ({"points": [[x_mm, y_mm], ...]}) or an image of the object')
    cage.add_argument("--pin-radius", type=_non_negative, default=0.0, metavar="MM")
    cage.add_argument(
        "--grid",
        type=_positive_int,
        nargs=3,
        metavar=("NX", "NY", "NT"),
        help="configuration grid (default: 81 81 180, refined in x/y for thin objects)",
    )
    cage.add_argument(
        "--tolerance",
        type=_non_negative,
        default=None,
        metavar="MM",
        help="persistence tolerance delta (default: dx + dy of the grid)",
    )
    cage.add_argument(
        "--method",
        choices=["analytic"],
        default="analytic",
        help="analytic: exact caging set from the polygon",
    )
    cage.add_argument(
        "--clearance",
        type=_non_negative,
        default=2.0,
        metavar="MM",
        help="gap between pins and object at the start opening",
    )
    cage.add_argument(
        "--stroke",
        type=_non_negative,
        default=150.0,
        metavar="MM",
        help="the gripper's largest pin-centre separation",
    )
    cage.add_argument("--json", action="store_true", help="print the result document as one JSON object")
    cage.add_argument("--plot", metavar="OUT.png", help="write the caging-set picture")
    _add_image_options(cage)
    cage.set_defaults(run=_cmd_cage)

    seg = sub.add_parser("segment", help="the object's silhouette in an image (polygon in mm and px)")
    seg.add_argument("image", help="PNG, JPEG, BMP or TIFF")
    _add_image_options(seg)
    seg.add_argument("--json", action="store_true", help="print the silhouette document as one JSON object")
    seg.add_argument("--plot", metavar="OUT.png", help="write the image with the outline drawn on it")
    seg.set_defaults(run=_cmd_segment)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage errors and --help: the exit code, also when called in-process
        return int(exc.code or 0)
    try:
        code: int = args.run(args)
    except CagenetError as exc:
        print(f"cagenet: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:
        print("cagenet: error: out of memory: try a smaller --grid", file=sys.stderr)
        return EXIT_USAGE
    return code


if __name__ == "__main__":
    raise SystemExit(main())
