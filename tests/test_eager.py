"""EagerLearner (Alg. 1): contract, the GP policy against scikit-learn, robustness, fallbacks,
resume, and a small learning test."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel

import npss
import npss.learners.eager as eager_module
from npss.fitting.gp import unpack
from npss.learners.eager import EagerConfig, EagerLearner
from npss.numerics import packed_products
from npss.preprocessing import standardise_contexts
from npss.samples import Samples
from npss.weighting.global_weighting import GlobalWeighting

SMALL = {"gp_subsample": 60, "gp_variance_landmarks": 40, "cv_every": 0}


def make(rng, n=120, **overrides):
    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    learner = npss.make_learner("eager", task, **{**SMALL, **overrides})
    contexts = task.sample_contexts(n, rng)
    proposals = learner.ask(contexts, rng)
    samples = Samples(contexts, proposals.thetas, proposals.covariances,
                      task.evaluate(proposals.thetas, contexts))
    return task, learner, samples


def check_proposals(proposals, q, d):
    assert proposals.thetas.shape == (q, d) and proposals.covariances.shape == (q, d, d)
    assert np.all(np.isfinite(proposals.thetas)) and np.all(np.isfinite(proposals.means))
    assert np.all(np.linalg.eigvalsh(proposals.covariances) > 0)


def test_tell_and_ask_contract(rng):
    task, learner, samples = make(rng)
    told = learner.tell(samples)
    proposals = learner.ask(task.sample_contexts(30, rng), rng)
    check_proposals(proposals, 30, 4)
    keys = set(learner.all_diagnostic_keys)
    assert set(told) <= keys and set(proposals.diagnostics) <= keys
    assert {"gp_lengthscale_0", "gp_lengthscale_1"} <= set(told)
    assert all(isinstance(v, float) and np.isfinite(v) for v in told.values())
    assert told["t_weighting"] > 0 and told["t_fitting"] > 0
    assert told["gp_fallback"] == 0.0 and told["gp_points"] == 120.0
    diagonal = npss.make_learner("eager", task, **SMALL, exploration_shape="diagonal")
    diagonal.tell(samples)
    off = diagonal.ask(task.sample_contexts(30, rng), rng).covariances * (1 - np.eye(4))
    assert np.all(off == 0)  # diag(s^2) sigma_*^2


@pytest.mark.parametrize("method", [{"gp_method": "exact", "gp_variance_landmarks": 0},
                                    {"gp_method": "sparse", "gp_inducing_tolerance": 0.0}])
def test_policy_is_the_weighted_gp(rng, method):
    """The mean and covariance of ask equal scikit-learn's GP with alpha = sigma_n^2 / (n p):
    exactly, and with the sparse GP when its greedy selection runs to the numerical rank of
    K_f (m <= n = 120 inducing points, residual at rounding level)."""
    task, learner, samples = make(rng, exploration_control="none", gp_prior_mean="constant",
                                 exploration_shape="diagonal", **method)
    learner.tell(samples)
    p, _ = GlobalWeighting(learner.config, task.context_low, task.context_high)(
        samples.contexts, samples.returns)  # a fresh weighting repeats the learner's first call
    d = 120 * p
    mean = p @ samples.thetas
    scale = np.sqrt(p @ (samples.thetas - mean) ** 2)
    x, c_mean, c_std = standardise_contexts(samples.contexts)
    ell, s_f, s_n = unpack(learner.xi)
    queries = task.sample_contexts(10, rng)
    proposals = learner.ask(queries, rng)
    kernel = ConstantKernel(s_f**2, "fixed") * RBF(ell, "fixed")
    for j in range(4):
        model = GaussianProcessRegressor(kernel, alpha=s_n**2 / d, optimizer=None)
        model.fit(x, (samples.thetas[:, j] - mean[j]) / scale[j])
        ref_mean, ref_std = model.predict((queries - c_mean) / c_std, return_std=True)
        np.testing.assert_allclose(proposals.means[:, j], mean[j] + scale[j] * ref_mean,
                                   atol=1e-8)
        np.testing.assert_allclose(proposals.covariances[:, j, j],
                                   scale[j] ** 2 * (ref_std**2 + s_n**2), rtol=1e-7)


def ask_both(rng, shape, count, **options):
    """A learner with ``exploration_shape=shape`` and one with the diagonal shape told the same
    memory, asked at the same ``count`` contexts: (task, learner, samples, by_shape, by_diag)."""
    task, learner, samples = make(rng, **options, exploration_shape=shape)
    diagonal = npss.make_learner("eager", task, **SMALL, **options, exploration_shape="diagonal")
    learner.tell(samples), diagonal.tell(samples)
    queries = task.sample_contexts(count, rng)
    by_shape = learner.ask(queries, np.random.default_rng(1))
    by_diag = diagonal.ask(queries, np.random.default_rng(1))
    np.testing.assert_allclose(by_shape.means, by_diag.means, rtol=1e-12, atol=1e-12)
    return task, learner, samples, by_shape, by_diag


def assert_entropy_is_logged(proposals):
    """The logged entropy_mean is the mean entropy of the proposals' Gaussians."""
    sign, log_det = np.linalg.slogdet(proposals.covariances)
    assert np.all(sign > 0)
    dim = proposals.covariances.shape[1]
    entropy = 0.5 * (dim * np.log(2 * np.pi * np.e) + log_det)
    assert proposals.diagnostics["entropy_mean"] == pytest.approx(entropy.mean(), rel=1e-10)


