"""Multi-task kernel regression (app.core.learning.mtkr): planted recovery, closed-form steps against a
generic optimiser, monotone objective, zero-shot algebra, storage round trip, input errors."""

from __future__ import annotations

import io
import json
import math
from dataclasses import replace
from typing import TypedDict

import numpy as np
import pytest
import scipy.optimize
from hypothesis import example, given, settings
from hypothesis import strategies as st

from app.core.learning import mtkr
from app.core.learning.mtkr import (
    Design,
    MTKRHyperparameters,
    MTKRModel,
    TaskData,
    design_matrix,
    fit,
    fit_with_report,
    kernel_weights,
    n_design_terms,
    objective,
)
from app.errors import InvalidInputError

FloatArray = np.ndarray


class Sizes(TypedDict):
    n_tasks: int
    n_views: int
    m_x: int
    m_y: int
    latent_k: int


# ---------------------------------------------------------------------------------------------------
# planted low-rank multi-task model


def planted(
    rng: np.random.Generator,
    *,
    n_tasks: int,
    n_views: int,
    m_x: int,
    m_y: int,
    latent_k: int,
    design: Design = "quadratic",
    sigma: float = 0.0,
    n_test: int = 0,
    sparsity: float = 0.0,
) -> tuple[list[TaskData], list[tuple[FloatArray, FloatArray]], FloatArray, FloatArray]:
    """Tasks from y = beta_k^T phi(x - c_k) + sigma e, beta_k = reshape(L* s*_k), c_k the mean feature.

    Returns the tasks, per task (X_test, noiseless Y_test) around the same centre, L* and S*.
    """
    p = n_design_terms(m_x, design)
    L_true = rng.normal(size=(p * m_y, latent_k))
    S_true = rng.normal(size=(latent_k, n_tasks)) * (rng.random((latent_k, n_tasks)) >= sparsity)
    tasks, tests = [], []
    for k in range(n_tasks):
        base = rng.uniform(0.5, 1.0, m_x)
        X = base + 0.2 * rng.normal(size=(n_views, m_x))
        centre = X.mean(axis=0)
        beta = (L_true @ S_true[:, k]).reshape(p, m_y)
        Y = design_matrix(X, centre, design) @ beta
        tasks.append(TaskData(f"task{k}", X, Y + sigma * rng.normal(size=Y.shape)))
        X_test = base + 0.2 * rng.normal(size=(n_test, m_x))
        tests.append((X_test, design_matrix(X_test, centre, design) @ beta))
    return tasks, tests, L_true, S_true


def noise_floor(sigma: float, *, n_tasks: int, n_views: int, m_x: int, m_y: int, latent_k: int) -> float:
    """3 sigma sqrt(P / N): P = d K + K T - K^2 free parameters (the GL(K) gauge of L S removed), N the
    label values. sigma sqrt(P / N) is the in-sample RMS error of a least-squares fit of P parameters;
    the 3 allows for the kernel weights (fewer effective views) and for held-out views."""
    d = n_design_terms(m_x, "quadratic") * m_y
    P = d * latent_k + latent_k * n_tasks - latent_k**2
    N = n_tasks * n_views * m_y
    return 3 * sigma * math.sqrt(P / N)


def tight(latent_k: int) -> MTKRHyperparameters:
    """Penalties small enough to leave no visible bias, rounds until W is still to 1e-8."""
    return MTKRHyperparameters(latent_k=latent_k, mu=1e-6, lam=1e-6, ridge=1e-6, tol=1e-8, max_iter=2000)


@pytest.mark.parametrize("extrapolate", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 4])
def test_planted_model_recovered_to_the_noise_floor(seed: int, extrapolate: bool) -> None:
    sigma = 0.01
    sizes = Sizes(n_tasks=30, n_views=10, m_x=3, m_y=2, latent_k=2)
    tasks, tests, _, _ = planted(np.random.default_rng(seed), sigma=sigma, n_test=20, **sizes)
    model = fit(tasks, replace(tight(2), extrapolate=extrapolate))
    assert model.converged
    err = np.concatenate([model.predict_task(k, X) - Y for k, (X, Y) in enumerate(tests)])
    assert np.sqrt(np.mean(err**2)) <= noise_floor(sigma, **sizes)


