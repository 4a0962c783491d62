"""Timing of the shape-context distance (issue 4, "Numbers"), printed as markdown tables.

1. Pairwise distance, 100 points, with TPS: ours (``app.core.shape``: ``describe`` of both contours plus
   ``match``, all timed, as OpenCV's ``computeDistance`` does everything) against OpenCV's
   ``ShapeContextDistanceExtractor`` on the same point sets in the same run. OpenCV's extractor lives
   in opencv-contrib, which cannot share an environment with the project's opencv-python-headless, so
   ``bench/reference_env.py`` runs ``bench/opencv_shape_context.py`` in a throwaway virtualenv (made
   under ~/.cache/cagenet/ on first use, with pip) and reads its JSON. The bar: ours >= 10x faster.
   Ours runs twice: with the service's settings (``ShapeContextSettings()``: tangent-relative
   histograms, mirror matching, the order-preserving DP over every cyclic shift, one TPS
   re-estimation), which the bar is about, and with OpenCV's own flags (fixed frame, no mirror,
   Hungarian assignment with 25 % dummies at cost 0.2, three TPS iterations, nearest-cost D_sc), the
   like-for-like pipeline.
2. One query against 1,400 stored views (``--index``): the 980 MPEG-7 silhouettes plus 420 of them
   turned by 30-330 degrees, described once into a ``ShapeIndex``; 20 queries (a silhouette from
   each of 20 classes, turned by 17 degrees so that it is not a stored view) with shortlists 50 and
   100: median and max wall time per query, the cheap stage alone, and how many of the exhaustive
   ranking's top 40 (2 x class size, the bull's-eye window) the shortlist keeps.
3. The full 980-shape bull's-eye run is timed with the CLI: ``cagenet bullseye DIR --workers 2 --json``
   (its last line has ``seconds``).

Shapes: 100-point contours (evenly spaced by arc length along the largest external contour) of MPEG-7
silhouettes from ../shared/data/mpeg7/png (same-class and cross-class pairs), and synthetic outlines,
so the bench runs without shared data. Both sides get identical float32-representable arrays. By
default each contour is centred on its point mean and scaled to unit mean pairwise distance
(``--frame unit``): OpenCV's float32 TPS solve fails on large origin-centred coordinates and then
returns 0.5 for any pair (see opencv_shape_context.py); ``--frame pixels`` passes image pixels as found.

Every figure is the median of N repeats after one warm-up call per pair. Distances are reported side by
side; they are on different scales (OpenCV adds 0.3 x its TPS bending term to a nearest-neighbour
chi-square cost) and are not compared.

Run from the repository root: ``python bench/bench_shape.py [--repeats N] [--quick] [--mpeg7 DIR]
[--frame unit|pixels] [--no-opencv] [--index]``. Wall-clock on whatever else the machine is doing; the script
asserts nothing.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
BENCH = Path(__file__).resolve().parent
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

import tables  # noqa: E402  (bench/tables.py: run as a script, bench/ is on sys.path)
from reference_env import OpenCVSettings, ReferenceEnvError, run_opencv_reference  # noqa: E402

from app.core.geometry import resample_outline  # noqa: E402

FloatArray = NDArray[np.float64]
Pair = tuple[FloatArray, FloatArray]

DEFAULT_MPEG7 = ROOT / ".." / "shared" / "data" / "mpeg7" / "png"
N_POINTS = 100
SPEEDUP_BAR = 10.0
# 5 same-class and 5 cross-class pairs of real silhouettes, spread over the 49 classes present
MPEG7_PAIRS = (
    (("apple", 1), ("apple", 2)),
    (("bird", 3), ("bird", 4)),
    (("device1", 1), ("device1", 5)),
    (("hammer", 1), ("hammer", 2)),
    (("teddy", 1), ("teddy", 7)),
    (("Heart", 1), ("apple", 1)),
    (("bottle", 1), ("spoon", 1)),
    (("fish", 1), ("lmfish", 1)),
    (("horseshoe", 1), ("key", 1)),
    (("butterfly", 1), ("cattle", 1)),
)
# OpenCV's result when its TPS solve reports "singular" and set 1 collapses (opencv_shape_context.py)
OPENCV_COLLAPSED = 0.5


@dataclass(frozen=True)
class ShapePair:
    label: str
    kind: str  # "same class", "cross class" or "synthetic"
    a: FloatArray  # (n, 2) float64, in the bench frame (see --frame)
    b: FloatArray


# ---------------------------------------------------------------------------------------------------
# shapes


def mpeg7_contour_px(path: Path, n: int) -> FloatArray:
    """``n`` points evenly spaced by arc length on the largest external contour, (n, 2) image px."""
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise SystemExit(f"cv2 could not read {path}")
    mask = (image > 127).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise SystemExit(f"{path}: no foreground")
    largest = max(contours, key=cv2.contourArea)
    outline_px = np.asarray(largest, dtype=np.float64).reshape(-1, 2)
    return resample_outline(outline_px, n)


def polar_outline(radius: Callable[[FloatArray], FloatArray], n: int, dense: int = 4000) -> FloatArray:
    """A star-shaped outline r(theta), densely traced then resampled to ``n`` points by arc length."""
    theta = np.linspace(0.0, 2.0 * math.pi, dense, endpoint=False)
    r = radius(theta)
    return resample_outline(np.column_stack([r * np.cos(theta), r * np.sin(theta)]), n)


def synthetic_pairs(n: int) -> list[ShapePair]:
    """Four pairs of analytic outlines (arbitrary units, about 100 across)."""

    def ellipse(a: float, b: float) -> FloatArray:
        t = np.linspace(0.0, 2.0 * math.pi, 4000, endpoint=False)
        return resample_outline(np.column_stack([a * np.cos(t), b * np.sin(t)]), n)

    def star(k: int, depth: float, phase: float = 0.0) -> FloatArray:
        return polar_outline(lambda t: 50.0 * (1.0 + depth * np.cos(k * (t - phase))), n)

    def blob(seed: int) -> FloatArray:
        rng = np.random.default_rng(seed)
        amps = rng.normal(0.0, 0.08, 6) / np.arange(1, 7)
        phases = rng.uniform(0.0, 2.0 * math.pi, 6)

        def radius(t: FloatArray) -> FloatArray:
            k = np.arange(2, 8)[:, None]
            terms = amps[:, None] * np.cos(k * t[None, :] + phases[:, None])
            return np.asarray(50.0 * (1.0 + terms.sum(axis=0)), dtype=np.float64)

        return polar_outline(radius, n)

    square = np.array([[-50.0, -50.0], [50.0, -50.0], [50.0, 50.0], [-50.0, 50.0]])
    rectangle = np.array([[-60.0, -40.0], [60.0, -40.0], [60.0, 40.0], [-60.0, 40.0]])
    return [
        ShapePair("circle / ellipse 2:1", "synthetic", ellipse(50.0, 50.0), ellipse(70.0, 35.0)),
        ShapePair(
            "square / rectangle 3:2",
            "synthetic",
            resample_outline(square, n),
            resample_outline(rectangle, n),
        ),
        ShapePair("5-star / 6-star", "synthetic", star(5, 0.4), star(6, 0.4, 0.3)),
        ShapePair("blob / other blob", "synthetic", blob(1), blob(2)),
    ]


def find_silhouette(folder: Path, cls: str, index: int) -> Path | None:
    """``<cls>-<index>.png`` in ``folder``, whether or not the index is zero-padded (bottle-01)."""
    for path in sorted(folder.glob(f"{cls}-*.png")):
        suffix = path.stem[len(cls) + 1 :]
        if suffix.isdigit() and int(suffix) == index:
            return path
    return None


def mpeg7_pairs(folder: Path, n: int) -> list[ShapePair]:
    pairs = []
    missing = []
    for (cls_a, i_a), (cls_b, i_b) in MPEG7_PAIRS:
        label = f"{cls_a}-{i_a} / {cls_b}-{i_b}"
        path_a, path_b = find_silhouette(folder, cls_a, i_a), find_silhouette(folder, cls_b, i_b)
        if path_a is None or path_b is None:
            missing.append(label)
            continue
        kind = "same class" if cls_a == cls_b else "cross class"
        pairs.append(ShapePair(label, kind, mpeg7_contour_px(path_a, n), mpeg7_contour_px(path_b, n)))
    if missing:
        print(f"_missing in {folder}: {', '.join(missing)}_\n")
    return pairs


def unit_frame(points: FloatArray) -> FloatArray:
    """``points`` centred on their mean and scaled to unit mean pairwise distance (dimensionless)."""
    centred = points - points.mean(axis=0)
    mean_distance = float(np.linalg.norm(centred[:, None, :] - centred[None, :, :], axis=2).mean())
    return np.asarray(centred / mean_distance, dtype=np.float64)


def load_shapes(mpeg7: Path | None, n: int, frame: str) -> list[ShapePair]:
    pairs: list[ShapePair] = []
    if mpeg7 is not None:
        if mpeg7.is_dir():
            pairs += mpeg7_pairs(mpeg7, n)
        else:
            print(f"_no MPEG-7 silhouettes at {mpeg7.resolve()}: synthetic shapes only_\n")
    pairs += synthetic_pairs(n)
    # float32 round trip, so both sides see exactly the coordinates OpenCV receives
    out = []
    for p in pairs:
        a, b = (unit_frame(p.a), unit_frame(p.b)) if frame == "unit" else (p.a, p.b)
        a32 = a.astype(np.float32).astype(np.float64)
        b32 = b.astype(np.float32).astype(np.float64)
        out.append(ShapePair(p.label, p.kind, a32, b32))
    return out


# ---------------------------------------------------------------------------------------------------
# ours: app.core.shape


class OursUnavailableError(RuntimeError):
    pass


def ours_api() -> tuple[Any, Any, Any]:
    """(ShapeContextSettings, describe, match) from app.core.shape, or OursUnavailableError."""
    try:
        from app.core.shape import (  # type: ignore[import-not-found, unused-ignore]
            ShapeContextSettings,
            describe,
            match,
        )
    except ImportError as exc:
        raise OursUnavailableError(f"app.core.shape not available yet ({exc})") from exc
    return ShapeContextSettings, describe, match


def ours_settings() -> Any:
    """The service's settings: the ones the bar is about."""
    settings_cls, _, _ = ours_api()
    return settings_cls()