def test_full_shape_is_the_weighted_residual_covariance(rng):
    """exploration_shape=full: the same means as the diagonal shape, and covariances
    kappa sigma_*^2(c*) diag(s) R diag(s) with R the weighted correlation of the residuals
    (checked against numpy's weighted covariance); the logged entropy is that of the Gaussians."""
    options = {"exploration_control": "none", "gp_prior_mean": "constant"}
    task, full, samples, by_full, by_diag = ask_both(rng, "full", 10, **options)
    p, _ = GlobalWeighting(full.config, task.context_low, task.context_high)(
        samples.contexts, samples.returns)
    reference = np.cov(samples.thetas.T, aweights=p, bias=True)  # residuals of theta_p
    scale = np.sqrt(np.diagonal(reference))
    for j in range(10):
        variance = by_diag.covariances[j, 0, 0] / scale[0] ** 2  # sigma_*^2(c*), kappa = 1
        np.testing.assert_allclose(by_full.covariances[j], variance * reference, rtol=1e-8,
                                   atol=1e-12)
        np.testing.assert_allclose(np.diagonal(by_full.covariances[j]),
                                   np.diagonal(by_diag.covariances[j]), rtol=1e-10)
    assert_entropy_is_logged(by_full)


def test_posterior_shape_is_the_correlation_around_the_gp_mean(rng):
    """exploration_shape=posterior: R is the weighted correlation of Y minus the GP's posterior
    mean at the training contexts; the diagonal (the per-dimension variances) is unchanged."""
    options = {"exploration_control": "none", "gp_prior_mean": "constant"}
    task, learner, samples, by_shape, by_diag = ask_both(rng, "posterior", 5, **options)
    policy = learner.policy
    p, _ = GlobalWeighting(learner.config, task.context_low, task.context_high)(
        samples.contexts, samples.returns)
    targets = (samples.thetas - policy.theta_mean) / policy.theta_scale
    residuals = targets - policy.gp.training_mean
    second = residuals.T @ (p[:, None] * residuals)
    std = np.sqrt(np.diagonal(second))
    np.testing.assert_allclose(policy.shape @ policy.shape.T, second / np.outer(std, std),
                               atol=1e-10)
    by_shape, by_diag = by_shape.covariances, by_diag.covariances
    np.testing.assert_allclose(np.diagonal(by_shape, axis1=1, axis2=2),
                               np.diagonal(by_diag, axis1=1, axis2=2), rtol=1e-10)
    assert np.abs(by_shape - by_shape * np.eye(4)).max() > 0  # correlations are kept


def test_residual_correlation_is_a_unit_diagonal_factor(rng):
    residuals = rng.standard_normal((50, 5)) @ rng.standard_normal((5, 5))
    p = rng.random(50)
    p /= p.sum()
    factor = eager_module.residual_correlation(residuals, p)
    reference = np.cov(residuals.T, aweights=p, bias=True) + np.outer(
        p @ residuals, p @ residuals)  # the second moment about 0
    std = np.sqrt(np.diagonal(reference))
    np.testing.assert_allclose(factor @ factor.T, reference / np.outer(std, std), atol=1e-12)
    collinear = np.repeat(residuals[:, :1], 3, axis=1)  # rank 1: jitter, still unit diagonal
    factor = eager_module.residual_correlation(collinear, p)
    assert np.all(np.isfinite(factor))
    np.testing.assert_allclose(np.diagonal(factor @ factor.T), 1.0, atol=1e-12)


