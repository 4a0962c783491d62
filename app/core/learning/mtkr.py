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
grows as p^2 T K^2 + (p K)^3: at m_x = 24, K = 8 a round on 1,000 objects took 0.43-0.49 s quadratic
and 13 ms linear (bench/bench_learning.py, one core).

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
     coordinate minimisation by soft thresholding, vectorised across tasks), warm-started; after
     every sweep, and once before the first, the optimality conditions on the current support and
     signs are solved exactly and kept where they check out (KKT), since coordinate descent alone
     converges only linearly when a task's basis columns are correlated. Each task stops when its
     KKT conditions hold or when a sweep moves none of its codes by more than ``lasso_tol`` times its
     largest; at most ``lasso_max_iter`` sweeps.
   * L step: the exact minimiser over L (Eq. 8). With L_o (p, K) the rows of output o, the loss is
     sum_o sum_i a_i (y_io - phi_i^T L_o s_i)^2 and lam ||L||^2 = lam sum_o ||L_o||^2, so the normal
     equations are block diagonal over outputs with one shared matrix,

         M vec(L_o) = sum_k s_k (x) Phi_k^T A_k Y_k[:, o],   M = sum_k (s_k s_k^T) (x) G_k + lam I,
         G_k = Phi_k^T A_k Phi_k  (p, p),

     (vec column-major, (x) the Kronecker product): M (p K, p K) is formed and factored once and
     solved for all m_y right-hand sides; the full system for vec(L), m_y^2 (p K)^2 entries, is never
     formed. When the views are fewer than p K (small knowledge bases, quadratic design) the same L
     comes from the N x N dual (push-through identity): Z^T Z = (S_v S_v^T) o (Phi_w Phi_w^T)
     (o the Hadamard product, by the mixed-product rule of (x)), L_o = Phi_w^T diag(gamma_o) S_v. The
     cheaper form is chosen by a flop count; both give the same L.
   * Balance (not in the paper): the exact minimiser of F over the scale of each latent column
     (L_j -> c_j L_j, s_j -> s_j / c_j leaves W unchanged), in closed form. Alternation drifts along
     this direction only slowly.

   F never increases: the L step and the balance are exact block minimisers, and every lasso sweep
   and accepted support solve lowers (never raises) each task's lasso value.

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

Nothing is random: the fit is a deterministic function of its inputs (no seed).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from functools import cached_property
from typing import Any, Literal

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

