"""npss.fitting.gp against scikit-learn's GaussianProcessRegressor (per-sample alpha = sigma_n^2 /
d),
finite differences, and the exact predictive variance."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_triangular
from scipy.optimize import check_grad
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

from npss.fitting.gp import (
    cholesky_with_jitter,
    fit_gp,
    fit_hyperparameters,
    nlml,
    pack,
    subsample_indices,
    unpack,
)
from npss.kernels import rbf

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