def test_local_correlation_is_the_kernel_weighted_residual_correlation(rng):
    """local_correlation: per query, residual_correlation with the weights p_i k(c*, c_i)
    renormalised (a loop over queries as the reference), and log det of R; with a kernel much
    wider than the contexts it is the one R of residual_correlation."""
    contexts, queries = rng.standard_normal((80, 2)), rng.standard_normal((7, 2))
    residuals = rng.standard_normal((80, 5)) @ rng.standard_normal((5, 5))
    p = rng.random(80)
    p /= p.sum()
    products = packed_products(residuals)
    factors, log_det = eager_module.local_correlation(queries, contexts, p, products, 0.7)
    for j, query in enumerate(queries):
        w = p * np.exp(-np.sum((contexts - query) ** 2, axis=1) / (2 * 0.7**2))
        reference = eager_module.residual_correlation(residuals, w / w.sum())
        np.testing.assert_allclose(factors[j], reference, atol=1e-10)
        sign, expected = np.linalg.slogdet(reference @ reference.T)
        assert sign > 0 and log_det[j] == pytest.approx(expected, abs=1e-9)
    wide, _ = eager_module.local_correlation(queries, contexts, p, products, 1e8)
    np.testing.assert_allclose(wide, np.broadcast_to(
        eager_module.residual_correlation(residuals, p), wide.shape), atol=1e-10)


def test_local_shape_follows_the_context(rng):
    """exploration_shape=local: the same means and per-dimension variances as the diagonal
    shape, correlations that differ between query contexts, and the logged entropy is that of
    the Gaussians."""
    options = {"exploration_control": "none", "shape_bandwidth": 0.3}
    _, _, _, by_local, by_diag = ask_both(rng, "local", 6, **options)
    np.testing.assert_allclose(np.diagonal(by_local.covariances, axis1=1, axis2=2),
                               np.diagonal(by_diag.covariances, axis1=1, axis2=2), rtol=1e-10)
    variances = np.diagonal(by_local.covariances, axis1=1, axis2=2)
    correlations = by_local.covariances / np.sqrt(variances[:, :, None] * variances[:, None, :])
    assert np.abs(correlations - correlations[0]).max() > 1e-3
    assert_entropy_is_logged(by_local)


def test_sparse_policy_approximates_the_exact_one_and_repeats_itself(rng):
    """Same memory, same ML-II: the sparse GP with m = 32 of n = 300 inducing contexts gives
    nearly the exact learner's proposals (GP variances: the diagonal shape), and two sparse
    learners give identical numbers. Lengthscales from 1 (not the default 2), at which 32
    inducing contexts do not yet span the kernel exactly."""
    short = {"gp_lengthscale_bounds": (1.0, 20.0), "gp_lengthscale_start": 1.0}
    task, exact, samples = make(rng, n=300, gp_method="exact", gp_variance_landmarks=0,
                                exploration_shape="diagonal", **short)
    options = {**SMALL, **short, "gp_method": "sparse", "gp_inducing_points": 32,
               "gp_inducing_tolerance": 0.0, "exploration_shape": "diagonal"}
    sparse = [npss.make_learner("eager", task, **options) for _ in range(2)]
    told = [learner.tell(samples) for learner in (exact, *sparse)]
    assert told[0]["gp_inducing_points"] == 0.0 and told[1]["gp_inducing_points"] == 32.0
    assert 0 < told[1]["gp_inducing_residual"] < 1.0 and told[0]["gp_inducing_residual"] == 0.0
    np.testing.assert_array_equal(exact.xi, sparse[0].xi)  # the same ML-II
    contexts = task.sample_contexts(50, rng)
    a, b, c = (learner.ask(contexts, np.random.default_rng(3)) for learner in (exact, *sparse))
    scale = exact.policy.theta_scale
    assert np.max(np.abs(b.means - a.means) / scale) < 1e-3  # m = 8: 0.03
    np.testing.assert_allclose(b.covariances, a.covariances, rtol=1e-4, atol=1e-12)
    assert b.diagnostics["gp_variance_exact"] == 0.0 and a.diagnostics["gp_variance_exact"] == 50
    for x, y in ((b.thetas, c.thetas), (b.means, c.means), (b.covariances, c.covariances)):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("case", ["equal", "duplicated", "scaled", "outlier"])