def test_shared_basis_identifies_tasks_with_fewer_views_than_terms() -> None:
    # p = 15 quadratic terms, 6 views a task: each task alone is underdetermined, the shared rank-2
    # basis is not (P / N = 0.07)
    sigma = 0.01
    sizes = Sizes(n_tasks=40, n_views=6, m_x=4, m_y=2, latent_k=2)
    assert n_design_terms(4, "quadratic") > sizes["n_views"]
    tasks, tests, _, _ = planted(np.random.default_rng(0), sigma=sigma, n_test=20, **sizes)
    model = fit(tasks, tight(2))
    err = np.concatenate([model.predict_task(k, X) - Y for k, (X, Y) in enumerate(tests)])
    rms = float(np.sqrt(np.mean(err**2)))
    assert rms <= noise_floor(sigma, **sizes)
    # the same kernel-weighted ridge per task, without the shared basis
    H = model.hyperparameters.bandwidth
    assert H is not None
    errs = []
    for task, (X_test, Y_test) in zip(tasks, tests, strict=True):
        c = task.centre
        Phi = design_matrix(task.X, c)
        a = kernel_weights(task.X, c, H)
        beta = np.linalg.solve(
            Phi.T @ (a[:, None] * Phi) + 1e-6 * np.eye(Phi.shape[1]), Phi.T @ (a[:, None] * task.Y)
        )
        errs.append(design_matrix(X_test, c) @ beta - Y_test)
    assert rms <= 0.1 * float(np.sqrt(np.mean(np.concatenate(errs) ** 2)))


def test_zero_shot_recovers_a_planted_novel_task() -> None:
    # a novel task whose code and centre are the weighted means of Eq. 9 and 12
    sigma = 0.01
    sizes = Sizes(n_tasks=30, n_views=10, m_x=3, m_y=2, latent_k=2)
    rng = np.random.default_rng(2)
    tasks, _, L_true, S_true = planted(rng, sigma=sigma, **sizes)
    model = fit(tasks, tight(2))
    w = rng.random(sizes["n_tasks"]) ** 4
    s_new = S_true @ w / w.sum()
    centre = np.stack([t.centre for t in tasks]).T @ w / w.sum()
    X_new = centre + 0.1 * rng.normal(size=(20, sizes["m_x"]))
    expected = design_matrix(X_new, centre) @ (L_true @ s_new).reshape(-1, sizes["m_y"])
    err = model.predict_zero_shot(w, X_new) - expected
    assert np.sqrt(np.mean(err**2)) <= noise_floor(sigma, **sizes)


# ---------------------------------------------------------------------------------------------------
# the closed-form steps against scipy.optimize, written from the objective's definition


def _residuals(
    L: FloatArray, S: FloatArray, tasks: list[TaskData], H: float, design: Design
) -> list[FloatArray]:
    """sqrt(a_ki) (y_ki - beta_k^T phi(x_ki - c_k)) per task, straight from the module docstring."""
    out = []
    p = n_design_terms(tasks[0].X.shape[1], design)
    for k, t in enumerate(tasks):
        c = t.centre
        beta = (L @ S[:, k]).reshape(p, -1)
        a = t.weights * kernel_weights(t.X, c, H)
        out.append(np.sqrt(a)[:, None] * (t.Y - design_matrix(t.X, c, design) @ beta))
    return out


def _reference_F(L: FloatArray, S: FloatArray, tasks: list[TaskData], hp: MTKRHyperparameters) -> float:
    assert hp.bandwidth is not None
    loss = sum(float(np.sum(r**2)) for r in _residuals(L, S, tasks, hp.bandwidth, hp.design))
    return loss + hp.mu * float(np.abs(S).sum()) + hp.lam * float(np.sum(L**2))


def _small_problem(seed: int, design: Design = "quadratic") -> tuple[list[TaskData], MTKRHyperparameters]:
    rng = np.random.default_rng(seed)
    tasks = [
        TaskData(f"t{k}", rng.uniform(0.4, 1.0, (4, 2)), rng.normal(size=(4, 2)), rng.uniform(0.2, 1.0, 4))
        for k in range(3)
    ]
    hp = MTKRHyperparameters(latent_k=2, mu=0.05, lam=0.1, bandwidth=0.3, design=design)
    return tasks, hp


