"""Timing of the multi-task kernel regression (SPEC §6, paper Algorithm 2), printed as markdown tables.

1. ``fit`` on the paper's size, 4 objects x 4 views (the paper: 4.8 ms in MATLAB; the issue's bar
   5 ms), and on 1,000 objects x 8 views (bar 10 s), for the quadratic design of Eq. 3 and the linear
   one: median wall time over repeats after one warm-up fit (of one round on 1,000 objects), rounds
   run, whether the stopping rule was met, ms per round and the L-step form chosen. Next to it the
   fit as it was before issue 5's speed work (bench/mtkr_reference.py: the same Algorithm 2 in
   vectorised numpy), timed in the same process on the same data, alternating with the current one
   so that both see the same load: its median, the speed-up (old median / new median) and
   ||W - W_old|| / ||W_old||, W = L S, how far apart the two fits are (rounding only: the same rounds
   of the same exact steps).
   Rows with a fixed number of rounds also give ||W - W_default|| / ||W_default|| against the same data
   fitted plainly with the default stopping rule: how far from it that budget stops. Extrapolated rows
   (``MTKRHyperparameters.extrapolate``: by default on where the views outnumber the L step's p K
   unknowns, so on for the 1,000-object rows and off for the 16-view ones) give the same gap, and
   have no reference columns (the reference fit has no extrapolation).
2. Zero-shot prediction without the shape context (bar 2 ms): ``predict_zero_shot`` for one new
   view from task weights (Eq. 9, 12), median over many calls.

The data are synthetic and realistic in size: m_x = 24 radial extents rho(phi_j) / l of star-shaped
silhouettes (a few random harmonics per object, perturbed per view), m_y = 2 + 16 label values drawn
from a planted low-rank quadratic model around each object's mean feature, plus noise 0.01.

Run from the repository root: ``python bench/bench_learning.py [--repeats N] [--repeats-large N]
[--quick] [--no-reference]``. The numbers are wall-clock on whatever else the machine is doing (the
load average is printed); the script asserts nothing. OpenBLAS's own threads spin against other work on
a loaded machine (a 100 ms fit can take 3 s): ``--blas-threads`` re-runs the script with
OPENBLAS_NUM_THREADS set (default 1).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
BENCH = Path(__file__).resolve().parent
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

import numpy as np  # noqa: E402
import scipy  # noqa: E402
import tables  # noqa: E402  (bench/tables.py: run as a script, bench/ is on sys.path)
from mtkr_reference import reference_fit  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from app.core.learning.mtkr import (  # noqa: E402
    Design,
    MTKRHyperparameters,
    MTKRModel,
    TaskData,
    design_matrix,
    fit_with_report,
    n_design_terms,
)

FloatArray = NDArray[np.float64]

M_X = 24  # radial extents per view
M_Y = 2 + 16  # (x0 / l, theta0, r_1 .. r_16)
SIGMA = 0.01  # label noise
BAR_SMALL_MS = 5.0
BAR_LARGE_S = 10.0
BAR_ZERO_SHOT_MS = 2.0


@dataclass(frozen=True)
class FitCase:
    label: str
    n_tasks: int
    n_views: int
    design: Design
    latent_k: int
    large: bool
    max_iter: int | None = None  # None: the default stopping rule (tol, max_iter)
    extrapolate: bool | None = None  # None: the default rule (on where N >= p K)


SMALL, LARGE = "16 views (4 x 4)", "8,000 views (1,000 x 8)"
CASES = (
    FitCase(SMALL, 4, 4, "quadratic", 2, False),
    FitCase(SMALL, 4, 4, "quadratic", 4, False),
    FitCase(SMALL, 4, 4, "linear", 2, False),
    FitCase(SMALL, 4, 4, "quadratic", 2, False, max_iter=10),
    FitCase(SMALL, 4, 4, "quadratic", 2, False, extrapolate=True),
    FitCase(LARGE, 1000, 8, "linear", 8, True, extrapolate=False),
    FitCase(LARGE, 1000, 8, "linear", 8, True),
    FitCase(LARGE, 1000, 8, "quadratic", 8, True, extrapolate=False),
    FitCase(LARGE, 1000, 8, "quadratic", 8, True),
    FitCase(LARGE, 1000, 8, "quadratic", 8, True, max_iter=10, extrapolate=False),
)


@dataclass(frozen=True)
class FitRow:
    case: FitCase
    repeats: int
    median_ms: float
    min_ms: float
    rounds: int
    converged: bool
    l_step: str
    extrapolated: bool
    old_median_ms: float | None = None  # the reference fit (bench/mtkr_reference.py), same process
    old_rounds: int | None = None
    old_gap: float | None = None  # ||W - W_old|| / ||W_old||


def radial_extents(harmonics: FloatArray, phases: FloatArray) -> FloatArray:
    """rho(phi_j) / max rho at M_X angles for rho = 1 + sum_h a_h cos(h phi + phase_h), h = 2, 3, ..."""
    phi = 2 * np.pi * np.arange(M_X) / M_X
    h = np.arange(2, 2 + len(harmonics))[:, None]
    rho = 1.0 + (harmonics[:, None] * np.cos(h * phi + phases[:, None])).sum(axis=0)
    extents: FloatArray = rho / rho.max()
    return extents


def knowledge_base(
    rng: np.random.Generator, n_tasks: int, n_views: int, planted_k: int = 4
) -> list[TaskData]:
    """Objects with views and labels from y = beta_k^T phi(x - c_k) + noise, beta_k = reshape(L* s*_k)."""
    p = n_design_terms(M_X, "quadratic")
    # label scale about 0.3; quadratic coefficients larger, as deviations of radial extents are ~0.05
    scale = np.concatenate([[0.3], np.full(M_X, 1.0), np.full(p - 1 - M_X, 3.0)])
    L_true = (scale[:, None, None] * rng.normal(size=(p, M_Y, planted_k))).reshape(
        p * M_Y, planted_k
    ) / planted_k
    tasks = []
    for k in range(n_tasks):
        harmonics = rng.uniform(0.0, 0.25, 4)
        phases = rng.uniform(0, 2 * np.pi, 4)
        X = np.stack(
            [
                radial_extents(harmonics + rng.normal(0, 0.03, 4), phases + rng.normal(0, 0.2, 4))
                for _ in range(n_views)
            ]
        )
        code = rng.normal(size=planted_k) * (rng.random(planted_k) < 0.75)
        beta = (L_true @ code).reshape(p, M_Y)
        Y = design_matrix(X, X.mean(axis=0)) @ beta + SIGMA * rng.normal(size=(n_views, M_Y))
        tasks.append(TaskData(f"object{k:04d}", X, Y))
    return tasks


def time_fit(case: FitCase, repeats: int, seed: int, reference: bool) -> tuple[FitRow, MTKRModel]:
    tasks = knowledge_base(np.random.default_rng(seed), case.n_tasks, case.n_views)
    hp = MTKRHyperparameters(latent_k=case.latent_k, design=case.design, extrapolate=case.extrapolate)
    if case.max_iter is not None:
        hp = replace(hp, max_iter=case.max_iter, tol=0.0)
    # warm-up: page faults, BLAS buffers, loading the compiled kernels; one round only when large
    warm = replace(hp, max_iter=1) if case.large else hp
    extrapolated = bool(fit_with_report(tasks, warm)[0].hyperparameters.extrapolate)
    reference = reference and not extrapolated  # the reference fit has no extrapolation
    if reference:
        reference_fit(tasks, warm)
    times, old_times = [], []
    model, report, old = None, None, None
    for _ in range(repeats):  # alternating, so that both fits see the same load
        t0 = time.perf_counter()
        model, report = fit_with_report(tasks, hp)
        times.append(1e3 * (time.perf_counter() - t0))
        if reference:
            t0 = time.perf_counter()
            old = reference_fit(tasks, hp)
            old_times.append(1e3 * (time.perf_counter() - t0))
    assert model is not None and report is not None
    gap = None
    if old is not None:
        W_old = old.L @ old.S
        gap = float(np.linalg.norm(np.asarray(model.L) @ np.asarray(model.S) - W_old) / np.linalg.norm(W_old))
    row = FitRow(
        case=case,
        repeats=repeats,
        median_ms=statistics.median(times),
        min_ms=min(times),
        rounds=model.n_iter,
        converged=model.converged,
        l_step=report.l_step_method,
        extrapolated=extrapolated,
        old_median_ms=statistics.median(old_times) if old_times else None,
        old_rounds=old.n_iter if old is not None else None,
        old_gap=gap,
    )
    return row, model


def time_zero_shot(model: MTKRModel, calls: int, seed: int) -> tuple[float, float]:
    """Median and minimum ms of one ``predict_zero_shot`` call for one new view (weights given)."""
    rng = np.random.default_rng(seed)
    weights = rng.random(model.n_tasks)
    x = np.asarray(model.centres[0]) + 0.01 * rng.normal(size=model.m_x)
    model.predict_zero_shot(weights, x)
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        model.predict_zero_shot(weights, x)
        times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times), min(times)


def _duration(ms: float, large: bool) -> str:
    return f"{ms / 1e3:.2f} s" if large else f"{ms:.2f} ms"


def machine_line() -> str:
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "(unset)")
    return tables.machine_line(
        f"numpy {np.__version__}", f"scipy {scipy.__version__}", f"OPENBLAS_NUM_THREADS={threads}"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument(
        "--repeats", type=int, default=None, help="timed fits of 16 views (default 50, quick 10)"
    )
    parser.add_argument(
        "--repeats-large", type=int, default=None, help="timed fits of 1,000 objects (default 3, quick 1)"
    )
    parser.add_argument("--calls", type=int, default=2000, help="timed zero-shot predictions per model")
    parser.add_argument(
        "--quick", action="store_true", help="fewer repeats; no quadratic fit on 1,000 objects"
    )
    parser.add_argument(
        "--no-reference", action="store_true", help="skip the pre-issue-5 fit (no speed-up columns)"
    )
    parser.add_argument(
        "--blas-threads", type=int, default=1, help="OPENBLAS_NUM_THREADS to run under (0: as is)"
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    wanted = str(args.blas_threads)
    if args.blas_threads > 0 and os.environ.get("OPENBLAS_NUM_THREADS") != wanted:
        # the variable is read when numpy loads OpenBLAS: start again with it set
        env = {**os.environ, "OPENBLAS_NUM_THREADS": wanted}
        os.execve(
            sys.executable, [sys.executable, __file__, *(argv if argv is not None else sys.argv[1:])], env
        )

    repeats: int = args.repeats if args.repeats is not None else (10 if args.quick else 50)
    repeats_large: int = args.repeats_large if args.repeats_large is not None else (1 if args.quick else 3)
    if min(repeats, repeats_large, args.calls) < 1:
        raise SystemExit("--repeats, --repeats-large and --calls must be >= 1")

    print(machine_line())
    print(
        f"\nm_x = {M_X}, m_y = {M_Y}, default hyperparameters except design and latent_k "
        f"({MTKRHyperparameters().as_dict()}); 'N rounds' rows run exactly N rounds (tol = 0)\n"
    )
    fits: list[FitRow] = []
    zero_shot: list[tuple[FitCase, float, float]] = []
    # W = L S of each default-stopping fit, to say how far a fixed budget of rounds stops from it
    reference: dict[tuple[int, str, int], FloatArray] = {}
    drift: dict[FitCase, float] = {}
    for case in CASES:
        if args.quick and case.large and case.design == "quadratic":
            continue
        row, model = time_fit(
            case, repeats_large if case.large else repeats, args.seed, not args.no_reference
        )
        fits.append(row)
        zero_shot.append((case, *time_zero_shot(model, args.calls, args.seed)))
        W = np.asarray(model.L) @ np.asarray(model.S)
        key = (case.n_tasks, case.design, case.latent_k)
        if case.max_iter is None and not row.extrapolated:
            reference[key] = W
        elif key in reference:
            drift[case] = float(np.linalg.norm(W - reference[key]) / np.linalg.norm(reference[key]))
        del model, W

    print("## Fit (Algorithm 2): median wall time, against the pre-issue-5 fit in the same process\n")
    rows = []
    for r in fits:
        bar = BAR_LARGE_S * 1e3 if r.case.large else BAR_SMALL_MS
        per_round = r.median_ms / r.rounds if r.rounds else float("nan")
        rounds = f"{r.rounds}{'' if r.converged or r.case.max_iter is not None else ' (cap)'}"
        if r.old_rounds is not None and r.old_rounds != r.rounds:
            rounds += f" (old {r.old_rounds})"
        rows.append(
            [
                r.case.label,
                r.case.design,
                str(r.case.latent_k),
                "default" if r.case.max_iter is None else f"{r.case.max_iter} rounds",
                ("yes" if r.extrapolated else "no") + (" (default)" if r.case.extrapolate is None else ""),
                str(r.repeats),
                _duration(r.median_ms, r.case.large),
                _duration(r.min_ms, r.case.large),
                rounds,
                f"{per_round:.2f}",
                r.l_step,
                _duration(r.old_median_ms, r.case.large) if r.old_median_ms is not None else "",
                f"{r.old_median_ms / r.median_ms:.1f}x" if r.old_median_ms is not None else "",
                f"{r.old_gap:.0e}" if r.old_gap is not None else "",
                f"{drift[r.case]:.1e}" if r.case in drift else "",
                f"{'yes' if r.median_ms <= bar else 'no'} ({bar / 1e3:g} s)"
                if r.case.large
                else f"{'yes' if r.median_ms <= bar else 'no'} ({bar:g} ms)",
            ]
        )
    tables.print_table(
        [
            "data",
            "design",
            "K",
            "stopping",
            "extrapolated",
            "repeats",
            "median",
            "min",
            "rounds",
            "ms / round",
            "L step",
            "old median",
            "speed-up",
            "W vs old",
            "W vs default",
            "within bar",
        ],
        rows,
    )
    print("## Zero-shot prediction, one view, shape context excluded: median over calls\n")
    rows = [
        [
            f"{c.n_tasks} tasks, {c.design}, K = {c.latent_k}"
            + ("" if c.max_iter is None else f", {c.max_iter} rounds")
            + ({None: "", True: ", extrapolated", False: ", plain"}[c.extrapolate]),
            str(args.calls),
            f"{1e3 * med:.1f} us",
            f"{1e3 * low:.1f} us",
            "yes" if med <= BAR_ZERO_SHOT_MS else "no",
        ]
        for c, med, low in zero_shot
    ]
    tables.print_table(["model", "calls", "median", "min", f"within {BAR_ZERO_SHOT_MS:g} ms"], rows)


if __name__ == "__main__":
    main()
