"""Shape matching: chi-square costs, correspondences, TPS re-estimation and the distance d_p (SPEC §5).

The pipeline of Belongie, Malik & Puzicha (PAMI 24(4), 2002), for silhouettes:

1. cost C_ij = chi-square between the histograms of point i of the (warped) shape a and point j of
   shape b, optionally mixed with a tangent term;
2. correspondences, either Belongie's bipartite assignment padded with dummy points
   (scipy.optimize.linear_sum_assignment), or an order-preserving matching of the two closed
   contours by dynamic programming, exact over every cyclic start shift (Ling & Jacobs, PAMI 29(2),
   2007; the shifts by Maes' divide and conquer, Inf. Proc. Letters 35, 1990); a point left
   unmatched costs the dummy cost either way;
3. a regularised thin-plate spline from a's points onto their partners (always from the unwarped
   a, so its bending energy is that of the whole warp); a is warped, its histograms recomputed in
   b's frame, and steps 1-3 repeat ``tps_iterations`` times. A re-estimation that raises d_p is
   undone and ends the iterations: it came from ambiguous or wrong correspondences (every point
   of a circle looks alike to tangent-relative histograms), and iterating from them does not
   recover. On 196 MPEG-7 shapes this raised the bull's-eye from 86.9 to 88.5 %;
4. d_p = sc_weight D_sc + appearance_weight D_ac + bending_weight D_be.

Symmetry: without a warp d_p(a, b) = d_p(b, a) (the cyclic matchings of a to b are those of b to a;
reflecting a against b is reflecting b against a, exactly so unless point pairs lie exactly on a bin
edge). The warp goes from a to b, so with TPS iterations the two directions differ slightly (see
tests/core/shape/test_matching.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from app.core.shape.descriptor import ShapeDescriptor, describe, histograms, mirrored, tangent_angles
from app.core.shape.settings import ShapeContextSettings
from app.core.shape.tps import _fit_warp, affine_cost, tps_kernel
from app.errors import InvalidInputError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

__all__ = ["ShapeMatch", "chi2_costs", "match", "shape_context_distance"]


@dataclass(frozen=True)
class ShapeMatch:
    """The outcome of matching shape ``a`` onto shape ``b``.

    Attributes
    ----------
    distance : float
        d_p = sc_weight sc_cost + appearance_weight appearance_cost + bending_weight bending_energy.
    sc_cost : float
        D_sc on the final warp (``settings.sc_cost``): chi-square units, 0 for identical shapes.
    appearance_cost : float
        D_ac: mean 0.5 (1 - cos) of the tangent angle between matched points after the warp, in [0, 1].
    bending_energy : float
        D_be: bending energy of the last thin-plate spline (normalised frame; 0 without TPS).
    affine_cost : float
        log(s_1 / s_2) of the last TPS's linear part (reported, not part of d_p).
    pairs : (m, 2) int64
        Correspondences [index in a, index in b], sorted by the index in a; indices refer to the
        descriptors' samples (for a mirrored match still to ``a``'s own samples).
    pair_costs : (m,) float64
        Their final chi-square costs.
    mean_cosine : float
        s_v of Eq. 10: mean cosine between matched vectors drawn from the first matched pair, in the
        normalised frames (a rotated onto b by least squares when rotation-invariant, reflected when
        ``mirrored``).
    n_left : int
        Wrong matches (Eq. 11): points of ``a`` left to a dummy plus pairs costing more than
        ``outlier_cost``.
    n_samp : int
        Points per shape.
    mirrored : bool
        The reflection of ``a`` matched better (only with ``settings.mirror``).
    warped : (n, 2) float64
        ``a``'s samples after the final warp, in ``b``'s normalised frame.
    """

    distance: float
    sc_cost: float
    appearance_cost: float
    bending_energy: float
    affine_cost: float
    pairs: IntArray = field(repr=False)
    pair_costs: FloatArray = field(repr=False)
    mean_cosine: float
    n_left: int
    n_samp: int
    mirrored: bool
    warped: FloatArray = field(repr=False)

    @property
    def components(self) -> dict[str, float]:
        """The unweighted terms of d_p (weights in the settings), for reports."""
        return {
            "sc_cost": self.sc_cost,
            "appearance_cost": self.appearance_cost,
            "bending_energy": self.bending_energy,
        }


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _chi2_kernel(ha: FloatArray, hb_t: FloatArray) -> FloatArray:
    # 0.5 sum (a - b)^2 / (a + b) = 0.5 (sum a + sum b) - 2 sum a b / (a + b): only bins filled in
    # both histograms enter the last sum, so only the non-zero bins of a row of ``ha`` are visited,
    # each against a contiguous row of the transposed ``hb`` (a / (a + b) needs no guard when a > 0)
    na, k = ha.shape
    nb = hb_t.shape[1]
    out = np.empty((na, nb))
    sb = np.zeros(nb)
    for q in range(k):
        for j in range(nb):
            sb[j] += hb_t[q, j]
    acc = np.empty(nb)
    for i in range(na):
        acc[:] = 0.0
        sa = 0.0
        for q in range(k):
            a = ha[i, q]
            if a > 0.0:
                sa += a
                for j in range(nb):
                    b = hb_t[q, j]
                    acc[j] += a * b / (a + b)
        for j in range(nb):
            c = 0.5 * (sa + sb[j]) - 2.0 * acc[j]
            out[i, j] = c if c > 0.0 else 0.0
    return out


def chi2_costs(ha: FloatArray, hb: FloatArray) -> FloatArray:
    """C_ij = 1/2 sum_k (h_a[i,k] - h_b[j,k])^2 / (h_a[i,k] + h_b[j,k]) (Belongie's cost), in [0, 1].

    Parameters
    ----------
    ha : (n_a, K) float64, hb : (n_b, K) float64
        Histograms normalised to sum 1 (or all-zero rows).

    Returns
    -------
    (n_a, n_b) float64
    """
    return _chi2_kernel(
        np.ascontiguousarray(ha, dtype=np.float64), np.ascontiguousarray(hb.T, dtype=np.float64)
    )


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _band_rows(Cd: FloatArray, L: IntArray, R: IntArray, skip: float, D: FloatArray) -> None:
    """Rows 1..n of the DP over the band (row 0 set by the caller): a diagonal step matches a point of
    each shape, a vertical or horizontal one skips a point of a or of b. Every cell a step can read
    from outside the band is set to +inf."""
    n = Cd.shape[0]
    inf = np.inf
    for i in range(1, n + 1):
        D[i, L[i]] = inf
        prev = D[i - 1]
        cur = D[i]
        crow = Cd[i - 1]
        left = inf
        for J in range(L[i], R[i] + 1):
            best = prev[J] + crow[J - 1] if J >= 1 else inf
            up = prev[J + 1] + skip
            if up < best:
                best = up
            if left + skip < best:
                best = left + skip
            cur[J + 1] = best
            left = best
        if i < n:
            for J in range(R[i] + 1, R[i + 1] + 1):
                cur[J + 1] = inf


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _region_dp(
    Cd: FloatArray,
    s: int,
    L: IntArray,
    R: IntArray,
    skip: float,
    D: FloatArray,
    pmin: IntArray,
    pmax: IntArray,
) -> float:
    # The cheapest path (0, s) -> (n, s + m) through the grid of a's points (rows) against b's
    # points twice over (columns, Cd = [C C]), using only columns L[i]..R[i] of row i: a diagonal
    # step matches a point of each, a vertical or horizontal one skips a point of a or of b. The
    # path's column span per row goes to pmin, pmax. D's column J + 1 holds grid column J, so that
    # column -1 exists and is +inf; every cell a step can read from outside the band is set to +inf.
    n = Cd.shape[0]
    m = Cd.shape[1] // 2
    inf = np.inf
    D[0, L[0]] = inf
    for J in range(L[0], R[0] + 1):
        D[0, J + 1] = (J - s) * skip if s <= J else inf
    for J in range(R[0] + 1, R[1] + 1):
        D[0, J + 1] = inf
    _band_rows(Cd, L, R, skip, D)
    cost = D[n, s + m + 1]
    i, J = n, s + m
    for k in range(n + 1):
        pmin[k] = 1 << 40
        pmax[k] = -1
    while True:  # trace back: every cell read here was written (or set to +inf) above
        if pmin[i] > J:
            pmin[i] = J
        if pmax[i] < J:
            pmax[i] = J
        if i == 0:
            if s >= J:
                break
            J -= 1
            continue
        v = D[i, J + 1]
        if J >= 1 and v == D[i - 1, J] + Cd[i - 1, J - 1]:
            i -= 1
            J -= 1
        elif v == D[i - 1, J + 1] + skip:
            i -= 1
        else:
            J -= 1
    return float(cost)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _region_bound(
    Cd: FloatArray, lo: int, hi: int, L: IntArray, R: IntArray, skip: float, D: FloatArray
) -> float:
    """A lower bound on the cost of every shift strictly between ``lo`` and ``hi``.

    Their paths lie in the band L..R (between the paths of ``lo`` and ``hi``). One DP over the band
    lets a path start at any column s of row 0 and end at any column e of row n, charged
    (s - lo) skip at its start and credited (e - m - lo) skip at its end: a true path of shift s
    (e = s + m) is charged exactly its cost, so the minimum is at most the cheapest shift's cost; a
    path that skips b's points by ending short of s + m pays skip for each, which keeps the bound
    close. Row 0 starts at (J - lo) skip for every column J past lo, which is both a start at J and
    a start further left followed by moves along row 0.
    """
    n = Cd.shape[0]
    m = Cd.shape[1] // 2
    inf = np.inf
    D[0, L[0]] = inf
    for J in range(L[0], R[0] + 1):
        D[0, J + 1] = (J - lo) * skip if lo < J else inf
    for J in range(R[0] + 1, R[1] + 1):
        D[0, J + 1] = inf
    _band_rows(Cd, L, R, skip, D)
    bound = inf
    for J in range(max(L[n], lo + 1 + m), min(R[n], hi - 1 + m) + 1):
        v = D[n, J + 1] - (J - m - lo) * skip
        if v < bound:
            bound = v
    return bound


# A region is dropped when its bound exceeds the best cost by more than this (relative): the bound's
# sums differ from the paths' own by rounding (1e-13 here), and a region is pruned only when no
# shift in it can tie or beat the best
_PRUNE_MARGIN = 1e-9
# regions this narrow are split without a bound: the bound would cost as much as the shift
_BOUND_MIN_WIDTH = 3


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _cyclic_dp(C: FloatArray, skip: float, prune: bool = True, ceiling: float = np.inf) -> tuple[int, float]:
    """Best start shift of b for the order-preserving matching, exact over all m shifts.

    Maes' divide and conquer (Maes 1990, for the cyclic string edit distance): optimal paths of
    different shifts can be taken not to cross, so the path of a middle shift lies between those of
    its neighbours, and all m shifts cost O(n m log m) cells instead of n m^2. With ``prune``, the
    regions of shifts are opened cheapest bound first (``_region_bound``) and those that cannot hold
    the best shift are not split: on MPEG-7 pairs 12 shifts of 100 are computed instead of all of
    them. The tree of splits, and so every shift's band and cost, is Maes' own; ties go to the
    lowest shift either way.

    ``ceiling`` (with ``prune``): the caller only needs the best shift if it costs less than this
    (another orientation already reached it). Regions are then pruned against the lower of the
    ceiling and the best so far. The answer is exact whenever its cost is within the pruning margin
    of the ceiling or below; above that, every shift costs more than the ceiling.
    """
    n, m = C.shape
    Cd = np.empty((n, 2 * m))
    for i in range(n):
        for j in range(m):
            Cd[i, j] = C[i, j]
            Cd[i, j + m] = C[i, j]
    D = np.full((n + 1, 2 * m + 2), np.inf)
    pmin = np.empty((m + 1, n + 1), dtype=np.int64)
    pmax = np.empty((m + 1, n + 1), dtype=np.int64)
    cost = np.full(m + 1, np.inf)
    L = np.zeros(n + 1, dtype=np.int64)
    R = np.full(n + 1, m, dtype=np.int64)
    cost[0] = _region_dp(Cd, 0, L, R, skip, D, pmin[0], pmax[0])
    for k in range(n + 1):  # shift m is shift 0 one turn later
        pmin[m, k] = pmin[0, k] + m
        pmax[m, k] = pmax[0, k] + m
    cost[m] = cost[0]
    best_shift, best = 0, cost[0]
    # open regions (lo, hi) of shifts not yet computed, with their bounds (-inf: not bounded)
    los = np.empty(m + 1, dtype=np.int64)
    his = np.empty(m + 1, dtype=np.int64)
    bounds = np.empty(m + 1)
    los[0], his[0], bounds[0] = 0, m, -np.inf
    count = 1
    while count > 0:
        k = 0
        if prune:
            for q in range(1, count):
                if bounds[q] < bounds[k]:
                    k = q
        else:
            k = count - 1
        lo, hi, bound = los[k], his[k], bounds[k]
        count -= 1
        los[k], his[k], bounds[k] = los[count], his[count], bounds[count]
        target = best if best < ceiling else ceiling
        if bound > target + _PRUNE_MARGIN * (1.0 + abs(target)):
            break  # the cheapest bound left: no other region can hold the best shift either
        for q in range(n + 1):
            L[q] = pmin[lo, q]
            R[q] = pmax[hi, q]
        mid = (lo + hi) // 2
        cost[mid] = _region_dp(Cd, mid, L, R, skip, D, pmin[mid], pmax[mid])
        if cost[mid] < best or (cost[mid] == best and mid < best_shift):
            best_shift, best = mid, cost[mid]
        for a, z in ((lo, mid), (mid, hi)):
            if z - a < 2:
                continue
            child_bound = -np.inf
            if prune and z - a > _BOUND_MIN_WIDTH:
                for q in range(n + 1):
                    L[q] = pmin[a, q]
                    R[q] = pmax[z, q]
                child_bound = _region_bound(Cd, a, z, L, R, skip, D)
            los[count], his[count], bounds[count] = a, z, child_bound
            count += 1
    return best_shift, best


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _dp_pairs(C: FloatArray, shift: int, skip: float) -> IntArray:
    n, m = C.shape
    D = np.empty((n + 1, m + 1))
    for j in range(m + 1):
        D[0, j] = j * skip
    for i in range(1, n + 1):
        D[i, 0] = i * skip
        jj = shift - 1  # b's point of column j, (j - 1 + shift) mod m, without a division per cell
        for j in range(1, m + 1):
            jj += 1
            if jj == m:
                jj = 0
            best = D[i - 1, j - 1] + C[i - 1, jj]
            up = D[i - 1, j] + skip
            if up < best:
                best = up
            left = D[i, j - 1] + skip
            if left < best:
                best = left
            D[i, j] = best
    out = np.empty((min(n, m), 2), dtype=np.int64)
    cnt = 0
    i, j = n, m
    jj = (j - 1 + shift) % m
    while i > 0 and j > 0:
        if D[i, j] == D[i - 1, j - 1] + C[i - 1, jj]:
            out[cnt, 0] = i - 1
            out[cnt, 1] = jj
            cnt += 1
            i -= 1
            j -= 1
            jj = jj - 1 if jj > 0 else m - 1
        elif D[i, j] == D[i - 1, j] + skip:
            i -= 1
        else:
            j -= 1
            jj = jj - 1 if jj > 0 else m - 1
    return out[:cnt][::-1].copy()


def _assign_hungarian(C: FloatArray, settings: ShapeContextSettings) -> IntArray:
    n_a, n_b = C.shape
    d = settings.n_dummies
    # every dummy entry, dummy-dummy included, costs outlier_cost: then leaving one point of each
    # shape unmatched costs outlier_cost in total (the freed dummy-dummy pair pays back the
    # other), and a real pair is kept iff it is cheaper than that (Belongie's costmat2)
    padded = np.full((n_a + d, n_b + d), settings.outlier_cost)
    padded[:n_a, :n_b] = C
    rows, cols = linear_sum_assignment(padded)
    keep = (rows < n_a) & (cols < n_b)
    return np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)


def _assign_dp(C: FloatArray, settings: ShapeContextSettings, ceiling: float = math.inf) -> IntArray | None:
    """The order-preserving correspondences; None when they would cost more than ``ceiling`` (then
    by more than the pruning margin: such an assignment cannot tie what set the ceiling)."""
    # a skipped point costs half the outlier cost, so that leaving one point of each shape out
    # costs outlier_cost, as with the Hungarian dummies
    skip = 0.5 * settings.outlier_cost
    shift, cost = _cyclic_dp(C, skip, True, ceiling)
    if cost > ceiling + _PRUNE_MARGIN * (1.0 + abs(ceiling)):
        return None
    return _dp_pairs(C, int(shift), skip)


def _tangent_costs(ta: FloatArray, tb: FloatArray) -> FloatArray:
    out: FloatArray = 0.5 * (1.0 - np.cos(ta[:, None] - tb[None, :]))
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _matched_terms(
    C: FloatArray,
    pairs: IntArray,
    pa: FloatArray,
    pb: FloatArray,
    ta: FloatArray,
    tb: FloatArray,
    rotation_invariant: bool,
    is_warped: bool,
) -> tuple[float, float, float]:
    """Over the matched pairs: the sum of their costs; the angle of the rotation R minimising
    sum |R pa - pb|^2 (0 unless ``rotation_invariant``; both shapes centred on the origin); and the
    mean tangent disagreement 0.5 (1 - cos) after that rotation (after the warp if ``is_warped``),
    1 with no pair."""
    total, sin_sum, cos_sum = 0.0, 0.0, 0.0
    for k in range(pairs.shape[0]):
        i, j = pairs[k, 0], pairs[k, 1]
        total += C[i, j]
        sin_sum += pa[i, 0] * pb[j, 1] - pa[i, 1] * pb[j, 0]
        cos_sum += pa[i, 0] * pb[j, 0] + pa[i, 1] * pb[j, 1]
    rotation = math.atan2(sin_sum, cos_sum) if rotation_invariant else 0.0
    if pairs.shape[0] == 0:
        return total, rotation, 1.0
    turn = 0.0 if is_warped else rotation
    disagreement = 0.0
    for k in range(pairs.shape[0]):
        disagreement += 0.5 * (1.0 - math.cos(ta[pairs[k, 0]] + turn - tb[pairs[k, 1]]))
    return total, rotation, disagreement / pairs.shape[0]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _mean_cosine(pa: FloatArray, pb: FloatArray, pairs: IntArray, rotation: float) -> float:
    """s_v (Eq. 10): mean cosine of the angle between p_k - p_0 (a's points turned by ``rotation``)
    and q_k - q_0 over the matched pairs k >= 1 (0 for a zero-length vector); 0 under two pairs."""
    m = pairs.shape[0]
    if m < 2:
        return 0.0
    c, s = math.cos(rotation), math.sin(rotation)
    i0, j0 = pairs[0, 0], pairs[0, 1]
    x0, y0 = pa[i0, 0] * c - pa[i0, 1] * s, pa[i0, 0] * s + pa[i0, 1] * c
    total = 0.0
    for k in range(1, m):
        i, j = pairs[k, 0], pairs[k, 1]
        ux = pa[i, 0] * c - pa[i, 1] * s - x0
        uy = pa[i, 0] * s + pa[i, 1] * c - y0
        vx, vy = pb[j, 0] - pb[j0, 0], pb[j, 1] - pb[j0, 1]
        norms = math.sqrt(ux * ux + uy * uy) * math.sqrt(vx * vx + vy * vy)
        if norms > 0.0:
            total += (ux * vx + uy * vy) / norms
    mean: float = total / (m - 1)
    return mean


@dataclass(frozen=True)
class _State:
    """One iteration's correspondences and warp, and the d_p they give."""

    C_sc: FloatArray
    pairs: IntArray
    tangents: FloatArray
    warped: FloatArray
    is_warped: bool
    bending: float
    affine: FloatArray
    rotation: float
    sc_cost: float
    appearance: float
    distance: float


def _evaluate(
    a: ShapeDescriptor,
    b: ShapeDescriptor,
    settings: ShapeContextSettings,
    C_sc: FloatArray,
    pairs: IntArray,
    tangents: FloatArray,
    warped: FloatArray,
    is_warped: bool,
    bending: float,
    affine: FloatArray,
) -> _State:
    n = a.n_points
    # the frame in which a's directions compare with b's: the warp's when there is one, else (when
    # rotation-invariant) the least-squares rotation of the matched points
    matched, rotation, appearance = _matched_terms(
        C_sc, pairs, a.points, b.points, tangents, b.tangents, settings.rotation_invariant, is_warped
    )
    if settings.sc_cost == "nearest":
        sc_cost = float(C_sc.min(axis=1).mean() + C_sc.min(axis=0).mean())
    else:
        sc_cost = (matched + settings.outlier_cost * (n - len(pairs))) / n
    distance = (
        settings.sc_weight * sc_cost
        + settings.appearance_weight * appearance
        + settings.bending_weight * bending
    )
    return _State(
        C_sc, pairs, tangents, warped, is_warped, bending, affine, rotation, sc_cost, appearance, distance
    )


_IDENTITY_AFFINE = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])