@pytest.mark.parametrize("method", ["primal", "dual"])
def test_l_step_is_the_minimiser_scipy_finds(method: str) -> None:
    tasks, hp = _small_problem(0)
    assert hp.bandwidth is not None
    prob = mtkr._prepare(tasks, hp)
    rng = np.random.default_rng(1)
    S = rng.normal(size=(hp.latent_k, len(tasks)))
    L_closed = mtkr._l_step(prob, np.ascontiguousarray(S.T), hp.lam, method)  # type: ignore[arg-type]
    shape = L_closed.shape
    p = n_design_terms(2, hp.design)

    def f_and_grad(flat: FloatArray) -> tuple[float, FloatArray]:
        L = flat.reshape(shape)
        resid = _residuals(L, S, tasks, hp.bandwidth or 0.0, hp.design)
        grad = 2 * hp.lam * L
        for k, (t, r) in enumerate(zip(tasks, resid, strict=True)):
            a_sqrt = np.sqrt(t.weights * kernel_weights(t.X, t.centre, hp.bandwidth or 0.0))
            Phi = a_sqrt[:, None] * design_matrix(t.X, t.centre, hp.design)
            # d loss / d beta_k = -2 Phi^T r (p, m_y); beta_k = reshape(L s_k) -> outer with s_k
            grad -= 2 * np.outer((Phi.T @ r).reshape(p * t.Y.shape[1]), S[:, k])
        value = sum(float(np.sum(r**2)) for r in resid) + hp.lam * float(np.sum(L**2))
        return value, grad.ravel()

    res = scipy.optimize.minimize(
        f_and_grad,
        np.zeros(L_closed.size),
        jac=True,
        method="BFGS",
        options={"gtol": 1e-12, "maxiter": 10_000},
    )
    L_generic = res.x.reshape(shape)
    assert np.linalg.norm(L_closed - L_generic) <= 1e-6 * np.linalg.norm(L_generic)


def test_primal_and_dual_l_steps_agree() -> None:
    tasks, hp = _small_problem(3)
    prob = mtkr._prepare(tasks, hp)
    codes = np.random.default_rng(0).normal(size=(len(tasks), hp.latent_k))
    primal = mtkr._l_step(prob, codes, hp.lam, "primal")
    dual = mtkr._l_step(prob, codes, hp.lam, "dual")
    np.testing.assert_allclose(primal, dual, rtol=1e-10, atol=1e-12 * np.abs(primal).max())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_s_step_satisfies_kkt_and_matches_scipy(seed: int) -> None:
    tasks, hp = _small_problem(seed)
    prob = mtkr._prepare(tasks, hp)
    rng = np.random.default_rng(seed + 10)
    L = rng.normal(size=(prob.p * prob.m_y, hp.latent_k))
    Bw = mtkr._code_design(prob, L)
    codes = mtkr._s_step(prob, Bw, rng.normal(size=(len(tasks), hp.latent_k)), hp).codes

    # KKT of min_s ||y - B s||^2 + mu ||s||_1: gradient g = -2 B^T (y - B s);
    # g_j = -mu sign(s_j) where s_j != 0, |g_j| <= mu where s_j = 0
    for k in range(len(tasks)):
        B, y = Bw[k], prob.y_flat[k]
        g = -2 * B.T @ (y - B @ codes[k])
        scale = 1e-9 * (np.abs(2 * B.T @ y).max() + hp.mu)
        active = codes[k] != 0
        np.testing.assert_allclose(g[active], -hp.mu * np.sign(codes[k][active]), atol=scale)
        assert np.all(np.abs(g[~active]) <= hp.mu + scale)

    # the same minimiser from L-BFGS-B on the smooth split s = u - v, u, v >= 0
    S_given = codes.T

    def f_and_grad(z: FloatArray) -> tuple[float, FloatArray]:
        K, T = S_given.shape
        u, v = z[: K * T].reshape(K, T), z[K * T :].reshape(K, T)
        S = u - v
        resid = _residuals(L, S, tasks, hp.bandwidth or 0.0, hp.design)
        gS = np.zeros_like(S)
        for k, r in enumerate(resid):
            gS[:, k] = -2 * Bw[k].T @ r.ravel()
        value = sum(float(np.sum(r**2)) for r in resid) + hp.mu * float(z.sum())
        return value, np.concatenate([(gS + hp.mu).ravel(), (-gS + hp.mu).ravel()])

    z0 = np.zeros(2 * S_given.size)
    res = scipy.optimize.minimize(
        f_and_grad,
        z0,
        jac=True,
        method="L-BFGS-B",
        bounds=[(0, None)] * z0.size,
        options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10_000},
    )
    K, T = S_given.shape
    S_generic = res.x[: K * T].reshape(K, T) - res.x[K * T :].reshape(K, T)
    assert np.linalg.norm(S_given - S_generic) <= 1e-6 * np.linalg.norm(S_generic)


