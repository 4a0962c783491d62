"""OpenCV's shape-context distance on contour pairs, timed; one JSON object on stdout.

Standalone: imports numpy, cv2 (from ``opencv-contrib-python-headless``) and the standard library only,
never ``app``, because it runs in the throwaway virtualenv made by ``bench/reference_env.py``
(opencv-contrib and the project's opencv-python-headless cannot share an environment).

Input: an .npz file (read with ``allow_pickle=False``) holding ``a_0, b_0, a_1, b_1, ...``, each an
(n_i, 2) float array of contour points (x, y; any unit, see "Scale" below), and optionally ``labels``, a
string array with one name per pair. Pairs may have different point counts, and a and b need not have
the same count. Settings come from the flags (defaults: the issue's 12 angular x 5 radial bins, radii
0.125 .. 2 of the mean distance, 3 TPS iterations, no rotation invariance).

For each pair: one untimed warm-up call, then ``--repeats`` timed calls of
``extractor.computeDistance(a, b)`` (``time.perf_counter``), reporting the distance and the median, min
and max milliseconds. ``median_ms`` at the top level is the median of the per-pair medians.

What ``ShapeContextDistanceExtractor.computeDistance`` does (opencv_contrib modules/shape, sc_dis.cpp,
tps_trans.cpp, hist_cost.cpp; checked against the 5.1 wheel where noted) and what matters for a
like-for-like comparison:

- It uses exactly the points it is given: no resampling, no subsampling; cost grows with n (about
  4 / 17 / 90 ms for 50 / 100 / 200 points here). So "100 points" means the caller samples 100 points,
  as ``bench_shape.py`` does for both sides. Points must be (n, 1, 2) or (1, n, 2) float32 (two
  channels); a plain (n, 2) array fails its channel assertion, so this script reshapes.
- ``iterations`` = rounds of: shape contexts of both sets (O(n^2) each, set 2 recomputed every round
  although it never moves), chi-square cost matrix with 25 dummy rows/columns at cost 0.2 (the
  defaults of ``createChiHistogramCostExtractor``), a Jonker-Volgenant style assignment on the
  (n + 25)^2 matrix, a TPS fit on the real-to-real matches and a warp of set 1 onto set 2. The distance
  returned is from the last round's cost matrix, i.e. before the last warp, so 3 iterations means 3
  matchings and 3 TPS fits, the third of which only adds bending energy.
- The shape-context term is not the assignment cost: it is max(mean of row minima, mean of column
  minima) of the real-point block of the cost matrix (a symmetric nearest-neighbour cost, verified
  with numpy against the wheel). The assignment is used only to pick TPS correspondences.
- The returned value is ``1.0 * sc_cost + 0.3 * sum over rounds of |Q_xx * Q_yy|`` with
  ``Q = w^T K w`` (TPS bending, product of the x and y parts, K's diagonal holding the regulariser).
  Image-appearance weight is 0.
- Regularisation: the extractor calls ``setRegularizationParameter(beta)`` on its TPS transformer
  every round with ``beta = (mean pairwise distance of the current set 1)^2``, so the value passed to
  ``createThinPlateSplineShapeTransformer`` has no effect (verified: 0, 1 and 1e4 give the same
  distance). ``--regularisation`` is passed anyway and reported, for the record.
- Set 2's log-polar radii are normalised by set 1's mean distance (not its own), so the first round
  is scale-sensitive when a and b differ in size; the distance is asymmetric (d(a, b) != d(b, a)).
- The "outlier" bookkeeping is a no-op in this code (inlier vectors are reserved, never resized),
  so every point takes part in every histogram.
- Scale: the TPS system is solved in float32 with ``cv::solve(DECOMP_LU)``, whose singularity test is
  an absolute pivot threshold. On large origin-centred coordinates (seen from a mean pairwise distance
  of about 150-200 upwards; not seen on MPEG-7 contours in their positive image-pixel coordinates) the
  solve reports "singular" and returns zeros, set 1 collapses to the origin, and the shape-context
  term becomes exactly 0.5 (chi-square against empty histograms), plus any bending of earlier rounds.
  Below that the distance is scale-invariant (identical from mean distance 0.01 to 150). Pass
  contours in a unit-sized frame (``bench_shape.py`` does by default).
- Single-threaded in effect: ``cv2.setNumThreads`` (``--threads``) changes the time by under 10 %.

Output JSON keys: ``cv2_version``, ``numpy_version``, ``python_version``, ``cv2_threads``,
``settings`` (as passed and as read back from the extractor, plus the cost extractor's dummies and
default cost and the weights), ``repeats``, ``pairs`` (``label``, ``n_a``, ``n_b``, ``distance``,
``median_ms``, ``min_ms``, ``max_ms``), ``median_ms``, ``min_pair_median_ms``, ``max_pair_median_ms``.

Run: ``python opencv_shape_context.py PAIRS.npz [--repeats 21] [--angular-bins 12] [--radial-bins 5]
[--inner-radius 0.125] [--outer-radius 2] [--iterations 3] [--rotation-invariant]
[--regularisation 0] [--threads N]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

Contour = NDArray[np.float32]  # (n, 1, 2), OpenCV's two-channel point layout
# mypy reads the cv2 stubs of the main environment's opencv-python-headless, which has no shape module
shape_cv2: Any = cv2


def load_pairs(path: Path) -> tuple[list[tuple[Contour, Contour]], list[str]]:
    """The ``a_i``, ``b_i`` arrays of ``path`` as (n, 1, 2) float32, and the pair labels."""
    with np.load(path, allow_pickle=False) as data:
        keys = set(data.files)
        pairs: list[tuple[Contour, Contour]] = []
        i = 0
        while f"a_{i}" in keys or f"b_{i}" in keys:
            if f"a_{i}" not in keys or f"b_{i}" not in keys:
                raise SystemExit(f"{path}: pair {i} needs both a_{i} and b_{i}")
            both = []
            for key in (f"a_{i}", f"b_{i}"):
                arr = np.asarray(data[key], dtype=np.float32)
                if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 3:
                    raise SystemExit(f"{path}: {key} must be (n >= 3, 2) points, got shape {arr.shape}")
                if not np.isfinite(arr).all():
                    raise SystemExit(f"{path}: {key} has non-finite coordinates")
                both.append(np.ascontiguousarray(arr.reshape(-1, 1, 2)))
            pairs.append((both[0], both[1]))
            i += 1
        if not pairs:
            raise SystemExit(f"{path}: no a_0 / b_0 arrays (keys: {sorted(keys)})")
        labels = [str(s) for s in data["labels"]] if "labels" in keys else [str(k) for k in range(i)]
    if len(labels) != len(pairs):
        raise SystemExit(f"{path}: {len(labels)} labels for {len(pairs)} pairs")
    return pairs, labels


def build_extractor(args: argparse.Namespace) -> Any:
    """``cv2.ShapeContextDistanceExtractor`` with the chi-square cost and a TPS transformer."""
    transformer = shape_cv2.createThinPlateSplineShapeTransformer(args.regularisation)
    extractor = shape_cv2.createShapeContextDistanceExtractor(
        args.angular_bins,
        args.radial_bins,
        args.inner_radius,
        args.outer_radius,
        args.iterations,
        shape_cv2.createChiHistogramCostExtractor(),
        transformer,
    )
    extractor.setRotationInvariant(args.rotation_invariant)
    return extractor


def read_back(extractor: Any, args: argparse.Namespace) -> dict[str, Any]:
    """The settings as the extractor holds them, so a mismatch with the flags shows in the output."""
    cost = extractor.getCostExtractor()
    return {
        "requested": {
            "angular_bins": args.angular_bins,
            "radial_bins": args.radial_bins,
            "inner_radius": args.inner_radius,
            "outer_radius": args.outer_radius,
            "iterations": args.iterations,
            "rotation_invariant": args.rotation_invariant,
            "regularisation": args.regularisation,
        },
        "extractor": {
            "angular_bins": extractor.getAngularBins(),
            "radial_bins": extractor.getRadialBins(),
            "inner_radius": extractor.getInnerRadius(),
            "outer_radius": extractor.getOuterRadius(),
            "iterations": extractor.getIterations(),
            "rotation_invariant": bool(extractor.getRotationInvariant()),
            "shape_context_weight": extractor.getShapeContextWeight(),
            "bending_energy_weight": extractor.getBendingEnergyWeight(),
            "image_appearance_weight": extractor.getImageAppearanceWeight(),
            "cost_extractor_dummies": cost.getNDummies(),
            "cost_extractor_default_cost": cost.getDefaultCost(),
            "transformer": "ThinPlateSplineShapeTransformer",
            "regularisation_note": "overwritten each iteration by (mean distance of set 1)^2",
        },
    }


def time_pair(extractor: Any, a: Contour, b: Contour, repeats: int) -> tuple[float, list[float]]:
    """The distance d(a, b) and the wall time (ms) of ``repeats`` calls after one warm-up."""
    distance = float(extractor.computeDistance(a, b))  # warm-up: allocations, page faults
    times_ms = []
    for _ in range(repeats):
        started = time.perf_counter()
        extractor.computeDistance(a, b)
        times_ms.append(1e3 * (time.perf_counter() - started))
    return distance, times_ms


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    parser.add_argument("pairs", type=Path, help=".npz with a_0, b_0, a_1, b_1, ... (n, 2) and labels")
    parser.add_argument("--repeats", type=int, default=21, help="timed calls per pair (default 21)")
    parser.add_argument("--angular-bins", type=int, default=12)
    parser.add_argument("--radial-bins", type=int, default=5)
    parser.add_argument("--inner-radius", type=float, default=0.125, help="of the mean distance")
    parser.add_argument("--outer-radius", type=float, default=2.0, help="of the mean distance")
    parser.add_argument("--iterations", type=int, default=3, help="TPS rounds (>= 1)")
    parser.add_argument("--rotation-invariant", action="store_true")
    parser.add_argument(
        "--regularisation", type=float, default=0.0, help="TPS parameter (overwritten by OpenCV)"
    )
    parser.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads (default: leave)")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.iterations < 1 or args.angular_bins < 1 or args.radial_bins < 2:
        parser.error("repeats, iterations, angular bins must be >= 1 and radial bins >= 2")
    if not 0 < args.inner_radius < args.outer_radius:
        parser.error(f"need 0 < inner radius < outer radius, got {args.inner_radius}, {args.outer_radius}")
    if not hasattr(cv2, "createShapeContextDistanceExtractor"):
        raise SystemExit(f"cv2 {cv2.__version__} has no shape module: install opencv-contrib-python-headless")
    if args.threads is not None:
        cv2.setNumThreads(args.threads)

    pairs, labels = load_pairs(args.pairs)
    extractor = build_extractor(args)
    rows: list[dict[str, Any]] = []
    for label, (a, b) in zip(labels, pairs, strict=True):
        distance, times_ms = time_pair(extractor, a, b, args.repeats)
        rows.append(
            {
                "label": label,
                "n_a": int(a.shape[0]),
                "n_b": int(b.shape[0]),
                "distance": distance,
                "median_ms": statistics.median(times_ms),
                "min_ms": min(times_ms),
                "max_ms": max(times_ms),
            }
        )
    medians = [row["median_ms"] for row in rows]
    out = {
        "cv2_version": cv2.__version__,
        "numpy_version": np.__version__,
        "python_version": platform.python_version(),
        "cv2_threads": cv2.getNumThreads(),
        "settings": read_back(extractor, args),
        "repeats": args.repeats,
        "pairs": rows,
        "median_ms": statistics.median(medians),
        "min_pair_median_ms": min(medians),
        "max_pair_median_ms": max(medians),
    }
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
