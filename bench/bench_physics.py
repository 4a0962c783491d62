"""Timing of the physics verification (issue 8), printed as markdown tables.

1. One simulated squeeze per start mode: median wall time and engine steps over the suggested starts
   and the samples of a verification (each squeeze is one sample).
2. One verification, ``verify_caging(result, pins, 20, 20)`` (2 suggested starts + 20 inside + 20
   outside), per start mode: median wall time over repeats with different seeds. The bar is 2 s.
   ``--core`` also times it with the core's quasi-static squeeze run from every start.

Run from the repository root: ``python bench/bench_physics.py [--repeats N] [--shapes ...]``. The
numbers are wall-clock on whatever else the machine is doing; the script asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from app.core.caging import caging_set  # noqa: E402
from app.core.pins import pin_configurations  # noqa: E402
from app.physics import START_MODES, pymunk_version, verify_caging  # noqa: E402
from app.physics.shapes import validation_shapes  # noqa: E402

DEFAULT_SHAPES = ("square", "rectangle", "ellipse_mouse", "hexagon", "mug_top", "piston", "star5", "cup_side")
BAR_S = 2.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="verifications per shape and mode")
    parser.add_argument("--shapes", nargs="+", default=list(DEFAULT_SHAPES))
    parser.add_argument("--core", action="store_true", help="also time verification with the core's check")
    parser.add_argument("--json", metavar="OUT.json", help="also write the numbers as JSON")
    args = parser.parse_args()
    shapes = validation_shapes()
    print(
        f"pymunk {pymunk_version()}, Python {platform.python_version()}, {os.cpu_count()} cores, "
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}, {args.repeats} repeats\n"
    )
    rows = []
    for name in args.shapes:
        result = caging_set(shapes[name])
        pins = pin_configurations(result)
        verify_caging(result, pins, 2, 2, seed=0)  # warm-up: imports, first engine space
        for mode in START_MODES:
            walls, squeeze_ms, steps, core_walls = [], [], [], []
            for repeat in range(args.repeats):
                t0 = time.perf_counter()
                v = verify_caging(result, pins, 20, 20, seed=repeat, mode=mode, time_budget_s=60.0)
                walls.append(time.perf_counter() - t0)
                squeeze_ms += [s.simulation.wall_ms for s in v.samples]
                steps += [s.simulation.steps for s in v.samples]
                if args.core:
                    t0 = time.perf_counter()
                    verify_caging(result, pins, 20, 20, seed=repeat, mode=mode, compare_core=True)
                    core_walls.append(time.perf_counter() - t0)
            rows.append(
                {
                    "shape": name,
                    "mode": mode,
                    "squeezes": len(squeeze_ms),
                    "squeeze_median_ms": statistics.median(squeeze_ms),
                    "squeeze_p90_ms": sorted(squeeze_ms)[int(0.9 * (len(squeeze_ms) - 1))],
                    "steps_median": statistics.median(steps),
                    "us_per_step": 1e3 * sum(squeeze_ms) / max(sum(steps), 1),
                    "verification_median_s": statistics.median(walls),
                    "verification_max_s": max(walls),
                    "with_core_median_s": statistics.median(core_walls) if core_walls else None,
                }
            )
            r = rows[-1]
            print(f"{name} {mode}: {r['verification_median_s']:.2f} s", file=sys.stderr, flush=True)

    head = "| shape | mode | squeeze median (ms) | p90 (ms) | steps | us/step | verification median (s) "
    head += "| max (s) |"
    if args.core:
        head += " with core check (s) |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for r in rows:
        line = (
            f"| {r['shape']} | {r['mode']} | {r['squeeze_median_ms']:.1f} | {r['squeeze_p90_ms']:.1f} | "
            f"{r['steps_median']:.0f} | {r['us_per_step']:.1f} | {r['verification_median_s']:.2f} | "
            f"{r['verification_max_s']:.2f} |"
        )
        if args.core:
            line += f" {r['with_core_median_s']:.2f} |"
        print(line)
    for mode in START_MODES:
        mine = [r for r in rows if r["mode"] == mode]
        med = statistics.median(r["verification_median_s"] for r in mine)
        squeeze = statistics.median(r["squeeze_median_ms"] for r in mine)
        worst = max(r["verification_max_s"] for r in mine)
        print(
            f"\n{mode}: median verification {med:.2f} s (bar {BAR_S:g} s), worst {worst:.2f} s; "
            f"median squeeze {squeeze:.1f} ms"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