def test_lasso_without_l1_is_least_squares_and_with_large_mu_is_zero() -> None:
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 12, 3))
    H = np.matmul(A.transpose(0, 2, 1), A)
    b = rng.normal(size=(5, 3))
    s0 = rng.normal(size=(5, 3))
    exact = np.linalg.solve(H, b[:, :, None])[:, :, 0]
    np.testing.assert_allclose(mtkr._lasso(H, b, s0, 0.0, 1000, 1e-12).codes, exact, rtol=1e-9, atol=1e-12)
    # mu / 2 >= max |b_j| makes s = 0 optimal (the gradient at 0 is -2 b)
    big = 2 * float(np.abs(b).max())
    assert np.all(mtkr._lasso(H, b, s0, big, 1000, 1e-12).codes == 0)


def test_lasso_descent_alone_converges_from_a_wrong_support() -> None:
    # a warm start with the wrong signs: the first support solve is refused, descent must find it
    H = np.array([[[2.0, 1.9], [1.9, 2.0]]])
    b = np.array([[1.0, -0.5]])
    mu = 0.1
    result = mtkr._lasso(H, b, np.array([[-1.0, 1.0]]), mu, 10_000, 1e-13)
    s = result.codes[0]
    g = 2 * (H[0] @ s - b[0])
    active = s != 0
    np.testing.assert_allclose(g[active], -mu * np.sign(s[active]), atol=1e-9)
    assert np.all(np.abs(g[~active]) <= mu * (1 + 1e-9))
    assert result.converged and result.sweeps > 0


# ---------------------------------------------------------------------------------------------------
# the objective never increases


@settings(max_examples=50, deadline=None)
# found by CI: a basis column that predicts almost nothing for a one-view task made the lasso's support
# solve numerically singular, and its huge solution passed the value check (F 16 -> 2e21)
@example(
    seed=220,
    n_tasks=4,
    n_views=1,
    m_x=2,
    m_y=3,
    design="linear",
    log_mu=0.0,
    log_lam=0.0,
    k_fraction=1.0,
    extrapolate=False,
)
# found by hypothesis: nine extrapolated steps kept in a row (primal form) each combined its Bw from the last
# one's, compounding rounding by up to beta = 8 a step to 3e-11, and the next S step, exact for that
# Bw, raised the true F by 5e-11 (relative 2.3e-11)
@example(
    seed=1388,
    n_tasks=2,
    n_views=1,
    m_x=1,
    m_y=1,
    design="constant",
    log_mu=0.0,
    log_lam=0.0,
    k_fraction=0.0,
    extrapolate=None,
)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_tasks=st.integers(2, 5),
    n_views=st.integers(1, 5),
    m_x=st.integers(1, 3),
    m_y=st.integers(1, 3),
    design=st.sampled_from(["constant", "linear", "quadratic"]),
    log_mu=st.floats(-5, 0),
    log_lam=st.floats(-5, 0),
    k_fraction=st.floats(0, 1),
    extrapolate=st.sampled_from([None, False, True]),
)
def test_objective_never_increases(
    seed: int,
    n_tasks: int,
    n_views: int,
    m_x: int,
    m_y: int,
    design: Design,
    log_mu: float,
    log_lam: float,
    k_fraction: float,
    extrapolate: bool | None,
) -> None:
    rng = np.random.default_rng(seed)
    tasks = [
        TaskData(
            f"t{k}",
            rng.normal(size=(n_views, m_x)),
            rng.normal(size=(n_views, m_y)),
            rng.uniform(0.1, 1.0, n_views),
        )
        for k in range(n_tasks)
    ]
    d = n_design_terms(m_x, design) * m_y
    K = 1 + round(k_fraction * (min(n_tasks, d) - 1))
    hp = MTKRHyperparameters(
        latent_k=K,
        mu=10**log_mu,
        lam=10**log_lam,
        design=design,
        max_iter=15,
        tol=0.0,
        extrapolate=extrapolate,
    )
    model = fit(tasks, hp)
    F = model.objective_history
    assert len(F) == model.n_iter + 1 <= 16
    rounding = 1e-12 * np.abs(F[:-1]) + 1e-300
    assert np.all(np.diff(F) <= rounding)
    assert objective(model, tasks) == pytest.approx(F[-1], rel=1e-10)

    # and every half step on its own: S step, L step, balance
    hp = model.hyperparameters
    prob = mtkr._prepare(tasks, hp)
    L, codes = mtkr._svd_init(mtkr._per_task_ridge(prob, hp.ridge), K)

    def value(L: FloatArray, codes: FloatArray) -> float:
        return mtkr._penalised(prob, mtkr._code_design(prob, L), L, codes, hp.mu, hp.lam)

    previous = value(L, codes)
    for _ in range(5):
        codes = mtkr._s_step(prob, mtkr._code_design(prob, L), codes, hp).codes
        after_s = value(L, codes)
        L = mtkr._l_step(prob, codes, hp.lam)
        after_l = value(L, codes)
        L, codes = mtkr._rebalance(L, codes, hp.mu, hp.lam)
        after_balance = value(L, codes)
        steps = np.array([previous, after_s, after_l, after_balance])
        assert np.all(np.diff(steps) <= 1e-12 * steps[:-1] + 1e-300)
        previous = after_balance