def opencv_like_settings() -> Any:
    """OpenCV's extractor's flags in our terms (opencv_shape_context.py sets them on its side)."""
    settings_cls, _, _ = ours_api()
    return settings_cls(
        rotation_invariant=False,
        mirror=False,
        matching="hungarian",
        outlier_cost=0.2,
        dummy_fraction=0.25,
        tps_iterations=3,
        sc_cost="nearest",
    )


def ours_pairwise(pairs: Sequence[Pair], repeats: int, settings: Any = None) -> list[float]:
    """Median ms per pair of ``match(describe(a, s), describe(b, s), s)``, after one warm-up call."""
    _, describe, match = ours_api()
    settings = ours_settings() if settings is None else settings
    medians = []
    for a, b in pairs:
        match(describe(a, settings), describe(b, settings), settings)  # warm-up: JIT, caches
        times_ms = []
        for _ in range(repeats):
            started = time.perf_counter()
            match(describe(a, settings), describe(b, settings), settings)
            times_ms.append(1e3 * (time.perf_counter() - started))
        medians.append(statistics.median(times_ms))
    return medians


def ours_distances(pairs: Sequence[Pair]) -> list[float]:
    """d(a, b) per pair; ``match`` may return a number or a result with a ``distance``."""
    _, describe, match = ours_api()
    settings = ours_settings()
    out = []
    for a, b in pairs:
        result = match(describe(a, settings), describe(b, settings), settings)
        out.append(float(getattr(result, "distance", result)))
    return out


