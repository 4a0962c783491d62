"""Multi-task kernel regression with a shared sparse basis (SPEC §6; paper Sec. 2.2, Eq. 3-9, 12, Alg. 2).

Model
-----
Task k (one object) has views i with features x_ki (m_x,) and labels y_ki (m_y,). Around the task
centre c_k, the sample-weighted mean of its features, a label is the local polynomial of Eq. 3

    y = beta^(k)^T phi(x - c_k),   phi(u) = (1, u_1 .. u_m, u_a u_b for a <= b)     (p,)

with beta^(k) = reshape(L s^(k), (p, m_y)) in numpy's row-major order (row j of beta^(k), the
coefficients of design term j for every output, is rows j m_y .. j m_y + m_y - 1 of L s^(k)). L (d, K),
d = p m_y, is a basis shared by all tasks and s^(k) (K,) the sparse code of task k (GO-MTL: Kumar &
Daumé, ICML 2012). ``fit`` minimises

    F(L, S) = sum_k sum_i a_ki ||y_ki - beta^(k)^T phi(x_ki - c_k)||^2 + mu ||S||_1 + lam ||L||_F^2
    a_ki = w_ki K_H(x_ki - c_k),   K_H(u) = exp(-||u||^2 / (2 H^2))                          (Eq. 4)

where w_ki are the views' sample weights (e.g. stable-pose probabilities). Two deliberate departures
from the paper's text:

* The paper writes lam ||L||_1. The Frobenius penalty is the one for which the L step is the closed
  form of Eq. 8 (a ridge system); an L1 penalty has no closed form and would need a proximal method.
* K_H drops Eq. 4's normalising constant (2 pi)^(-m/2) H^(-m): it multiplies the whole loss, so keeping
  it would only rescale mu and lam, by a factor of order 10^±20 at m_x = 24. Without it a view at its
  centre weighs w_ki, and mu, lam are in units of (weighted) squared label error.

Every prediction depends on L and S only through W = L S (d, T), the tasks' stacked parameters
(zero-shot included: beta_new = reshape(W w / sum w)). F is not a function of W alone: L A, A^-1 S
gives the same W for any invertible A (K, K) and different penalties.

Design (``MTKRHyperparameters.design``)
----------------------------------------
"quadratic" is Eq. 3 as written: p = 1 + m + m (m + 1) / 2, 325 terms at m_x = 24 against 4-8 views a
task. A task alone cannot identify that many coefficients; what makes the problem well posed is that
the tasks share the K columns of L and the ridge terms (``ridge`` in the per-task start, lam in the L
step) shrink the directions the data do not determine. The quadratic terms are products of small
deviations from the centre, so for the same effect they need larger coefficients and the ridge shrinks
them hardest: the fit stays near the linear model unless the data ask for curvature. "linear"
(p = 1 + m) and "constant" (p = 1: each task predicts one label, and zero-shot prediction is a weighted
mean in code space) are the cheaper, lower-variance members of the same family. The primal L step
grows as p^2 T K^2 + (p K)^3 (see Cost below).

Algorithm 2
-----------
1. Per-task start: ridge regression of each task alone, beta^(k) = argmin loss_k + ridge ||beta||_F^2,
   solved in its n_k-dimensional dual (beta = Phi^T (Phi Phi^T + ridge I)^-1 Y on sqrt(a)-weighted
   rows) when n_k <= p.
2. SVD start: the stacked solutions Theta = [vec beta^(1) .. vec beta^(T)] (d, T) = U Sigma V^T give
   L = U_K Sigma_K^(1/2), S = Sigma_K^(1/2) V_K^T: the best rank-K approximation of Theta, its scale
   split evenly between the two factors (the penalties are not invariant to L -> c L, S -> S / c).
3. Rounds of three exact block minimisations of F, until a round changes W by at most ``tol``
   (relative, Frobenius) or after ``max_iter`` rounds:

   * S step: one lasso per task, min_s s^T H_k s - 2 b_k^T s + mu ||s||_1, H_k = sum_i a_i B_i^T B_i,
     b_k = sum_i a_i B_i^T y_i, B_i = (phi_i^T L_o)_o (m_y, K). Cyclic coordinate descent (exact
     coordinate minimisation by soft thresholding, on this K x K form, task by task), warm-started;
     after every sweep, and once before the first, the optimality conditions on the current support and
     signs are solved exactly and kept where they check out (KKT), since coordinate descent alone
     converges only linearly when a task's basis columns are correlated. Each task stops when its
     KKT conditions hold or when a sweep moves none of its codes by more than ``lasso_tol`` times its
     largest; at most ``lasso_max_iter`` sweeps.
   * L step: the exact minimiser over L (Eq. 8). With L_o (p, K) the rows of output o, the loss is
     sum_o sum_i a_i (y_io - phi_i^T L_o s_i)^2 and lam ||L||^2 = lam sum_o ||L_o||^2, so the normal
     equations are block diagonal over outputs with one shared matrix,

         M vec(L_o) = sum_k s_k (x) Phi_k^T A_k Y_k[:, o],   M = sum_k (s_k s_k^T) (x) G_k + lam I,
         G_k = Phi_k^T A_k Phi_k  (p, p),

     (vec column-major, (x) the Kronecker product): M (p K, p K) is formed from the G_k (computed once
     per fit: they do not change across rounds) and factored once and solved for all m_y right-hand
     sides; the full system for vec(L), m_y^2 (p K)^2 entries, is never formed. When the views are
     fewer than p K (small knowledge bases, quadratic design) the same L comes from the N x N dual
     (push-through identity): Z^T Z = (S_v S_v^T) o (Phi_w Phi_w^T) (o the Hadamard product, by the
     mixed-product rule of (x)), L_o = Phi_w^T diag(gamma_o) S_v. The cheaper form is chosen by a
     flop count; both give the same L.
   * Balance (not in the paper): the exact minimiser of F over the scale of each latent column
     (L_j -> c_j L_j, s_j -> s_j / c_j leaves W unchanged), in closed form. Alternation drifts along
     this direction only slowly.

   F never increases: the L step and the balance are exact block minimisers, and every lasso sweep
   and accepted support solve lowers (never raises) each task's lasso value. On large knowledge bases
   a round may end with a step past it (not in the paper; "Extrapolation" below).

Stopping and convergence
------------------------
The stopping rule watches W, not F: along the gauge (L A, A^-1 S) the loss is constant and only the
small penalties fall, so F keeps creeping for hundreds of rounds after the predictions have settled.
How fast W settles depends on the data. Block minimisation converges linearly at best, and the
factor per round can be close to 1: on the planted data of bench/bench_learning.py (1,000 objects x
8 views, m_x = 24, K = 8) the quadratic design took 54 rounds to tol = 1e-4 (the factor near 0.95 at
the end) and the linear one, which cannot represent those labels, 255. With fewer label values than
basis entries (N m_y < d K: a knowledge base of a few objects) the loss falls below the noise level
within a few rounds and the penalties alone choose among near-interpolants; W then moves by 1e-3 ..
1e-4 per round for hundreds of rounds, W after 10 rounds is 38 % away from W at tol = 1e-4 (4 objects
x 4 views), and the stopping rule (``tol``, ``max_iter``, both stored with the model) is part of the
estimator. With latent_k = T every task can have a column of its own and nothing forces sharing;
sharing needs latent_k < T.

Cost
----
The rounds run in one of two ways, by the L-step form:

* dual (views fewer than p K: the paper-sized knowledge bases). A round costs some 30,000
  multiply-adds at 16 views, less than numpy's per-call overhead on the ~30 array operations it takes,
  so all rounds run in one compiled kernel (``_dual_rounds``), with L kept as its coordinates in an
  orthonormal basis of the span of the weighted design rows (r = min(p, N) of them instead of p);
  the lasso, the N x N solve, the balance, the objective and the change of W are r-sized products,
  and L itself is formed once, after the last round. The 16-view fit (375 rounds at K = 2) went from
  105 ms to about 4 ms (median, bench/bench_learning.py, which also times the numpy rounds it replaced
  in the same process).
* primal (many views). A Python loop of large BLAS calls; the lasso is the same compiled kernel.
  Forming M (K (K + 1) p (p + 1) T / 2 multiply-adds) and its Cholesky factorisation ((p K)^3 / 6) are
  all but a few per cent of a round at p K in the thousands, and both run near the BLAS peak: at
  m_x = 24, K = 8, T = 1,000 (p K = 2,600) forming M takes 0.12-0.15 s on one core and a float64
  factor 0.15-0.17 s. From p K = 1,024 on, M is factored in float32 and the solution refined in
  float64 (``_spd_solve_refined``, LAPACK's dsposv scheme: 76 ms for the factor, two refinement
  steps of ~25 ms, the answer as accurate as the float64 factor's, and that factor where float32
  fails). A round then costs ~0.3 s and the 54 plain rounds to tol = 1e-4 some 17-19 s. Going
  below that takes fewer flops than an exact L step needs, more cores, or fewer rounds. Conjugate
  gradients preconditioned with an earlier round's factor needed 4-7 iterations (each two passes
  over the 8,000 design rows and two triangular solves) and a new factor every few rounds to reach
  the factorisation's accuracy, which came to no less time; stopped far short of it, the L step
  would no longer be the exact block minimiser. A second core does not help on these machines:
  with OPENBLAS_NUM_THREADS=2 the factor took 0.17-0.20 s against 0.15-0.16 s, the product of M
  0.14-0.15 s against 0.12 s. The linear design (p K = 200) is bound by the products with the
  8,000 design rows instead: about 7 ms a round, 1.9 s for its 255 rounds.

Extrapolation (``MTKRHyperparameters.extrapolate``)
---------------------------------------------------
Fewer rounds, each still a descent step. After round t has taken (L, S) from X_(t-1) to Y_t, the
point Z_t = Y_t + beta (Y_t - X_(t-1)), balanced, replaces Y_t when F(Z_t) < F(Y_t); beta starts at
1, grows by 1.5 after a kept step (to at most 8) and halves after a refused one. Testing Z_t costs
no pass over the design rows (B_i is linear in L); keeping it costs one in the primal form, where
B_i are carried between rounds: the next round would combine the combination again, and a streak of
kept steps compounds its rounding by up to beta a step. F still never increases. ``tol`` watches the
plain round's move ||W(Y_t) - W(X_(t-1))||, the test of a fixed point of the alternation, and the
round that meets it returns Y_t, not a step past it. (An earlier attempt that watched the move to
Z_t took 72 rounds instead of 54 on the bench's quadratic problem: the steps past a round move W
further by design.) On bench/bench_learning.py's planted data (1,000 objects x 8 views) it took the
quadratic design from 54 rounds to 26 and the linear one from 255 to 88; the quadratic answer is as
far from a much longer fit (400 rounds towards tol = 1e-7) as the plain one (||W - W_long|| /
||W_long|| = 8.0e-3 against 7.9e-3). It does not always shorten a fit. Where plain alternation
creeps along a valley of F and stops on the rule because each round moves W little (small planted
problems with a shared basis), extrapolation keeps descending the valley and can take more rounds to
a lower F: 270 rounds to F 0.817 against 35 to 0.823 on the bench's data for 50 objects (quadratic,
K = 4: 400 views for p K = 1,300 unknowns per output). That is the regime of the "Stopping and
convergence" section, fewer label values than basis entries, where the penalties alone choose among
near-interpolants. Hence the default (``extrapolate`` None): on where the L step is over-determined,
N >= p K weighted views (the bench's 8,000 views against 2,600 and 200 unknowns), off below it. The
paper-sized knowledge bases, the shipped model and every fit of docs/learning.md's evaluation
(27-101 views against 1,300 unknowns) are therefore the plain alternation, as before;
``extrapolate`` True or False overrides the rule.

Nothing is random: the fit is a deterministic function of its inputs (no seed).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from functools import cache, cached_property
from typing import Any, Literal, cast

import numba
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from app.errors import InvalidInputError

__all__ = [
    "DESIGNS",
    "FORMAT_VERSION",
    "Design",
    "FitReport",
    "MTKRHyperparameters",
    "MTKRModel",
    "TaskData",
    "design_matrix",
    "fit",
    "fit_with_report",
    "kernel_weights",
    "n_design_terms",
    "objective",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Design = Literal["constant", "linear", "quadratic"]
DESIGNS: tuple[Design, ...] = ("constant", "linear", "quadratic")

#: version of the ``to_arrays`` / ``metadata`` layout, checked by ``MTKRModel.from_arrays``; version 1
#: predates ``MTKRHyperparameters.extrapolate`` (its fits were all plain alternation)
FORMAT_VERSION = 2
# The per-task Gram matrices G_k (upper triangles, p (p + 1) / 2 values each) are kept between L steps
# up to this many float64 values (512 MiB; 1000 quadratic tasks at m_x = 24 take 424 MiB) and
# recomputed each L step in chunks of about _CHUNK_ELEMENTS values (128 MiB) beyond it.
_CACHE_ELEMENTS = 2**26
_CHUNK_ELEMENTS = 2**24
# below this many unknowns a dense LU solve beats the Cholesky call's fixed overhead (scipy's wrappers
# cost tens of microseconds, the whole 16-view L step not much more)
_SMALL_SYSTEM = 256
# the lasso's support solve treats a pivot at or below this fraction of its largest diagonal entry as
# zero: conditioning past 1e12 leaves no digits worth trusting in a 2-8 unknown solve
_SINGULAR_PIVOT = 1e-12
# rows per block of the compiled triangular solves: the updates between blocks are BLAS products
_SUBSTITUTION_BLOCK = 64
# the primal system is factored in float32 and refined in float64 (LAPACK's dsposv scheme) from this
# many unknowns on: below it the float64 factor costs no more than the refinement's passes
_MIXED_PRECISION_MIN = 1024
# dsposv's cap on refinement steps before it falls back to the float64 factor
_REFINE_MAX = 30
# extrapolation (MTKRHyperparameters.extrapolate): the first step length past a round's end, its
# growth after a kept step, its shrinkage after a refused one, and its cap. Chosen on the planted
# problems of bench/bench_learning.py (module docstring, "Extrapolation")
_EXTRAPOLATION_START = 1.0
_EXTRAPOLATION_GROW = 1.5
_EXTRAPOLATION_SHRINK = 0.5
_EXTRAPOLATION_MAX = 8.0


# ---------------------------------------------------------------------------------------------------
# validation helpers


def _check_int(name: str, value: object, low: int, high: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InvalidInputError(f"{name} must be an integer, got {value!r}")
    if value < low or (high is not None and value > high):
        bound = f"[{low}, {high}]" if high is not None else f">= {low}"
        raise InvalidInputError(f"{name} must be {bound}, got {value}")


def _check_float(name: str, value: object, *, low: float = 0.0, open_low: bool = False) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float | np.floating)
        or not math.isfinite(value)
    ):
        raise InvalidInputError(f"{name} must be a finite number, got {value!r}")
    if value < low or (open_low and value == low):
        raise InvalidInputError(f"{name} must be {'>' if open_low else '>='} {low:g}, got {value!r}")


def _as_float_array(value: ArrayLike, name: str, ndim: int) -> FloatArray:
    try:
        arr = np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be a {ndim}-D array of numbers ({exc})") from None
    if arr.ndim != ndim:
        raise InvalidInputError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{name} has non-finite values (NaN or inf)")
    arr.setflags(write=False)
    return arr


def _as_points(X: ArrayLike, m_x: int, name: str = "X") -> tuple[FloatArray, bool]:
    """Coerce (m_x,) or (n, m_x) features to (n, m_x); also whether the input was one point."""
    try:
        arr = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name} must be an (n, {m_x}) array of numbers ({exc})") from None
    single = arr.ndim == 1
    if single:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != m_x:
        raise InvalidInputError(f"{name} must have shape ({m_x},) or (n, {m_x}), got {np.shape(X)}")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{name} has non-finite values (NaN or inf)")
    return arr, single


# ---------------------------------------------------------------------------------------------------
# hyperparameters and data


@dataclass(frozen=True)
class MTKRHyperparameters:
    """Everything ``fit`` needs besides the data; stored with the model (``as_dict``).

    Parameters
    ----------
    latent_k : int
        K, the number of shared basis columns (latent tasks); at most the number of tasks.
    mu : float
        Weight of ||S||_1, >= 0 (sparsity of the codes).
    lam : float
        Weight of ||L||_F^2, > 0 (Frobenius form, see the module docstring).
    ridge : float
        Ridge of the per-task start (step 1), > 0; it makes that start unique when p > n_k.
    bandwidth : float or None
        H of Eq. 4, in feature units (the features' own scale, e.g. radial extent / l). None: resolved
        by ``fit`` as ``bandwidth_factor`` x the median distance of a view to its task centre (over
        all views, zero distances left out; 1.0 if every view sits at its centre, where K_H = 1 for
        any H). The fitted model stores the resolved number.
    bandwidth_factor : float
        Multiplier of the median rule, > 0. At 1 a view at the median distance weighs exp(-1/2) = 0.61.
    design : {"quadratic", "linear", "constant"}
        Terms of the local polynomial (Eq. 3 is "quadratic"; see the module docstring).
    max_iter : int
        Cap on rounds (S step, L step, balance), >= 0; 0 returns the SVD start.
    tol : float
        Stop after a round with ||W_t - W_(t-1)||_F <= tol ||W_t||_F, W = L S, >= 0 (0: only when a
        round leaves W exactly as it was). Predictions are linear in W, so this bounds how much the
        last round moved them (see the module docstring for why W and not F).
    lasso_max_iter : int
        Cap on coordinate-descent sweeps in one S step, >= 1.
    lasso_tol : float
        A task's lasso stops when a sweep moves none of its codes by more than ``lasso_tol`` x its
        largest |code| (if the exact support solve has not finished it first), > 0.
    extrapolate : bool or None
        After each round, try a step past its end along the round's move, (L, S) + beta (delta L,
        delta S), and keep it only if it lowers F (so F still never increases); beta grows after a
        kept step and shrinks after a refused one. Not in the paper. ``tol`` then watches the plain
        round's move, and the round that meets it is returned without a step past it. None: resolved
        by ``fit``, on where the L step is over-determined (weighted views N >= p K, the unknowns of
        each output's L_o) and off elsewhere, so that a small knowledge base gets Algorithm 2's plain
        alternation (module docstring, "Extrapolation"). The fitted model stores the resolved value.
    """

    latent_k: int = 4
    mu: float = 1e-3
    lam: float = 1e-3
    ridge: float = 1e-3
    bandwidth: float | None = None
    bandwidth_factor: float = 1.0
    design: Design = "quadratic"
    max_iter: int = 500
    tol: float = 1e-4
    lasso_max_iter: int = 1000
    lasso_tol: float = 1e-8
    extrapolate: bool | None = None

    def __post_init__(self) -> None:
        _check_int("latent_k", self.latent_k, 1)
        _check_float("mu", self.mu)
        _check_float("lam", self.lam, open_low=True)
        _check_float("ridge", self.ridge, open_low=True)
        if self.bandwidth is not None:
            _check_float("bandwidth", self.bandwidth, open_low=True)
        _check_float("bandwidth_factor", self.bandwidth_factor, open_low=True)
        if self.design not in DESIGNS:
            raise InvalidInputError(f"design must be one of {DESIGNS}, got {self.design!r}")
        _check_int("max_iter", self.max_iter, 0)
        _check_float("tol", self.tol)
        _check_int("lasso_max_iter", self.lasso_max_iter, 1)
        _check_float("lasso_tol", self.lasso_tol, open_low=True)
        if self.extrapolate is not None and not isinstance(self.extrapolate, bool):
            raise InvalidInputError(f"extrapolate must be true, false or None, got {self.extrapolate!r}")

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready values (for model manifests); ``from_dict`` inverts it exactly."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> MTKRHyperparameters:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InvalidInputError(f"hyperparameters has unknown keys {unknown}; known: {sorted(known)}")
        return cls(**dict(values))


@dataclass(frozen=True)
class TaskData:
    """The views of one task (object): features, labels and optional sample weights.

    Parameters
    ----------
    name : str
        Unique task name (the object's id in the knowledge base).
    X : (n_k, m_x) float64, feature units
        One feature vector per view (e.g. radial extents rho / l, SPEC §6).
    Y : (n_k, m_y) float64, label units
        One label per view (e.g. the encoded primary caging section).
    sample_weight : (n_k,) float64 or None
        Non-negative view weights w_ki with a positive sum (e.g. stable-pose probabilities); None
        weighs every view 1. They weight the task centre and the loss.
    """

    name: str
    X: FloatArray = field(repr=False)
    Y: FloatArray = field(repr=False)
    sample_weight: FloatArray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InvalidInputError(f"name must be a non-empty string, got {self.name!r}")
        X = _as_float_array(self.X, f"X of task {self.name!r}", 2)
        Y = _as_float_array(self.Y, f"Y of task {self.name!r}", 2)
        if X.shape[0] < 1 or X.shape[1] < 1 or Y.shape[1] < 1:
            raise InvalidInputError(
                f"task {self.name!r} needs at least one view, feature and output, "
                f"got X {X.shape}, Y {Y.shape}"
            )
        if Y.shape[0] != X.shape[0]:
            raise InvalidInputError(
                f"Y of task {self.name!r} must have one row per row of X ({X.shape[0]}), got {Y.shape[0]}"
            )
        object.__setattr__(self, "X", X)
        object.__setattr__(self, "Y", Y)
        if self.sample_weight is not None:
            w = _as_float_array(self.sample_weight, f"sample_weight of task {self.name!r}", 1)
            if w.shape != (X.shape[0],):
                raise InvalidInputError(
                    f"sample_weight of task {self.name!r} must have shape ({X.shape[0]},), got {w.shape}"
                )
            if (w < 0).any() or not w.sum() > 0:
                raise InvalidInputError(
                    f"sample_weight of task {self.name!r} must be >= 0 with a positive sum, got {w.tolist()}"
                )
            object.__setattr__(self, "sample_weight", w)

    @property
    def n_views(self) -> int:
        return int(self.X.shape[0])

    @property
    def weights(self) -> FloatArray:
        """(n_k,) float64: the sample weights, ones when none were given."""
        return np.ones(self.n_views) if self.sample_weight is None else self.sample_weight

    @property
    def centre(self) -> FloatArray:
        """(m_x,) float64: c_k, the sample-weighted mean feature (the expansion point of Eq. 3)."""
        w = self.weights
        centre: FloatArray = w @ self.X / w.sum()
        return centre


# ---------------------------------------------------------------------------------------------------
# Eq. 3 and Eq. 4


def n_design_terms(m_x: int, design: Design) -> int:
    """p, the length of the design vector for ``m_x`` features."""
    return {"constant": 1, "linear": 1 + m_x, "quadratic": 1 + m_x + m_x * (m_x + 1) // 2}[design]


def design_matrix(X: ArrayLike, centre: ArrayLike, design: Design = "quadratic") -> FloatArray:
    """Design vectors of Eq. 3 around ``centre``.

    Parameters
    ----------
    X : (n, m_x) or (m_x,) float64, feature units
    centre : (m_x,) float64, feature units
        The expansion point c (a task centre, or the weighted centre of Eq. 12).
    design : {"quadratic", "linear", "constant"}

    Returns
    -------
    (n, p) float64 (one row for a 1-D ``X``)
        Row i is (1, u, u_a u_b for a <= b in row-major upper-triangular order), u = x_i - c; the
        linear design stops after u, the constant one after 1.
    """
    c = np.asarray(centre, dtype=np.float64)
    if c.ndim != 1 or not np.isfinite(c).all():
        raise InvalidInputError(f"centre must be a finite 1-D array, got shape {c.shape}")
    pts, _ = _as_points(X, c.shape[0])
    if design not in DESIGNS:
        raise InvalidInputError(f"design must be one of {DESIGNS}, got {design!r}")
    return _design(pts - c, design)


def _design(U: FloatArray, design: Design) -> FloatArray:
    """(n, p) design rows from deviations U (n, m_x), unchecked."""
    n, m = U.shape
    p = n_design_terms(m, design)
    out = np.empty((n, p))
    out[:, 0] = 1.0
    if design != "constant":
        out[:, 1 : 1 + m] = U
    if design == "quadratic":
        rows, cols = _triu_indices(m)
        out[:, 1 + m :] = U[:, rows] * U[:, cols]
    return out


@cache
def _triu_indices(m: int) -> tuple[IntArray, IntArray]:
    """np.triu_indices(m), kept: building them costs more than a small design matrix."""
    rows, cols = (i.astype(np.int64) for i in np.triu_indices(m))
    rows.setflags(write=False)
    cols.setflags(write=False)
    return rows, cols


def kernel_weights(X: ArrayLike, centre: ArrayLike, bandwidth: float) -> FloatArray:
    """K_H(x - c) = exp(-||x - c||^2 / (2 H^2)) (Eq. 4 without its normalising constant).

    Parameters
    ----------
    X : (n, m_x) float64, feature units
    centre : (m_x,) float64, feature units
    bandwidth : float
        H, > 0, feature units.

    Returns
    -------
    (n,) float64 in (0, 1]
    """
    _check_float("bandwidth", bandwidth, open_low=True)
    c = np.asarray(centre, dtype=np.float64)
    pts, _ = _as_points(X, c.shape[0])
    return _kernel(np.sum((pts - c) ** 2, axis=1), float(bandwidth))


def _kernel(sq_dist: FloatArray, bandwidth: float) -> FloatArray:
    weights: FloatArray = np.exp(-0.5 * sq_dist / (bandwidth * bandwidth))
    return weights


def _resolve_extrapolate(prob: _Problem, hp: MTKRHyperparameters) -> bool:
    """``hp.extrapolate``, or where it is None, whether the L step is over-determined: N >= p K."""
    if hp.extrapolate is not None:
        return hp.extrapolate
    return len(prob.views[0]) >= prob.p * hp.latent_k


def _resolve_bandwidth(tasks: Sequence[TaskData], hp: MTKRHyperparameters) -> float:
    if hp.bandwidth is not None:
        return float(hp.bandwidth)
    dist = np.concatenate([np.linalg.norm(t.X - t.centre, axis=1) for t in tasks])
    dist = dist[dist > 0]
    return float(hp.bandwidth_factor * np.median(dist)) if dist.size else 1.0


# ---------------------------------------------------------------------------------------------------
# the prepared problem: padded per-task arrays, sqrt(a)-weighted


@dataclass(frozen=True)
class _Problem:
    """All tasks' views as padded (T, n_max, .) arrays; padding rows are zero after weighting.

    ``Phi_w`` and ``Y_w`` carry sqrt(a_ki), so every weighted sum of squares is a plain one.
    """

    design: Design
    m_x: int
    m_y: int
    p: int
    bandwidth: float
    names: tuple[str, ...]
    centres: FloatArray  # (T, m_x)
    Phi_w: FloatArray  # (T, n_max, p)
    Y_w: FloatArray  # (T, n_max, m_y)

    @property
    def n_tasks(self) -> int:
        return int(self.Phi_w.shape[0])

    @property
    def n_max(self) -> int:
        return int(self.Phi_w.shape[1])

    @cached_property
    def phi_flat(self) -> FloatArray:
        """(T n_max, p): one GEMM computes every B_i."""
        return self.Phi_w.reshape(-1, self.p)

    @cached_property
    def y_flat(self) -> FloatArray:
        """(T, n_max m_y): the targets of each task's stacked residual."""
        return self.Y_w.reshape(self.n_tasks, -1)

    @cached_property
    def views(self) -> tuple[IntArray, IntArray]:
        """Flat indices into (T n_max) of the views that carry weight, and their task index."""
        flat = np.flatnonzero(self.phi_flat[:, 0] > 0)  # the constant term is sqrt(a_ki)
        return flat, flat // self.n_max

    @cached_property
    def phi_t_y(self) -> FloatArray:
        """(T, p, m_y): Phi_k^T A_k Y_k, the right-hand side pieces of the primal L step."""
        product: FloatArray = np.matmul(self.Phi_w.transpose(0, 2, 1), self.Y_w)
        return product

    @cached_property
    def gram_views(self) -> FloatArray:
        """(N, N): Phi_w Phi_w^T over the weighted views, the fixed factor of the dual L step."""
        flat, _ = self.views
        Phi = self.phi_flat[flat]
        return Phi @ Phi.T

    @cached_property
    def view_basis(self) -> tuple[FloatArray, FloatArray]:
        """Q (p, r) with orthonormal columns and Rt (N, r), r = min(p, N), with Phi_v = Rt Q^T.

        Phi_v (N, p) are the weighted views' design rows (``views``); Phi_v^T = Q R is its thin QR, so
        Rt = R^T holds the rows' coordinates in an orthonormal basis of their span (``_dual_rounds``).
        """
        flat, _ = self.views
        Q, R = np.linalg.qr(self.phi_flat[flat].T)
        return np.ascontiguousarray(Q), np.ascontiguousarray(R.T)

    @cached_property
    def gram_tasks(self) -> FloatArray | None:
        """(T, p (p + 1) / 2): the upper triangles, row by row, of every task's G_k = Phi_k^T A_k Phi_k.

        They do not change across rounds, so they are computed once, when they fit the cache budget
        (else None, and every primal L step recomputes them in chunks).
        """
        if self.n_tasks * (self.p * (self.p + 1) // 2) > _CACHE_ELEMENTS:
            return None
        grams: FloatArray = _packed_grams_kernel(self.Phi_w, 0, self.n_tasks)
        return grams


def _prepare(
    tasks: Sequence[TaskData], hp: MTKRHyperparameters, centres: FloatArray | None = None
) -> _Problem:
    if isinstance(tasks, TaskData) or not isinstance(tasks, Sequence) or len(tasks) == 0:
        raise InvalidInputError(f"tasks must be a non-empty sequence of TaskData, got {type(tasks).__name__}")
    for i, t in enumerate(tasks):
        if not isinstance(t, TaskData):
            raise InvalidInputError(f"tasks[{i}] must be a TaskData, got {type(t).__name__}")
    m_x, m_y = tasks[0].X.shape[1], tasks[0].Y.shape[1]
    for t in tasks:
        if t.X.shape[1] != m_x or t.Y.shape[1] != m_y:
            raise InvalidInputError(
                f"every task must have {m_x} features and {m_y} outputs (as task {tasks[0].name!r}), "
                f"task {t.name!r} has {t.X.shape[1]} and {t.Y.shape[1]}"
            )
    names = tuple(t.name for t in tasks)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InvalidInputError(f"task names must be unique, repeated: {dup}")
    # padded (T, n_max, .) copies, so that the rest is a few whole-array operations rather than a
    # dozen small ones per task (which cost more than the 16-view fit's rounds); weight 0 pads
    T, n_max = len(tasks), max(t.n_views for t in tasks)
    X = np.zeros((T, n_max, m_x))
    Y = np.zeros((T, n_max, m_y))
    w = np.zeros((T, n_max))
    for k, t in enumerate(tasks):
        X[k, : t.n_views] = t.X
        Y[k, : t.n_views] = t.Y
        w[k, : t.n_views] = 1.0 if t.sample_weight is None else t.sample_weight
    own = np.stack([t.centre for t in tasks])
    if centres is None:
        centres = own
    if hp.bandwidth is not None:
        bandwidth = float(hp.bandwidth)
    else:  # ``_resolve_bandwidth`` on the padded arrays: every view's distance to its task's own centre
        dist = np.linalg.norm(X - own[:, None, :], axis=2)[_real_views(tasks, n_max)]
        dist = dist[dist > 0]
        bandwidth = float(hp.bandwidth_factor * np.median(dist)) if dist.size else 1.0
    if not bandwidth * bandwidth > 0:
        # the kernel divides by H^2: where that underflows to 0, a view at its task's centre (the one
        # view of a one-view task) weighs 0/0 = NaN, and the fit fails far from the cause
        raise InvalidInputError(
            f"bandwidth {bandwidth:.3g} is too small: its square underflows (raise bandwidth_factor)"
        )
    p = n_design_terms(m_x, hp.design)
    U = X - centres[:, None, :]
    sqrt_a = np.sqrt(w * _kernel(np.sum(U * U, axis=2), bandwidth))
    Phi_w = sqrt_a[:, :, None] * _design(U.reshape(T * n_max, m_x), hp.design).reshape(T, n_max, p)
    Y_w = sqrt_a[:, :, None] * Y
    return _Problem(hp.design, m_x, m_y, p, bandwidth, names, centres, Phi_w, Y_w)


def _real_views(tasks: Sequence[TaskData], n_max: int) -> NDArray[np.bool_]:
    """(T, n_max): True for the rows of the padded arrays that hold a view (padding is False)."""
    n_views = np.array([t.n_views for t in tasks])
    mask: NDArray[np.bool_] = np.arange(n_max)[None, :] < n_views[:, None]
    return mask


# ---------------------------------------------------------------------------------------------------
# Algorithm 2, step by step. Codes are handled as (T, K) inside (one row per task); the model stores
# S = codes.T (K, T) as the paper writes it.


def _per_task_ridge(prob: _Problem, ridge: float) -> FloatArray:
    """Theta (d, T): vec beta^(k) of the ridge fit of each task alone (Algorithm 2, step 1)."""
    Phi, Y = prob.Phi_w, prob.Y_w
    if prob.n_max <= prob.p:
        # dual: beta = Phi^T (Phi Phi^T + ridge I)^-1 Y, an n_k x n_k system per task (padding rows are
        # zero, so their dual variables are zero too)
        gram = np.matmul(Phi, Phi.transpose(0, 2, 1)) + ridge * np.eye(prob.n_max)
        beta = np.matmul(Phi.transpose(0, 2, 1), np.linalg.solve(gram, Y))
    else:
        gram = np.matmul(Phi.transpose(0, 2, 1), Phi) + ridge * np.eye(prob.p)
        beta = np.linalg.solve(gram, np.matmul(Phi.transpose(0, 2, 1), Y))
    theta: FloatArray = np.ascontiguousarray(beta.reshape(prob.n_tasks, -1).T)  # row-major vec, as L s
    return theta


def _svd_init(theta: FloatArray, latent_k: int) -> tuple[FloatArray, FloatArray]:
    """L0 = U_K Sigma_K^(1/2) (d, K), codes0 = V_K Sigma_K^(1/2) (T, K) (Algorithm 2, step 2).

    The top K singular triplets come from the eigenvectors of the smaller Gram matrix (Theta^T Theta
    when T <= d): a (5850, 1000) Theta took 0.3 s that way and 2.2 s through a full SVD (one core). Only K
    triplets are needed and only as a start, so squaring the condition number costs nothing that
    matters; triplets with sigma <= 1e-12 sigma_1 (Theta of rank < K) start as zero columns, which
    the alternation keeps at zero (an effectively smaller K).
    """
    d, T = theta.shape
    wide = d >= T
    gram = theta.T @ theta if wide else theta @ theta.T
    n = gram.shape[0]
    values, vectors = scipy.linalg.eigh(gram, subset_by_index=[n - latent_k, n - 1], check_finite=False)
    order = np.argsort(values)[::-1]
    values, vectors = values[order], vectors[:, order]
    sigma = np.sqrt(np.maximum(values, 0.0))
    keep = sigma > 1e-12 * max(float(sigma[0]), np.finfo(float).tiny)
    inv = np.divide(1.0, sigma, out=np.zeros_like(sigma), where=keep)
    root = np.sqrt(np.where(keep, sigma, 0.0))
    # the (K,)-sized scale factors are applied before the one (d, T) x (T, K) product, not after it
    vectors = np.ascontiguousarray(vectors)
    if wide:
        L0 = theta @ (vectors * (inv * root))  # U Sigma^(1/2), U = Theta V Sigma^-1
        codes0 = vectors * root
    else:
        L0 = vectors * root
        codes0 = theta.T @ (vectors * (inv * root))  # V Sigma^(1/2), V = Theta^T U Sigma^-1
    # singular vectors have arbitrary signs: fix each by its largest entry, so the start does not
    # depend on the LAPACK build (a positive column scale leaves the largest entry where it was)
    sign = np.sign(L0[np.argmax(np.abs(L0), axis=0), np.arange(latent_k)])
    sign[sign == 0] = 1.0
    return np.ascontiguousarray(L0 * sign), np.ascontiguousarray(codes0 * sign)


def _code_design(prob: _Problem, L: FloatArray) -> FloatArray:
    """Bw (T, n_max m_y, K): sqrt(a)-weighted B_i stacked per task, so task k's loss is ||Y_k - Bw_k s||^2.

    With the row-major layout L.reshape(p, m_y K) is free and phi_i^T times it is B_i (m_y, K)
    flattened: one GEMM for every view of every task.
    """
    K = L.shape[1]
    B = prob.phi_flat @ L.reshape(prob.p, prob.m_y * K)
    return B.reshape(prob.n_tasks, prob.n_max * prob.m_y, K)


def _loss(prob: _Problem, Bw: FloatArray, codes: FloatArray) -> float:
    """The kernel-weighted squared loss, sum_k ||Y_k - Bw_k s_k||^2, from residuals (not from H, b:
    the expanded form loses the digits of a small loss)."""
    resid = prob.y_flat - np.matmul(Bw, codes[:, :, None])[:, :, 0]
    return float(np.einsum("ij,ij->", resid, resid))


def _penalised(
    prob: _Problem, Bw: FloatArray, L: FloatArray, codes: FloatArray, mu: float, lam: float
) -> float:
    return _loss(prob, Bw, codes) + mu * float(np.abs(codes).sum()) + lam * float(np.einsum("ij,ij->", L, L))


@dataclass(frozen=True)
class _LassoResult:
    codes: FloatArray  # (T, K)
    sweeps: int
    converged: bool


def _lasso(
    H: FloatArray, b: FloatArray, codes0: FloatArray, mu: float, max_sweeps: int, tol: float
) -> _LassoResult:
    """min_s s^T H_k s - 2 b_k^T s + mu ||s||_1 for every task k (the S step's lasso).

    Parameters
    ----------
    H : (T, K, K) float64, symmetric positive semi-definite
    b : (T, K) float64
    codes0 : (T, K) float64
        Warm start (the current codes).
    mu, max_sweeps, tol
        L1 weight; cap on coordinate-descent sweeps; a task is done when a sweep moves none of its
        codes by more than tol x its largest |code|, or when the support solve verifies its KKT
        conditions.

    Returns the codes, the sweeps of the slowest task and whether every task finished. The work is
    ``_lasso_kernel``'s: every step lowers (never raises) each task's lasso value.
    """
    codes, sweeps, converged = _lasso_kernel(
        np.ascontiguousarray(H, dtype=np.float64),
        np.ascontiguousarray(b, dtype=np.float64),
        np.ascontiguousarray(codes0, dtype=np.float64),
        float(mu),
        int(max_sweeps),
        float(tol),
    )
    return _LassoResult(codes, int(sweeps), bool(converged))


def _s_step(prob: _Problem, Bw: FloatArray, codes: FloatArray, hp: MTKRHyperparameters) -> _LassoResult:
    """Algorithm 2's S step: the lasso of every task given L (through Bw = _code_design(prob, L)).

    Only the K x K Gram form H_k = Bw_k^T Bw_k, b_k = Bw_k^T y_k reaches the lasso, so its sweeps cost
    K^2 per task whatever the number of views and outputs.
    """
    Bt = Bw.transpose(0, 2, 1)
    H = np.matmul(Bt, Bw)
    b = np.matmul(Bt, prob.y_flat[:, :, None])[:, :, 0]
    return _lasso(H, b, codes, hp.mu, hp.lasso_max_iter, hp.lasso_tol)


def _balance_scale(l2: FloatArray, l1: FloatArray, mu: float, lam: float) -> FloatArray:
    """c_j of ``_rebalance`` from ||L_j||^2 and ||s_j||_1."""
    scale = np.ones(len(l2))
    if mu > 0:
        ok = (l2 > 0) & (l1 > 0)
        scale[ok] = np.cbrt(mu * l1[ok] / (2.0 * lam * l2[ok]))
    return scale


def _rebalance(L: FloatArray, codes: FloatArray, mu: float, lam: float) -> tuple[FloatArray, FloatArray]:
    """Exact minimisation of F over the scale of each latent column (the loss sees only L S).

    L_j -> c_j L_j, s_j -> s_j / c_j leaves L S unchanged and turns the penalties into
    lam c^2 ||L_j||^2 + mu ||s_j||_1 / c, least at c^3 = mu ||s_j||_1 / (2 lam ||L_j||^2). Block coordinate
    descent moves along this direction only slowly; with mu = 0 there is no minimum (c -> 0) and
    nothing is done.
    """
    scale = _balance_scale(np.einsum("ij,ij->j", L, L), np.abs(codes).sum(axis=0), mu, lam)
    return L * scale, codes / scale


def _l_step_method(prob: _Problem, K: int) -> Literal["primal", "dual"]:
    """The cheaper way to the same L, by flop count (formation + Cholesky + back-substitution)."""
    T, p, N = prob.n_tasks, prob.p, len(prob.views[0])
    pk = p * K
    primal = 0.5 * K * (K + 1) * p * (p + 1) * T + pk**3 / 3 + 2.0 * pk * pk * prob.m_y
    if T * p * (p + 1) // 2 > _CACHE_ELEMENTS:
        primal += 2.0 * T * prob.n_max * p * p
    dual = 2.0 * N * N * K + N**3 / 3 + 2.0 * N * N * prob.m_y + 2.0 * N * p * prob.m_y * K
    return "dual" if dual < primal else "primal"


def _l_step(
    prob: _Problem, codes: FloatArray, lam: float, method: Literal["auto", "primal", "dual"] = "auto"
) -> FloatArray:
    """Algorithm 2's L step: argmin_L F(L, S) in closed form (Eq. 8), separated by output dimension."""
    K = codes.shape[1]
    if method == "auto":
        method = _l_step_method(prob, K)
    if method == "dual":
        return _l_step_dual(prob, codes, lam)
    return _l_step_primal(prob, codes, lam)


def _spd_solve(A: FloatArray, rhs: FloatArray) -> FloatArray:
    """A^-1 rhs for symmetric positive definite A (lam > 0 makes every L-step matrix so); A is overwritten.

    Give A and rhs in Fortran order: LAPACK then factors and solves in place instead of on copies
    (54 MB of A at K p = 2600).
    """
    if A.shape[0] <= _SMALL_SYSTEM:
        return np.asarray(np.linalg.solve(A, rhs), dtype=np.float64)
    x: FloatArray = scipy.linalg.cho_solve(
        scipy.linalg.cho_factor(A, lower=True, overwrite_a=True, check_finite=False),
        rhs,
        overwrite_b=True,
        check_finite=False,
    )
    return x


def _spd_solve_refined(A: FloatArray, rhs: FloatArray, factor: NDArray[np.float32]) -> FloatArray:
    """A^-1 rhs as LAPACK's dsposv finds it: a float32 Cholesky factor, float64 residuals.

    The float32 factor costs half the float64 one. Each refinement step x += A32^-1 (rhs - A x) gains
    about -log10(cond(A) eps32) digits, and the loop stops at dsposv's test, every column's residual
    within sqrt(n) eps64 ||A||_inf ||x||_inf: a backward error as small as the float64 factor's, so
    the answer is as accurate as ``_spd_solve``'s (not the same bits). Unlike dsposv the float32
    solution itself is not tested (one residual, a pass over A's 54 MB at p K = 2,600, saved): it
    has float32's digits, and float64's test passes only where cond(A) is near 1. Where float32
    cannot factor A (cond(A) near 1 / eps32 = 1.7e7) or the steps stop converging, A is factored in
    float64 instead, as dsposv does. A is left as it was unless that fallback runs; ``factor`` (same
    shape, Fortran order) is overwritten.
    """
    np.copyto(factor, A, casting="same_kind")
    chol, info = scipy.linalg.lapack.spotrf(factor, lower=1, clean=0, overwrite_a=1)
    if info == 0:
        x: FloatArray = scipy.linalg.lapack.spotrs(chol, rhs.astype(np.float32), lower=1)[0].astype(
            np.float64
        )
        bound = math.sqrt(A.shape[0]) * np.finfo(np.float64).eps * float(scipy.linalg.lapack.dlange("I", A))
        residual = rhs - A @ x
        for _ in range(_REFINE_MAX):
            x += scipy.linalg.lapack.spotrs(chol, residual.astype(np.float32), lower=1)[0]
            residual = rhs - A @ x
            if np.all(np.abs(residual).max(axis=0) <= bound * np.abs(x).max(axis=0)):
                return x
    return _spd_solve(A, np.asfortranarray(rhs))


@dataclass
class _PrimalBuffers:
    """The primal L step's large arrays, allocated once per fit and overwritten every round.

    M alone is (K p)^2 values, 54 MB at K = 8, p = 325: a fresh array each round costs its page faults
    again, and a C-ordered one a copy inside LAPACK.
    """

    M: FloatArray  # (K p, K p), Fortran order
    blocks: FloatArray  # (K (K + 1) / 2, p (p + 1) / 2)
    factor: NDArray[np.float32] | None  # (K p, K p), Fortran order: M's float32 Cholesky factor

    @classmethod
    def allocate(cls, p: int, K: int) -> _PrimalBuffers:
        n = K * p
        return cls(
            np.empty((n, n), order="F"),
            np.empty((K * (K + 1) // 2, p * (p + 1) // 2)),
            np.empty((n, n), dtype=np.float32, order="F") if n >= _MIXED_PRECISION_MIN else None,
        )


def _l_step_primal(
    prob: _Problem, codes: FloatArray, lam: float, buffers: _PrimalBuffers | None = None
) -> FloatArray:
    """M vec(L_o) = R_o with M = sum_k (s_k s_k^T) (x) G_k + lam I (p K, p K), one factorisation for all o.

    Block (a, b) of M is sum_k s_ka s_kb G_k (p, p): symmetric, and equal to block (b, a). So only
    the K (K + 1) / 2 blocks a <= b are accumulated, each as its upper triangle, by one
    (pairs, T) x (T, p (p + 1) / 2) product of the codes' pairwise products with the packed Gram
    matrices (computed once per fit, ``_Problem.gram_tasks``): K (K + 1) p (p + 1) T / 2 flops, a
    quarter of the plain K^2 p^2 T, and 2 n_k / (K + 1) times fewer than building M from the views'
    Kronecker columns s_k (x) phi_i. That product and the Cholesky factorisation of M are all but a few
    per cent of the step at K p in the thousands; ``_fill_primal_system`` unpacks the blocks.
    """
    T, K = codes.shape
    p, m_y = prob.p, prob.m_y
    if buffers is None:
        buffers = _PrimalBuffers.allocate(p, K)
    pair_a, pair_b = np.triu_indices(K)
    pairs = codes[:, pair_a] * codes[:, pair_b]  # (T, K (K + 1) / 2)
    gram = prob.gram_tasks
    blocks = buffers.blocks
    if gram is not None:
        np.matmul(pairs.T, gram, out=blocks)
    else:
        blocks[:] = 0.0
        step = max(1, _CHUNK_ELEMENTS // blocks.shape[1])
        for lo in range(0, T, step):
            hi = min(lo + step, T)
            blocks += pairs[lo:hi].T @ _packed_grams_kernel(prob.Phi_w, lo, hi)
    _fill_primal_system(blocks, K, p, float(lam), buffers.M)
    R = (codes.T @ prob.phi_t_y.reshape(T, p * m_y)).reshape(K * p, m_y)
    # (K p, m_y): column o is vec(L_o), entry (j, a) of L_o at a p + j
    if buffers.factor is not None:
        X = _spd_solve_refined(buffers.M, R, buffers.factor)
    else:
        X = _spd_solve(buffers.M, np.asfortranarray(R))
    # L[j m_y + o, a] = L_o[j, a]
    L: FloatArray = np.ascontiguousarray(X.reshape(K, p, m_y).transpose(1, 2, 0)).reshape(p * m_y, K)
    return L


def _l_step_dual(prob: _Problem, codes: FloatArray, lam: float) -> FloatArray:
    """The same L from the N x N dual: vec(L_o) = Z (Z^T Z + lam I)^-1 y_o, z_i = s_k(i) (x) phi_i.

    Z^T Z = (S_v S_v^T) o (Phi_w Phi_w^T) by the mixed-product rule, and Z gamma_o folds back to
    L_o = Phi_w^T diag(gamma_o) S_v, so neither Z nor the Kronecker columns are ever formed. (``fit``
    runs this step inside ``_dual_rounds``, in the coordinates of ``_Problem.view_basis``.)
    """
    flat, task = prob.views
    K = codes.shape[1]
    Sv = codes[task]  # (N, K)
    A = (Sv @ Sv.T) * prob.gram_views
    A.flat[:: len(flat) + 1] += lam
    gamma = _spd_solve(A, prob.Y_w.reshape(-1, prob.m_y)[flat])  # (N, m_y)
    E = (gamma[:, :, None] * Sv[:, None, :]).reshape(len(flat), prob.m_y * K)
    L: FloatArray = (prob.phi_flat[flat].T @ E).reshape(prob.p * prob.m_y, K)  # (p, m_y K) is L row-major
    return L


def _relative_change(L: FloatArray, codes: FloatArray, L_old: FloatArray, codes_old: FloatArray) -> float:
    """||W - W_old||_F / ||W||_F for W = L codes^T (d, T), without forming either W.

    [L, L_old] = Q R (thin QR, d x 2K) gives W - W_old = Q R [codes, -codes_old]^T and W = Q R_11 codes^T,
    and Q has orthonormal columns: two (2K, T) products instead of two (d, T) ones (47 MB each at
    d = 5850, T = 1000). Householder QR is backward stable, so the difference is as accurate as one
    taken between the two products.
    """
    K = L.shape[1]
    # mode "r" returns R alone, as an array (numpy's stubs type every mode as a QR result)
    R = cast(FloatArray, np.linalg.qr(np.concatenate([L, L_old], axis=1), mode="r"))
    diff = float(np.linalg.norm(R @ np.concatenate([codes, -codes_old], axis=1).T))
    scale = float(np.linalg.norm(R[:, :K] @ codes.T))
    return diff / scale if scale > 0 else (0.0 if diff == 0 else math.inf)


# ---------------------------------------------------------------------------------------------------
# compiled kernels: the lasso, the primal system's Gram matrices and blocks, and whole rounds of the
# dual form. Small problems (the paper's 16 views: 375 rounds of some 30,000 multiply-adds each) are
# bound by per-call overhead, which numpy pays on every one of a round's ~30 array operations.


@numba.njit(cache=True, nogil=True)
def _lasso_value_one(H: FloatArray, b: FloatArray, s: FloatArray, mu: float) -> float:
    """s^T H s - 2 b^T s + mu ||s||_1: one task's lasso, up to the constant ||y||^2."""
    K = s.shape[0]
    value = 0.0
    l1 = 0.0
    for j in range(K):
        hs = 0.0
        for i in range(K):
            hs += H[j, i] * s[i]
        value += s[j] * (hs - 2.0 * b[j])
        l1 += abs(s[j])
    return value + mu * l1


@numba.njit(cache=True, nogil=True)
def _support_solve_one(
    H: FloatArray, b: FloatArray, s: FloatArray, mu: float, A: FloatArray, x: FloatArray, idx: IntArray
) -> bool:
    """The exact lasso minimiser of one task if its support and signs are already those of ``s``.

    On the support A with signs sigma the optimality conditions are linear, H_AA s_A = b_A - mu / 2
    sigma_A (with mu = 0 the support is every coordinate with H_jj > 0); the solution is the minimiser
    iff its signs are sigma and |b_j - (H s)_j| <= mu / 2 off A (KKT). It replaces ``s`` (and True is
    returned) when those checks pass and the lasso value did not rise. Coordinate descent converges
    only linearly when the basis columns are correlated for a task (hundreds of sweeps); once it has
    found the support this one solve finishes the job. ``A`` (K, K), ``x`` (K,) and ``idx`` (K,) are
    scratch.
    """
    K = s.shape[0]
    m = 0
    for j in range(K):
        if (H[j, j] > 0.0) if mu == 0.0 else (s[j] != 0.0):
            idx[m] = j
            m += 1
    for u in range(m):
        for v in range(m):
            A[u, v] = H[idx[u], idx[v]]
        x[u] = b[idx[u]] - 0.5 * mu * np.sign(s[idx[u]])
    # Gaussian elimination with partial pivoting (LAPACK's gesv). A pivot within rounding of zero is
    # a numerically singular support (duplicate basis columns, or a column that predicts almost
    # nothing for this task): stay with descent. Rounding makes such an H_AA slightly indefinite, so
    # the huge solution it gives can even pass the value check below (H_kk 4.6e-23 beside entries of
    # 1: codes of 1e37 and F 2e21 after a round of a fit whose start had F 16).
    scale = 0.0
    for u in range(m):
        scale = max(scale, abs(A[u, u]))
    for c in range(m):
        piv = c
        for r in range(c + 1, m):
            if abs(A[r, c]) > abs(A[piv, c]):
                piv = r
        if abs(A[piv, c]) <= _SINGULAR_PIVOT * scale:
            return False
        if piv != c:
            for v in range(m):
                A[c, v], A[piv, v] = A[piv, v], A[c, v]
            x[c], x[piv] = x[piv], x[c]
        for r in range(c + 1, m):
            f = A[r, c] / A[c, c]
            for v in range(c + 1, m):
                A[r, v] -= f * A[c, v]
            x[r] -= f * x[c]
    for c in range(m - 1, -1, -1):
        acc = x[c]
        for v in range(c + 1, m):
            acc -= A[c, v] * x[v]
        x[c] = acc / A[c, c]
    cand = np.zeros(K)
    for u in range(m):
        if not np.isfinite(x[u]):
            return False
        if mu != 0.0 and np.sign(x[u]) != np.sign(s[idx[u]]):
            return False
        cand[idx[u]] = x[u]
    bmax = 0.0
    for j in range(K):
        bmax = max(bmax, abs(b[j]))
    bound = 0.5 * mu * (1.0 + 1e-9) + 1e-12 * (bmax + mu)
    u = 0
    for j in range(K):
        if u < m and idx[u] == j:
            u += 1
            continue
        hx = 0.0
        for i in range(K):
            hx += H[j, i] * cand[i]
        if not abs(b[j] - hx) <= bound:
            return False
    if not _lasso_value_one(H, b, cand, mu) <= _lasso_value_one(H, b, s, mu):
        return False
    s[:] = cand
    return True


@numba.njit(cache=True, nogil=True)
def _cd_sweep_one(H: FloatArray, b: FloatArray, s: FloatArray, mu: float, g: FloatArray) -> float:
    """One cyclic coordinate-descent sweep over one task's code, in place; the largest move.

    Coordinate j's exact minimiser is soft(b_j - sum_{l != j} H_jl s_l, mu / 2) / H_jj (0 where
    H_jj = 0: a basis column that predicts nothing for the task gets no weight). ``g`` (K,) is scratch
    for H s, recomputed each sweep so rounding does not accumulate.
    """
    K = s.shape[0]
    for j in range(K):
        acc = 0.0
        for i in range(K):
            acc += H[j, i] * s[i]
        g[j] = acc
    change = 0.0
    for j in range(K):
        d = H[j, j]
        inv = 1.0 / d if d > 0.0 else 0.0
        old = s[j]
        r = b[j] - g[j] + d * old
        new = np.sign(r) * max(abs(r) - 0.5 * mu, 0.0) * inv
        step = new - old
        for i in range(K):
            g[i] += H[j, i] * step  # H is symmetric: column j is row j
        s[j] = new
        change = max(change, abs(step))
    return change


@numba.njit(cache=True, nogil=True)
def _lasso_kernel(
    H: FloatArray, b: FloatArray, codes0: FloatArray, mu: float, max_sweeps: int, tol: float
) -> tuple[FloatArray, int, bool]:
    """``_lasso``, one task at a time (the tasks' lassos are independent).

    Each task starts with a support solve on the warm start's support; then sweeps of coordinate
    descent, each followed by a support solve, until one is accepted or a sweep moves no code by more
    than ``tol`` x the task's largest |code|, at most ``max_sweeps`` sweeps. Returns the codes, the
    sweeps of the slowest task and whether every task finished before the cap.
    """
    T, K = codes0.shape
    codes = codes0.copy()
    A = np.empty((K, K))
    x = np.empty(K)
    g = np.empty(K)
    idx = np.empty(K, dtype=np.int64)
    most = 0
    converged = True
    for t in range(T):
        s = codes[t]
        done = _support_solve_one(H[t], b[t], s, mu, A, x, idx)
        sweeps = 0
        while sweeps < max_sweeps and not done:
            sweeps += 1
            change = _cd_sweep_one(H[t], b[t], s, mu, g)
            largest = 0.0
            for j in range(K):
                largest = max(largest, abs(s[j]))
            moving = change > tol * largest
            done = _support_solve_one(H[t], b[t], s, mu, A, x, idx) or not moving
        most = max(most, sweeps)
        converged = converged and done
    return codes, most, converged


@numba.njit(cache=True, nogil=True)
def _packed_grams_kernel(Phi_w: FloatArray, lo: int, hi: int) -> FloatArray:
    """(hi - lo, p (p + 1) / 2): upper triangles, row by row, of G_k = Phi_k^T A_k Phi_k, tasks lo .. hi - 1.

    One BLAS product per task into a (p, p) scratch that stays in cache, then its upper triangle
    copied out: faster than numpy's batched product of all tasks followed by a gather of the triangles
    (845 MB of full Gram matrices at T = 1000, p = 325).
    """
    p = Phi_w.shape[2]
    out = np.empty((hi - lo, p * (p + 1) // 2))
    for t in range(lo, hi):
        Phi = np.ascontiguousarray(Phi_w[t])
        G = np.dot(np.ascontiguousarray(Phi.T), Phi)
        off = 0
        for a in range(p):
            for c in range(a, p):
                out[t - lo, off + c - a] = G[a, c]
            off += p - a
    return out


@numba.njit(cache=True, nogil=True)
def _fill_primal_system(blocks: FloatArray, K: int, p: int, lam: float, M: FloatArray) -> None:
    """M = blocks unpacked + lam I in place; block (a, b) = block (b, a) = the packed row of pair a <= b.

    M is in Fortran order, so each block is written a column at a time (contiguous), reading the packed
    triangle (which fits in cache) partly out of order instead.
    """
    pair = 0
    for a in range(K):
        for b in range(a, K):
            src = blocks[pair]
            pair += 1
            for col in range(p):
                # packed index of (row, col): row * p - row (row - 1) / 2 + col - row above the
                # diagonal, and with row and col swapped below it (contiguous there)
                for row in range(col + 1):
                    v = src[row * p - row * (row - 1) // 2 + col - row]
                    M[a * p + row, b * p + col] = v
                    if a != b:
                        M[b * p + row, a * p + col] = v
                base = col * p - col * (col - 1) // 2 - col
                for row in range(col + 1, p):
                    v = src[base + row]
                    M[a * p + row, b * p + col] = v
                    if a != b:
                        M[b * p + row, a * p + col] = v
    for i in range(K * p):
        M[i, i] += lam


@numba.njit(cache=True, nogil=True)
def _spd_solve_kernel(A: FloatArray, Y: FloatArray) -> FloatArray:
    """A^-1 Y for symmetric positive definite A (N, N), Y (N, m): Cholesky, then forward and back
    substitution a block of rows at a time, so that all but the diagonal blocks are BLAS products.

    Up to one block the factorisation is written out here: at N = 16, LAPACK's call through numpy
    (a copy to Fortran order, the call, zeroing the upper triangle) takes longer than the N^3 / 6
    multiply-adds. LAPACK factors anything larger, and anything this loop finds not positive
    definite (so that the error is LAPACK's).
    """
    n, m = Y.shape
    C = np.zeros((n, n))
    small = n <= _SUBSTITUTION_BLOCK
    if small:
        for j in range(n):
            d = A[j, j]
            for k in range(j):
                d -= C[j, k] * C[j, k]
            if not d > 0.0:
                small = False
                break
            C[j, j] = math.sqrt(d)
            for i in range(j + 1, n):
                acc = A[i, j]
                for k in range(j):
                    acc -= C[i, k] * C[j, k]
                C[i, j] = acc / C[j, j]
    if not small:
        C = np.ascontiguousarray(np.linalg.cholesky(A))  # lower, C order
    X = Y.copy()
    for i0 in range(0, n, _SUBSTITUTION_BLOCK):  # C Z = Y
        i1 = min(i0 + _SUBSTITUTION_BLOCK, n)
        if i0 > 0:
            X[i0:i1] -= np.dot(np.ascontiguousarray(C[i0:i1, :i0]), np.ascontiguousarray(X[:i0]))
        for i in range(i0, i1):
            for j in range(i0, i):
                c = C[i, j]
                for o in range(m):
                    X[i, o] -= c * X[j, o]
            d = C[i, i]
            for o in range(m):
                X[i, o] /= d
    for i1 in range(n, 0, -_SUBSTITUTION_BLOCK):  # C^T X = Z
        i0 = max(i1 - _SUBSTITUTION_BLOCK, 0)
        if i1 < n:
            X[i0:i1] -= np.dot(np.ascontiguousarray(C[i1:, i0:i1].T), np.ascontiguousarray(X[i1:]))
        for i in range(i1 - 1, i0 - 1, -1):
            for j in range(i + 1, i1):
                c = C[j, i]
                for o in range(m):
                    X[i, o] -= c * X[j, o]
            d = C[i, i]
            for o in range(m):
                X[i, o] /= d
    return X


@numba.njit(cache=True, nogil=True)
def _dual_rounds(
    Rt: FloatArray,
    gram: FloatArray,
    Yv: FloatArray,
    task: IntArray,
    codes: FloatArray,
    Bv: FloatArray,
    w_prev: FloatArray,
    perp2: float,
    mu: float,
    lam: float,
    max_iter: int,
    tol: float,
    lasso_max_iter: int,
    lasso_tol: float,
    extrapolate: bool,
    history: FloatArray,
    changes: FloatArray,
    sweeps: IntArray,
) -> tuple[FloatArray, FloatArray, int, bool]:
    """Rounds of Algorithm 2 with the dual L step, L kept as coordinates F in an orthonormal basis Q.

    The weighted design rows are phi_i = Q Rt[i] (``_Problem.view_basis``: Phi_v^T = Q R, Q (p, r)
    with orthonormal columns, r = min(p, N)). Every dual L step returns L_o = Phi_v^T diag(gamma_o) S_v,
    whose columns lie in span Q, and the balance only rescales columns, so after the first round
    L.reshape(p, m_y K) = Q F exactly, F (r, m_y K) = R E with E[i, o K + a] = gamma_io s_k(i)a. In
    these coordinates every quantity of a round is an r-sized product: B_i = Rt[i] F (the rows of
    ``_code_design``), ||L_j||^2 = ||F_j||^2 (balance and penalty), W = L S^T = (Q (x) I) F S^T, so
    ||Delta W|| = ||Delta (F S^T)||. L itself (p m_y K values) is formed once, after the last round.

    Parameters
    ----------
    Rt : (N, r), gram : (N, N) = Phi_v Phi_v^T, Yv : (N, m_y) the weighted labels, task : (N,) task of
        each weighted view
    codes : (T, K) the start; Bv : (N, m_y K) its rows B_i for the start's L (any L: the first S step
        needs only these); w_prev : (r m_y, T) the start's W in coordinates and perp2 the squared
        norm of the rest of it (outside span Q)
    extrapolate
        ``MTKRHyperparameters.extrapolate``, as ``_rounds_primal`` does it, in coordinates: from the
        second round on (the first starts outside span Q), the point F + beta (F - F_prev),
        codes + beta (codes - codes_prev), balanced, replaces the round's end when its objective
        is lower.
    history (max_iter + 1,), changes (max_iter,), sweeps (max_iter,)
        Filled from index 1, 0 and 0 on.

    Returns the codes, F, the rounds run and whether the last met ``tol``.
    """
    N, r = Rt.shape
    m_y = Yv.shape[1]
    T, K = codes.shape
    R = np.ascontiguousarray(Rt.T)
    H = np.empty((T, K, K))
    b = np.empty((T, K))
    H_next = np.empty((T, K, K))
    b_next = np.empty((T, K))
    A = np.empty((N, N))
    E = np.empty((N, m_y * K))
    F = np.zeros((r, m_y * K))
    beta = _EXTRAPOLATION_START
    _gram_and_loss(Bv, Yv, task, codes, H, b)
    for it in range(max_iter):
        F_prev = F
        codes_prev = codes
        # S step
        codes, n_sweeps, _ = _lasso_kernel(H, b, codes, mu, lasso_max_iter, lasso_tol)
        sweeps[it] = n_sweeps
        # L step: (S_v S_v^T o gram + lam I) gamma = Yv, then F = R E
        for i in range(N):
            for j in range(N):
                dot = 0.0
                for a in range(K):
                    dot += codes[task[i], a] * codes[task[j], a]
                A[i, j] = dot * gram[i, j]
            A[i, i] += lam
        gamma = _spd_solve_kernel(A, Yv)
        for i in range(N):
            k = task[i]
            for o in range(m_y):
                for a in range(K):
                    E[i, o * K + a] = gamma[i, o] * codes[k, a]
        F = np.dot(R, E)
        l2 = _balance_coordinates(F, codes, mu, lam)
        # the next S step's rows and Gram form, and the objective (``_penalised``)
        Bv = np.dot(Rt, F)
        value = _gram_and_loss(Bv, Yv, task, codes, H, b) + mu * _l1(codes) + lam * l2
        # the stopping rule: W = L S^T in coordinates, w[c m_y + o, k] = sum_a F[c, o K + a] s_ka
        w = np.dot(F.reshape(r * m_y, K), np.ascontiguousarray(codes.T))
        diff2 = perp2
        size2 = 0.0
        for row in range(r * m_y):
            for k in range(T):
                step = w[row, k] - w_prev[row, k]
                diff2 += step * step
                size2 += w[row, k] * w[row, k]
        perp2 = 0.0
        diff, size = math.sqrt(diff2), math.sqrt(size2)
        changes[it] = diff / size if size > 0.0 else (0.0 if diff == 0.0 else math.inf)
        if changes[it] <= tol:
            history[it + 1] = value
            return codes, F, it + 1, True
        if extrapolate and it > 0:
            F_e = F + beta * (F - F_prev)
            codes_e = codes + beta * (codes - codes_prev)
            l2_e = _balance_coordinates(F_e, codes_e, mu, lam)
            Bv_e = np.dot(Rt, F_e)
            value_e = _gram_and_loss(Bv_e, Yv, task, codes_e, H_next, b_next) + mu * _l1(codes_e) + lam * l2_e
            if value_e < value:  # (False for a NaN)
                F, codes, Bv, value = F_e, codes_e, Bv_e, value_e
                H, H_next = H_next, H
                b, b_next = b_next, b
                w = np.dot(F.reshape(r * m_y, K), np.ascontiguousarray(codes.T))
                beta = min(beta * _EXTRAPOLATION_GROW, _EXTRAPOLATION_MAX)
            else:
                beta *= _EXTRAPOLATION_SHRINK
        history[it + 1] = value
        w_prev = w
    return codes, F, max_iter, False


@numba.njit(cache=True, nogil=True)
def _l1(codes: FloatArray) -> float:
    total = 0.0
    for k in range(codes.shape[0]):
        for a in range(codes.shape[1]):
            total += abs(codes[k, a])
    return total


@numba.njit(cache=True, nogil=True)
def _gram_and_loss(
    Bv: FloatArray, Yv: FloatArray, task: IntArray, codes: FloatArray, H: FloatArray, b: FloatArray
) -> float:
    """One pass over the rows B_i (N, m_y K): the S step's H_k = sum_i B_i^T B_i and b_k = sum_i B_i^T y_i
    into ``H``, ``b``, and the loss sum_i ||y_i - B_i s_k(i)||^2 (from residuals) as the result.

    A task's views are consecutive (``task`` does not decrease). Entry (a, c) of B_i^T B_i is a sum
    over o of x[o K + a] x[o K + c], x the row; summed along the whole row instead, as x[j] x[j + d]
    for each offset d = c - a, every product has an accumulator of its own (a loop over (a, c) inside
    would be short dependent chains), and the sums fold into H_k once per task.
    """
    N, m_y = Yv.shape
    K = codes.shape[1]
    width = m_y * K
    H[:] = 0.0
    b[:] = 0.0
    acc = np.empty((K, width))
    acc_b = np.empty(width)
    loss = 0.0
    i = 0
    while i < N:
        k = task[i]
        acc[:] = 0.0
        acc_b[:] = 0.0
        while i < N and task[i] == k:
            x = Bv[i]
            for d in range(K):
                for j in range(width - d):
                    acc[d, j] += x[j] * x[j + d]
            for o in range(m_y):
                y = Yv[i, o]
                pred = 0.0
                for a in range(K):
                    v = x[o * K + a]
                    acc_b[o * K + a] += v * y
                    pred += v * codes[k, a]
                loss += (y - pred) ** 2
            i += 1
        # (index arithmetic, not j % K: an integer division per entry costs more than the sums)
        for d in range(K):
            for o in range(m_y):
                for a in range(K - d):
                    H[k, a, a + d] += acc[d, o * K + a]
        for a in range(K):
            for c in range(a):
                H[k, a, c] = H[k, c, a]
        for o in range(m_y):
            for a in range(K):
                b[k, a] += acc_b[o * K + a]
    return loss


@numba.njit(cache=True, nogil=True)
def _balance_coordinates(F: FloatArray, codes: FloatArray, mu: float, lam: float) -> float:
    """``_rebalance`` in place on L's coordinates F (r, m_y K); returns ||L||_F^2 = ||F||_F^2 after it.

    Column j of L is entries o K + j of every row of F. The loops run along whole rows of F (m_y K
    contiguous values, one accumulator each) and fold into the K columns at the end: a loop over the
    K columns inside would be K short dependent chains.
    """
    r, width = F.shape
    T, K = codes.shape
    sums = np.zeros(width)
    for c in range(r):
        for j in range(width):
            sums[j] += F[c, j] * F[c, j]
    m_y = width // K
    l2 = np.zeros(K)
    for o in range(m_y):
        for a in range(K):
            l2[a] += sums[o * K + a]
    l1 = np.zeros(K)
    for k in range(T):
        for a in range(K):
            l1[a] += abs(codes[k, a])
    scale = np.ones(K)
    for a in range(K):
        if mu > 0.0 and l2[a] > 0.0 and l1[a] > 0.0:
            scale[a] = np.cbrt(mu * l1[a] / (2.0 * lam * l2[a]))
    tiled = np.empty(width)
    for o in range(m_y):
        for a in range(K):
            tiled[o * K + a] = scale[a]
    for c in range(r):
        for j in range(width):
            F[c, j] *= tiled[j]
    for k in range(T):
        for a in range(K):
            codes[k, a] /= scale[a]
    total = 0.0
    for a in range(K):
        total += l2[a] * scale[a] * scale[a]
    return total


# ---------------------------------------------------------------------------------------------------
# the rounds (Algorithm 2, step 3)


@dataclass(frozen=True)
class _Rounds:
    L: FloatArray  # (d, K)
    codes: FloatArray  # (T, K)
    history: list[float]  # F after the start and after each round
    changes: list[float]
    sweeps: list[int]
    converged: bool


def _rounds_primal(
    prob: _Problem, hp: MTKRHyperparameters, L: FloatArray, codes: FloatArray, Bw: FloatArray, F0: float
) -> _Rounds:
    """Rounds with the primal L step: a Python loop, each round a handful of large BLAS calls."""
    buffers = _PrimalBuffers.allocate(prob.p, hp.latent_k)
    history, changes, sweeps = [F0], [], []
    converged = False
    beta = _EXTRAPOLATION_START
    for it in range(hp.max_iter):
        lasso = _s_step(prob, Bw, codes, hp)
        sweeps.append(lasso.sweeps)
        L_new = _l_step_primal(prob, lasso.codes, hp.lam, buffers)
        L_new, codes_new = _rebalance(L_new, lasso.codes, hp.mu, hp.lam)
        Bw_new = _code_design(prob, L_new)
        F_new = _penalised(prob, Bw_new, L_new, codes_new, hp.mu, hp.lam)
        changes.append(_relative_change(L_new, codes_new, L, codes))
        converged = changes[-1] <= hp.tol
        if hp.extrapolate and it > 0 and not converged:
            # (the first round starts from the SVD start, not from a round's end: no direction yet)
            L_e, codes_e, Bw_e, F_e = _extrapolate(prob, hp, beta, (L_new, codes_new, Bw_new), (L, codes, Bw))
            if F_e < F_new:  # (False for a NaN)
                # The combined Bw only screens Z_t. Kept, Z_t starts the next round, and a Bw combined
                # from it carries its rounding on times beta: a streak of kept steps compounds it (9 at
                # beta up to 8 put 3e-11 into Bw, and the next S step, exact for that Bw, raised the
                # true F by 5e-11). Computed from L, the kept point's Bw and F are those of its L.
                Bw_e = _code_design(prob, L_e)
                F_e = _penalised(prob, Bw_e, L_e, codes_e, hp.mu, hp.lam)
            if F_e < F_new:
                L_new, codes_new, Bw_new, F_new = L_e, codes_e, Bw_e, F_e
                beta = min(beta * _EXTRAPOLATION_GROW, _EXTRAPOLATION_MAX)
            else:
                beta *= _EXTRAPOLATION_SHRINK
        history.append(F_new)
        L, codes, Bw = L_new, codes_new, Bw_new
        if converged:
            break
    return _Rounds(L, codes, history, changes, sweeps, converged)


def _extrapolate(
    prob: _Problem,
    hp: MTKRHyperparameters,
    beta: float,
    end: tuple[FloatArray, FloatArray, FloatArray],
    start: tuple[FloatArray, FloatArray, FloatArray],
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """(L, codes, Bw, F) at end + beta (end - start), balanced.

    Bw is linear in L and the balance scales L's columns, so Bw at the new point is the same
    combination of the two Bw, its columns scaled alike: no pass over the design rows. Its error is
    start's error times beta plus rounding, so F is for the test only: ``_rounds_primal`` recomputes
    Bw and F from L for a point it keeps.
    """
    (L1, c1, B1), (L0, c0, B0) = end, start
    L = L1 + beta * (L1 - L0)
    codes = c1 + beta * (c1 - c0)
    scale = _balance_scale(np.einsum("ij,ij->j", L, L), np.abs(codes).sum(axis=0), hp.mu, hp.lam)
    L *= scale
    codes /= scale
    Bw = (B1 + beta * (B1 - B0)) * scale
    return L, codes, Bw, _penalised(prob, Bw, L, codes, hp.mu, hp.lam)


def _rounds_dual(
    prob: _Problem, hp: MTKRHyperparameters, L: FloatArray, codes: FloatArray, Bw: FloatArray, F0: float
) -> _Rounds:
    """Rounds with the dual L step, all inside the compiled ``_dual_rounds``."""
    flat, task = prob.views
    K = hp.latent_k
    p, m_y, T = prob.p, prob.m_y, prob.n_tasks
    Q, Rt = prob.view_basis
    r = Q.shape[1]
    # the start in coordinates: its part in span Q, and what lies outside (only the first round's
    # change sees that: every later L is in span Q)
    L_wide = L.reshape(p, m_y * K)
    F_start = Q.T @ L_wide
    w_start = F_start.reshape(r * m_y, K) @ codes.T
    perp = (L_wide - Q @ F_start).reshape(p * m_y, K) @ codes.T
    history = np.empty(hp.max_iter + 1)
    history[0] = F0
    changes = np.empty(hp.max_iter)
    sweeps = np.zeros(hp.max_iter, dtype=np.int64)
    codes_out, F, n_iter, converged = _dual_rounds(
        Rt,
        prob.gram_views,
        np.ascontiguousarray(prob.Y_w.reshape(-1, m_y)[flat]),
        task.astype(np.int64),
        np.ascontiguousarray(codes),
        np.ascontiguousarray(Bw.reshape(T * prob.n_max, m_y * K)[flat]),
        np.ascontiguousarray(w_start),
        float(np.einsum("ij,ij->", perp, perp)),
        float(hp.mu),
        float(hp.lam),
        int(hp.max_iter),
        float(hp.tol),
        int(hp.lasso_max_iter),
        float(hp.lasso_tol),
        bool(hp.extrapolate),
        history,
        changes,
        sweeps,
    )
    if n_iter > 0:
        L = np.ascontiguousarray((Q @ F).reshape(p * m_y, K))
        codes = codes_out
    return _Rounds(
        L,
        codes,
        history[: n_iter + 1].tolist(),
        changes[:n_iter].tolist(),
        sweeps[:n_iter].tolist(),
        bool(converged),
    )


# ---------------------------------------------------------------------------------------------------
# the model


def _check_weights(weights: ArrayLike, n_tasks: int) -> FloatArray:
    try:
        w = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"weights must be a ({n_tasks},) array of numbers ({exc})") from None
    if w.shape != (n_tasks,):
        raise InvalidInputError(f"weights must have shape ({n_tasks},) (one per task), got {w.shape}")
    if not np.isfinite(w).all():
        raise InvalidInputError("weights has non-finite values (NaN or inf)")
    if (w < 0).any():
        raise InvalidInputError(f"weights must be >= 0, got a minimum of {float(w.min())!r}")
    if not w.sum() > 0:
        raise InvalidInputError("weights must not all be zero (Eq. 9 divides by their sum)")
    return w


@dataclass(frozen=True)
class MTKRModel:
    """A fitted multi-task kernel regression (the output of ``fit``).

    Attributes
    ----------
    L : (d, K) float64
        Shared basis, d = p m_y; beta^(k) = (L s^(k)).reshape(p, m_y) (row-major).
    S : (K, T) float64
        Sparse codes, column k is s^(k).
    centres : (T, m_x) float64, feature units
        c_k, each task's sample-weighted mean feature (the expansion point of its Eq. 3).
    task_names : tuple of str
        T names, in the column order of ``S``.
    hyperparameters : MTKRHyperparameters
        As fitted, with ``bandwidth`` resolved to the number used.
    objective_history : (n_iter + 1,) float64
        F after the SVD start and after every round; non-increasing.
    change_history : (n_iter,) float64
        ||W_t - W_(t-1)||_F / ||W_t||_F for each round, W = L S (d, T) the tasks' stacked parameters.
    converged : bool
        True when the last round changed W by at most ``tol`` (relative); False when ``max_iter``
        stopped the fit.
    n_iter : int
        Rounds run.
    """

    L: FloatArray = field(repr=False)
    S: FloatArray = field(repr=False)
    centres: FloatArray = field(repr=False)
    task_names: tuple[str, ...]
    hyperparameters: MTKRHyperparameters
    objective_history: FloatArray = field(repr=False)
    change_history: FloatArray = field(repr=False)
    converged: bool
    n_iter: int

    def __post_init__(self) -> None:
        for name in ("L", "S", "centres", "objective_history", "change_history"):
            arr = np.array(getattr(self, name), dtype=np.float64, copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "task_names", tuple(str(n) for n in self.task_names))
        d, K = self.L.shape if self.L.ndim == 2 else (0, 0)
        T = len(self.task_names)
        if self.L.ndim != 2 or self.S.shape != (K, T) or self.centres.ndim != 2 or len(self.centres) != T:
            raise InvalidInputError(
                f"inconsistent model shapes: L {self.L.shape}, S {self.S.shape} (expected ({K}, {T})), "
                f"centres {self.centres.shape} (expected ({T}, m_x)), {T} task names"
            )
        p = n_design_terms(self.m_x, self.hyperparameters.design)
        if d == 0 or d % p:
            raise InvalidInputError(f"L has {d} rows, not a multiple of p = {p} design terms")
        if self.objective_history.ndim != 1 or self.change_history.shape != (self.n_iter,):
            raise InvalidInputError(
                f"objective_history must be 1-D and change_history ({self.n_iter},), got "
                f"{self.objective_history.shape} and {self.change_history.shape}"
            )

    # -- sizes ---------------------------------------------------------------------------------------

    @property
    def n_tasks(self) -> int:
        return len(self.task_names)

    @property
    def latent_k(self) -> int:
        return int(self.L.shape[1])

    @property
    def m_x(self) -> int:
        return int(self.centres.shape[1])

    @property
    def n_terms(self) -> int:
        """p, the length of the design vector."""
        return n_design_terms(self.m_x, self.hyperparameters.design)

    @property
    def m_y(self) -> int:
        return int(self.L.shape[0]) // self.n_terms

    # -- Eq. 3, 9, 12 ----------------------------------------------------------------------------------

    def design(self, X: ArrayLike, centre: ArrayLike) -> FloatArray:
        """(n, p) design vectors of Eq. 3 for features X (n, m_x) around ``centre`` (m_x,)."""
        return design_matrix(X, centre, self.hyperparameters.design)

    def task_index(self, task: int | str) -> int:
        """Column of ``S`` for a task given by index or name."""
        if isinstance(task, str):
            try:
                return self.task_names.index(task)
            except ValueError:
                raise InvalidInputError(f"task {task!r} is not in the model's {self.n_tasks} tasks") from None
        if isinstance(task, bool) or not isinstance(task, int | np.integer) or not 0 <= task < self.n_tasks:
            raise InvalidInputError(f"task must be a name or an index in [0, {self.n_tasks}), got {task!r}")
        return int(task)

    def beta(self, code: ArrayLike) -> FloatArray:
        """(p, m_y) beta = reshape(L s, (p, m_y)) for a code s (K,): column o maps phi to output o."""
        s = np.asarray(code, dtype=np.float64)
        if s.shape != (self.latent_k,):
            raise InvalidInputError(f"code must have shape ({self.latent_k},), got {s.shape}")
        beta: FloatArray = (self.L @ s).reshape(self.n_terms, self.m_y)
        return beta

    def predict_task(self, task: int | str, X: ArrayLike) -> FloatArray:
        """Labels of new views of a known task: beta^(k)^T phi(x - c_k) (Eq. 3).

        Parameters
        ----------
        task : int or str
            Index (column of ``S``) or name.
        X : (n, m_x) or (m_x,) float64, feature units

        Returns
        -------
        (n, m_y) float64, or (m_y,) for a 1-D ``X``
        """
        k = self.task_index(task)
        return self._predict(self.S[:, k], self.centres[k], X)

    def zero_shot_parameters(self, weights: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """s_new = sum_k w_k s^(k) / sum_k w_k (Eq. 9) and c_new = sum_k w_k c_k / sum_k w_k (Eq. 12).

        Parameters
        ----------
        weights : (T,) float64
            Non-negative task weights (from shape similarity), not all zero; only their ratios matter.

        Returns
        -------
        code : (K,) float64
        centre : (m_x,) float64, feature units
        """
        w = _check_weights(weights, self.n_tasks)
        w = w / w.sum()
        code: FloatArray = self.S @ w
        centre: FloatArray = w @ self.centres
        return code, centre

    def predict_zero_shot(self, weights: ArrayLike, X: ArrayLike) -> FloatArray:
        """Labels of a novel object: beta_new^T phi(x - c_new), beta_new = reshape(L s_new) (Eq. 9, 12).

        Parameters
        ----------
        weights : (T,) float64
            Non-negative task weights, not all zero (``zero_shot_parameters``).
        X : (n, m_x) or (m_x,) float64, feature units
            The novel object's features (usually one view).

        Returns
        -------
        (n, m_y) float64, or (m_y,) for a 1-D ``X``
        """
        code, centre = self.zero_shot_parameters(weights)
        return self._predict(code, centre, X)

    def _predict(self, code: FloatArray, centre: FloatArray, X: ArrayLike) -> FloatArray:
        pts, single = _as_points(X, self.m_x)
        y: FloatArray = _design(pts - centre, self.hyperparameters.design) @ self.beta(code)
        return y[0] if single else y

    # -- storage -------------------------------------------------------------------------------------

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain numeric and unicode arrays for an ``.npz`` that loads with allow_pickle=False."""
        return {
            "L": np.array(self.L),
            "S": np.array(self.S),
            "centres": np.array(self.centres),
            "objective_history": np.array(self.objective_history),
            "change_history": np.array(self.change_history),
            "task_names": np.array(self.task_names, dtype=np.str_),
        }

    def metadata(self) -> dict[str, Any]:
        """JSON-ready scalars that go with ``to_arrays`` (for the model manifest)."""
        return {
            "format": "mtkr",
            "format_version": FORMAT_VERSION,
            "hyperparameters": self.hyperparameters.as_dict(),
            "converged": self.converged,
            "n_iter": self.n_iter,
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> MTKRModel:
        """Inverse of ``to_arrays`` and ``metadata``: the same model, bit for bit."""
        missing = sorted(
            {"L", "S", "centres", "objective_history", "change_history", "task_names"} - set(arrays)
        )
        if missing:
            raise InvalidInputError(f"arrays is missing {missing}")
        for key in ("format", "format_version", "hyperparameters", "converged", "n_iter"):
            if key not in meta:
                raise InvalidInputError(f"meta is missing {key!r}")
        if meta["format"] != "mtkr" or meta["format_version"] not in (1, FORMAT_VERSION):
            raise InvalidInputError(
                f"meta describes format {meta['format']!r} version {meta['format_version']!r}, "
                f"expected 'mtkr' version 1 or {FORMAT_VERSION}"
            )
        hyperparameters = dict(meta["hyperparameters"])
        if meta["format_version"] == 1:
            hyperparameters["extrapolate"] = False
        for key in ("L", "S", "centres", "objective_history", "change_history"):
            if arrays[key].dtype != np.float64:
                raise InvalidInputError(f"arrays[{key!r}] must be float64, got {arrays[key].dtype}")
        names = arrays["task_names"]
        if names.dtype.kind != "U" or names.ndim != 1:
            raise InvalidInputError(f"arrays['task_names'] must be a 1-D unicode array, got {names.dtype}")
        return cls(
            L=arrays["L"],
            S=arrays["S"],
            centres=arrays["centres"],
            task_names=tuple(str(n) for n in names),
            hyperparameters=MTKRHyperparameters.from_dict(hyperparameters),
            objective_history=arrays["objective_history"],
            change_history=arrays["change_history"],
            converged=bool(meta["converged"]),
            n_iter=int(meta["n_iter"]),
        )


# ---------------------------------------------------------------------------------------------------
# public entry points


@dataclass(frozen=True)
class FitReport:
    """How a fit went (for benches and logs; not stored with the model)."""

    l_step_method: str
    lasso_sweeps: tuple[int, ...]
    timings_ms: dict[str, float]


def fit(tasks: Sequence[TaskData], hp: MTKRHyperparameters | None = None) -> MTKRModel:
    """Fit the shared basis L and codes S to the tasks' views (Algorithm 2).

    Parameters
    ----------
    tasks : sequence of TaskData
        T >= latent_k tasks with the same m_x and m_y and unique names.
    hp : MTKRHyperparameters, optional
        Defaults to ``MTKRHyperparameters()``.

    Returns
    -------
    MTKRModel
        Deterministic given the inputs (nothing is random).
    """
    return fit_with_report(tasks, hp)[0]


def fit_with_report(
    tasks: Sequence[TaskData], hp: MTKRHyperparameters | None = None
) -> tuple[MTKRModel, FitReport]:
    """``fit``, also returning which L-step form ran, the lasso sweeps per round and stage timings."""
    hp = MTKRHyperparameters() if hp is None else hp
    t0 = time.perf_counter()
    prob = _prepare(tasks, hp)
    K = hp.latent_k
    if min(prob.n_tasks, prob.p * prob.m_y) < K:
        raise InvalidInputError(
            f"latent_k must be at most the number of tasks ({prob.n_tasks}) and of parameters per task "
            f"({prob.p * prob.m_y}), got {K}"
        )
    t1 = time.perf_counter()
    L, codes = _svd_init(_per_task_ridge(prob, hp.ridge), K)
    Bw = _code_design(prob, L)
    start = _penalised(prob, Bw, L, codes, hp.mu, hp.lam)
    method = _l_step_method(prob, K)
    hp = replace(hp, bandwidth=prob.bandwidth, extrapolate=_resolve_extrapolate(prob, hp))
    t2 = time.perf_counter()
    rounds = (_rounds_dual if method == "dual" else _rounds_primal)(prob, hp, L, codes, Bw, start)
    t3 = time.perf_counter()
    model = MTKRModel(
        L=rounds.L,
        S=rounds.codes.T,
        centres=prob.centres,
        task_names=prob.names,
        hyperparameters=hp,
        objective_history=np.array(rounds.history),
        change_history=np.array(rounds.changes),
        converged=rounds.converged,
        n_iter=len(rounds.changes),
    )
    timings = {"prepare": t1 - t0, "init": t2 - t1, "iterate": t3 - t2, "total": time.perf_counter() - t0}
    report = FitReport(method, tuple(rounds.sweeps), {k: 1e3 * v for k, v in timings.items()})
    return model, report


def objective(
    params: MTKRModel | tuple[ArrayLike, ArrayLike],
    tasks: Sequence[TaskData],
    hp: MTKRHyperparameters | None = None,
) -> float:
    """F(L, S) of the module docstring on ``tasks``.

    Parameters
    ----------
    params : MTKRModel or (L (d, K), S (K, T))
        A model (its centres and hyperparameters are used) or a basis and codes (the tasks' own
        centres and ``hp`` are used, the bandwidth resolved as ``fit`` does).
    tasks : sequence of TaskData
        In the order of the columns of S.
    hp : MTKRHyperparameters, optional
        Required with (L, S); ignored with a model.
    """
    if isinstance(params, MTKRModel):
        hp, centres = params.hyperparameters, np.array(params.centres)
        L, S = np.array(params.L), np.array(params.S)
    else:
        if hp is None:
            raise InvalidInputError("hp is required when params is (L, S)")
        L = _as_float_array(params[0], "L", 2)
        S = _as_float_array(params[1], "S", 2)
        centres = None
    prob = _prepare(tasks, hp, centres)
    if L.shape[0] != prob.p * prob.m_y or S.shape != (L.shape[1], prob.n_tasks):
        raise InvalidInputError(
            f"L must be ({prob.p * prob.m_y}, K) and S (K, {prob.n_tasks}), got {L.shape} and {S.shape}"
        )
    codes = np.ascontiguousarray(S.T)
    return _penalised(prob, _code_design(prob, L), L, codes, hp.mu, hp.lam)