def test_objective_matches_its_definition() -> None:
    tasks, hp = _small_problem(5)
    model = fit(tasks, hp)
    expected = _reference_F(np.array(model.L), np.array(model.S), tasks, model.hyperparameters)
    assert objective(model, tasks) == pytest.approx(expected, rel=1e-12)
    assert objective((model.L, model.S), tasks, model.hyperparameters) == pytest.approx(expected, rel=1e-12)
    assert model.objective_history[-1] == pytest.approx(expected, rel=1e-12)


# ---------------------------------------------------------------------------------------------------
# design vector, kernel, bandwidth rule


def test_design_vector_of_eq3() -> None:
    x, c = np.array([3.0, 5.0]), np.array([1.0, 1.0])
    u1, u2 = 2.0, 4.0
    np.testing.assert_array_equal(design_matrix(x, c), [[1, u1, u2, u1 * u1, u1 * u2, u2 * u2]])
    np.testing.assert_array_equal(design_matrix(x, c, "linear"), [[1, u1, u2]])
    np.testing.assert_array_equal(design_matrix(x, c, "constant"), [[1]])
    m = 24
    assert n_design_terms(m, "quadratic") == 1 + m + m * (m + 1) // 2 == 325


def test_kernel_weight_at_one_bandwidth() -> None:
    H = 0.3
    X = np.array([[0.0, 0.0], [H, 0.0], [0.0, 2 * H]])
    np.testing.assert_allclose(kernel_weights(X, np.zeros(2), H), [1.0, math.exp(-0.5), math.exp(-2.0)])


def test_bandwidth_rule_is_resolved_and_stored() -> None:
    tasks, _ = _small_problem(0)
    factor = 1.5
    model = fit(tasks, MTKRHyperparameters(latent_k=2, bandwidth=None, bandwidth_factor=factor))
    distances = np.concatenate([np.linalg.norm(t.X - t.centre, axis=1) for t in tasks])
    assert model.hyperparameters.bandwidth == pytest.approx(factor * float(np.median(distances)))


def test_zero_weight_views_do_not_matter() -> None:
    tasks, hp = _small_problem(1)
    t = tasks[0]
    weights = np.array([1.0, 0.0, 1.0, 1.0])
    changed_Y = t.Y.copy()
    changed_Y[1] += 100.0
    a = fit([TaskData(t.name, t.X, t.Y, weights), *tasks[1:]], hp)
    b = fit([TaskData(t.name, t.X, changed_Y, weights), *tasks[1:]], hp)
    np.testing.assert_array_equal(a.L, b.L)
    np.testing.assert_array_equal(a.S, b.S)


def test_fit_is_deterministic() -> None:
    tasks, hp = _small_problem(2)
    a, b = fit(tasks, hp), fit(tasks, hp)
    np.testing.assert_array_equal(a.L, b.L)
    np.testing.assert_array_equal(a.S, b.S)
    np.testing.assert_array_equal(a.objective_history, b.objective_history)