def _dp_ceiling(
    a: ShapeDescriptor, b: ShapeDescriptor, settings: ShapeContextSettings, tangent_costs: bool, d_p: float
) -> float:
    """The order-preserving DP's cost above which a state's d_p would exceed ``d_p`` (inf: no such
    cost). The DP charges matched costs plus skip = outlier_cost / 2 per point left on either side,
    which with equal point counts is n sc_cost: d_p is then sc_weight cost / n plus the bending term,
    as long as the DP runs on the chi-square costs alone (no ``tangent_costs`` mixed in) and no
    appearance term enters."""
    if (
        settings.matching != "dp"
        or settings.sc_cost != "assignment"
        or settings.sc_weight <= 0.0
        or settings.appearance_weight != 0.0
        or tangent_costs
        or a.n_points != b.n_points
        or not math.isfinite(d_p)
    ):
        return math.inf
    return d_p * a.n_points / settings.sc_weight


def _step(
    a: ShapeDescriptor,
    b: ShapeDescriptor,
    settings: ShapeContextSettings,
    hist: FloatArray,
    tangents: FloatArray,
    warped: FloatArray,
    is_warped: bool,
    bending: float,
    affine: FloatArray,
    worst: float = math.inf,
) -> _State | None:
    """Costs of a's current (warped) histograms against b's, correspondences, and their d_p; None
    when that d_p is certain to exceed ``worst`` (the caller would discard the state)."""
    C_sc = chi2_costs(hist, b.histograms)
    C = C_sc
    tangent_costs = settings.tangent_weight > 0.0 and (is_warped or not settings.rotation_invariant)
    if tangent_costs:
        beta = settings.tangent_weight
        C = (1.0 - beta) * C_sc + beta * _tangent_costs(tangents, b.tangents)
    if settings.matching == "hungarian":
        pairs: IntArray | None = _assign_hungarian(C, settings)
    else:
        ceiling = _dp_ceiling(a, b, settings, tangent_costs, worst - settings.bending_weight * bending)
        pairs = _assign_dp(C, settings, ceiling)
    if pairs is None:
        return None
    return _evaluate(a, b, settings, C_sc, pairs, tangents, warped, is_warped, bending, affine)


