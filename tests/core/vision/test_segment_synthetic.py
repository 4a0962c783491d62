"""Segmentation accuracy on 200 synthetic camera images with known masks (tests/core/vision/synth.py).

The issue's bar is a mask IoU >= 0.97 on every generated case, across object sizes and contrasts. It
does not hold yet, so the tests assert the fraction of cases that does reach it (a floor: raise it as
``segment`` improves) and list every failing seed with its parameters when the floor is missed; a
strict xfail records the bar itself and turns into a failure the day it holds. "edge limit" in the
messages is the IoU a perfect segmenter would get after the optical blur: a case below the bar there
is lost to the optics, not to the segmenter. ``python bench/synthetic_segmentation.py`` prints the
same data grouped by size, contrast, shadow and JPEG, and a montage of the worst cases.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from matplotlib.path import Path

from app.core.vision import decode_image
from tests.core.vision import synth

SEEDS = range(200)
BAR = 0.97
# Measured on SEEDS with app/core/vision/segment.py of 2026-12-13 19:00: floors to keep (module docstring).
# (The exact quadric background of 19:00 moved seed 78's outline from 0.97015 to 0.96998: 153 -> 152;
# restoring the blur-rounded corners of the outline, 2026-12-22: 152 -> 154.)
MASK_FLOOR = 157 / 200
SILHOUETTE_FLOOR = 154 / 200


@dataclass(frozen=True)
class Result:
    params: synth.SynthParams
    iou: float  # segment's mask vs the truth; 0 when segment raised
    silhouette_iou: float  # the silhouette polygon rasterised vs the truth; 0 when a step raised
    edge_limit: float
    error: str
    margin_px: float  # the least distance of the object or its shadow from the frame's edge


def _margin(case: synth.SynthCase) -> float:
    p = case.params
    outlines = [case.polygon_px, case.polygon_px + np.asarray(p.shadow_offset_px)]
    lo = min(float(o.min()) for o in outlines)
    hi_u = max(float(o[:, 0].max()) for o in outlines)
    hi_v = max(float(o[:, 1].max()) for o in outlines)
    return min(lo, p.width - 1 - hi_u, p.height - 1 - hi_v)


def _run(seed: int) -> Result:
    case = synth.render(seed)
    e = synth.evaluate(case)
    return Result(case.params, e.iou, e.silhouette_iou, synth.edge_limit_iou(case), e.error, _margin(case))


@pytest.fixture(scope="module")
def results() -> list[Result]:
    return [_run(seed) for seed in SEEDS]


def _report(failing: list[Result], score: str) -> str:
    lines = []
    for r in sorted(failing, key=lambda r: getattr(r, score)):
        error = f" [{r.error}]" if r.error else ""
        value = getattr(r, score)
        lines.append(f"  {score} {value:.3f} (edge limit {r.edge_limit:.3f}) {r.params.describe()}{error}")
    return "\n".join(lines)


def _check_fraction(results: list[Result], score: str, floor: float) -> None:
    failing = [r for r in results if getattr(r, score) < BAR]
    fraction = 1 - len(failing) / len(results)
    assert fraction >= floor, (
        f"{score} >= {BAR} on {fraction:.1%} of {len(results)} synthetic cases, below the floor of "
        f"{floor:.0%}; failing seeds:\n" + _report(failing, score)
    )


def test_render_is_deterministic() -> None:
    a, b = synth.render(7), synth.render(7)
    assert a.params == b.params
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.mask, b.mask)
    assert not np.array_equal(a.rgb[:10, :10], synth.render(8).rgb[:10, :10])


@pytest.mark.parametrize("seed", range(5))
def test_truth_mask_is_the_polygon(seed: int) -> None:
    case = synth.render(seed)
    h, w = case.mask.shape
    vv, uu = np.mgrid[0:h, 0:w]
    centres = np.stack([uu.ravel(), vv.ravel()], axis=1)
    expected = Path(case.polygon_px).contains_points(centres).reshape(h, w)
    assert np.array_equal(case.mask, expected)
    # the anti-aliased coverage in the image integrates to the polygon's area
    u, v = case.polygon_px.T
    area = 0.5 * abs(float(np.dot(u, np.roll(v, -1)) - np.dot(v, np.roll(u, -1))))
    perimeter = float(np.linalg.norm(case.polygon_px - np.roll(case.polygon_px, -1, axis=0), axis=1).sum())
    coverage = synth._coverage(case.polygon_px, h, w)
    assert abs(float(coverage.sum()) - area) <= 0.02 * perimeter


def test_cases_span_the_requested_ranges(results: list[Result]) -> None:
    params = [r.params for r in results]
    n = len(params)
    assert {(p.width, p.height) for p in params} == set(synth.SIZES)
    fractions = [p.size_fraction for p in params]
    assert 0.08 <= min(fractions) < 0.12 and 0.56 < max(fractions) <= 0.60
    contrasts = [p.delta_e for p in params]
    assert 14 <= min(contrasts) < 20 and 70 < max(contrasts) <= 81
    assert all(5 <= p.n_vertices <= 40 for p in params)
    for kind in ("convex", "lobed", "jagged", "star"):
        assert any(p.shape.endswith(kind) for p in params), kind
    assert 0.1 * n < sum("elongated" in p.shape for p in params) < 0.3 * n
    assert 0.1 * n < sum(p.grey for p in params) < 0.4 * n
    for share in (
        sum(p.polarity == "dark" for p in params),
        sum(p.shadow for p in params),
        sum(p.jpeg_quality is not None for p in params),
    ):
        assert 0.4 * n < share < 0.6 * n
    assert all(0.15 <= p.shadow_darkening <= 0.35 for p in params if p.shadow)
    assert all(0.5 <= p.blur_sigma_px <= 2.0 and 1.0 <= p.noise_sigma <= 5.0 for p in params)
    assert all(60 <= p.jpeg_quality <= 95 for p in params if p.jpeg_quality is not None)
    # every object and its shadow lie inside the frame with a margin
    assert all(r.margin_px >= 0.05 * min(r.params.width, r.params.height) for r in results)


def test_jpeg_cases_decode_to_the_same_pixels() -> None:
    case = next(c for c in map(synth.render, range(20)) if c.jpeg is not None)
    assert case.jpeg is not None
    assert np.array_equal(decode_image(case.jpeg).rgb, case.rgb)


def test_mask_iou_reaches_the_bar_on_the_measured_fraction(results: list[Result]) -> None:
    _check_fraction(results, "iou", MASK_FLOOR)


def test_silhouette_iou_reaches_the_bar_on_the_measured_fraction(results: list[Result]) -> None:
    _check_fraction(results, "silhouette_iou", SILHOUETTE_FLOOR)


@pytest.mark.xfail(strict=True, reason="the issue's bar (IoU >= 0.97 on every case) is not met yet")
def test_every_case_reaches_the_bar(results: list[Result]) -> None:
    failing = [r for r in results if min(r.iou, r.silhouette_iou) < BAR]
    assert not failing, f"{len(failing)} cases below {BAR}:\n" + _report(failing, "iou")


def test_almost_every_case_is_resolvable_after_the_blur(results: list[Result]) -> None:
    # a perfect segmenter would meet the bar on nearly all cases: the bar is not unfair to the generator
    resolvable = sum(r.edge_limit >= BAR for r in results)
    assert resolvable >= math.floor(0.9 * len(results))