@pytest.mark.parametrize(
    ("design", "n_tasks", "n_views", "latent_k"),
    [("quadratic", 6, 4, 2), ("linear", 20, 4, 4), ("quadratic", 12, 5, 3)],
)
def test_extrapolated_rounds_are_the_same_in_the_primal_and_the_dual_form(
    monkeypatch: pytest.MonkeyPatch, design: Design, n_tasks: int, n_views: int, latent_k: int
) -> None:
    # the Python loop of _rounds_primal and the compiled _dual_rounds take the same steps, refused ones
    # included, so their fits differ by rounding only
    tasks, _, _, _ = planted(
        np.random.default_rng(n_tasks), n_tasks=n_tasks, n_views=n_views, m_x=3, m_y=2, latent_k=2, sigma=0.05
    )
    hp = MTKRHyperparameters(latent_k=latent_k, design=design, extrapolate=True, max_iter=200)
    fits = {}
    for method in ("primal", "dual"):
        monkeypatch.setattr(mtkr, "_l_step_method", lambda prob, K, method=method: method)
        fits[method] = fit_with_report(tasks, hp)
    (primal, primal_report), (dual, dual_report) = fits["primal"], fits["dual"]
    assert (primal_report.l_step_method, dual_report.l_step_method) == ("primal", "dual")
    assert primal.n_iter == dual.n_iter and primal.converged == dual.converged
    np.testing.assert_allclose(primal.objective_history, dual.objective_history, rtol=1e-9)
    W_primal, W_dual = np.asarray(primal.L) @ primal.S, np.asarray(dual.L) @ dual.S
    assert np.linalg.norm(W_primal - W_dual) <= 1e-8 * np.linalg.norm(W_dual)


def test_extrapolation_stops_sooner_as_close_to_a_tighter_fit_and_on_a_plain_round() -> None:
    # a problem whose plain alternation creeps (40 tasks sharing 3 columns, 15 quadratic terms): with
    # extrapolation the stopping rule is met in 9 rounds instead of 15, and the answer is as far from
    # a fit run 10 times tighter (3,000 rounds) as the plain one is
    tasks, _, _, _ = planted(
        np.random.default_rng(3), n_tasks=40, n_views=6, m_x=4, m_y=2, latent_k=3, sigma=0.05
    )
    hp = MTKRHyperparameters(latent_k=3, design="quadratic")
    plain, extrapolated = (
        fit(tasks, replace(hp, extrapolate=False)),
        fit(tasks, replace(hp, extrapolate=True)),
    )
    tighter = fit(tasks, replace(hp, tol=hp.tol / 10, max_iter=5000, extrapolate=True))
    assert plain.converged and extrapolated.converged and tighter.converged
    assert extrapolated.n_iter < plain.n_iter

    def distance(model: MTKRModel) -> float:
        W, W_tight = np.asarray(model.L) @ model.S, np.asarray(tighter.L) @ tighter.S
        return float(np.linalg.norm(W - W_tight) / np.linalg.norm(W_tight))

    assert distance(extrapolated) <= 1.1 * distance(plain)
    # tol watches the plain round's move, and that round's end is what is returned
    assert extrapolated.change_history[-1] <= hp.tol < extrapolated.change_history[-2]
    assert objective(extrapolated, tasks) == pytest.approx(extrapolated.objective_history[-1], rel=1e-12)
    F = extrapolated.objective_history
    assert np.all(np.diff(F) <= 1e-12 * np.abs(F[:-1]))


def test_extrapolation_is_on_by_default_where_the_l_step_is_over_determined() -> None:
    # N >= p K weighted views: 40 x 6 = 240 views, p K = 15 x 3 (quadratic, m_x = 4)
    tasks, _, _, _ = planted(
        np.random.default_rng(3), n_tasks=40, n_views=6, m_x=4, m_y=2, latent_k=3, sigma=0.05
    )
    hp = MTKRHyperparameters(latent_k=3, max_iter=5)
    assert fit(tasks, hp).hyperparameters.extrapolate is True
    assert fit(tasks[:7], hp).hyperparameters.extrapolate is False  # 42 views < 45
    assert fit(tasks, replace(hp, extrapolate=False)).hyperparameters.extrapolate is False
    on = fit(tasks, replace(hp, extrapolate=True))
    np.testing.assert_array_equal(fit(tasks, hp).L, on.L)


def test_fit_report_names_the_l_step_form() -> None:
    tasks, hp = _small_problem(0)
    model, report = fit_with_report(tasks, hp)
    assert report.l_step_method in ("primal", "dual")
    assert len(report.lasso_sweeps) == model.n_iter
    assert model.change_history.shape == (model.n_iter,)
    assert model.converged == (model.change_history[-1] <= hp.tol)


# ---------------------------------------------------------------------------------------------------
# zero-shot prediction (Eq. 9, 12)


@pytest.fixture(scope="module")
def model() -> MTKRModel:
    tasks, _, _, _ = planted(
        np.random.default_rng(7), n_tasks=5, n_views=4, m_x=3, m_y=2, latent_k=2, sigma=0.01
    )
    return fit(tasks, MTKRHyperparameters(latent_k=3))


