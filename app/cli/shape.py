"""`cagenet similarity` and `cagenet bullseye`: shape-context distances between silhouettes (SPEC §5)."""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import re
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from app.cli.common import int_at_least, load_outline, non_negative, positive, positive_int
from app.errors import InvalidInputError

SHAPE_FILE = re.compile(r"^(?P<label>.+)-(?P<index>\d+)\.(?:png|gif)$", re.IGNORECASE)


def register(sub: Any) -> None:
    sim = sub.add_parser("similarity", help="shape-context distance and similarity Sv of two shapes")
    sim.add_argument("a", help="SHAPE.json, a binary silhouette image or a photo of one object")
    sim.add_argument("b", help="the same, for the second shape")
    sim.add_argument(
        "--d-thd",
        type=positive,
        default=None,
        metavar="D",
        help="distance threshold of Eq. 11",
    )
    sim.add_argument("--json", action="store_true", help="print the result as one JSON object")
    _add_settings_options(sim)
    sim.set_defaults(run=run_similarity)

    eye = sub.add_parser("bullseye", help="MPEG-7 CE-Shape-1 bull's-eye score of a folder of silhouettes")
    eye.add_argument("folder", help="a folder of <class>-<n>.png|gif silhouettes")
    eye.add_argument(
        "--shortlist",
        type=int_at_least(0),
        default=None,
        metavar="K",
        help="fully match only the K views nearest by the cheap distance (default: core's; 0: exhaustive)",
    )
    eye.add_argument(
        "--workers", type=positive_int, default=None, metavar="N", help="processes (default: CPU count)"
    )
    eye.add_argument("--json", action="store_true", help="the last line is one JSON object")
    _add_settings_options(eye)
    eye.set_defaults(run=run_bullseye)


def _add_settings_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("shape context (default: the service's settings)")
    g.add_argument("--n-points", type=int_at_least(8), default=None, metavar="N", help="contour samples")
    g.add_argument(
        "--rotation-invariant",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="tangent-relative histograms",
    )
    g.add_argument(
        "--mirror", action=argparse.BooleanOptionalAction, default=None, help="also match mirrored"
    )
    g.add_argument("--matching", choices=["hungarian", "dp"], default=None, help="correspondence model")
    g.add_argument("--tps-iterations", type=int_at_least(0), default=None, metavar="K")
    g.add_argument("--outlier-cost", type=non_negative, default=None, metavar="C", help="dummy match cost")


def _settings(args: argparse.Namespace) -> Any:
    from app.core.shape import ShapeContextSettings

    overrides = {
        name: getattr(args, name)
        for name in ("n_points", "rotation_invariant", "mirror", "matching", "tps_iterations", "outlier_cost")
        if getattr(args, name) is not None
    }
    return replace(ShapeContextSettings(), **overrides)


