"""The hybrid learner (Alg. 3): the structural test of docs/algorithms.md#sec-7 (flat locality:
hybrid with a linear global dual == memory-based learner), the placement of the phases, checkpoint
resume and the combined configuration. The shared fitting path is tested against a per-query
reference in
test_memory.py for both learners."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import entropy

import npss
from npss.learners.hybrid import HybridConfig
from npss.samples import Samples


def memory_samples(task, n: int, seed: int) -> Samples:
    rng = np.random.default_rng(seed)
    contexts = task.sample_contexts(n, rng)
    thetas = task.optimum(contexts) + 0.5 * rng.normal(size=(n, task.param_dim))
    covariances = np.broadcast_to(0.25 * np.eye(task.param_dim), (n, task.param_dim,
                                                                  task.param_dim))
    return Samples(contexts, thetas, covariances, task.evaluate(thetas, contexts))


@pytest.mark.parametrize("param_dim", [4, 30])
def test_flat_locality_hybrid_equals_memory(param_dim: int) -> None:
    """h -> inf without adaptation gives q = 1/n, so the local dual is the global linear dual,
    u = p, and both learners must propose the same thetas for the same rng
    (docs/algorithms.md#sec-7)."""
    task = npss.make_task("quadratic", param_dim=param_dim, context_dim=3)
    samples = memory_samples(task, 300, seed=0)
    flat = dict(bandwidth=1e8, adapt_bandwidth=False, epsilon=0.5, gamma_per_dim=0.02,
                local_features="linear")
    memory = npss.make_learner("memory", task, **flat)
    hybrid = npss.make_learner("hybrid", task, features="linear", dual_gtol=1e-10, **flat)
    memory.tell(samples)
    told = hybrid.tell(samples)
    contexts = task.sample_contexts(40, np.random.default_rng(1))
    ours = memory.ask(contexts, np.random.default_rng(2))
    theirs = hybrid.ask(contexts, np.random.default_rng(2))
    assert told["kl"] == pytest.approx(0.5, abs=1e-6)
    assert ours.diagnostics["kl_max"] == pytest.approx(0.5, abs=1e-6)
    np.testing.assert_allclose(theirs.diagnostics["kl_u_max"], 0.5, atol=1e-6)
    np.testing.assert_allclose(theirs.means, ours.means, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(theirs.covariances, ours.covariances, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(theirs.thetas, ours.thetas, rtol=1e-6, atol=1e-7)


def test_per_query_kl_and_ess_of_u() -> None:
    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    samples = memory_samples(task, 300, seed=3)
    hybrid = npss.make_learner("hybrid", task, features="quadratic", adapt_bandwidth=False)
    hybrid.tell(samples)
    query = np.array([[0.2, -0.4]])
    diagnostics = hybrid.ask(query, np.random.default_rng(0)).diagnostics
    normalised = (samples.contexts - task.context_low) / (task.context_high - task.context_low)
    c_star = (query[0] - task.context_low) / (task.context_high - task.context_low)
    w = np.exp(-0.5 * np.sum((normalised - c_star) ** 2, axis=1) / 0.15**2)
    q = w / w.sum()
    u = q * np.exp(hybrid.log_d)
    u /= u.sum()
    assert diagnostics["kl_u_max"] == pytest.approx(entropy(u, q), rel=1e-8)
    assert diagnostics["ess_u_min"] == pytest.approx(1.0 / np.sum(u**2), rel=1e-8)
    assert diagnostics["ess_q_min"] == pytest.approx(1.0 / np.sum(q**2), rel=1e-8)


def test_weighting_in_tell_and_fitting_in_ask() -> None:
    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    hybrid = npss.make_learner("hybrid", task, cv_every=0)
    told = hybrid.tell(memory_samples(task, 200, seed=4))
    asked = hybrid.ask(task.sample_contexts(10, np.random.default_rng(0)),
                       np.random.default_rng(1)).diagnostics
    assert told["t_weighting"] > 0 and told["t_fitting"] == 0
    assert asked["t_weighting"] == 0 and asked["t_fitting"] > 0
    assert {"eta", "kl", "ess"} <= set(told) and "kl_u_mean" in asked


def test_resume_from_state_dict_is_bit_identical() -> None:
    task = npss.make_task("quadratic", param_dim=3, context_dim=2)
    first, second = memory_samples(task, 120, seed=5), memory_samples(task, 120, seed=6)
    contexts = task.sample_contexts(8, np.random.default_rng(0))
    options = dict(cv_every=2, v_lengthscale_grid=(0.5, 1.0), v_penalty_grid=(1e-3,),
                   nystrom_size=60)
    original = npss.make_learner("hybrid", task, **options)
    original.tell(first)
    original.ask(contexts, np.random.default_rng(1))
    state = original.state_dict()
    assert all(isinstance(v, float) for v in state.values())
    original.tell(second)
    expected = original.ask(contexts, np.random.default_rng(2))
    resumed = npss.make_learner("hybrid", task, **options)
    resumed.load_state_dict(state)
    resumed.tell(second)
    np.testing.assert_array_equal(resumed.ask(contexts, np.random.default_rng(2)).thetas,
                                  expected.thetas)


def test_config_combines_the_three_groups_and_validates_each() -> None:
    config = HybridConfig()
    assert (config.bandwidth, config.gamma_per_dim, config.epsilon) == (0.15, 0.02, 0.5)
    for key, value in (("bandwidth", -1.0), ("query_chunk", 0), ("features", "cubic"),
                       ("epsilon", 0.0), ("dual_threads", 0)):
        with pytest.raises(ValueError, match=f"learner.{key}"):
            HybridConfig(**{key: value})