def test_zero_shot_with_one_task_is_that_task(model: MTKRModel) -> None:
    X = np.random.default_rng(0).uniform(0.5, 1.0, (6, model.m_x))
    for k in range(model.n_tasks):
        w = np.zeros(model.n_tasks)
        w[k] = 0.3
        np.testing.assert_array_equal(model.predict_zero_shot(w, X), model.predict_task(k, X))
        np.testing.assert_array_equal(model.predict_task(model.task_names[k], X), model.predict_task(k, X))


@pytest.mark.parametrize("scale", [1e-6, 3.0, 1e6])
def test_zero_shot_weights_are_scale_invariant(model: MTKRModel, scale: float) -> None:
    rng = np.random.default_rng(1)
    w = rng.random(model.n_tasks)
    X = rng.uniform(0.5, 1.0, (4, model.m_x))
    np.testing.assert_allclose(
        model.predict_zero_shot(scale * w, X), model.predict_zero_shot(w, X), rtol=1e-12
    )


def test_zero_shot_is_eq_9_and_12(model: MTKRModel) -> None:
    w = np.arange(1.0, model.n_tasks + 1)
    x = np.full(model.m_x, 0.7)
    code, centre = model.zero_shot_parameters(w)
    np.testing.assert_allclose(code, model.S @ w / w.sum(), rtol=1e-14)
    np.testing.assert_allclose(centre, w @ model.centres / w.sum(), rtol=1e-14)
    expected = design_matrix(x, centre)[0] @ (model.L @ code).reshape(model.n_terms, model.m_y)
    np.testing.assert_allclose(model.predict_zero_shot(w, x), expected, rtol=1e-12)
    assert model.predict_zero_shot(w, x).shape == (model.m_y,)


@pytest.mark.parametrize(
    ("weights", "message"),
    [
        ("nan", "weights has non-finite"),
        ("negative", "weights must be >= 0"),
        ("zeros", "weights must not all be zero"),
        ("short", r"weights must have shape \(5,\)"),
    ],
)
def test_zero_shot_refuses_bad_weights(model: MTKRModel, weights: str, message: str) -> None:
    w = {
        "nan": np.array([1.0, np.nan, 1.0, 1.0, 1.0]),
        "negative": np.array([1.0, -0.1, 1.0, 1.0, 1.0]),
        "zeros": np.zeros(5),
        "short": np.ones(4),
    }[weights]
    with pytest.raises(InvalidInputError, match=message):
        model.predict_zero_shot(w, np.zeros(model.m_x))


def test_predictions_refuse_bad_features(model: MTKRModel) -> None:
    with pytest.raises(InvalidInputError, match=r"X must have shape \(3,\) or \(n, 3\)"):
        model.predict_task(0, np.zeros(4))
    with pytest.raises(InvalidInputError, match="X has non-finite"):
        model.predict_zero_shot(np.ones(5), [np.nan, 0.0, 0.0])
    with pytest.raises(InvalidInputError, match="task 'nope' is not in the model"):
        model.predict_task("nope", np.zeros(3))
    with pytest.raises(InvalidInputError, match=r"task must be a name or an index in \[0, 5\)"):
        model.predict_task(5, np.zeros(3))


# ---------------------------------------------------------------------------------------------------
# storage


def test_arrays_round_trip_exactly_without_pickle(model: MTKRModel) -> None:
    arrays = model.to_arrays()
    assert all(a.dtype.kind in "fiuU" for a in arrays.values())
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds like allow_pickle
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as npz:
        loaded = {key: npz[key] for key in npz.files}
    meta = json.loads(json.dumps(model.metadata()))
    again = MTKRModel.from_arrays(loaded, meta)
    for key, value in arrays.items():
        np.testing.assert_array_equal(again.to_arrays()[key], value)
        assert again.to_arrays()[key].dtype == value.dtype
    assert again.task_names == model.task_names
    assert again.hyperparameters == model.hyperparameters
    assert (again.converged, again.n_iter) == (model.converged, model.n_iter)
    X = np.full((2, model.m_x), 0.6)
    np.testing.assert_array_equal(
        again.predict_zero_shot(np.ones(5), X), model.predict_zero_shot(np.ones(5), X)
    )