# ---------------------------------------------------------------------------------------------------
# output


@dataclass(frozen=True)
class OpenCVRow:
    distance: float
    median_ms: float
    min_ms: float
    max_ms: float


def opencv_rows(result: dict[str, Any]) -> list[OpenCVRow]:
    return [
        OpenCVRow(float(p["distance"]), float(p["median_ms"]), float(p["min_ms"]), float(p["max_ms"]))
        for p in result["pairs"]
    ]


def machine_line() -> str:
    return tables.machine_line(
        f"numpy {np.__version__}", f"OpenCV {cv2.__version__} ({cv2.getNumThreads()} threads)"
    )


def opencv_line(result: dict[str, Any]) -> str:
    s = result["settings"]["extractor"]
    return (
        f"OpenCV reference: opencv-contrib {result['cv2_version']} (numpy {result['numpy_version']}, "
        f"Python {result['python_version']}, {result['cv2_threads']} threads) in "
        f"{result.get('python', 'the reference venv')}; ShapeContextDistanceExtractor "
        f"{s['angular_bins']} x {s['radial_bins']} bins, radii {s['inner_radius']:g} .. "
        f"{s['outer_radius']:g}, {s['iterations']} iterations, rotation invariant "
        f"{s['rotation_invariant']}, chi-square cost with {s['cost_extractor_dummies']} dummies at "
        f"{s['cost_extractor_default_cost']:.2g}, TPS (bending weight {s['bending_energy_weight']:.2g}); "
        f"{result['repeats']} repeats per pair"
    )