def _first(
    a: ShapeDescriptor, b: ShapeDescriptor, settings: ShapeContextSettings, worst: float = math.inf
) -> _State | None:
    return _step(a, b, settings, a.histograms, a.tangents, a.points, False, 0.0, _IDENTITY_AFFINE, worst)


def _refine(a: ShapeDescriptor, b: ShapeDescriptor, settings: ShapeContextSettings, best: _State) -> _State:
    """The TPS re-estimations from the unwarped state ``best``; the best state reached."""
    pa, pb = a.points, b.points
    K_aa = tps_kernel(pa, pa)
    for _ in range(settings.tps_iterations):
        if len(best.pairs) < 3:
            break
        ok, warped, bending, affine = _fit_warp(
            pa,
            K_aa,
            np.ascontiguousarray(best.pairs[:, 0]),
            np.ascontiguousarray(pb[best.pairs[:, 1]]),
            float(settings.tps_regularisation),
        )
        if not ok:  # degenerate correspondences (all on one line): keep what we have
            break
        tangents = tangent_angles(warped)
        hist = histograms(warped, tangents, settings)
        state = _step(a, b, settings, hist, tangents, warped, True, float(bending), affine, best.distance)
        # a re-estimation that makes d_p worse is undone: the correspondences it came from were
        # ambiguous (a symmetric shape) or wrong, and iterating from them would not recover
        if state is None or state.distance > best.distance:
            break
        best = state
    return best