def run_similarity(args: argparse.Namespace) -> int:
    from app.core.learning.zero_shot import ZeroShotSettings
    from app.core.shape import describe, match, similarity

    settings = _settings(args)
    d_thd = args.d_thd if args.d_thd is not None else ZeroShotSettings().d_thd
    t0 = time.perf_counter()
    a, b = describe(load_outline(args.a), settings), describe(load_outline(args.b), settings)
    t1 = time.perf_counter()
    m = match(a, b, settings)
    t2 = time.perf_counter()
    sv = similarity(m, d_thd)
    doc = {
        "a": args.a,
        "b": args.b,
        "distance": m.distance,
        "components": _components(m),
        "similarity": sv,
        "d_thd": d_thd,
        "n_left": m.n_left,
        "n_samp": m.n_samp,
        "settings": settings.as_dict(),
        "timings_ms": {"load_and_describe": 1e3 * (t1 - t0), "match": 1e3 * (t2 - t1)},
    }
    if args.json:
        json.dump(doc, sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
        return 0
    parts = ", ".join(f"{k} {v:.4f}" for k, v in _components(m).items())
    print(f"shape-context distance d_p {m.distance:.4f} ({parts})")
    print(f"similarity Sv {sv:.4f} (d_thd {d_thd:g}; {m.n_left} of {m.n_samp} matches wrong)")
    print(f"time: load and describe {1e3 * (t1 - t0):.1f} ms, match {1e3 * (t2 - t1):.1f} ms")
    return 0


def _components(m: Any) -> dict[str, float]:
    """The terms of d_p (Belongie's shape-context, appearance and bending costs)."""
    names = ("sc_cost", "appearance_cost", "bending_energy", "mean_cosine")
    return {name: float(getattr(m, name)) for name in names if hasattr(m, name)}


@dataclass(frozen=True)
class _Shapes:
    paths: list[Path]
    labels: list[str]


def _find_shapes(folder: str) -> _Shapes:
    root = Path(folder)
    if not root.is_dir():
        raise InvalidInputError(f"{folder} is not a folder")
    found = sorted(
        (m.group("label"), int(m.group("index")), p)
        for p in root.iterdir()
        if p.is_file() and (m := SHAPE_FILE.match(p.name))
    )
    if not found:
        raise InvalidInputError(f"{folder} holds no <class>-<n>.png|gif files")
    labels = [label for label, _, _ in found]
    sizes = {label: labels.count(label) for label in labels}
    if len(sizes) < 2:
        raise InvalidInputError(f"{folder} holds one class only ({labels[0]}): the score needs two or more")
    return _Shapes([p for _, _, p in found], labels)


class _Progress:
    """A progress bar on stderr: redrawn in place on a terminal, a line per 10 % otherwise."""

    def __init__(self, total: int, what: str, stream: TextIO | None = None) -> None:
        self.total, self.what = total, what
        self.stream = sys.stderr if stream is None else stream  # looked up now: tests replace it
        self.tty = self.stream.isatty()
        self.started = time.perf_counter()
        self.shown = -1

    def update(self, done: int) -> None:
        tenth = 10 * done // self.total
        if not self.tty and tenth == self.shown:
            return
        self.shown = tenth
        elapsed = time.perf_counter() - self.started
        left = elapsed / done * (self.total - done) if done else math.nan
        width = 30
        bar = "#" * (width * done // self.total)
        line = f"{self.what} [{bar:<{width}}] {done}/{self.total} {elapsed:.0f} s, ~{left:.0f} s left"
        self.stream.write(("\r" + line) if self.tty else line + "\n")
        if self.tty and done == self.total:
            self.stream.write("\n")
        self.stream.flush()


_INDEX: Any = None  # the worker's shape index, inherited through fork rather than sent to each task
_SHORTLIST: int | None = None


def _rank_rows(rows: range) -> tuple[int, NDArray[np.float64]]:
    """Distances of the queries ``rows`` to every view. Views outside the shortlist were never fully
    matched: they rank after every matched one, among themselves by the cheap distance."""
    out = np.empty((len(rows), _INDEX.size), dtype=np.float64)
    for k, i in enumerate(rows):
        hits = _INDEX.query(_INDEX.descriptors[i], shortlist=_SHORTLIST)
        full = np.array([h.distance for h in hits])
        cheap = np.array([h.cheap_distance for h in hits])
        index = np.array([h.index for h in hits])
        matched = np.isfinite(full)
        ceiling = full[matched].max() if matched.any() else 0.0
        out[k, index] = np.where(matched, full, ceiling + 1.0 + cheap)
    return rows.start, out


def run_bullseye(args: argparse.Namespace) -> int:
    from app.core.shape import DEFAULT_SHORTLIST, ShapeIndex, bullseye, describe

    global _INDEX, _SHORTLIST
    started = time.perf_counter()
    settings = _settings(args)
    shapes = _find_shapes(args.folder)
    n = len(shapes.paths)
    progress = _Progress(n, "describe")
    descriptors = []
    for k, path in enumerate(shapes.paths):
        descriptors.append(describe(load_outline(str(path)), settings))
        progress.update(k + 1)
    shortlist = DEFAULT_SHORTLIST if args.shortlist is None else (args.shortlist or None)
    _INDEX, _SHORTLIST = ShapeIndex(descriptors, settings), shortlist
    workers = max(1, min(args.workers or os.cpu_count() or 1, n))
    distances = np.empty((n, n), dtype=np.float64)
    chunk = max(1, min(16, n // (4 * workers)))
    tasks = [range(i, min(n, i + chunk)) for i in range(0, n, chunk)]
    progress = _Progress(n, "match")
    done = 0
    if workers == 1:
        results: Any = map(_rank_rows, tasks)
        for start, rows in results:
            distances[start : start + len(rows)] = rows
            done += len(rows)
            progress.update(done)
    else:
        # fork: the workers inherit the index; only row numbers and distance rows cross the pipe
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            for start, rows in pool.imap_unordered(_rank_rows, tasks):
                distances[start : start + len(rows)] = rows
                done += len(rows)
                progress.update(done)
    score = bullseye(distances, shapes.labels)
    seconds = time.perf_counter() - started
    classes = len(set(shapes.labels))
    if args.json:
        doc = {
            "bullseye": score,
            "n_shapes": n,
            "n_classes": classes,
            "shortlist": shortlist,
            "workers": workers,
            "settings": settings.as_dict(),
            "seconds": seconds,
        }
        print(json.dumps(doc, allow_nan=False))
    else:
        short = f"shortlist {shortlist}" if shortlist else "exhaustive"
        print(f"{n} shapes in {classes} classes, {short}, {workers} workers, {seconds:.1f} s")
        print(f"bull's-eye {score:.2f} %")
    return 0
