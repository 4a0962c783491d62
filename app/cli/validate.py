"""`cagenet validate`: every shape's caging set checked by simulated squeezes (issue 8).

A thin layer over ``app.physics.validation``: the shapes (the built-in golden, concave and knowledge-base
shapes, or a folder of SHAPE.json polygons), one verification per start mode, and the table
docs/method.md ("Physics verification") holds, or one JSON object. Needs the optional physics
dependency (pymunk).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from app.cli.common import int_at_least, non_negative, positive

# the library's names, repeated so that `cagenet --help` does not import it
START_MODES = ("contact", "far")


def register(sub: Any) -> None:
    p = sub.add_parser(
        "validate",
        help="check caging sets by simulated squeezes in a physics engine (needs pymunk)",
        description="Per shape: the fraction of starts inside the primary section that end at X0, and of "
        "starts outside that do not, in each start mode, and how often the physics agrees with the core's "
        "quasi-static squeeze (docs/method.md, 'Physics verification').",
    )
    p.add_argument(
        "--shapes",
        default="builtin",
        metavar="builtin|golden|DIR",
        help="builtin: the golden and concave shapes and every view of the paper and novel objects; "
        "golden: the golden and concave shapes only; or a folder of SHAPE.json polygons (default: builtin)",
    )
    p.add_argument("--only", nargs="+", metavar="NAME", help="only these shapes (by name)")
    p.add_argument("--n-inside", type=int_at_least(0), default=20, metavar="N", help="samples inside")
    p.add_argument("--n-outside", type=int_at_least(0), default=20, metavar="N", help="samples outside")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="sampling seed (default 0)")
    p.add_argument("--pin-radius", type=non_negative, default=0.0, metavar="MM")
    p.add_argument("--modes", nargs="+", choices=START_MODES, default=list(START_MODES), help="start modes")
    p.add_argument(
        "--time-budget",
        type=positive,
        default=60.0,
        metavar="S",
        help="seconds per shape and mode before the remaining samples are skipped (default 60)",
    )
    p.add_argument("--samples", action="store_true", help="with --json: every simulated start")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from app.errors import InvalidInputError
    from app.physics.simulation import require_engine
    from app.physics.validation import BAR, builtin_shapes, folder_shapes, validate_shapes

    require_engine()  # one clear error up front when the engine is missing
    if args.shapes in ("builtin", "golden"):
        shapes = builtin_shapes(knowledge=args.shapes == "builtin")
    else:
        shapes = folder_shapes(Path(args.shapes))
    if args.only:
        unknown = sorted(set(args.only) - {s.name for s in shapes})
        if unknown:
            raise InvalidInputError(f"no shapes named {unknown}")
        shapes = [s for s in shapes if s.name in set(args.only)]

    def progress(row: Any) -> None:
        if args.quiet:
            return
        parts = [f"{row.name}:"]
        if not row.verifications:
            parts.append(row.status)
        for mode, v in row.verifications.items():
            inside = "-" if v.inside_x0_rate is None else f"{100 * v.inside_x0_rate:.0f}%"
            parts.append(f"{mode} in->X0 {inside}")
        parts.append(f"({row.time_s:.1f} s)")
        print(" ".join(parts), file=sys.stderr, flush=True)

    report = validate_shapes(
        shapes,
        n_inside=args.n_inside,
        n_outside=args.n_outside,
        seed=args.seed,
        pin_radius=args.pin_radius,
        modes=tuple(args.modes),
        time_budget_s=args.time_budget,
        progress=progress,
    )
    if args.json:
        print(json.dumps(report.to_dict(samples=args.samples), allow_nan=False))
        return 0
    for line in report.table_lines():
        print(line)
    summary = report.summary()

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f}%"

    for group in ("trusted", "untrusted"):
        for mode in report.modes:
            pooled = summary[group][mode]
            rates = ", ".join(f"{k} {pct(v['rate'])} of {v['n']}" for k, v in pooled.items())
            print(f"{group} ({summary[group]['shapes']} shapes), {mode}: {rates}")
    below = ", ".join(summary["below_bar"]) or "none"
    print(f"inside -> X0 below {100 * BAR:.0f} % ({report.modes[0]}): {below}")
    print(f"{len(report.rows)} shapes in {report.time_s:.1f} s")
    return 0
