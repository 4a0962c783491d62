from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core.shape import bullseye
from app.errors import InvalidInputError


def block_distances(labels: list[str]) -> np.ndarray:
    same = np.array([[a == b for b in labels] for a in labels])
    return np.where(same, 0.0, 1.0)


def test_perfect_retrieval_is_100() -> None:
    labels = [c for c in "ABCDE" for _ in range(4)]
    assert bullseye(block_distances(labels), labels) == 100.0


def test_ties_break_by_index() -> None:
    # all distances equal: every query retrieves shapes 0..3 (top 2 x class size 2)
    labels = ["A", "A", "B", "B", "C", "C"]
    hits = {"A": 2, "B": 2, "C": 0}
    expected = 100.0 * sum(hits[label] for label in labels) / (2 * len(labels))
    assert bullseye(np.ones((6, 6)), labels) == pytest.approx(expected)


def test_reversed_ranking_counts_only_what_falls_in_the_window() -> None:
    # 3 classes of 2; each query ranks the other classes first: its top 4 hold 4 strangers
    # and no class mate, itself included (its distance is the largest)
    labels = ["A", "A", "B", "B", "C", "C"]
    d = 1.0 - block_distances(labels)
    assert bullseye(d, labels) == 0.0


def test_rows_are_queries() -> None:
    # row 0 finds its class mate, row 1 does not: the matrix is not symmetrised
    labels = ["A", "A", "B", "B", "C", "C"]
    d = np.ones((6, 6))
    d[1, :] = [5.0, 9.0, 0.0, 0.0, 0.0, 0.0]  # query 1 ranks B, B, C, C before A
    expected_hits = [2, 0, 2, 2, 0, 0]  # others: ties by index take shapes 0..3
    assert bullseye(d, labels) == pytest.approx(100.0 * sum(expected_hits) / (2 * 6))


@settings(max_examples=30, deadline=None)
@given(st.integers(2, 5), st.integers(2, 6), st.integers(0, 2**31 - 1))
def test_equal_classes_score_is_hits_over_class_size_times_n(n_classes: int, size: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    labels = [f"c{k}" for k in range(n_classes) for _ in range(size)]
    d = rng.random((len(labels), len(labels)))
    hits = 0
    for i, label in enumerate(labels):
        top = np.argsort(d[i], kind="stable")[: 2 * size]
        hits += sum(labels[j] == label for j in top)
    assert bullseye(d, labels) == pytest.approx(100.0 * hits / (size * len(labels)))


@pytest.mark.parametrize(
    ("d", "labels", "message"),
    [
        (np.zeros((2, 3)), ["a", "b"], "square"),
        (np.full((2, 2), np.nan), ["a", "b"], "NaN"),
        (np.zeros((2, 2)), ["a"], "labels"),
    ],
)
def test_bad_input_is_refused(d: np.ndarray, labels: list[str], message: str) -> None:
    with pytest.raises(InvalidInputError, match=message):
        bullseye(d, labels)