def _finish(a: ShapeDescriptor, b: ShapeDescriptor, settings: ShapeContextSettings, st: _State) -> ShapeMatch:
    n = a.n_points
    ia, ib = st.pairs[:, 0], st.pairs[:, 1]
    pair_costs = st.C_sc[ia, ib]
    mean_cosine = _mean_cosine(a.points, b.points, st.pairs, st.rotation)
    n_left = int(n - len(st.pairs) + np.count_nonzero(pair_costs > settings.outlier_cost))
    return ShapeMatch(
        distance=float(st.distance),
        sc_cost=st.sc_cost,
        appearance_cost=st.appearance,
        bending_energy=st.bending,
        affine_cost=affine_cost(st.affine),
        pairs=st.pairs,
        pair_costs=pair_costs,
        mean_cosine=mean_cosine,
        n_left=n_left,
        n_samp=n,
        mirrored=False,
        warped=st.warped,
    )


def _check_pair(a: ShapeDescriptor, b: ShapeDescriptor, settings: ShapeContextSettings) -> None:
    for name, d in (("a", a), ("b", b)):
        if not isinstance(d, ShapeDescriptor):
            raise InvalidInputError(f"{name} must be a ShapeDescriptor, got {type(d).__name__}")
        if d.key != settings.descriptor_key():
            raise InvalidInputError(
                f"{name} was described with other settings ({d.key}) than these ({settings.descriptor_key()})"
            )