def test_a_format_1_model_reads_as_a_plain_fit(model: MTKRModel) -> None:
    # written before extrapolation existed: no such hyperparameter, and every fit was plain alternation
    arrays, meta = model.to_arrays(), model.metadata()
    old_hp = {k: v for k, v in meta["hyperparameters"].items() if k != "extrapolate"}
    again = MTKRModel.from_arrays(arrays, {**meta, "format_version": 1, "hyperparameters": old_hp})
    assert again.hyperparameters.extrapolate is False
    assert again.hyperparameters == replace(model.hyperparameters, extrapolate=False)


def test_from_arrays_refuses_foreign_or_broken_input(model: MTKRModel) -> None:
    arrays, meta = model.to_arrays(), model.metadata()
    with pytest.raises(InvalidInputError, match=r"arrays is missing \['S'\]"):
        MTKRModel.from_arrays({k: v for k, v in arrays.items() if k != "S"}, meta)
    with pytest.raises(InvalidInputError, match="expected 'mtkr' version 1 or 2"):
        MTKRModel.from_arrays(arrays, {**meta, "format_version": 99})
    with pytest.raises(InvalidInputError, match="must be float64"):
        MTKRModel.from_arrays({**arrays, "L": arrays["L"].astype(np.float32)}, meta)
    with pytest.raises(InvalidInputError, match="inconsistent model shapes"):
        MTKRModel.from_arrays({**arrays, "S": arrays["S"][:, :2]}, meta)
    with pytest.raises(InvalidInputError, match="unknown keys"):
        MTKRModel.from_arrays(arrays, {**meta, "hyperparameters": {**meta["hyperparameters"], "gamma": 1}})


# ---------------------------------------------------------------------------------------------------
# input errors name the parameter


def test_task_data_refuses_bad_arrays() -> None:
    X, Y = np.zeros((3, 2)), np.zeros((3, 1))
    with pytest.raises(InvalidInputError, match="X of task 'a' has non-finite"):
        TaskData("a", np.array([[np.nan, 0.0]]), np.zeros((1, 1)))
    with pytest.raises(InvalidInputError, match="Y of task 'a' must have one row per row of X"):
        TaskData("a", X, np.zeros((2, 1)))
    with pytest.raises(InvalidInputError, match="sample_weight of task 'a' must be >= 0"):
        TaskData("a", X, Y, np.array([1.0, -1.0, 1.0]))
    with pytest.raises(InvalidInputError, match=r"sample_weight of task 'a' must have shape \(3,\)"):
        TaskData("a", X, Y, np.ones(2))
    with pytest.raises(InvalidInputError, match="name must be a non-empty string"):
        TaskData("", X, Y)


def test_fit_refuses_inconsistent_tasks() -> None:
    a = TaskData("a", np.zeros((2, 2)), np.zeros((2, 1)))
    with pytest.raises(InvalidInputError, match="every task must have 2 features and 1 outputs"):
        fit([a, TaskData("b", np.zeros((2, 3)), np.zeros((2, 1)))], MTKRHyperparameters(latent_k=1))
    with pytest.raises(InvalidInputError, match=r"task names must be unique, repeated: \['a'\]"):
        fit([a, a], MTKRHyperparameters(latent_k=1))
    with pytest.raises(InvalidInputError, match=r"latent_k must be at most the number of tasks \(2\)"):
        fit([a, TaskData("b", np.ones((2, 2)), np.ones((2, 1)))], MTKRHyperparameters(latent_k=3))
    with pytest.raises(InvalidInputError, match="tasks must be a non-empty sequence"):
        fit([], MTKRHyperparameters(latent_k=1))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"latent_k": 0}, "latent_k must be >= 1"),
        ({"lam": 0.0}, "lam must be > 0"),
        ({"mu": -1.0}, "mu must be >= 0"),
        ({"ridge": math.nan}, "ridge must be a finite number"),
        ({"bandwidth": 0.0}, "bandwidth must be > 0"),
        ({"design": "cubic"}, "design must be one of"),
        ({"max_iter": 1.5}, "max_iter must be an integer"),
        ({"tol": -1.0}, "tol must be >= 0"),
        ({"extrapolate": 1}, "extrapolate must be true, false or None"),
    ],
)
def test_hyperparameters_are_checked(change: dict[str, object], message: str) -> None:
    with pytest.raises(InvalidInputError, match=message):
        MTKRHyperparameters(**change)  # type: ignore[arg-type]


def test_hyperparameters_round_trip_through_json() -> None:
    hp = MTKRHyperparameters(latent_k=3, mu=0.1, bandwidth=0.25, design="linear")
    assert MTKRHyperparameters.from_dict(json.loads(json.dumps(hp.as_dict()))) == hp
