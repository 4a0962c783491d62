"""The compiled kernels of app.core.learning.mtkr against numpy twins written the plain way.

The twins are the vectorised numpy versions the kernels replaced (the lasso, the Gram matrices, the
primal system) or the step-by-step numpy path (whole rounds of the dual form), so a kernel that drifts
from what the numpy code computes fails here, not only in the end-to-end fits of test_mtkr.py.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from numpy.typing import NDArray

from app.core.learning import mtkr
from app.core.learning.mtkr import Design, MTKRHyperparameters, TaskData

FloatArray = NDArray[np.float64]


# ---------------------------------------------------------------------------------------------------
# numpy twins


def _lasso_value(H: FloatArray, b: FloatArray, s: FloatArray, mu: float) -> FloatArray:
    Hs = np.matmul(H, s[:, :, None])[:, :, 0]
    value: FloatArray = np.einsum("tk,tk->t", s, Hs - 2.0 * b) + mu * np.abs(s).sum(axis=1)
    return value


def _cd_sweep(H: FloatArray, b: FloatArray, s: FloatArray, mu: float) -> tuple[FloatArray, FloatArray]:
    K = s.shape[1]
    s = s.copy()
    diag = np.diagonal(H, axis1=1, axis2=2)
    inv = np.divide(1.0, diag, out=np.zeros_like(diag), where=diag > 0)
    g = np.matmul(H, s[:, :, None])[:, :, 0]
    change = np.zeros(len(s))
    for j in range(K):
        old = s[:, j].copy()
        r = b[:, j] - g[:, j] + diag[:, j] * old
        new = np.sign(r) * np.maximum(np.abs(r) - 0.5 * mu, 0.0) * inv[:, j]
        step = new - old
        g += H[:, j, :] * step[:, None]
        s[:, j] = new
        np.maximum(change, np.abs(step), out=change)
    return s, change


def _support_solve(
    H: FloatArray, b: FloatArray, s: FloatArray, mu: float
) -> tuple[FloatArray, NDArray[np.bool_]]:
    n, K = s.shape
    sigma = np.sign(s)
    act = np.diagonal(H, axis1=1, axis2=2) > 0 if mu == 0 else sigma != 0
    Hm = np.where(act[:, :, None] & act[:, None, :], H, 0.0)
    Hm[:, np.arange(K), np.arange(K)] += ~act
    rhs = np.where(act, b - 0.5 * mu * sigma, 0.0)
    x = np.linalg.solve(Hm, rhs[:, :, None])[:, :, 0]
    signs_ok = np.ones(n, dtype=bool) if mu == 0 else np.all(~act | (np.sign(x) == sigma), axis=1)
    slack = np.abs(b - np.matmul(H, x[:, :, None])[:, :, 0])
    bound = 0.5 * mu * (1.0 + 1e-9) + 1e-12 * (np.abs(b).max(axis=1, keepdims=True) + mu)
    accept = signs_ok & np.all(act | (slack <= bound), axis=1)
    accept &= _lasso_value(H, b, x, mu) <= _lasso_value(H, b, s, mu)
    return np.where(accept[:, None], x, s), accept


def _lasso_twin(
    H: FloatArray, b: FloatArray, s0: FloatArray, mu: float, max_sweeps: int, tol: float
) -> tuple[FloatArray, int, bool]:
    s, done = _support_solve(H, b, s0, mu)
    sweeps = 0
    while sweeps < max_sweeps and not done.all():
        sweeps += 1
        todo = np.flatnonzero(~done)
        st, change = _cd_sweep(H[todo], b[todo], s[todo], mu)
        moving = change > tol * np.abs(st).max(axis=1)
        st, solved = _support_solve(H[todo], b[todo], st, mu)
        s[todo] = st
        done[todo] = solved | ~moving
    return s, sweeps, bool(done.all())


def _packed_grams_twin(Phi_w: FloatArray) -> FloatArray:
    p = Phi_w.shape[2]
    rows, cols = np.triu_indices(p)
    full = np.matmul(Phi_w.transpose(0, 2, 1), Phi_w)
    packed: FloatArray = full[:, rows, cols]
    return packed


def _primal_system_twin(blocks: FloatArray, K: int, p: int, lam: float) -> FloatArray:
    rows, cols = np.triu_indices(p)
    M = np.empty((K, p, K, p))
    for pair, (a, b) in enumerate(zip(*np.triu_indices(K), strict=True)):
        block = np.empty((p, p))
        block[rows, cols] = blocks[pair]
        block[cols, rows] = blocks[pair]
        M[a, :, b, :] = block
        M[b, :, a, :] = block
    M2 = M.reshape(K * p, K * p)
    M2.flat[:: K * p + 1] += lam
    return M2


# ---------------------------------------------------------------------------------------------------
# problems


def _lasso_problems(rng: np.random.Generator, n: int, K: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    A = rng.normal(size=(n, 3 * K, K))
    A[: n // 4, :, -1] = A[: n // 4, :, 0] + 1e-3 * rng.normal(size=(n // 4, 3 * K))  # correlated columns
    H = np.matmul(A.transpose(0, 2, 1), A)
    b = rng.normal(size=(n, K)) * rng.uniform(0.1, 3.0, (n, 1))
    s0 = rng.normal(size=(n, K)) * (rng.random((n, K)) < 0.6)
    return H, b, s0


def _tasks(
    rng: np.random.Generator, n_tasks: int, n_views: int, m_x: int, m_y: int, *, uneven: bool = True
) -> list[TaskData]:
    sizes = [max(1, n_views - (k % 3 if uneven else 0)) for k in range(n_tasks)]
    return [
        TaskData(
            f"t{k}",
            rng.uniform(0.3, 1.0, (n, m_x)),
            rng.normal(size=(n, m_y)),
            rng.uniform(0.2, 1.0, n),
        )
        for k, n in enumerate(sizes)
    ]


# ---------------------------------------------------------------------------------------------------
# the lasso


@pytest.mark.parametrize("mu", [0.0, 1e-3, 0.3, 3.0])
@pytest.mark.parametrize("K", [1, 2, 5])
def test_lasso_kernel_equals_the_numpy_twin(mu: float, K: int) -> None:
    H, b, s0 = _lasso_problems(np.random.default_rng(K), 40, K)
    codes, sweeps, converged = mtkr._lasso_kernel(H, b, s0, mu, 2000, 1e-10)
    twin, twin_sweeps, twin_converged = _lasso_twin(H, b, s0.copy(), mu, 2000, 1e-10)
    np.testing.assert_allclose(codes, twin, rtol=1e-9, atol=1e-12 * np.abs(twin).max())
    assert np.array_equal(codes == 0, twin == 0)
    assert converged == twin_converged
    assert abs(sweeps - twin_sweeps) <= 1  # rounding can move a borderline stop by a sweep
    # and the wrapper passes it through
    result = mtkr._lasso(H, b, s0, mu, 2000, 1e-10)
    np.testing.assert_array_equal(result.codes, codes)
    assert (result.sweeps, result.converged) == (sweeps, converged)


def test_lasso_kernel_leaves_its_warm_start_alone_and_lowers_every_task() -> None:
    H, b, s0 = _lasso_problems(np.random.default_rng(3), 30, 4)
    before = s0.copy()
    for mu in (0.0, 0.05, 1.0):
        codes = mtkr._lasso_kernel(H, b, s0, mu, 3, 1e-12)[0]  # few sweeps: not finished
        np.testing.assert_array_equal(s0, before)
        rise = _lasso_value(H, b, codes, mu) - _lasso_value(H, b, s0, mu)
        assert np.all(rise <= 1e-12 * np.abs(_lasso_value(H, b, s0, mu)))


def test_lasso_kernel_survives_a_singular_support() -> None:
    # two identical basis columns: the support solve on both is singular, descent still converges
    a = np.array([1.0, 2.0, -1.0])
    A = np.stack([a, a, np.array([0.5, -1.0, 2.0])], axis=1)
    H = (A.T @ A)[None]
    b = np.array([[2.0, 2.0, -1.0]])
    codes, _, _ = mtkr._lasso_kernel(H, b, np.array([[1.0, 1.0, 1.0]]), 1e-2, 5000, 1e-13)
    g = 2 * (H[0] @ codes[0] - b[0])
    active = codes[0] != 0
    np.testing.assert_allclose(g[active], -1e-2 * np.sign(codes[0][active]), atol=1e-8)
    assert np.all(np.abs(g[~active]) <= 1e-2 * (1 + 1e-6))


# ---------------------------------------------------------------------------------------------------
# the primal system


@pytest.mark.parametrize("design", ["constant", "linear", "quadratic"])
def test_packed_grams_kernel_equals_the_numpy_twin(design: Design) -> None:
    tasks = _tasks(np.random.default_rng(0), 7, 5, 3, 2)
    prob = mtkr._prepare(tasks, MTKRHyperparameters(latent_k=2, design=design))
    packed = mtkr._packed_grams_kernel(prob.Phi_w, 2, 6)
    twin = _packed_grams_twin(prob.Phi_w[2:6])
    np.testing.assert_allclose(packed, twin, rtol=1e-13, atol=1e-15 * np.abs(twin).max())
    gram = prob.gram_tasks
    assert gram is not None
    np.testing.assert_array_equal(gram[2:6], packed)


@pytest.mark.parametrize(("K", "p"), [(1, 1), (3, 4), (4, 10)])
def test_primal_system_fill_equals_the_numpy_twin(K: int, p: int) -> None:
    rng = np.random.default_rng(K + p)
    blocks = rng.normal(size=(K * (K + 1) // 2, p * (p + 1) // 2))
    M = np.full((K * p, K * p), np.nan, order="F")
    mtkr._fill_primal_system(blocks, K, p, 0.25, M)
    np.testing.assert_array_equal(M, _primal_system_twin(blocks, K, p, 0.25))


def test_primal_l_step_reuses_its_buffers_and_recomputes_grams_beyond_the_cache(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    tasks = _tasks(np.random.default_rng(1), 9, 6, 2, 3)
    hp = MTKRHyperparameters(latent_k=3, mu=0.01, lam=0.1, bandwidth=0.4)
    prob = mtkr._prepare(tasks, hp)
    rng = np.random.default_rng(2)
    buffers = mtkr._PrimalBuffers.allocate(prob.p, 3)
    fresh = [mtkr._l_step_primal(prob, rng.normal(size=(9, 3)), hp.lam) for _ in range(2)]
    rng = np.random.default_rng(2)
    reused = [mtkr._l_step_primal(prob, rng.normal(size=(9, 3)), hp.lam, buffers) for _ in range(2)]
    for a, b in zip(fresh, reused, strict=True):
        np.testing.assert_array_equal(a, b)
    # no cached Gram matrices: the chunks (two tasks each here) give the same L
    monkeypatch.setattr(mtkr, "_CACHE_ELEMENTS", 0)
    monkeypatch.setattr(mtkr, "_CHUNK_ELEMENTS", 2 * prob.p * (prob.p + 1) // 2)
    chunked = mtkr._prepare(tasks, hp)
    assert chunked.gram_tasks is None
    codes = np.random.default_rng(3).normal(size=(9, 3))
    np.testing.assert_allclose(
        mtkr._l_step_primal(chunked, codes, hp.lam),
        mtkr._l_step_primal(prob, codes, hp.lam),
        rtol=1e-10,
        atol=1e-13,
    )


@pytest.mark.parametrize("n", [1, 7, 64, 65, 150])
def test_spd_solve_kernel_equals_numpy(n: int) -> None:
    # both sides of the written-out factorisation (n <= 64) and the blocked substitution (n > 64)
    rng = np.random.default_rng(n)
    B = rng.normal(size=(n, n + 3))
    A = B @ B.T + 1e-3 * np.eye(n)
    Y = rng.normal(size=(n, 5))
    X = mtkr._spd_solve_kernel(A, Y)
    np.testing.assert_allclose(A @ X, Y, rtol=1e-8, atol=1e-8 * np.abs(Y).max())
    np.testing.assert_allclose(X, np.linalg.solve(A, Y), rtol=1e-7, atol=1e-9 * np.abs(X).max())


def test_spd_solve_kernel_refuses_an_indefinite_matrix() -> None:
    with pytest.raises(np.linalg.LinAlgError):
        mtkr._spd_solve_kernel(np.array([[1.0, 2.0], [2.0, 1.0]]), np.ones((2, 1)))


def _spd(rng: np.random.Generator, n: int, cond: float) -> FloatArray:
    """A symmetric positive definite matrix (Fortran order) with eigenvalues from 1 to cond."""
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return np.asfortranarray((Q * np.geomspace(1.0, cond, n)) @ Q.T)


FLOAT64_SOLVE = mtkr._spd_solve


@pytest.fixture
def fallbacks(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """One entry per call of the float64 solve (the refined solve's fallback)."""
    calls: list[int] = []

    def counted(A: FloatArray, b: FloatArray) -> FloatArray:
        calls.append(1)
        return FLOAT64_SOLVE(A, b)

    monkeypatch.setattr(mtkr, "_spd_solve", counted)
    return calls


@pytest.mark.parametrize("cond", [1e2, 1e5, 4.5e6])  # 4.5e6: the bench's 1,000-object system
def test_refined_solve_is_as_accurate_as_the_float64_factor(fallbacks: list[int], cond: float) -> None:
    rng = np.random.default_rng(int(cond))
    n = 300
    A = _spd(rng, n, cond)
    rhs = rng.normal(size=(n, 4))
    exact = np.linalg.solve(A, rhs)
    kept = A.copy(order="F")
    x = mtkr._spd_solve_refined(A, rhs, np.empty((n, n), dtype=np.float32, order="F"))
    assert not fallbacks  # no fallback: float32 factored it and the steps converged
    np.testing.assert_array_equal(A, kept)
    # as near the exact solution as a float64 factor's error bound, cond(A) eps64
    direct = FLOAT64_SOLVE(A.copy(order="F"), np.asfortranarray(rhs))
    scale = np.linalg.norm(exact)
    assert np.linalg.norm(x - exact) <= max(10 * np.linalg.norm(direct - exact), 100 * cond * 2.2e-16 * scale)


def test_refined_solve_falls_back_to_float64_where_float32_cannot_factor(fallbacks: list[int]) -> None:
    rng = np.random.default_rng(11)
    n = 200
    A = _spd(rng, n, 1e12)  # float32 sees a singular (or indefinite) matrix
    rhs = rng.normal(size=(n, 3))
    expected = FLOAT64_SOLVE(A.copy(order="F"), np.asfortranarray(rhs))
    x = mtkr._spd_solve_refined(A.copy(order="F"), rhs, np.empty((n, n), dtype=np.float32, order="F"))
    assert fallbacks == [1]
    np.testing.assert_array_equal(x, expected)


def test_primal_buffers_hold_a_float32_factor_only_for_large_systems(monkeypatch: pytest.MonkeyPatch) -> None:
    assert mtkr._PrimalBuffers.allocate(100, 8).factor is None  # 800 unknowns
    factor = mtkr._PrimalBuffers.allocate(325, 8).factor  # 2,600: the bench's 1,000-object system
    assert factor is not None and factor.dtype == np.float32 and factor.flags.f_contiguous
    # the L step through the refined solve is the float64 one, to rounding
    tasks = _tasks(np.random.default_rng(8), 12, 6, 3, 2)
    hp = MTKRHyperparameters(latent_k=4, mu=0.01, lam=1e-3, bandwidth=0.5)
    prob = mtkr._prepare(tasks, hp)
    codes = np.random.default_rng(9).normal(size=(12, 4))
    float64 = mtkr._l_step_primal(prob, codes, hp.lam)
    monkeypatch.setattr(mtkr, "_MIXED_PRECISION_MIN", 1)
    buffers = mtkr._PrimalBuffers.allocate(prob.p, 4)
    assert buffers.factor is not None
    refined = mtkr._l_step_primal(prob, codes, hp.lam, buffers)
    np.testing.assert_allclose(refined, float64, rtol=1e-9, atol=1e-12 * np.abs(float64).max())


def test_relative_change_equals_the_difference_of_the_products() -> None:
    rng = np.random.default_rng(4)
    L, L_old = rng.normal(size=(40, 3)), rng.normal(size=(40, 3))
    codes, codes_old = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    W, W_old = L @ codes.T, L_old @ codes_old.T
    expected = np.linalg.norm(W - W_old) / np.linalg.norm(W)
    assert mtkr._relative_change(L, codes, L_old, codes_old) == pytest.approx(expected, rel=1e-12)
    # small changes keep their digits: the difference is taken in the orthonormal basis, not as
    # ||W||^2 + ||W_old||^2 - 2 <W, W_old>
    L_near = L + 1e-9 * rng.normal(size=L.shape)
    near = np.linalg.norm(L_near @ codes.T - W) / np.linalg.norm(L_near @ codes.T)
    assert mtkr._relative_change(L_near, codes, L, codes) == pytest.approx(near, rel=1e-5)
    assert mtkr._relative_change(L, codes, L, codes) == pytest.approx(0.0, abs=1e-15)
    assert mtkr._relative_change(0 * L, codes, 0 * L, codes) == 0.0


# ---------------------------------------------------------------------------------------------------
# whole rounds of the dual form


def _numpy_rounds(
    prob: mtkr._Problem, hp: MTKRHyperparameters, L: FloatArray, codes: FloatArray
) -> tuple[FloatArray, FloatArray, list[float], list[float]]:
    """The rounds with the numpy steps: S step, dual L step, balance, objective, change of W."""
    history = [mtkr._penalised(prob, mtkr._code_design(prob, L), L, codes, hp.mu, hp.lam)]
    changes = []
    for _ in range(hp.max_iter):
        lasso = mtkr._s_step(prob, mtkr._code_design(prob, L), codes, hp)
        L_new, codes_new = mtkr._rebalance(
            mtkr._l_step_dual(prob, lasso.codes, hp.lam), lasso.codes, hp.mu, hp.lam
        )
        history.append(mtkr._penalised(prob, mtkr._code_design(prob, L_new), L_new, codes_new, hp.mu, hp.lam))
        W, W_old = L_new @ codes_new.T, L @ codes.T
        changes.append(float(np.linalg.norm(W - W_old) / np.linalg.norm(W)))
        L, codes = L_new, codes_new
    return L, codes, history, changes


@pytest.mark.parametrize(
    ("design", "n_tasks", "n_views", "m_x", "m_y", "K", "mu"),
    [
        ("quadratic", 4, 4, 3, 2, 2, 1e-2),  # N < p: r = N, a proper subspace
        ("quadratic", 5, 3, 2, 3, 3, 0.0),  # no L1 (no balance)
        ("linear", 6, 4, 2, 2, 4, 0.1),  # N > p: r = p
        ("constant", 3, 5, 2, 1, 1, 1e-3),
    ],
)
def test_dual_rounds_equal_the_numpy_steps(
    design: Design, n_tasks: int, n_views: int, m_x: int, m_y: int, K: int, mu: float
) -> None:
    tasks = _tasks(np.random.default_rng(n_tasks + K), n_tasks, n_views, m_x, m_y)
    hp = MTKRHyperparameters(latent_k=K, mu=mu, lam=1e-2, design=design, max_iter=12, tol=0.0)
    prob = mtkr._prepare(tasks, hp)
    hp = replace(hp, bandwidth=prob.bandwidth)
    L, codes = mtkr._svd_init(mtkr._per_task_ridge(prob, hp.ridge), K)
    Bw = mtkr._code_design(prob, L)
    start = mtkr._penalised(prob, Bw, L, codes, hp.mu, hp.lam)
    rounds = mtkr._rounds_dual(prob, hp, L, codes, Bw, start)
    L_np, codes_np, history, changes = _numpy_rounds(prob, hp, L, codes)
    scale = np.abs(L_np).max()
    np.testing.assert_allclose(rounds.L, L_np, rtol=1e-7, atol=1e-9 * scale)
    np.testing.assert_allclose(rounds.codes, codes_np, rtol=1e-7, atol=1e-9 * np.abs(codes_np).max())
    # tol 0 stops only at an exact fixed point (W unchanged to the bit), which some CPUs reach within
    # max_iter on the small constant-design case (an AMD EPYC after 10 rounds): the rounds run must
    # match the numpy rounds as far as they go
    ran = len(rounds.sweeps)
    assert ran == hp.max_iter or rounds.converged
    assert not rounds.converged or rounds.changes[-1] == 0.0
    np.testing.assert_allclose(rounds.history, history[: ran + 1], rtol=1e-10)
    np.testing.assert_allclose(rounds.changes, changes[:ran], rtol=1e-6, atol=1e-12)


def test_dual_rounds_start_anywhere() -> None:
    # a start outside the span of the views' design rows: only its first round's change of W sees
    # the part outside (every later L is inside), and the result is the numpy path's
    tasks = _tasks(np.random.default_rng(5), 3, 3, 3, 2)  # 3 + 2 + 1 views, p = 10 quadratic terms
    hp = MTKRHyperparameters(latent_k=2, mu=1e-2, lam=1e-2, max_iter=4, tol=0.0)
    prob = mtkr._prepare(tasks, hp)
    hp = replace(hp, bandwidth=prob.bandwidth)
    rng = np.random.default_rng(6)
    L = rng.normal(size=(prob.p * prob.m_y, 2))
    codes = rng.normal(size=(3, 2))
    Q, _ = prob.view_basis
    assert Q.shape[1] == 6 < prob.p
    Bw = mtkr._code_design(prob, L)
    start = mtkr._penalised(prob, Bw, L, codes, hp.mu, hp.lam)
    rounds = mtkr._rounds_dual(prob, hp, L, codes, Bw, start)
    L_np, codes_np, history, changes = _numpy_rounds(prob, hp, L, codes)
    np.testing.assert_allclose(rounds.L, L_np, rtol=1e-7, atol=1e-9 * np.abs(L_np).max())
    np.testing.assert_allclose(rounds.codes, codes_np, rtol=1e-7, atol=1e-9 * np.abs(codes_np).max())
    np.testing.assert_allclose(rounds.history, history, rtol=1e-10)
    np.testing.assert_allclose(rounds.changes, changes, rtol=1e-6)


def test_dual_rounds_stop_at_the_tolerance_and_with_no_rounds() -> None:
    tasks = _tasks(np.random.default_rng(7), 4, 3, 3, 2)
    hp = MTKRHyperparameters(latent_k=2, mu=1e-3, lam=1e-3, tol=1e-3)
    model, report = mtkr.fit_with_report(tasks, hp)
    assert report.l_step_method == "dual"
    assert model.converged and model.change_history[-1] <= hp.tol < model.change_history[-2]
    start = mtkr.fit(tasks, replace(hp, max_iter=0))
    assert start.n_iter == 0 and len(start.objective_history) == 1
    assert start.objective_history[0] == model.objective_history[0]