def match(
    a: ShapeDescriptor,
    b: ShapeDescriptor,
    settings: ShapeContextSettings | None = None,
    *,
    a_mirrored: ShapeDescriptor | None = None,
) -> ShapeMatch:
    """Match shape ``a`` onto shape ``b`` (Belongie, Malik & Puzicha 2002; SPEC §5).

    Parameters
    ----------
    a, b : ShapeDescriptor
        Described with ``settings`` (same ``descriptor_key()``).
    settings : ShapeContextSettings, optional
        Defaults to ``ShapeContextSettings()``.
    a_mirrored : ShapeDescriptor, optional
        ``mirrored(a, settings)``, when the caller matches one query against many views and has it
        already (its histograms cost as much as a match's cost matrix).

    Returns
    -------
    ShapeMatch
        With ``settings.mirror`` the better (lower d_p) of ``a`` and its reflection.

    Notes
    -----
    The TPS warps ``a`` onto ``b``, so d_p is not exactly symmetric; identical shapes give 0.
    """
    settings = ShapeContextSettings() if settings is None else settings
    _check_pair(a, b, settings)
    plain = _first(a, b, settings)
    assert plain is not None  # no ceiling, so a state
    if not settings.mirror:
        return _finish(a, b, settings, _refine(a, b, settings, plain))
    # Only the orientation with the lower unwarped d_p is refined: on 490 MPEG-7 shapes this gave
    # the bull's-eye of refining both (89.57 vs 89.59 %) at 30 % less time. The reflection's
    # assignment stops as soon as it cannot beat the plain one's d_p.
    a_flip = mirrored(a, settings) if a_mirrored is None else a_mirrored
    flip = _first(a_flip, b, settings, plain.distance)
    if flip is None or plain.distance <= flip.distance:
        return _finish(a, b, settings, _refine(a, b, settings, plain))
    return _unflip(_finish(a_flip, b, settings, _refine(a_flip, b, settings, flip)), a.n_points)


def _unflip(m: ShapeMatch, n: int) -> ShapeMatch:
    """A match of a's reflection, with indices back on a's own samples."""
    # sample k of the reflection is sample (n - k) mod n of a (reversed, same start)
    pairs = m.pairs.copy()
    pairs[:, 0] = (n - pairs[:, 0]) % n
    order = np.argsort(pairs[:, 0], kind="stable")
    return replace(
        m,
        pairs=pairs[order],
        pair_costs=m.pair_costs[order],
        mirrored=True,
        warped=m.warped[(n - np.arange(n)) % n],
    )


def shape_context_distance(
    contour_a: ArrayLike, contour_b: ArrayLike, settings: ShapeContextSettings | None = None
) -> float:
    """d_p between two closed contours (any units), describing both with ``settings``."""
    settings = ShapeContextSettings() if settings is None else settings
    return match(describe(contour_a, settings), describe(contour_b, settings), settings).distance