def fmt_distance(d: float | None, opencv: bool = False) -> str:
    if d is None:
        return "n/a"
    if opencv and abs(d - OPENCV_COLLAPSED) < 1e-6:
        return f"{d:.4f} (TPS solve failed)"
    return f"{d:.4f}"


def print_pairwise(
    shapes: list[ShapePair],
    opencv: list[OpenCVRow] | None,
    ours_ms: list[float] | None,
    ours_d: list[float] | None,
    like_ms: list[float] | None,
) -> None:
    print(f"## Pairwise distance, {N_POINTS} points, with TPS: median wall time per pair (ms)\n")
    columns = [
        "pair",
        "kind",
        "n",
        "OpenCV ms",
        "OpenCV min .. max",
        "ours ms",
        "OpenCV / ours",
        "ours, OpenCV's flags, ms",
        "OpenCV / that",
        "OpenCV distance",
        "our distance",
    ]
    table = []
    for i, p in enumerate(shapes):
        cv_row = opencv[i] if opencv is not None else None
        ours = ours_ms[i] if ours_ms is not None else None
        like = like_ms[i] if like_ms is not None else None
        ratio = cv_row.median_ms / ours if cv_row is not None and ours is not None else None
        like_ratio = cv_row.median_ms / like if cv_row is not None and like is not None else None
        table.append(
            [
                p.label,
                p.kind,
                f"{len(p.a)} / {len(p.b)}",
                f"{cv_row.median_ms:.2f}" if cv_row is not None else "n/a",
                f"{cv_row.min_ms:.2f} .. {cv_row.max_ms:.2f}" if cv_row is not None else "n/a",
                f"{ours:.3f}" if ours is not None else "n/a",
                f"{ratio:.1f}x" if ratio is not None else "n/a",
                f"{like:.3f}" if like is not None else "n/a",
                f"{like_ratio:.1f}x" if like_ratio is not None else "n/a",
                fmt_distance(cv_row.distance if cv_row is not None else None, opencv=True),
                fmt_distance(ours_d[i] if ours_d is not None else None),
            ]
        )
    tables.print_table(columns, table)


def faster_of(first: list[OpenCVRow], second: list[OpenCVRow]) -> list[OpenCVRow]:
    """Per pair, the OpenCV run with the lower median: the ratio against ours errs on OpenCV's side."""
    return [a if a.median_ms <= b.median_ms else b for a, b in zip(first, second, strict=True)]


def print_summary(opencv: list[OpenCVRow] | None, ours_ms: list[float] | None) -> None:
    parts = []
    cv_median = statistics.median(r.median_ms for r in opencv) if opencv else None
    ours_median = statistics.median(ours_ms) if ours_ms else None
    if opencv and cv_median is not None:
        medians = [r.median_ms for r in opencv]
        parts.append(
            f"OpenCV median over pairs {cv_median:.2f} ms (pair medians {min(medians):.2f} .. "
            f"{max(medians):.2f} ms)"
        )
        collapsed = sum(abs(r.distance - OPENCV_COLLAPSED) < 1e-6 for r in opencv)
        if collapsed:
            parts.append(f"{collapsed} OpenCV result(s) are the collapsed-TPS value 0.5, not a distance")
    if ours_median is not None:
        parts.append(f"ours {ours_median:.3f} ms")
    if cv_median is not None and ours_median is not None and opencv and ours_ms:
        ratio = cv_median / ours_median
        per_pair = statistics.median(r.median_ms / m for r, m in zip(opencv, ours_ms, strict=True))
        verdict = "met" if ratio >= SPEEDUP_BAR else "NOT met"
        parts.append(
            f"ratio of medians {ratio:.1f}x (median of per-pair ratios {per_pair:.1f}x); bar "
            f">= {SPEEDUP_BAR:g}x faster than OpenCV: {verdict}"
        )
    if parts:
        print("; ".join(parts) + ".\n")