#: version of the ``to_arrays`` / ``metadata`` layout, checked by ``MTKRModel.from_arrays``
FORMAT_VERSION = 1
# The per-task Gram matrices G_k (upper triangles, p (p + 1) / 2 values each) are kept between L steps
# up to this many float64 values (512 MiB; 1000 quadratic tasks at m_x = 24 take 424 MiB) and
# recomputed each L step in chunks of about _CHUNK_ELEMENTS values (128 MiB) beyond it.
_CACHE_ELEMENTS = 2**26
_CHUNK_ELEMENTS = 2**24
# below this many unknowns a dense LU solve beats the Cholesky call's fixed overhead (scipy's wrappers
# cost tens of microseconds, the whole 16-view L step not much more)
_SMALL_SYSTEM = 256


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
        rows, cols = np.triu_indices(m)
        out[:, 1 + m :] = U[:, rows] * U[:, cols]
    return out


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
    def triu(self) -> tuple[IntArray, IntArray]:
        """Row and column indices of the upper triangle of a (p, p) matrix."""
        rows, cols = np.triu_indices(self.p)
        return rows.astype(np.int64), cols.astype(np.int64)

    def packed_grams(self, lo: int, hi: int) -> FloatArray:
        """(hi - lo, p (p + 1) / 2): upper triangles of G_k = Phi_k^T A_k Phi_k for tasks lo .. hi - 1."""
        rows, cols = self.triu
        flat = rows * self.p + cols
        packed = np.empty((hi - lo, len(flat)))
        step = max(1, _CHUNK_ELEMENTS // (self.p * self.p))  # full (p, p) products, one chunk at a time
        for start in range(lo, hi, step):
            Phi = self.Phi_w[start : min(start + step, hi)]
            full = np.matmul(Phi.transpose(0, 2, 1), Phi).reshape(len(Phi), -1)
            np.take(full, flat, axis=1, out=packed[start - lo : start - lo + len(Phi)])
        return packed

    @cached_property
    def gram_tasks(self) -> FloatArray | None:
        """Packed G_k of every task when they fit the cache budget, else None (recomputed per L step)."""
        if self.n_tasks * len(self.triu[0]) > _CACHE_ELEMENTS:
            return None
        return self.packed_grams(0, self.n_tasks)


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
    if centres is None:
        centres = np.stack([t.centre for t in tasks])
    bandwidth = _resolve_bandwidth(tasks, hp)
    p = n_design_terms(m_x, hp.design)
    T, n_max = len(tasks), max(t.n_views for t in tasks)
    Phi_w = np.zeros((T, n_max, p))
    Y_w = np.zeros((T, n_max, m_y))
    for k, t in enumerate(tasks):
        U = t.X - centres[k]
        sqrt_a = np.sqrt(t.weights * _kernel(np.sum(U * U, axis=1), bandwidth))
        Phi_w[k, : t.n_views] = sqrt_a[:, None] * _design(U, hp.design)
        Y_w[k, : t.n_views] = sqrt_a[:, None] * t.Y
    return _Problem(hp.design, m_x, m_y, p, bandwidth, names, centres, Phi_w, Y_w)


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
    if wide:
        V = vectors
        U = (theta @ V) * inv
    else:
        U = vectors
        V = (theta.T @ U) * inv
    sigma = np.where(keep, sigma, 0.0)
    # singular vectors have arbitrary signs: fix each by its largest entry, so the start does not
    # depend on the LAPACK build
    sign = np.sign(U[np.argmax(np.abs(U), axis=0), np.arange(latent_k)])
    sign[sign == 0] = 1.0
    root = np.sqrt(sigma)
    return np.ascontiguousarray(U * (root * sign)), np.ascontiguousarray(V * (root * sign))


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


def _lasso_value(H: FloatArray, b: FloatArray, s: FloatArray, mu: float) -> FloatArray:
    """(n,) s^T H s - 2 b^T s + mu ||s||_1 per task: the task's loss up to its constant ||y||^2."""
    Hs = np.matmul(H, s[:, :, None])[:, :, 0]
    value: FloatArray = np.einsum("tk,tk->t", s, Hs - 2.0 * b) + mu * np.abs(s).sum(axis=1)
    return value


def _cd_sweep(H: FloatArray, b: FloatArray, s: FloatArray, mu: float) -> tuple[FloatArray, FloatArray]:
    """One cyclic coordinate-descent sweep over every task at once; new codes and each task's largest move.

    Coordinate j's exact minimiser is soft(b_j - sum_{l != j} H_jl s_l, mu / 2) / H_jj (0 where
    H_jj = 0: a basis column that predicts nothing for the task gets no weight).
    """
    K = s.shape[1]
    # (K, K, n) and (K, n) layouts: coordinate j of every task is one contiguous row
    Hk = np.ascontiguousarray(H.transpose(1, 2, 0))
    sk = np.array(s.T, order="C")
    bk = b.T
    diag = np.ascontiguousarray(np.diagonal(H, axis1=1, axis2=2).T)
    inv = np.divide(1.0, diag, out=np.zeros_like(diag), where=diag > 0)
    g = np.einsum("jkn,kn->jn", Hk, sk)  # H s, recomputed each sweep so rounding does not accumulate
    change = np.zeros(s.shape[0])
    for j in range(K):
        old = sk[j].copy()
        r = bk[j] - g[j] + diag[j] * old
        new = np.sign(r) * np.maximum(np.abs(r) - 0.5 * mu, 0.0) * inv[j]
        step = new - old
        g += Hk[j] * step  # H is symmetric: column j is row j
        sk[j] = new
        np.maximum(change, np.abs(step), out=change)
    return np.ascontiguousarray(sk.T), change


def _support_solve(
    H: FloatArray, b: FloatArray, s: FloatArray, mu: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """The exact lasso minimiser for tasks whose support and signs are already those of ``s``.

    On the support A with signs sigma the optimality conditions are linear, H_AA s_A = b_A - mu / 2
    sigma_A; the solution is the minimiser iff its signs are sigma and |b_j - (H s)_j| <= mu / 2 off
    A (KKT). Returns the candidate codes and which tasks accept them (KKT holds and the lasso value
    did not rise). Coordinate descent converges only linearly when the basis columns are correlated
    for a task (hundreds of sweeps); once it has found the support this one solve finishes the job.
    """
    n, K = s.shape
    accept = np.zeros(n, dtype=bool)
    sigma = np.sign(s)
    diag_pos = np.diagonal(H, axis1=1, axis2=2) > 0
    act = diag_pos if mu == 0 else sigma != 0
    both = act[:, :, None] & act[:, None, :]
    Hm = np.where(both, H, 0.0)
    Hm[:, np.arange(K), np.arange(K)] += ~act  # identity on the inactive coordinates
    rhs = np.where(act, b - 0.5 * mu * sigma, 0.0)
    try:
        x = np.linalg.solve(Hm, rhs[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:  # a singular support (duplicate basis columns): stay with descent
        return s, accept
    finite = np.isfinite(x).all(axis=1)
    x[~finite] = 0.0
    signs_ok = np.ones(n, dtype=bool) if mu == 0 else np.all(~act | (np.sign(x) == sigma), axis=1)
    slack = np.abs(b - np.matmul(H, x[:, :, None])[:, :, 0])
    bound = 0.5 * mu * (1.0 + 1e-9) + 1e-12 * (np.abs(b).max(axis=1, keepdims=True) + mu)
    kkt_ok = np.all(act | (slack <= bound), axis=1)
    accept = finite & signs_ok & kkt_ok
    accept[accept] &= _lasso_value(H[accept], b[accept], x[accept], mu) <= _lasso_value(
        H[accept], b[accept], s[accept], mu
    )
    return np.where(accept[:, None], x, s), accept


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

    Every step lowers (never raises) each task's lasso value: exact coordinate minimisation, and
    support solves that are accepted only if they do not raise it.
    """
    s, done = _support_solve(H, b, codes0, mu)
    sweeps = 0
    while sweeps < max_sweeps and not done.all():
        sweeps += 1
        todo = np.flatnonzero(~done)
        Ht, bt = H[todo], b[todo]
        st, change = _cd_sweep(Ht, bt, s[todo], mu)
        still = change > tol * np.abs(st).max(axis=1)
        st, solved = _support_solve(Ht, bt, st, mu)
        s[todo] = st
        done[todo] = solved | ~still
    return _LassoResult(s, sweeps, bool(done.all()))


def _s_step(prob: _Problem, Bw: FloatArray, codes: FloatArray, hp: MTKRHyperparameters) -> _LassoResult:
    """Algorithm 2's S step: the lasso of every task given L (through Bw = _code_design(prob, L))."""
    Bt = Bw.transpose(0, 2, 1)
    H = np.matmul(Bt, Bw)
    b = np.matmul(Bt, prob.y_flat[:, :, None])[:, :, 0]
    return _lasso(H, b, codes, hp.mu, hp.lasso_max_iter, hp.lasso_tol)


def _rebalance(L: FloatArray, codes: FloatArray, mu: float, lam: float) -> tuple[FloatArray, FloatArray]:
    """Exact minimisation of F over the scale of each latent column (the loss sees only L S).

    L_j -> c_j L_j, s_j -> s_j / c_j leaves L S unchanged and turns the penalties into
    lam c^2 ||L_j||^2 + mu ||s_j||_1 / c, least at c^3 = mu ||s_j||_1 / (2 lam ||L_j||^2). Block coordinate
    descent moves along this direction only slowly; with mu = 0 there is no minimum (c -> 0) and
    nothing is done.
    """
    scale = np.ones(L.shape[1])
    if mu > 0:
        l2 = np.einsum("ij,ij->j", L, L)
        l1 = np.abs(codes).sum(axis=0)
        ok = (l2 > 0) & (l1 > 0)
        scale[ok] = np.cbrt(mu * l1[ok] / (2.0 * lam * l2[ok]))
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
    """A^-1 rhs for symmetric positive definite A (lam > 0 makes every L-step matrix so); A is overwritten."""
    if A.shape[0] <= _SMALL_SYSTEM:
        return np.asarray(np.linalg.solve(A, rhs), dtype=np.float64)
    x: FloatArray = scipy.linalg.cho_solve(
        scipy.linalg.cho_factor(A, lower=True, overwrite_a=True, check_finite=False),
        rhs,
        overwrite_b=True,
        check_finite=False,
    )
    return x


def _l_step_primal(prob: _Problem, codes: FloatArray, lam: float) -> FloatArray:
    """M vec(L_o) = R_o with M = sum_k (s_k s_k^T) (x) G_k + lam I (p K, p K), one factorisation for all o.

    Block (a, b) of M is sum_k s_ka s_kb G_k (p, p): symmetric, and equal to block (b, a). So only
    the K (K + 1) / 2 blocks a <= b are accumulated, each as its upper triangle, by one
    (pairs, T) x (T, p (p + 1) / 2) product of the codes' pairwise products with the packed Gram
    matrices: K (K + 1) p (p + 1) T / 2 flops, a quarter of the plain K^2 p^2 T, and 2 n_k / (K + 1)
    times fewer than building M from the views' Kronecker columns s_k (x) phi_i.
    """
    T, K = codes.shape
    p, m_y = prob.p, prob.m_y
    pair_a, pair_b = np.triu_indices(K)
    pairs = codes[:, pair_a] * codes[:, pair_b]  # (T, K (K + 1) / 2)
    gram = prob.gram_tasks
    if gram is not None:
        blocks = pairs.T @ gram
    else:
        rows, _ = prob.triu
        blocks = np.zeros((len(pair_a), len(rows)))
        step = max(1, _CHUNK_ELEMENTS // len(rows))
        for lo in range(0, T, step):
            blocks += pairs[lo : lo + step].T @ prob.packed_grams(lo, min(lo + step, T))
    # vec(L_o) is column-major for L_o (p, K): entry (j, a) sits at a p + j, so block (a, b) of M
    # couples L_o[:, a] with L_o[:, b]
    rows, cols = prob.triu
    M = np.empty((K, p, K, p))
    block = np.empty((p, p))
    for pair, (a, b) in enumerate(zip(pair_a.tolist(), pair_b.tolist(), strict=True)):
        block[rows, cols] = blocks[pair]
        block[cols, rows] = blocks[pair]
        M[a, :, b, :] = block
        M[b, :, a, :] = block
    M2 = M.reshape(K * p, K * p)
    M2.flat[:: K * p + 1] += lam
    R = (codes.T @ prob.phi_t_y.reshape(T, p * m_y)).reshape(K * p, m_y)
    X = _spd_solve(M2, R)  # (K p, m_y): column o is vec(L_o), entry (j, a) of L_o at a p + j
    # L[j m_y + o, a] = L_o[j, a]
    L: FloatArray = np.ascontiguousarray(X.reshape(K, p, m_y).transpose(1, 2, 0)).reshape(p * m_y, K)
    return L


def _l_step_dual(prob: _Problem, codes: FloatArray, lam: float) -> FloatArray:
    """The same L from the N x N dual: vec(L_o) = Z (Z^T Z + lam I)^-1 y_o, z_i = s_k(i) (x) phi_i.

    Z^T Z = (S_v S_v^T) o (Phi_w Phi_w^T) by the mixed-product rule, and Z gamma_o folds back to
    L_o = Phi_w^T diag(gamma_o) S_v, so neither Z nor the Kronecker columns are ever formed.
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
        if meta["format"] != "mtkr" or meta["format_version"] != FORMAT_VERSION:
            raise InvalidInputError(
                f"meta describes format {meta['format']!r} version {meta['format_version']!r}, "
                f"expected 'mtkr' version {FORMAT_VERSION}"
            )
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
            hyperparameters=MTKRHyperparameters.from_dict(meta["hyperparameters"]),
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


def _relative_change(new: FloatArray, old: FloatArray) -> float:
    scale = float(np.linalg.norm(new))
    diff = float(np.linalg.norm(new - old))
    return diff / scale if scale > 0 else (0.0 if diff == 0 else math.inf)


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
    history = [_penalised(prob, Bw, L, codes, hp.mu, hp.lam)]
    method = _l_step_method(prob, K)
    t2 = time.perf_counter()
    sweeps: list[int] = []
    changes: list[float] = []
    W = L @ codes.T
    converged = False
    for _ in range(hp.max_iter):
        lasso = _s_step(prob, Bw, codes, hp)
        sweeps.append(lasso.sweeps)
        L = _l_step(prob, lasso.codes, hp.lam, method)
        L, codes = _rebalance(L, lasso.codes, hp.mu, hp.lam)
        Bw = _code_design(prob, L)
        history.append(_penalised(prob, Bw, L, codes, hp.mu, hp.lam))
        W_new = L @ codes.T
        changes.append(_relative_change(W_new, W))
        W = W_new
        if changes[-1] <= hp.tol:
            converged = True
            break
    t3 = time.perf_counter()
    model = MTKRModel(
        L=L,
        S=codes.T,
        centres=prob.centres,
        task_names=prob.names,
        hyperparameters=replace(hp, bandwidth=prob.bandwidth),
        objective_history=np.array(history),
        change_history=np.array(changes),
        converged=converged,
        n_iter=len(changes),
    )
    timings = {"prepare": t1 - t0, "init": t2 - t1, "iterate": t3 - t2, "total": time.perf_counter() - t0}
    report = FitReport(method, tuple(sweeps), {k: 1e3 * v for k, v in timings.items()})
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
