"""Timing and memory of the analytic caging set (SPEC §2-3), printed as markdown tables.

1. ``caging_set`` per shape and grid: median total and per-stage wall time over repeats, after one
   warm-up call (numba JIT or cache load), and grid cells per second.
2. The same process times the slow twin ``tests.twins.slow_grasp_function`` (shapely, one
   configuration at a time) on a random sample of grid cells, extrapolates it to the full grid, and
   checks on that sample that it agrees with the compiled landscape.
3. Peak resident memory of one full computation per grid, each in a fresh subprocess, against the
   baseline of a child that only imports the modules (and of one that also ran a tiny warm-up).
4. The pin configurations' squeeze (``app.core.squeeze``, compiled) per shape at the target grid,
   from random starts, against the same search in plain numpy (``tests.twins.numpy_squeeze``) in the
   same process: median ms per descent, the ratio, and whether every path came out the same.

Run from the repository root: ``python bench/bench_caging.py [--repeats N] [--quick]``. The numbers
are wall-clock on whatever else the machine is doing; the script asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
# tests.twins lives in the tests package, which is not installed: reach it from the checkout
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import tables  # noqa: E402  (bench/tables.py: run as a script, bench/ is on sys.path)

from app.core.caging import CagingResult, caging_set  # noqa: E402

FloatArray = NDArray[np.float64]
GridShape = tuple[int, int, int]

REFERENCE_SHAPES = ROOT / "tests" / "golden" / "reference_caging" / "shapes"
DEFAULT_SHAPES = ("square", "mug_top", "piston", "star5")
GRIDS: tuple[GridShape, ...] = ((41, 41, 90), (81, 81, 180), (121, 121, 360))
LARGE_CELLS = 121 * 121 * 360  # grids this big get ``--repeats-large`` repeats
WARMUP_GRID: GridShape = (11, 11, 8)
STAGES = ("grid", "landscape", "minima", "floods", "families", "section", "total")
TARGET_GRID: GridShape = (81, 81, 180)
TARGET_MS = 100.0
MEMORY_BAR_KIB = 1024 * 1024  # the bar: 1 GiB peak at 121 x 121 x 360


@dataclass(frozen=True)
class TimingRow:
    shape: str
    grid: GridShape
    repeats: int
    median_ms: dict[str, float]
    min_total_ms: float
    status: str


@dataclass(frozen=True)
class ReferenceRow:
    shape: str
    grid: GridShape
    sample: int
    slow_us_per_cell: float
    landscape_ns_per_cell: float
    total_ns_per_cell: float
    max_abs_diff: float
    inf_mismatches: int


def grid_label(grid: GridShape) -> str:
    return "x".join(str(n) for n in grid)


def parse_grid(text: str) -> GridShape:
    parts = [int(p) for p in text.lower().split("x")]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"grid must look like 81x81x180, got {text!r}")
    return parts[0], parts[1], parts[2]


def cells(grid: GridShape) -> int:
    return grid[0] * grid[1] * grid[2]


def load_shape(name: str) -> FloatArray:
    """A reference silhouette, (N, 2) float64 mm."""
    path = REFERENCE_SHAPES / f"{name}.json"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in REFERENCE_SHAPES.glob("*.json")))
        raise SystemExit(f"unknown shape {name!r}; known: {known}")
    return np.asarray(json.loads(path.read_text())["points"], dtype=np.float64)


def machine_line() -> str:
    coretype = os.environ.get("OPENBLAS_CORETYPE")
    return tables.machine_line(
        f"numpy {np.__version__}",
        f"numba {numba.__version__}",
        f"numba threads {numba.get_num_threads()} "
        f"(threading layer setting {getattr(numba.config, 'THREADING_LAYER', '?')})",
        f"OPENBLAS_CORETYPE={coretype if coretype is not None else '(unset)'} "
        "(may be set by the environment; left unchanged)",
    )


# ---------------------------------------------------------------------------------------------------
# 1 + 2: timings and the slow twin, in this process


def time_caging(
    name: str, points: FloatArray, grid: GridShape, repeats: int, pin_radius: float
) -> tuple[TimingRow, CagingResult]:
    """Median per-stage timings of ``repeats`` calls after one warm-up; also the last result."""
    result = caging_set(points, pin_radius, grid)  # warm-up: JIT compile or cache load, page faults
    runs: list[dict[str, float]] = []
    for _ in range(repeats):
        result = caging_set(points, pin_radius, grid)
        runs.append(result.timings_ms)
    median_ms = {stage: statistics.median(run[stage] for run in runs) for stage in STAGES}
    row = TimingRow(
        shape=name,
        grid=grid,
        repeats=repeats,
        median_ms=median_ms,
        min_total_ms=min(run["total"] for run in runs),
        status=result.status.value,
    )
    return row, result


def compare_with_twin(
    name: str, result: CagingResult, timing: TimingRow, sample: int, rng: np.random.Generator
) -> ReferenceRow:
    """Time the slow twin on ``sample`` random grid cells and compare it with ``result.landscape``."""
    from tests.twins import slow_grasp_function  # shapely: imported here, so memory children skip it

    grid = result.grid
    landscape = result.landscape
    n_cells = landscape.size
    flat = rng.choice(n_cells, size=min(sample, n_cells), replace=False)
    ix, iy, it = np.unravel_index(flat, landscape.shape)
    X = np.column_stack([grid.xs[ix], grid.ys[iy], grid.thetas[it]])
    t0 = time.perf_counter()
    slow = slow_grasp_function(result.polygon, X, result.pin_radius)
    slow_s = time.perf_counter() - t0
    fast = landscape.ravel()[flat]
    both_finite = np.isfinite(slow) & np.isfinite(fast)
    inf_mismatches = int(np.count_nonzero(np.isfinite(slow) != np.isfinite(fast)))
    max_abs_diff = float(np.abs(slow[both_finite] - fast[both_finite]).max()) if both_finite.any() else 0.0
    return ReferenceRow(
        shape=name,
        grid=timing.grid,
        sample=len(flat),
        slow_us_per_cell=1e6 * slow_s / len(flat),
        landscape_ns_per_cell=1e6 * timing.median_ms["landscape"] / n_cells,
        total_ns_per_cell=1e6 * timing.median_ms["total"] / n_cells,
        max_abs_diff=max_abs_diff,
        inf_mismatches=inf_mismatches,
    )


def compare_squeeze(shapes: dict[str, FloatArray], starts: int, rng: np.random.Generator) -> None:
    """Section 4: the compiled descent against ``tests.twins.numpy_squeeze``, same starts and seeds."""
    from app.core.squeeze import squeeze
    from tests.twins import numpy_squeeze

    print(f"## Squeeze: compiled descent against the numpy one, {starts} random starts per shape\n")
    table = []
    for name, points in shapes.items():
        result = caging_set(points, grid_shape=TARGET_GRID)
        radius = result.grid.radius
        compiled, plain, same, steps = [], [], 0, []
        squeeze(result.polygon, (0.0, 0.0, 0.0), result.grid)  # compile or load the kernel
        for seed in range(starts):
            x, y = rng.uniform(-0.4 * radius, 0.4 * radius, 2)
            start = (float(x), float(y), float(rng.uniform(-np.pi, np.pi)))
            t0 = time.perf_counter()
            got = squeeze(result.polygon, start, result.grid, result.pin_radius, seed=seed)
            t1 = time.perf_counter()
            path, escaped = numpy_squeeze(result.polygon, start, result.grid, result.pin_radius, seed)
            t2 = time.perf_counter()
            compiled.append(t1 - t0)
            plain.append(t2 - t1)
            steps.append(len(got.path))
            same += got.escaped == escaped and got.path.shape == path.shape and bool((got.path == path).all())
        c, n = statistics.median(compiled), statistics.median(plain)
        table.append(
            [
                name,
                str(int(statistics.median(steps))),
                f"{1e3 * c:.2f}",
                f"{1e3 * n:.2f}",
                f"{n / c:.1f}x",
                f"{same}/{starts}",
            ]
        )
    tables.print_table(
        ["shape", "path points (median)", "compiled ms", "numpy ms", "ratio", "same path"], table
    )


def print_timings(rows: list[TimingRow]) -> None:
    print("## Analytic caging set: median wall time per call (ms)\n")
    columns = ["shape", "grid", "cells", "status", "repeats", *STAGES, "min total", "Mcells/s"]
    table = []
    for r in rows:
        n = cells(r.grid)
        stage_cells = [f"{r.median_ms[stage]:.1f}" for stage in STAGES]
        rate = n / (r.median_ms["total"] / 1e3) / 1e6
        table.append(
            [
                r.shape,
                grid_label(r.grid),
                f"{n:,}",
                r.status,
                str(r.repeats),
                *stage_cells,
                f"{r.min_total_ms:.1f}",
                f"{rate:.1f}",
            ]
        )
    tables.print_table(columns, table)
    at_target = [r.median_ms["total"] for r in rows if r.grid == TARGET_GRID]
    if at_target:
        print(
            f"Median per stage is taken stage by stage, so the stages need not sum to the total. "
            f"At {grid_label(TARGET_GRID)} the slowest shape's median total is {max(at_target):.1f} ms "
            f"(context, not asserted: <= {TARGET_MS:.0f} ms on the 2-core reference machine).\n"
        )


def print_reference(rows: list[ReferenceRow]) -> None:
    print("## Against the slow twin (tests.twins.slow_grasp_function, shapely), same process\n")
    columns = [
        "shape",
        "grid",
        "sample",
        "twin us/cell",
        "twin full grid s (extrapolated)",
        "landscape ns/cell",
        "pipeline ns/cell",
        "twin / landscape",
        "twin / pipeline",
        "max abs diff (mm)",
        "inf mismatches",
    ]
    table = []
    for r in rows:
        twin_ns = 1e3 * r.slow_us_per_cell
        table.append(
            [
                r.shape,
                grid_label(r.grid),
                str(r.sample),
                f"{r.slow_us_per_cell:.1f}",
                f"{r.slow_us_per_cell * cells(r.grid) / 1e6:.1f}",
                f"{r.landscape_ns_per_cell:.2f}",
                f"{r.total_ns_per_cell:.1f}",
                f"{twin_ns / r.landscape_ns_per_cell:,.0f}x",
                f"{twin_ns / r.total_ns_per_cell:,.0f}x",
                f"{r.max_abs_diff:.2e}",
                str(r.inf_mismatches),
            ]
        )
    tables.print_table(columns, table)
    print(
        "twin / landscape: the twin's per-cell cost over the compiled landscape stage's; twin / pipeline: "
        "over the whole caging_set call (landscape, minima, floods, families, section), per cell. "
        "Agreement is over the sampled cells where both are finite; an inf mismatch is a cell one "
        "calls infeasible and the other does not.\n"
    )


# ---------------------------------------------------------------------------------------------------
# 3: peak memory, one fresh subprocess per measurement


def vm_hwm_kib() -> int | None:
    """Peak RSS of this address space (VmHWM, KiB), or None where /proc is not available."""
    try:
        status = Path("/proc/self/status").read_text()
    except OSError:
        return None
    for line in status.splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    return None


def child(spec: str, pin_radius: float) -> None:
    """Run one memory measurement and print it as JSON: 'import', 'warm' or 'SHAPE:NXxNYxNT'."""
    out: dict[str, float | str | None] = {"spec": spec}
    if spec != "import":
        # the same tiny warm-up in every non-import child, so JIT / cache-load memory is in the baseline
        caging_set(load_shape("square"), pin_radius, WARMUP_GRID)
    if spec not in ("import", "warm"):
        name, _, grid_text = spec.partition(":")
        result = caging_set(load_shape(name), pin_radius, parse_grid(grid_text))
        out["total_ms"] = result.timings_ms["total"]
    out["maxrss_kib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    out["hwm_kib"] = vm_hwm_kib()
    print(json.dumps(out))


@dataclass(frozen=True)
class MemoryRow:
    label: str
    grid: GridShape | None
    maxrss_kib: float
    hwm_kib: float | None


def run_child(spec: str, pin_radius: float) -> tuple[float, float | None]:
    """(ru_maxrss, VmHWM) in KiB of a fresh interpreter running ``child(spec)``."""
    command = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        spec,
        "--pin-radius",
        str(pin_radius),
    ]
    done = subprocess.run(command, capture_output=True, text=True, check=False, cwd=ROOT)
    if done.returncode != 0:
        raise SystemExit(f"memory child {spec!r} failed ({done.returncode}):\n{done.stderr}")
    parsed = json.loads(done.stdout.strip().splitlines()[-1])
    hwm = parsed["hwm_kib"]
    return float(parsed["maxrss_kib"]), (float(hwm) if hwm is not None else None)


def measure_memory(shapes: list[str], grids: list[GridShape], pin_radius: float) -> list[MemoryRow]:
    """The two baselines, then one child per (grid, shape)."""
    rows = [
        MemoryRow("(imports only)", None, *run_child("import", pin_radius)),
        MemoryRow(f"(imports + {grid_label(WARMUP_GRID)} warm-up)", None, *run_child("warm", pin_radius)),
    ]
    rows.extend(
        MemoryRow(name, grid, *run_child(f"{name}:{grid_label(grid)}", pin_radius))
        for grid in grids
        for name in shapes
    )
    return rows


def print_memory(rows: list[MemoryRow]) -> None:
    print("## Peak resident memory of a fresh process\n")
    mib = 1024.0

    def peak(row: MemoryRow) -> float:
        return row.hwm_kib if row.hwm_kib is not None else row.maxrss_kib

    warm = peak(rows[1])
    columns = [
        "shape",
        "grid",
        "cells",
        "peak RSS MiB (VmHWM)",
        "over warm baseline MiB",
        "bytes/cell",
        "ru_maxrss MiB",
        "< 1 GiB",
    ]
    table = []
    for row in rows:
        extra = peak(row) - warm
        n = cells(row.grid) if row.grid is not None else 0
        table.append(
            [
                row.label,
                grid_label(row.grid) if row.grid is not None else "-",
                f"{n:,}" if n else "-",
                f"{peak(row) / mib:.0f}",
                f"{extra / mib:.0f}" if row is not rows[0] else "-",
                f"{1024 * extra / n:.0f}" if n else "-",
                f"{row.maxrss_kib / mib:.0f}",
                ("yes" if max(peak(row), row.maxrss_kib) < MEMORY_BAR_KIB else "NO") if n else "-",
            ]
        )
    tables.print_table(columns, table)
    print(
        "Each grid row is one process: imports, the tiny warm-up, then one caging_set call. VmHWM is the "
        "peak of the child's own address space. ru_maxrss (RUSAGE_SELF) is read too, but on Linux it "
        "also carries the high-water mark of the process image replaced by exec, i.e. of the spawning "
        "benchmark, so the children are spawned before the benchmark allocates anything large. The "
        "issue's bar: a peak under 1 GiB at 121x121x360.\n"
    )


# ---------------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--repeats", type=int, default=None, help="timed calls per grid (default 7, quick 2)")
    parser.add_argument(
        "--repeats-large",
        type=int,
        default=None,
        help=f"at most this many on grids of >= {LARGE_CELLS:,} cells (default 3, quick 1)",
    )
    parser.add_argument("--quick", action="store_true", help="fewer repeats, samples and memory children")
    parser.add_argument(
        "--shapes", nargs="+", default=list(DEFAULT_SHAPES), help="reference shape names, or 'all'"
    )
    parser.add_argument("--grids", nargs="+", type=parse_grid, default=list(GRIDS), help="e.g. 81x81x180")
    parser.add_argument(
        "--sample", type=int, default=None, help="twin configurations (default 2000, quick 300)"
    )
    parser.add_argument("--pin-radius", type=float, default=0.0, help="mm")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-memory", action="store_true", help="skip the subprocess memory table")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)

    if args.child is not None:
        child(args.child, args.pin_radius)
        return

    repeats: int = args.repeats if args.repeats is not None else (2 if args.quick else 7)
    repeats_large: int = args.repeats_large if args.repeats_large is not None else (1 if args.quick else 3)
    sample: int = args.sample if args.sample is not None else (300 if args.quick else 2000)
    if repeats < 1 or repeats_large < 1 or sample < 1:
        raise SystemExit("--repeats, --repeats-large and --sample must be >= 1")
    shape_names: list[str] = args.shapes
    if shape_names == ["all"]:
        shape_names = sorted(p.stem for p in REFERENCE_SHAPES.glob("*.json"))
    grids: list[GridShape] = args.grids
    shapes = {name: load_shape(name) for name in shape_names}

    print(machine_line())
    print()
    # quick: one shape per grid; the landscape and flood buffers scale with the cells, not the shape
    memory = (
        None
        if args.no_memory
        else measure_memory(shape_names[:1] if args.quick else shape_names, grids, args.pin_radius)
    )
    rng = np.random.default_rng(args.seed)
    timings: list[TimingRow] = []
    references: list[ReferenceRow] = []
    for grid in grids:
        n = min(repeats, repeats_large) if cells(grid) >= LARGE_CELLS else repeats
        for name, points in shapes.items():
            row, result = time_caging(name, points, grid, n, args.pin_radius)
            timings.append(row)
            references.append(compare_with_twin(name, result, row, sample, rng))
            del result  # one landscape alive at a time
    print_timings(timings)
    print_reference(references)
    if memory is not None:
        print_memory(memory)
    compare_squeeze(shapes, 10 if args.quick else 40, rng)


if __name__ == "__main__":
    main()
