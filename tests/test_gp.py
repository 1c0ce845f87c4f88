"""npss.fitting.gp against scikit-learn's GaussianProcessRegressor (per-sample alpha = sigma_n^2 /
d), finite differences, and the exact predictive variance; the sparse (DTC) GP against the exact
one: equal with every context inducing, within its proven bound and a measured one for m < n
(docs/algorithms.md#sec-5.13)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_triangular
from scipy.optimize import check_grad
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

import npss.fitting.gp as gp_module
from npss.fitting.gp import (
    INDUCING_FLOOR,
    cholesky_with_jitter,
    fit_gp,
    fit_hyperparameters,
    fit_sparse_gp,
    greedy_inducing,
    nlml,
    pack,
    subsample_indices,
    unpack,
)
from npss.kernels import rbf, strided_landmarks

JITTERS = (0.0, 1e-8, 1e-6, 1e-4)


def data(rng, n=40, d_out=3):
    x = rng.uniform(-2, 2, size=(n, 2))
    y = np.sin(x @ rng.normal(size=(2, d_out))) + 0.3 * rng.normal(size=(n, d_out))
    weights = rng.exponential(size=n)
    return x, y, weights / weights.mean()


def sklearn_gp(xi, x, y, weights):
    ell, s_f, s_n = unpack(xi)
    kernel = ConstantKernel(s_f**2, "fixed") * RBF(ell, "fixed")
    model = GaussianProcessRegressor(kernel, alpha=s_n**2 / weights, optimizer=None,
                                     normalize_y=False)
    return model.fit(x, y)


def test_posterior_matches_sklearn_output_by_output(rng):
    x, y, w = data(rng)
    xi = pack(np.array([0.9, 1.6]), 1.3, 0.4)
    gp = fit_gp(xi, x, y, w, JITTERS)
    queries = rng.uniform(-2.5, 2.5, size=(25, 2))
    mean, variance, bound = gp.predict(queries)
    assert gp.jitter == 0.0 and np.all(bound == 0)
    for j in range(y.shape[1]):
        ref_mean, ref_std = sklearn_gp(xi, x, y[:, j], w).predict(queries, return_std=True)
        np.testing.assert_allclose(mean[:, j], ref_mean, atol=1e-9)
        np.testing.assert_allclose(variance - 0.4**2, ref_std**2, atol=1e-9)  # + sigma_n^2


def test_nlml_matches_sklearn_summed_over_outputs(rng):
    x, y, w = data(rng)
    xi = pack(np.array([0.7, 2.0]), 0.8, 0.3)
    value, _, jitter = nlml(xi, x, y, w, JITTERS)
    reference = -sum(sklearn_gp(xi, x, y[:, j], w).log_marginal_likelihood_value_
                     for j in range(y.shape[1]))
    assert jitter == 0.0
    assert value == pytest.approx(reference, rel=1e-10)


@pytest.mark.parametrize("jitters", [JITTERS, (1e-2,)])
def test_nlml_gradient_matches_finite_differences(rng, jitters):
    x, y, w = data(rng, n=30)
    for _ in range(3):
        xi = pack(rng.uniform(0.4, 2.0, size=2), rng.uniform(0.5, 2.0), rng.uniform(0.1, 0.8))
        err = check_grad(lambda z: nlml(z, x, y, w, jitters)[0],
                         lambda z: nlml(z, x, y, w, jitters)[1], xi, epsilon=1e-6)
        assert err < 1e-4 * max(1.0, np.linalg.norm(nlml(xi, x, y, w, jitters)[1]))


def test_jitter_policy_on_a_singular_kernel(rng):
    x = np.repeat(rng.normal(size=(10, 2)), 3, axis=0)  # duplicated contexts
    k_f = rbf(x, x, 1.0, 1.0)
    factor, jitter = cholesky_with_jitter(k_f, np.zeros(30), 1.0, JITTERS)
    assert jitter > 0
    low = np.tril(factor)
    np.testing.assert_allclose(low @ low.T, k_f + jitter * np.eye(30), atol=1e-12)
    none, level = cholesky_with_jitter(-np.eye(3), np.zeros(3), 1.0, JITTERS)
    assert none is None and np.isnan(level)
    # tiny noise on duplicated contexts: the GP still fits and predicts finitely
    xi = pack(np.ones(2), 1.0, 1e-3)
    gp = fit_gp(xi, x, rng.normal(size=(30, 2)), np.full(30, 1e6), JITTERS)
    assert gp is not None
    mean, variance, _ = gp.predict(x[:5])
    assert np.all(np.isfinite(mean)) and np.all(variance > 0)
    with pytest.raises(np.linalg.LinAlgError):  # noise 1e-306: no jitter, no factorisation
        nlml(xi, x, rng.normal(size=(30, 2)), np.full(30, 1e300), (0.0,))


def test_bounded_variance_is_within_its_proven_bound(rng):
    x = rng.uniform(-1.7, 1.7, size=(500, 3))
    y = np.sin(x @ rng.normal(size=(3, 4))) + 0.2 * rng.normal(size=(500, 4))
    w = rng.exponential(size=500)
    w /= w.mean()
    xi = pack(np.array([0.8, 1.2, 1.0]), 1.0, 0.3)
    queries = rng.uniform(-1.9, 1.9, size=(300, 3))
    exact = fit_gp(xi, x, y, w, JITTERS)
    ref_mean, ref_var, _ = exact.predict(queries)
    ell, s_f, s_n = unpack(xi)
    v = solve_triangular(exact.factor, rbf(queries / ell, x / ell, 1.0, s_f**2).T, lower=True)
    np.testing.assert_allclose(ref_var, s_f**2 + s_n**2 - np.sum(v**2, axis=0), atol=1e-12)
    for landmarks, tolerance in ((40, 1e-3), (150, 1e-3), (150, 1e-9)):
        bounded = fit_gp(xi, x, y, w, JITTERS, landmarks, tolerance)
        mean, var, bound = bounded.predict(queries)
        np.testing.assert_allclose(mean, ref_mean, atol=1e-12)
        assert np.all(var - ref_var >= -1e-10)  # the estimate never understates
        assert np.all(var - ref_var <= bound + 1e-10)
        assert np.all(bound <= tolerance * ref_var + 1e-10)  # else computed exactly
    assert np.sum(bound == 0) == 300  # at tolerance 1e-9 every query fell back to exact
    _, _, loose = fit_gp(xi, x, y, w, JITTERS, 300, 1e-3).predict(queries)
    assert np.sum(loose > 0) > 150  # and at 1e-3 with 300 landmarks most did not


def test_mlii_improves_and_respects_bounds(rng):
    x, y, w = data(rng, n=60)
    bounds = np.log(np.array([[0.05, 20.0]] * 2 + [[0.05, 10.0], [1e-3, 2.0]]))
    xi0 = pack(np.ones(2), 1.0, 0.5)
    result = fit_hyperparameters(xi0, x, y, w, bounds, 50, JITTERS)
    assert result.value < nlml(xi0, x, y, w, JITTERS)[0]
    assert np.all(result.xi >= bounds[:, 0] - 1e-12) and np.all(result.xi <= bounds[:, 1] + 1e-12)
    for direction in np.eye(4):
        for step in (-0.05, 0.05):
            probe = np.clip(result.xi + step * direction, bounds[:, 0], bounds[:, 1])
            assert nlml(probe, x, y, w, JITTERS)[0] >= result.value - 1e-6


def test_subsample_is_deterministic_and_spans_the_weights(rng):
    w = rng.exponential(size=3000)
    idx = subsample_indices(w, 1000)
    assert len(idx) == 1000 and len(np.unique(idx)) == 1000
    np.testing.assert_array_equal(idx, subsample_indices(w.copy(), 1000))
    assert np.argmin(w) in idx and np.argmax(w) in idx
    assert np.mean(w[idx]) == pytest.approx(np.mean(w), rel=0.02)
    np.testing.assert_array_equal(subsample_indices(w[:50], 1000), np.arange(50))


def test_short_lengthscales_skip_the_nystrom_bound(rng):
    x, y, w = data(rng, n=200)
    assert fit_gp(pack(np.full(2, 0.05), 1.0, 0.3), x, y, w, JITTERS, 50).nystrom_map is None
    assert fit_gp(pack(np.full(2, 3.0), 1.0, 0.3), x, y, w, JITTERS, 50).nystrom_map is not None


def smooth_data(rng, n, noise_std, d_out=5):
    """Contexts of the hole task's scale (3-D, standardised: uniform on [-sqrt 3, sqrt 3]^3),
    targets smooth at lengthscale 1 with unit noise, mean-1 exponential weights, and queries."""
    x = rng.uniform(-np.sqrt(3), np.sqrt(3), size=(n, 3))
    y = 0.7 * np.sin(x @ rng.normal(size=(3, d_out))) + rng.normal(size=(n, d_out))
    w = rng.exponential(size=n)
    queries = rng.uniform(-np.sqrt(3), np.sqrt(3), size=(300, 3))
    return x, y, w / w.mean(), queries, pack(np.ones(3), 0.7, noise_std)


def test_greedy_inducing_is_a_pivoted_cholesky_of_the_kernel(rng):
    x = rng.uniform(-2, 2, size=(400, 2))
    s2 = 0.8
    pivots, rows, residual = greedy_inducing(x, s2, 100)
    np.testing.assert_array_equal(pivots, greedy_inducing(x.copy(), s2, 100)[0])  # no rng
    assert pivots.shape == (100,) and rows.shape == (100, 400)
    assert len(np.unique(pivots)) == 100
    k_mm, k_mn = rbf(x[pivots], x[pivots], 1.0, s2), rbf(x[pivots], x, 1.0, s2)
    factor = rows[:, pivots].T
    np.testing.assert_allclose(np.triu(factor, 1), 0.0, atol=1e-10)  # lower triangular
    np.testing.assert_allclose(factor @ factor.T, k_mm, atol=1e-12)
    q_nn = k_mn.T @ np.linalg.solve(k_mm, k_mn)
    np.testing.assert_allclose(rows.T @ rows, q_nn, atol=1e-8)
    np.testing.assert_allclose(residual, s2 - np.diag(q_nn), atol=1e-8)
    assert np.all(residual >= 0) and np.all(residual[pivots] == 0)
    # greedy: a far smaller worst residual than as many strided contexts
    strided = strided_landmarks(400, 100)
    k_sn = rbf(x[strided], x, 1.0, s2)
    strided_residual = s2 - np.sum(k_sn * np.linalg.solve(
        rbf(x[strided], x[strided], 1.0, s2) + 1e-10 * np.eye(100), k_sn), axis=0)
    assert residual.max() < 0.05 * strided_residual.max()


def test_greedy_inducing_stops_at_the_tolerance(rng):
    x = rng.uniform(-2, 2, size=(400, 2))
    precision = rng.exponential(size=400) / 0.3**2
    for tolerance in (1e-2, 1e-4):
        pivots, _, residual = greedy_inducing(x, 1.0, 400, precision, tolerance)
        assert np.max(residual * precision) <= tolerance  # stopped by the tolerance ...
        assert pivots.size < 400 and pivots.size % 32 == 0  # ... at a block boundary
        shorter = greedy_inducing(x, 1.0, pivots.size - 32)[2]
        assert np.max(shorter * precision) > tolerance  # and not a block earlier
    pivots, _, residual = greedy_inducing(x, 1.0, 400)  # no tolerance: the numerical floor
    assert residual.max() <= INDUCING_FLOOR and pivots.size < 400


def test_sparse_gp_equals_the_exact_gp_when_every_context_is_inducing(rng):
    x, y, w = data(rng)
    xi = pack(np.array([0.9, 1.6]), 1.3, 0.4)
    queries = rng.uniform(-2.5, 2.5, size=(25, 2))
    ref_mean, ref_var, _ = fit_gp(xi, x, y, w, JITTERS).predict(queries)
    sparse = fit_sparse_gp(xi, x, y, w, JITTERS, 40)
    assert sparse.size == 40 and sparse.jitter == 0.0  # all 40 training contexts
    np.testing.assert_array_equal(np.sort(np.round(sparse.inducing * [0.9, 1.6], 12), axis=0),
                                  np.sort(np.round(x, 12), axis=0))
    mean, variance, bound = sparse.predict(queries)
    assert mean.shape == (25, 3) and variance.shape == bound.shape == (25,)
    np.testing.assert_allclose(mean, ref_mean, atol=1e-8)
    np.testing.assert_allclose(variance, ref_var, atol=1e-9)
    assert np.all(bound >= 0) and np.all(sparse.predict(x[:5])[2] < 1e-9)  # 0 at inducing points


def test_sparse_gp_is_within_its_proven_bound(rng):
    """var_dtc - e_* <= var_exact <= var_dtc - e_* + delta and |mean_dtc - mean_exact|_j <=
    sqrt(delta y_j^T K_y^-1 y_j), delta = E[(h_* - a^T h)^2] for the residual process h and the
    DTC weights a = (Q + Lambda)^-1 q_* (docs/algorithms.md#sec-5.13), with m < n."""
    x, y, w, queries, xi = smooth_data(rng, 600, 0.3)
    ell, s_f, s_n = unpack(xi)
    exact = fit_gp(xi, x, y, w, JITTERS)
    ref_mean, ref_var, _ = exact.predict(queries)
    for m in (40, 120):
        sparse = fit_sparse_gp(xi, x, y, w, JITTERS, m)
        mean, variance, e_star = sparse.predict(queries)
        z, xs, qs = sparse.inducing, x / ell, queries / ell
        k_mm = rbf(z, z, 1.0, s_f**2)
        k_mn, k_mq = rbf(z, xs, 1.0, s_f**2), rbf(z, qs, 1.0, s_f**2)
        residual = rbf(xs, xs, 1.0, s_f**2) - k_mn.T @ np.linalg.solve(k_mm, k_mn)  # E
        cross = rbf(xs, qs, 1.0, s_f**2) - k_mn.T @ np.linalg.solve(k_mm, k_mq)  # e_*
        q_nq = k_mn.T @ np.linalg.solve(k_mm, k_mq)
        a = np.linalg.solve(k_mn.T @ np.linalg.solve(k_mm, k_mn) + np.diag(s_n**2 / w), q_nq)
        delta = e_star - 2 * np.sum(a * cross, axis=0) + np.sum(a * (residual @ a), axis=0)
        assert np.all(delta >= -1e-10) and np.all(e_star >= 0)
        assert np.all(variance - e_star <= ref_var + 1e-9)
        assert np.all(ref_var <= variance - e_star + delta + 1e-9)
        energy = np.sum(y * exact.alpha, axis=0)  # y_j^T K_y^-1 y_j
        assert np.all(np.abs(mean - ref_mean) <= np.sqrt(np.outer(delta, energy)) + 1e-9)
        assert np.max(np.abs(mean - ref_mean)) > 1e-4  # m < n: a real approximation


@pytest.mark.parametrize(("noise_std", "mean_error", "variance_error"),
                         [(1.0, 2e-3, 1e-4), (0.3, 2e-2, 1e-3)])
def test_sparse_gp_error_at_the_hole_scale(noise_std, mean_error, variance_error):
    """The measured accuracy at m = 300 inducing points, lengthscale 1 (the ML-II lower bound)
    in 3-D standardised contexts, n = 1500 (docs/algorithms.md#sec-5.13): the largest mean error
    below ``mean_error`` (standardised theta units) and the largest relative variance error
    below ``variance_error``, over three seeds; and m = 100 is clearly worse."""
    for seed in range(3):
        x, y, w, queries, xi = smooth_data(np.random.default_rng(seed), 1500, noise_std)
        ref_mean, ref_var, _ = fit_gp(xi, x, y, w, JITTERS).predict(queries)
        errors = []
        for m in (100, 300):
            mean, variance, _ = fit_sparse_gp(xi, x, y, w, JITTERS, m).predict(queries)
            errors.append((np.max(np.abs(mean - ref_mean)),
                           np.max(np.abs(variance - ref_var) / ref_var)))
        assert errors[1][0] < mean_error and errors[1][1] < variance_error, errors
        assert errors[0][0] > 10 * errors[1][0], errors


def test_sparse_gp_is_deterministic_and_follows_the_jitter_policy(rng):
    x, y, w, queries, xi = smooth_data(rng, 300, 0.5)
    first = fit_sparse_gp(xi, x, y, w, JITTERS, 100, 1e-3)
    second = fit_sparse_gp(xi, x.copy(), y.copy(), w.copy(), JITTERS, 100, 1e-3)
    for a, b in zip(first.predict(queries), second.predict(queries), strict=True):
        np.testing.assert_array_equal(a, b)
    # weight on five points only, noise 1e-3: A = I + V Lambda^-1 V^T has entries ~1e26, so its
    # rounding errors (~1e10) swamp the identity and A is indefinite in floating point whatever the
    # BLAS; the first jitter level (1e-8 tr(A) / m, ~1e16) restores it. (At weights 1e10 the
    # entries are ~1e16 and whether A factorises depends on the BLAS's rounding.)
    concentrated = np.full(300, 1e-6)
    concentrated[:5] = 1e20
    tiny_noise = pack(np.ones(3), 1.0, 1e-3)
    jittered = fit_sparse_gp(tiny_noise, x, y, concentrated, JITTERS, 100)
    assert jittered.jitter == 1e-8
    mean, variance, _ = jittered.predict(queries)
    assert np.all(np.isfinite(mean)) and np.all(variance >= 1e-6)
    assert fit_sparse_gp(tiny_noise, x, y, concentrated, (0.0,), 100) is None  # no jitter: fails
    bad = w.copy()
    bad[3] = np.nan
    assert fit_sparse_gp(xi, x, y, bad, JITTERS, 100) is None
    assert fit_sparse_gp(xi, x, y, np.full(300, 1e308), JITTERS, 100) is None  # overflow


@pytest.mark.parametrize("sparse", [False, True])
def test_training_mean_is_the_prediction_at_the_training_inputs(sparse: bool) -> None:
    rng = np.random.default_rng(3)
    inputs = rng.uniform(-2, 2, (80, 2))
    targets = np.c_[np.sin(inputs[:, 0]), np.cos(inputs[:, 1])]
    targets += 0.1 * rng.standard_normal((80, 2))
    weights = rng.uniform(0.1, 2.0, 80)
    xi = gp_module.pack(np.array([0.8, 1.2]), 1.0, 0.3)
    if sparse:
        model = gp_module.fit_sparse_gp(xi, inputs, targets, weights, (1e-8,), 80, 0.0)
    else:
        model = gp_module.fit_gp(xi, inputs, targets, weights, (1e-8,))
    mean, _, _ = model.predict(inputs)
    np.testing.assert_allclose(model.training_mean, mean, atol=1e-8)