def test_robust_to_degenerate_memories(rng, case):
    task, learner, samples = make(rng)
    contexts, thetas, returns = samples.contexts, samples.thetas, samples.returns
    if case == "equal":
        returns = np.full_like(returns, -3.0)
    elif case == "duplicated":
        contexts, thetas = np.repeat(contexts[:12], 10, axis=0), np.repeat(thetas[:12], 10, 0)
    elif case == "scaled":
        returns = 1e9 * returns
    else:
        returns = returns.copy()
        returns[7] = 1e12
    told = learner.tell(Samples(contexts, thetas, samples.covariances, returns))
    check_proposals(learner.ask(task.sample_contexts(25, rng), rng), 25, 4)
    assert told["degenerate_returns"] == float(case == "equal")
    assert told["gp_fallback"] == 0.0 and np.isfinite(told["gp_nlml"])


@pytest.mark.parametrize(("method", "fit"), [("exact", "fit_gp"), ("sparse", "fit_sparse_gp")])
def test_fallbacks_when_the_gp_cannot_be_factorised(rng, monkeypatch, method, fit):
    task, learner, samples = make(rng, gp_method=method)
    real = getattr(eager_module, fit)
    monkeypatch.setattr(eager_module, fit, lambda *a, **k: None)
    told = learner.tell(samples)
    assert told["gp_fallback"] == 3.0 and learner.policy is None
    prior = learner.ask(task.sample_contexts(5, rng), rng)
    np.testing.assert_array_equal(prior.means, np.broadcast_to(task.init_mean, (5, 4)))
    monkeypatch.setattr(eager_module, fit, real)
    learner.tell(samples)
    policy = learner.policy
    calls = []

    def fail_first(*args, **kwargs):  # the new xi fails, the previous one works
        calls.append(args[0])
        return None if len(calls) == 1 else real(*args, **kwargs)

    monkeypatch.setattr(eager_module, fit, fail_first)
    assert learner.tell(samples)["gp_fallback"] == 1.0
    np.testing.assert_array_equal(calls[1], policy.gp.xi)
    monkeypatch.setattr(eager_module, fit, lambda *a, **k: None)
    assert learner.tell(samples)["gp_fallback"] == 2.0 and learner.policy is not None


def test_resume_from_state_dict_is_bit_identical(rng):
    task, first, samples = make(rng, cv_every=2)
    first.tell(samples)
    second = npss.make_learner("eager", task, **{**SMALL, "cv_every": 2})
    second.load_state_dict(first.state_dict())
    shifted = Samples(samples.contexts, samples.thetas, samples.covariances,
                      samples.returns[::-1].copy())
    told = [learner.tell(shifted) for learner in (first, second)]
    timing = {"t_weighting", "t_fitting"}
    assert {k: v for k, v in told[0].items() if k not in timing} == {
        k: v for k, v in told[1].items() if k not in timing}
    contexts = task.sample_contexts(20, rng)
    a = first.ask(contexts, np.random.default_rng(5))
    b = second.ask(contexts, np.random.default_rng(5))
    np.testing.assert_array_equal(a.thetas, b.thetas)
    np.testing.assert_array_equal(a.covariances, b.covariances)


def quadratic_theta(x):
    """A theta (m, 4) quadratic in the standardised context x (m, 2)."""
    return 0.3 + x @ np.array([[1.0, -2.0, 0.5, 0.0], [0.5, 1.0, 0.0, -1.0]]) \
        + x**2 @ np.array([[2.0, 0.0, -1.0, 0.5], [0.0, 1.5, 0.5, 0.0]])


