from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.shape import describe, match, similarity, similarity_weight
from app.errors import InvalidInputError
from tests import shapes


def test_sv_is_eq_11_of_the_match_terms() -> None:
    m = match(describe(shapes.ellipse()), describe(shapes.star()))
    d_thd = 0.4
    expected = 0.5 * (1 + m.mean_cosine - m.distance / d_thd) - m.n_left / (3 * m.n_samp)
    assert similarity(m, d_thd) == pytest.approx(expected)


def test_sv_falls_with_distance_and_wrong_matches() -> None:
    m = match(describe(shapes.ellipse()), describe(shapes.star()))
    assert similarity(replace(m, distance=m.distance + 0.1), 0.5) < similarity(m, 0.5)
    assert similarity(replace(m, n_left=m.n_left + 3), 0.5) == pytest.approx(
        similarity(m, 0.5) - 3 / (3 * m.n_samp)
    )


@pytest.mark.parametrize("d_thd", [0.0, -1.0, math.nan, math.inf, True])
def test_bad_threshold_is_refused(d_thd: float) -> None:
    d = describe(shapes.star())
    with pytest.raises(InvalidInputError, match="d_thd"):
        similarity(match(d, d), d_thd)


def test_weights_clip_and_raise_to_gamma() -> None:
    sv = np.array([-0.5, 0.0, 0.25, 1.0, 1.2])
    gamma = 2.0
    np.testing.assert_allclose(similarity_weight(sv, gamma), np.clip(sv, 0, 1) ** gamma)
    assert similarity_weight(0.5, 3.0) == pytest.approx(0.5**3)
    assert isinstance(similarity_weight(0.5, 1.0), float)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-3, 3), min_size=2, max_size=20),
    st.floats(0.1, 10),
)
def test_weights_are_non_negative_and_monotone(sv: list[float], gamma: float) -> None:
    ordered = np.sort(np.array(sv))
    w = similarity_weight(ordered, gamma)
    assert np.all(w >= 0) and np.all(w <= 1)
    assert np.all(np.diff(w) >= 0)


@pytest.mark.parametrize("gamma", [0.0, -1.0, math.nan])
def test_bad_gamma_is_refused(gamma: float) -> None:
    with pytest.raises(InvalidInputError, match="gamma"):
        similarity_weight(0.5, gamma)
