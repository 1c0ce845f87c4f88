"""CREPSLearner: the policy against an independent weighted ridge fit on the C-REPS weights,
the covariance guard, robustness and a small learning test."""

from __future__ import annotations

import numpy as np
import pytest

import npss
from npss.learners.creps import CREPSConfig, positive_definite
from npss.preprocessing import box_normalise, quadratic_features, standardise_returns
from npss.samples import Samples
from npss.weighting.dual import solve_dual


def make(rng, n=200, **overrides):
    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    learner = npss.make_learner("creps", task, **overrides)
    contexts = task.sample_contexts(n, rng)
    proposals = learner.ask(contexts, rng)
    samples = Samples(contexts, proposals.thetas, proposals.covariances,
                      task.evaluate(proposals.thetas, contexts))
    return task, learner, samples


def test_policy_is_weighted_ridge_on_the_creps_weights(rng):
    task, learner, samples = make(rng, dual_gtol=1e-10, dual_ftol=0.0)
    told = learner.tell(samples)
    c_hat = box_normalise(samples.contexts, task.context_low, task.context_high)
    standard, _ = standardise_returns(samples.returns)
    p = solve_dual(standard, quadratic_features(c_hat), 0.5, gtol=1e-10, ftol=0.0).weights
    psi = np.column_stack([np.ones(200), c_hat])
    # ridge 1e-4 on the slopes as extra least-squares rows: an independent reference
    rows = np.vstack([np.sqrt(p)[:, None] * psi, np.sqrt(1e-4) * np.eye(3)[1:]])
    targets = np.vstack([np.sqrt(p)[:, None] * samples.thetas, np.zeros((2, 4))])
    w_ref = np.linalg.lstsq(rows, targets, rcond=None)[0]
    residuals = samples.thetas - psi @ w_ref
    sigma_ref = np.cov(residuals.T, aweights=p, ddof=0)
    np.testing.assert_allclose(learner.mean_map, w_ref, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(learner.covariance, sigma_ref, rtol=1e-5, atol=1e-8)
    queries = task.sample_contexts(7, rng)
    proposals = learner.ask(queries, rng)
    np.testing.assert_allclose(
        proposals.means, np.column_stack([np.ones(7), box_normalise(
            queries, task.context_low, task.context_high)]) @ w_ref, rtol=1e-5, atol=1e-7)
    assert told["covariance_jitter"] == 0.0 and told["kl"] == pytest.approx(0.5, abs=1e-5)
    assert set(told) <= set(learner.all_diagnostic_keys)


def test_positive_definite_guard():
    good = np.diag([1.0, 2.0])
    fixed, delta = positive_definite(good, (1e-10, 1e-8))
    assert delta == 0.0
    np.testing.assert_array_equal(fixed, good)
    singular = np.ones((3, 3))
    fixed, delta = positive_definite(singular, (1e-10, 1e-8, 1e-6))
    assert delta > 0
    np.linalg.cholesky(fixed)
    fixed, delta = positive_definite(np.zeros((2, 2)), (1e-10,))
    np.linalg.cholesky(fixed)


@pytest.mark.parametrize("case", ["equal", "duplicated", "scaled", "outlier", "identical"])
def test_robust_to_degenerate_memories(rng, case):
    task, learner, samples = make(rng)
    contexts, thetas, returns = samples.contexts, samples.thetas, samples.returns
    if case == "equal":
        returns = np.full_like(returns, 2.0)
    elif case == "duplicated":
        contexts, thetas = np.repeat(contexts[:2], 100, axis=0), np.repeat(thetas[:20], 10, 0)
    elif case == "scaled":
        returns = 1e9 * returns
    elif case == "outlier":
        returns = returns.copy()
        returns[3] = 1e12
    else:  # every theta equal: Sigma = 0 needs the guard
        thetas = np.zeros_like(thetas)
    told = learner.tell(Samples(contexts, thetas, samples.covariances, returns))
    proposals = learner.ask(task.sample_contexts(20, rng), rng)
    assert np.all(np.isfinite(proposals.thetas))
    assert np.all(np.linalg.eigvalsh(proposals.covariances) > 0)
    assert told["degenerate_returns"] == float(case == "equal")
    assert (told["covariance_jitter"] > 0) == (case == "identical")


def test_config_validation_and_defaults():
    assert CREPSConfig().features == "quadratic"
    with pytest.raises(ValueError, match="learner.ridge"):
        CREPSConfig(ridge=-1.0)
    with pytest.raises(ValueError, match="learner.covariance_jitter_levels"):
        CREPSConfig(covariance_jitter_levels=())


def test_resume_from_state_dict(rng):
    task, first, samples = make(rng)
    first.tell(samples)
    second = npss.make_learner("creps", task)
    second.load_state_dict(first.state_dict())
    for learner in (first, second):
        learner.tell(samples)
    contexts = task.sample_contexts(9, rng)
    np.testing.assert_array_equal(first.ask(contexts, np.random.default_rng(1)).thetas,
                                  second.ask(contexts, np.random.default_rng(1)).thetas)


def test_creps_learns_the_quadratic_task():
    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    gains = []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        learner = npss.make_learner("creps", task)
        contexts = task.sample_contexts(300, rng)
        proposals = learner.ask(contexts, rng)
        memory = Samples(contexts, proposals.thetas, proposals.covariances,
                         task.evaluate(proposals.thetas, contexts))
        first = memory.returns.mean()
        for _ in range(15):
            learner.tell(memory)
            contexts = task.sample_contexts(60, rng)
            proposals = learner.ask(contexts, rng)
            new = Samples(contexts, proposals.thetas, proposals.covariances,
                          task.evaluate(proposals.thetas, contexts))
            memory = memory.append(new).last(300)
        gains.append(new.returns.mean() - first)
    assert min(gains) > 1.0, gains
