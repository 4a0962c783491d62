"""The `cagenet` command. Bad input exits 2 with one line on stderr and writes nothing."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from app import __version__
from app.errors import CagenetError, InvalidInputError

EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        # one line, like every other input error
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


def _load_shape(path: str) -> Any:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidInputError(f"cannot read {path}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidInputError(f"{path} is not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(doc, dict) or "points" not in doc:
        raise InvalidInputError(f'{path} must be a JSON object {{"points": [[x_mm, y_mm], ...]}}')
    return doc["points"]


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {v}")
    return v


def _non_negative(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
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
    from app.report import caging_document, summary_lines

    points = _load_shape(args.shape)
    plot_target = _writable_target(args.plot) if args.plot else None
    result = caging_set(
        points,
        pin_radius=args.pin_radius,
        grid_shape=tuple(args.grid) if args.grid else None,
        tolerance_mm=args.tolerance,
    )
    started = time.perf_counter()
    pins = pin_configurations(result, clearance_mm=args.clearance, stroke_mm=args.stroke)
    doc = caging_document(result, pins, {"pins": 1e3 * (time.perf_counter() - started)})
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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cagenet", description=__doc__)
    parser.add_argument("--version", action="version", version=f"cagenet {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    cage = sub.add_parser("cage", help="caging set and pin configurations of a polygon (mm)")
    cage.add_argument("shape", help='SHAPE.json: {"points": [[x_mm, y_mm], ...]}')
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
    cage.set_defaults(run=_cmd_cage)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
