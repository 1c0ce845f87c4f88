"""Hole-reaching smoke test: with the entropy bound taken against the previous policy, the
exploration contracts fast enough that the exploratory collision rate falls from its peak within
a short run (one narrow hole, a small memory; the local dual and fit of the papers, epsilon 1
and linear features). The default, published rule contracts more slowly
(it learns better over the paper's 500 iterations of many contexts, docs/ablations.md section 9)
and does not pass this check."""

from __future__ import annotations

import numpy as np
import pytest

from npss.experiment.config import RunConfig, Schedule
from npss.experiment.trial import run_trial

# One hole (the context box is 1 cm wide), 300 samples, 60 per iteration: ~10 s on 2 cores.
TASK = {"context_low": [0.3, 1.5, 1.0], "context_high": [0.31, 1.51, 1.01]}
SCHEDULE = Schedule(initial=300, per_iteration=60, keep=300, iterations=30, eval_contexts=0)


def collision_rates(seed: int) -> np.ndarray:
    config = RunConfig(task="hole", learner="memory", task_options=TASK,
                       learner_options={"gamma_per_dim": 0.05, "entropy_reference": "previous",
                                        "entropy_target": "entropy", "epsilon": 1.0,
                                        "local_features": "linear"}, schedule=SCHEDULE, trials=1,
                       seed=seed, log_episodes=False, progress=False)
    return np.array([step.row["collided_mean"] for step in run_trial(config, 0)])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0])
def test_exploratory_collision_rate_falls_from_its_peak(seed: int) -> None:
    rates = collision_rates(seed)
    # the mean enters the hole first (collisions rise from ~3 %), then the contraction wins
    peak = np.convolve(rates[1:21], np.ones(3) / 3, mode="valid").max()
    assert rates[-6:].mean() < 0.7 * peak, rates
