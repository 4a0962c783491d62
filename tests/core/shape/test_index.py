from __future__ import annotations

import numpy as np
import pytest

from app.core.shape import ShapeContextSettings, ShapeIndex, describe, match
from app.core.shape.matching import chi2_costs
from app.errors import InvalidInputError
from tests import shapes
from tests.core.shape.contours import ASYMMETRIC_L, rotate, star_shaped

SETTINGS = ShapeContextSettings()


def library() -> list[np.ndarray]:
    rng = np.random.default_rng(7)
    generic = [star_shaped(list(rng.uniform(0.35, 1.0, k))) for k in (5, 7, 9, 11)]
    return [shapes.ellipse(), shapes.star(), ASYMMETRIC_L, shapes.hexagon(), shapes.knife(), *generic]


@pytest.fixture(scope="module")
def index() -> ShapeIndex:
    return ShapeIndex([describe(c, SETTINGS) for c in library()], SETTINGS)


def test_exhaustive_query_is_brute_force_matching(index: ShapeIndex) -> None:
    query = describe(rotate(shapes.star(6, 30, 14), 0.4), SETTINGS)
    hits = index.query(query, shortlist=None)
    brute = [match(query, d, SETTINGS).distance for d in index.descriptors]
    assert sorted(h.index for h in hits) == list(range(len(index)))
    for h in hits:
        assert h.match is not None and h.distance == brute[h.index]
    assert [h.index for h in hits] == sorted(range(len(brute)), key=lambda i: (brute[i], i))


def test_a_stored_view_finds_itself_first_through_a_short_shortlist(index: ShapeIndex) -> None:
    for k, d in enumerate(index.descriptors):
        hits = index.query(d, shortlist=3)
        assert hits[0].index == k and hits[0].distance == pytest.approx(0.0, abs=1e-12)
        assert sum(h.match is not None for h in hits) == 3
        assert all(h.distance == np.inf for h in hits[3:])


def test_cheap_distance_brackets_the_unwarped_chi_square_cost(index: ShapeIndex) -> None:
    # per bin, h = (sqrt a - sqrt b)^2 / 2 <= (a - b)^2 / (2 (a + b)) <= 2 h, and the bounds survive
    # the nearest-neighbour minima and means of D_sc
    query = describe(shapes.triangle(), SETTINGS)
    cheap = index.cheap_distances(query)
    for k, d in enumerate(index.descriptors):
        C = chi2_costs(query.histograms, d.histograms)
        d_sc = C.min(axis=1).mean() + C.min(axis=0).mean()
        assert cheap[k] - 1e-12 <= d_sc <= 2 * cheap[k] + 1e-12


def test_mirror_index_finds_the_reflection() -> None:
    s = ShapeContextSettings(mirror=True)
    views = [describe(c, s) for c in library()]
    idx = ShapeIndex(views, s)
    reflected = describe(ASYMMETRIC_L * np.array([-1.0, 1.0]), s)
    best = idx.query(reflected, shortlist=2)[0]
    assert best.index == 2 and best.match is not None and best.match.mirrored


def test_bad_use_is_refused(index: ShapeIndex) -> None:
    with pytest.raises(InvalidInputError, match="at least one"):
        ShapeIndex([], SETTINGS)
    with pytest.raises(InvalidInputError, match="shortlist"):
        index.query(index.descriptors[0], shortlist=0)
    other = describe(shapes.star(), ShapeContextSettings(n_points=40))
    with pytest.raises(InvalidInputError, match="other settings"):
        index.query(other)
    with pytest.raises(InvalidInputError, match="other settings"):
        ShapeIndex([other], SETTINGS)


@pytest.mark.parametrize("shortlist", [None, 3])
def test_threaded_matching_gives_the_same_ranking(index: ShapeIndex, shortlist: int | None) -> None:
    query = index.descriptors[1]
    serial = index.query(query, shortlist)
    threaded = index.query(query, shortlist, threads=3)
    assert [(h.index, h.distance, h.cheap_distance) for h in serial] == [
        (h.index, h.distance, h.cheap_distance) for h in threaded
    ]
    with pytest.raises(InvalidInputError, match="threads"):
        index.query(query, shortlist, threads=0)
