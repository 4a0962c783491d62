"""The multi-task kernel regression fit as it was before issue 5's speed work, kept as a timing reference.

A trimmed copy of ``app/core/learning/mtkr.py`` at commit 1015850 (``_prepare`` through the L step and the
round loop of ``fit_with_report``); bench/bench_learning.py runs it next to the current ``fit`` on the same
data, in the same process, to report the speed-up and how far apart the two fits are. It computes the
same estimator (the same Algorithm 2, vectorised numpy with a Python loop over rounds and lasso sweeps)
and is not used by the application. Validation, the data classes and the design helpers, which did not
change, are imported from the application.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from app.core.learning.mtkr import (
    Design,
    MTKRHyperparameters,
    TaskData,
    _design,
    _kernel,
    _resolve_bandwidth,
    n_design_terms,
)
from app.errors import InvalidInputError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_CACHE_ELEMENTS = 2**26
_CHUNK_ELEMENTS = 2**24
_SMALL_SYSTEM = 256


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


def _relative_change(new: FloatArray, old: FloatArray) -> float:
    scale = float(np.linalg.norm(new))
    diff = float(np.linalg.norm(new - old))
    return diff / scale if scale > 0 else (0.0 if diff == 0 else math.inf)


@dataclass(frozen=True)
class ReferenceFit:
    """What the old ``fit`` computed: L (d, K), S (K, T) and its histories."""

    L: FloatArray
    S: FloatArray
    objective_history: FloatArray
    change_history: FloatArray
    converged: bool
    l_step_method: str

    @property
    def n_iter(self) -> int:
        return len(self.change_history)


def reference_fit(tasks: Sequence[TaskData], hp: MTKRHyperparameters) -> ReferenceFit:
    """The old ``fit_with_report`` loop (Algorithm 2), without the model object and report."""
    prob = _prepare(tasks, hp)
    K = hp.latent_k
    if min(prob.n_tasks, prob.p * prob.m_y) < K:
        raise InvalidInputError(f"latent_k = {K} is too large for these tasks")
    L, codes = _svd_init(_per_task_ridge(prob, hp.ridge), K)
    Bw = _code_design(prob, L)
    history = [_penalised(prob, Bw, L, codes, hp.mu, hp.lam)]
    method = _l_step_method(prob, K)
    changes: list[float] = []
    W = L @ codes.T
    converged = False
    for _ in range(hp.max_iter):
        lasso = _s_step(prob, Bw, codes, hp)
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
    return ReferenceFit(L, codes.T, np.array(history), np.array(changes), converged, method)
