"""Entropy control against the previous policy: on the quadratic task the proposals' entropy
(``entropy_mean``) falls by the bound gamma per iteration while CECER binds (memory, hybrid) and
under the eager learner's controlled exploration, and the generation tracker finds the newest
batch of the FIFO memory."""

from __future__ import annotations

import numpy as np
import pytest

import npss
from npss.experiment.config import RunConfig, Schedule
from npss.fitting.local_fit import GenerationTracker
from npss.samples import Samples

SCHEDULE = Schedule(initial=300, per_iteration=60, keep=300, iterations=15, eval_contexts=0)
GAMMA_PER_DIM = 0.05  # D = 10: gamma = 0.5 nats per iteration


def realised_drops(learner: str, **options: object) -> tuple[np.ndarray, np.ndarray]:
    """(-diff of entropy_mean, cecer_lambda_mean) for iterations 3.. of one quadratic trial."""
    from npss.experiment.trial import run_trial

    config = RunConfig(task="quadratic", learner=learner, schedule=SCHEDULE, trials=1,
                       learner_options={"gamma_per_dim": GAMMA_PER_DIM, **options},
                       log_episodes=False, progress=False)
    rows = [step.row for step in run_trial(config, 0)]
    entropy = np.array([r.get("entropy_mean", np.nan) for r in rows])
    lam = np.array([r.get("cecer_lambda_mean", 0.0) for r in rows])
    return -np.diff(entropy)[2:], lam[3:]


@pytest.mark.parametrize("learner", ["memory", "hybrid"])
def test_realised_entropy_drop_follows_gamma(learner: str) -> None:
    gamma = GAMMA_PER_DIM * 10
    drops, lam = realised_drops(learner, entropy_reference="previous", entropy_target="entropy")
    binding = lam < 0.99
    assert binding.sum() >= 8, lam
    assert abs(drops[binding].mean() / gamma - 1.0) < 0.25, drops


@pytest.mark.parametrize("learner", ["memory", "hybrid"])
def test_memory_reference_lags_the_policy(learner: str) -> None:
    """The reference over every stored generation realises well under half of the bound."""
    drops, lam = realised_drops(learner, entropy_reference="memory",
                                entropy_target="covariance")
    assert drops[lam < 0.99].mean() < 0.5 * GAMMA_PER_DIM * 10, drops


@pytest.mark.parametrize("shape", ["diagonal", "full", "posterior", "local"])
def test_eager_exploration_entropy_drops_by_gamma(shape: str) -> None:
    drops, _ = realised_drops("eager", cv_every=0, gp_subsample=100, exploration_shape=shape)
    assert abs(drops.mean() / (GAMMA_PER_DIM * 10) - 1.0) < 0.25, drops


def make_samples(rng: np.random.Generator, n: int) -> Samples:
    return Samples(rng.random((n, 2)), rng.standard_normal((n, 3)),
                   np.broadcast_to(np.eye(3), (n, 3, 3)), rng.standard_normal(n))


def test_generation_tracker_counts_the_newest_rows_and_resumes() -> None:
    rng = np.random.default_rng(0)
    tracker = GenerationTracker()
    memory = make_samples(rng, 30)
    assert tracker.update(memory) == 30  # the initial batch is one generation
    for batch in (10, 7, 30, 45):
        state = tracker.state_dict()
        assert all(isinstance(v, float) for v in state.values())
        memory = memory.append(make_samples(rng, batch)).last(30)
        resumed = GenerationTracker()
        resumed.load_state_dict(state)
        assert tracker.update(memory) == min(batch, 30)
        assert resumed.update(memory) == min(batch, 30)


def test_unknown_reference_is_rejected() -> None:
    task = npss.make_task("quadratic")
    with pytest.raises(ValueError, match="learner.entropy_reference"):
        npss.make_learner("memory", task, entropy_reference="older")
    with pytest.raises(ValueError, match="learner.return_transform"):
        npss.make_learner("hybrid", task, return_transform="log")


def test_shrink_only_cecer_never_grows_a_direction() -> None:
    from npss.fitting.cecer import cecer

    rng = np.random.default_rng(3)
    a = rng.standard_normal((5, 4, 4))
    old = a @ np.swapaxes(a, 1, 2) + 0.5 * np.eye(4)
    b = rng.standard_normal((5, 4, 6))
    sample = 3.0 * b @ np.swapaxes(b, 1, 2) / 6  # wider than old in some directions
    result = cecer(sample, old, 0.3, max_expansion=1.0)
    chol = np.linalg.cholesky(old)
    inverse = np.linalg.inv(chol)
    whitened = inverse @ result.covariance @ np.swapaxes(inverse, 1, 2)
    assert np.all(np.linalg.eigvalsh(whitened) <= 1.0 + 1e-9)
    dets = np.linalg.slogdet(result.covariance)[1] - np.linalg.slogdet(old)[1]
    np.testing.assert_allclose(0.5 * dets, -0.3, atol=1e-6)  # the entropy target still holds


def test_uniform_share_keeps_the_total_drop() -> None:
    drops, lam = realised_drops("memory", entropy_uniform_share=0.5, entropy_reference="previous")
    assert abs(drops[lam < 0.99].mean() / (GAMMA_PER_DIM * 10) - 1.0) < 0.1, drops