@pytest.mark.parametrize("prior", ["linear", "squares"])
def test_prior_mean_is_the_weighted_least_squares_fit(rng, prior):
    """gp_prior_mean=linear / squares: the policy's prior mean is the p-weighted least-squares fit
    of theta on [1, c~] / [1, c~, c~^2] with the fit's ridge of 1e-6 on the slopes (numpy's lstsq
    on sqrt(p)-scaled rows and sqrt(ridge) rows), and with squares it reproduces a theta that is
    quadratic in the context, where the linear fit cannot."""
    task, learner, samples = make(rng, gp_prior_mean=prior)
    x, _, _ = standardise_contexts(samples.contexts)
    quadratic = quadratic_theta(x)
    samples = Samples(samples.contexts, quadratic, samples.covariances, samples.returns)
    learner.tell(samples)
    policy = learner.policy
    p, _ = GlobalWeighting(learner.config, task.context_low, task.context_high)(
        samples.contexts, samples.returns)
    columns = [np.ones((120, 1)), x] + ([x**2] if prior == "squares" else [])
    design = np.concatenate(columns, axis=1)
    root = np.sqrt(p)[:, None]
    k = design.shape[1]
    ridge_rows = np.sqrt(1e-6) * np.eye(k)[1:]  # the slopes only
    beta = np.linalg.lstsq(np.concatenate([root * design, ridge_rows]),
                           np.concatenate([root * quadratic, np.zeros((k - 1, 4))]),
                           rcond=None)[0]
    queries = rng.normal(size=(15, 2))
    expected = np.concatenate([np.ones((15, 1)), queries]
                              + ([queries**2] if prior == "squares" else []), axis=1) @ beta
    np.testing.assert_allclose(policy.prior_mean(queries), expected, rtol=1e-9, atol=1e-9)
    error = np.max(np.abs(policy.prior_mean(queries) - quadratic_theta(queries)))
    assert (error < 1e-4) if prior == "squares" else (error > 0.1)


def test_config_validation_names_the_key():
    with pytest.raises(ValueError, match="learner.gp_noise_std_start"):
        EagerConfig(gp_noise_std_start=5.0)
    with pytest.raises(ValueError, match="learner.gp_lengthscale_bounds"):
        EagerConfig(gp_lengthscale_bounds=(0.0, 1.0))
    with pytest.raises(ValueError, match="learner.epsilon"):
        EagerConfig(epsilon=-1.0)
    with pytest.raises(ValueError, match="learner.shape_bandwidth"):
        EagerConfig(shape_bandwidth=0.0)
    with pytest.raises(ValueError, match="'diagonal', 'full', 'posterior', 'local'"):
        EagerConfig(exploration_shape="wide")
    with pytest.raises(ValueError, match="'constant', 'linear' or 'squares'"):
        EagerConfig(gp_prior_mean="cubic")
    assert EagerLearner.Config is EagerConfig


@pytest.mark.slow
def test_eager_learns_the_quadratic_task():
    # The policy mean's return at fixed held-out contexts rises from -1.47 to about -0.2 in 12
    # iterations (gain ~1.2 in each seed); the exploratory return rises less (0.7-1.1), as the
    # default contraction (gamma_per_dim 0.001) keeps the exploration's noise.
    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    held_out = task.sample_contexts(100, np.random.default_rng(99))
    gains, exploratory = [], []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        learner = npss.make_learner("eager", task, gp_subsample=200, gp_variance_landmarks=100,
                                    cv_every=5, v_penalty_grid=(1e-2, 1e-3), cv_folds=3)
        contexts = task.sample_contexts(200, rng)
        proposals = learner.ask(contexts, rng)
        before = task.evaluate(learner.predict_mean(held_out), held_out).mean()
        memory = Samples(contexts, proposals.thetas, proposals.covariances,
                         task.evaluate(proposals.thetas, contexts))
        first = memory.returns.mean()
        for _ in range(12):
            learner.tell(memory)
            contexts = task.sample_contexts(40, rng)
            proposals = learner.ask(contexts, rng)
            new = Samples(contexts, proposals.thetas, proposals.covariances,
                          task.evaluate(proposals.thetas, contexts))
            memory = memory.append(new).last(200)
        gains.append(task.evaluate(learner.predict_mean(held_out), held_out).mean() - before)
        exploratory.append(new.returns.mean() - first)
    assert min(gains) > 1.0, gains
    assert min(exploratory) > 0.5, exploratory
