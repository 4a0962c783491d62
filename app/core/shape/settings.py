"""Shape-context settings (SPEC §5): one frozen, validated value shared by describe, match and the index."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

from app.errors import InvalidInputError

__all__ = ["Matching", "ScCost", "ShapeContextSettings"]

Matching = Literal["hungarian", "dp"]
ScCost = Literal["nearest", "assignment"]


def _check_int(name: str, value: object, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise InvalidInputError(f"{name} must be an integer, got {value!r}")
    if not low <= value <= high:
        raise InvalidInputError(f"{name} must be in [{low}, {high}], got {value}")


def _check_float(name: str, value: object, low: float, high: float, *, open_low: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InvalidInputError(f"{name} must be a finite number, got {value!r}")
    if value < low or value > high or (open_low and value == low):
        bracket = "(" if open_low else "["
        raise InvalidInputError(f"{name} must be in {bracket}{low:g}, {high:g}], got {value!r}")


@dataclass(frozen=True)
class ShapeContextSettings:
    """How contours are described and matched (Belongie, Malik & Puzicha, PAMI 24(4), 2002).

    Parameters
    ----------
    n_points : int
        Points sampled evenly by arc length along the closed contour (SPEC §5: 100; Belongie used
        100 for silhouettes, the caging paper 30).
    n_radial, n_angular : int
        Log-polar histogram bins: ``n_radial`` distance bins with log-spaced edges from ``r_inner`` to
        ``r_outer`` (the innermost bin also takes every closer point), ``n_angular`` angle bins.
    r_inner, r_outer : float
        Radial bin range, relative to the mean distance between sampled points (scale invariance).
        Points farther than ``r_outer`` are not counted.
    rotation_invariant : bool
        Measure the angles of a histogram from the contour tangent at its point instead of the
        frame's x-axis. The histograms (and so the distance) become invariant to rotation, at the
        price of telling apart shapes that differ only by a rotation (a 6 and a 9).
    mirror : bool
        Also consider the reflection of the first shape (mirror images become the same shape: a
        left and a right hand). Both orientations are matched without a warp and the one with the
        lower d_p is refined with the TPS iterations.
    matching : {"hungarian", "dp"}
        Correspondence model. "hungarian": the bipartite assignment of Belongie with dummy points
        (scipy.optimize.linear_sum_assignment). "dp": an order-preserving matching along the two
        closed contours by dynamic programming, best over every cyclic shift of the start point
        (the matching of Ling & Jacobs, PAMI 29(2), 2007); points may be skipped at the dummy cost.
    outlier_cost : float
        Cost of leaving a point unmatched (Belongie's eps_dum = 0.25): a pair of points is matched
        only if its chi-square cost (in [0, 1]) is below this. Also the threshold above which a
        matched pair counts as wrong in ``n_left`` (SPEC §5, Eq. 11).
    dummy_fraction : float
        Hungarian only: dummy points added, as a fraction of ``n_points`` (Belongie's ndum_frac =
        0.25): at most that many points of each shape may stay unmatched.
    tps_iterations : int
        Thin-plate-spline re-estimations: match, fit a regularised TPS from the first shape onto the
        second, recompute the warped shape's histograms, match again. 0 compares the raw shapes.
    tps_regularisation : float
        lambda in (K + lambda I), relative to the normalised frame (mean point distance 1). This is
        Belongie's beta_k = mean_dist^2 beta_init with beta_init = 1.
    sc_cost : {"nearest", "assignment"}
        Shape-context term D_sc of the distance. "nearest": Belongie's symmetric mean of the nearest
        chi-square cost from either side. "assignment": the mean cost of the final correspondences,
        unmatched points charged ``outlier_cost``.
    sc_weight, appearance_weight, bending_weight : float
        d_p = sc_weight D_sc + appearance_weight D_ac + bending_weight D_be. Belongie's digits used
        1, 1.6 and 0.3 with an image-patch appearance term; a silhouette has no interior, so D_ac
        here is the mean tangent disagreement 0.5 (1 - cos) of the matched pairs after the warp.
    tangent_weight : float
        beta in the matching cost (1 - beta) C_sc + beta C_tan, C_tan = 0.5 (1 - cos(dtheta))
        (Belongie's ori_weight). Used only where tangents are comparable: from the start when not
        rotation-invariant, after the first warp otherwise.

    Notes
    -----
    The defaults are the service's settings, chosen by the MPEG-7 bull's-eye on the 49-class
    development set (10 shapes a class, exhaustive matching; Belongie's own pipeline, Hungarian,
    fixed frame, nearest-cost D_sc, 3 TPS iterations, is the baseline): rotation-invariant
    histograms (+6 points: the set rotates shapes within a class), mirror matching (+6), the
    order-preserving DP instead of the Hungarian assignment (+3), the assignment-cost D_sc (+1)
    and one TPS iteration rather than three (+1; zero loses 2). Bending weight 0.3 beat 0 and 1,
    outlier cost 0.25 beat 0.15 and 0.4, and lambda in [0.3, 3] made no difference.
    """

    n_points: int = 100
    n_radial: int = 5
    n_angular: int = 12
    r_inner: float = 0.125
    r_outer: float = 2.0
    rotation_invariant: bool = True
    mirror: bool = True
    matching: Matching = "dp"
    outlier_cost: float = 0.25
    dummy_fraction: float = 0.25
    tps_iterations: int = 1
    tps_regularisation: float = 1.0
    sc_cost: ScCost = "assignment"
    sc_weight: float = 1.0
    appearance_weight: float = 0.0
    bending_weight: float = 0.3
    tangent_weight: float = 0.0

    def __post_init__(self) -> None:
        _check_int("n_points", self.n_points, 8, 2000)
        _check_int("n_radial", self.n_radial, 1, 64)
        _check_int("n_angular", self.n_angular, 1, 360)
        _check_float("r_inner", self.r_inner, 0.0, 1e3, open_low=True)
        _check_float("r_outer", self.r_outer, 0.0, 1e3, open_low=True)
        if self.r_outer <= self.r_inner:
            raise InvalidInputError(
                f"r_outer must be larger than r_inner, got r_inner={self.r_inner!r}, r_outer={self.r_outer!r}"
            )
        for name in ("rotation_invariant", "mirror"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidInputError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if self.matching not in ("hungarian", "dp"):
            raise InvalidInputError(f"matching must be 'hungarian' or 'dp', got {self.matching!r}")
        if self.sc_cost not in ("nearest", "assignment"):
            raise InvalidInputError(f"sc_cost must be 'nearest' or 'assignment', got {self.sc_cost!r}")
        _check_float("outlier_cost", self.outlier_cost, 0.0, 1e3, open_low=True)
        _check_float("dummy_fraction", self.dummy_fraction, 0.0, 1.0)
        _check_int("tps_iterations", self.tps_iterations, 0, 50)
        _check_float("tps_regularisation", self.tps_regularisation, 0.0, 1e6)
        for name in ("sc_weight", "appearance_weight", "bending_weight"):
            _check_float(name, getattr(self, name), 0.0, 1e6)
        _check_float("tangent_weight", self.tangent_weight, 0.0, 1.0)

    @property
    def n_bins(self) -> int:
        """Bins of one histogram, n_radial x n_angular."""
        return self.n_radial * self.n_angular

    @property
    def n_dummies(self) -> int:
        """Dummy points padded to each side of the Hungarian assignment."""
        return round(self.dummy_fraction * self.n_points)

    def descriptor_key(self) -> tuple[Any, ...]:
        """The settings a ShapeDescriptor depends on: two descriptors are comparable iff these agree."""
        return (
            self.n_points,
            self.n_radial,
            self.n_angular,
            self.r_inner,
            self.r_outer,
            self.rotation_invariant,
        )

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (for reports and model manifests)."""
        return asdict(self)
