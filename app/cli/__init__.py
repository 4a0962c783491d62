"""The `cagenet` command. Bad input exits 2 with one line on stderr and writes nothing."""

from __future__ import annotations

import os

# Before numpy loads: the core's matrices are small (hundreds of rows), where a threaded BLAS only
# contends with itself; on a busy 2-core machine an MTKR fit took 3.9 s threaded and 0.17 s not. A
# caller who wants threads sets the variable.
for _variable in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # not OMP: numba's own threads stay
    os.environ.setdefault(_variable, "1")

import sys  # noqa: E402
from collections.abc import Sequence  # noqa: E402

from app import __version__  # noqa: E402
from app.cli import cage, calibrate, evaluate, learn, predict, segment, serve, shape, validate, viewer  # noqa: E402
from app.cli.common import EXIT_USAGE, Parser  # noqa: E402
from app.errors import CagenetError  # noqa: E402

__all__ = ["build_parser", "main"]


def build_parser() -> Parser:
    parser = Parser(prog="cagenet", description=__doc__)
    parser.add_argument("--version", action="version", version=f"cagenet {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for command in (cage, segment, shape, learn, evaluate, serve, predict, viewer, validate, calibrate):
        command.register(sub)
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