# ---------------------------------------------------------------------------------------------------
# 2. one query against 1,400 stored views

INDEX_VIEWS = 1400
INDEX_QUERIES = 20
INDEX_WINDOW = 40  # 2 x class size: the bull's-eye window


def index_outlines(folder: Path) -> tuple[list[FloatArray], list[str]]:
    """The 980 silhouettes' outlines (px) and 420 turned copies of the first ones, with class labels."""
    paths = sorted(folder.glob("*.png"))
    outlines = [mpeg7_contour_px(p, 300) for p in paths]
    labels = [p.stem.rsplit("-", 1)[0] for p in paths]
    k = 0
    while len(outlines) < INDEX_VIEWS:
        theta = math.radians(30.0 * (1 + k % 11))
        c, s = math.cos(theta), math.sin(theta)
        outlines.append(outlines[k] @ np.array([[c, s], [-s, c]]))
        labels.append(labels[k])
        k += 1
    return outlines, labels


def print_index(folder: Path, repeats: int) -> None:
    from app.core.shape import ShapeContextSettings, ShapeIndex, describe

    print(f"## One query against {INDEX_VIEWS} stored views (service settings)\n")
    if not folder.is_dir():
        print(f"_no MPEG-7 silhouettes at {folder}: skipped_\n")
        return
    settings = ShapeContextSettings()
    outlines, labels = index_outlines(folder)
    started = time.perf_counter()
    index = ShapeIndex([describe(o, settings) for o in outlines], settings)
    build_s = time.perf_counter() - started
    classes = sorted(set(labels[:980]))
    picks = [labels.index(c) for c in classes[:: max(1, len(classes) // INDEX_QUERIES)][:INDEX_QUERIES]]
    turn = math.radians(17.0)
    rot = np.array([[math.cos(turn), math.sin(turn)], [-math.sin(turn), math.cos(turn)]])
    queries = [describe(outlines[i] @ rot, settings) for i in picks]
    print(
        f"{len(index)} views described and indexed in {build_s:.1f} s; {len(queries)} queries, "
        f"{repeats} timed repeats each after one warm-up\n"
    )
    cheap_ms = []
    for q in queries:
        index.cheap_distances(q)
        for _ in range(repeats):
            t0 = time.perf_counter()
            index.cheap_distances(q)
            cheap_ms.append(1e3 * (time.perf_counter() - t0))
    exhaustive = [index.query(q, shortlist=None) for q in queries]
    truth = [{h.index for h in hits[:INDEX_WINDOW]} for hits in exhaustive]
    rows = []
    for shortlist in (50, 100):
        times = []
        kept = []
        for q, best in zip(queries, truth, strict=True):
            hits = index.query(q, shortlist=shortlist)
            kept.append(len(best & {h.index for h in hits[:INDEX_WINDOW]}) / INDEX_WINDOW)
            for _ in range(repeats):
                t0 = time.perf_counter()
                index.query(q, shortlist=shortlist)
                times.append(time.perf_counter() - t0)
        rows.append(
            [
                str(shortlist),
                f"{statistics.median(times):.3f}",
                f"{max(times):.3f}",
                f"{statistics.median(cheap_ms):.1f}",
                f"{100 * statistics.mean(kept):.1f} % (min {100 * min(kept):.0f} %)",
                "yes" if statistics.median(times) <= 1.0 else "no",
            ]
        )
    tables.print_table(
        ["shortlist", "median s", "max s", "cheap stage ms", "exhaustive top 40 kept", "within 1 s"], rows
    )
    print()


# ---------------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=21, help="timed calls per pair (default 21)")
    parser.add_argument("--quick", action="store_true", help="5 repeats")
    parser.add_argument("--mpeg7", type=Path, default=DEFAULT_MPEG7, help="folder of <class>-<n>.png")
    parser.add_argument("--no-mpeg7", action="store_true", help="synthetic shapes only")
    parser.add_argument(
        "--frame",
        choices=("unit", "pixels"),
        default="unit",
        help="unit: each contour centred, unit mean pairwise distance (default); pixels: as found",
    )
    parser.add_argument("--no-opencv", action="store_true", help="skip the OpenCV reference")
    parser.add_argument("--index", action="store_true", help="also time a query against 1,400 stored views")
    parser.add_argument("--opencv-threads", type=int, default=None, help="cv2.setNumThreads there")
    parser.add_argument("--opencv-timeout", type=float, default=600.0, help="s, for the reference run")
    args = parser.parse_args(argv)
    repeats: int = 5 if args.quick else args.repeats
    if repeats < 1:
        parser.error("repeats must be >= 1")

    print("# Shape-context bench\n")
    print(machine_line() + "\n")
    shapes = load_shapes(None if args.no_mpeg7 else args.mpeg7, N_POINTS, args.frame)
    pairs: list[Pair] = [(p.a, p.b) for p in shapes]
    print(
        f"{len(shapes)} pairs of {N_POINTS}-point contours, frame: {args.frame}, {repeats} repeats "
        "after one warm-up per pair.\n"
    )

    # 1. pairwise distance against OpenCV ------------------------------------------------------------
    # OpenCV runs before and after ours, so that a slow spell of the machine on either side shows; each
    # pair is compared with the faster of its two OpenCV medians
    runs: list[list[OpenCVRow]] = []

    def reference_run(when: str) -> None:
        try:
            result = run_opencv_reference(
                pairs,
                OpenCVSettings(threads=args.opencv_threads),
                repeats,
                labels=[p.label for p in shapes],
                timeout=args.opencv_timeout,
            )
        except ReferenceEnvError as exc:
            print(f"_OpenCV reference unavailable ({when}): {exc}_\n")
            return
        rows = opencv_rows(result)
        if not runs:
            print(opencv_line(result) + "\n")
        print(
            f"OpenCV {when} ours: median over pairs {statistics.median(r.median_ms for r in rows):.2f} ms\n"
        )
        runs.append(rows)

    if not args.no_opencv:
        reference_run("before")

    ours_ms: list[float] | None = None
    ours_d: list[float] | None = None
    like_ms: list[float] | None = None
    try:
        ours_d = ours_distances(pairs)
        ours_ms = ours_pairwise(pairs, repeats)
        like_ms = ours_pairwise(pairs, repeats, opencv_like_settings())
        print(f"ours: app.core.shape with {ours_settings()!r}\n")
        print(f"ours, OpenCV's flags: {opencv_like_settings()!r}\n")
    except OursUnavailableError as exc:
        print(f"_ours: {exc}_\n")

    if not args.no_opencv:
        reference_run("after")
    opencv = faster_of(runs[0], runs[1]) if len(runs) == 2 else (runs[0] if runs else None)

    print_pairwise(shapes, opencv, ours_ms, ours_d, like_ms)
    print_summary(opencv, ours_ms)
    if opencv and like_ms:
        like_ratio = statistics.median(r.median_ms for r in opencv) / statistics.median(like_ms)
        print(f"With OpenCV's own flags ours takes {statistics.median(like_ms):.3f} ms: {like_ratio:.1f}x.\n")
    print(
        "OpenCV / ours: how many times faster ours is. Distances are on different scales and only "
        "reported: OpenCV's is max(mean row minimum, mean column minimum) of its last chi-square cost "
        "matrix plus 0.3 x its accumulated TPS bending term, and asymmetric (d(a, b) != d(b, a)).\n"
    )

    # 2. one query against 1,400 stored views ---------------------------------------------------------
    if args.index:
        print_index(args.mpeg7, 3 if args.quick else 5)

    return 0


if __name__ == "__main__":
    raise SystemExit(main())
