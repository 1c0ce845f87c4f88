"""Every learner learns: on the quadratic task its mean return rises by a clear margin within a
few dozen iterations, for 3 seeds (no golden numbers; the margin is relative to the start)."""

from __future__ import annotations

import numpy as np
import pytest

from npss.experiment.config import RunConfig, Schedule
from npss.experiment.trial import run_trial

SCHEDULE = Schedule(initial=300, per_iteration=60, keep=300, iterations=25, eval_contexts=50)
# CECER lowers the entropy by at most gamma = gamma_per_dim * D nats per update, and the eager
# learner's exploration control by exactly gamma. The defaults (0.01-0.04 per dimension) are
# sized for the paper's 500 hole iterations; in 25 iterations they would keep most of the
# initial exploration noise (E||noise||^2 ~ 8 of the initial -15) by design. The test checks
# learning, so it lets the exploration shrink faster.
OPTIONS = {"memory": {"gamma_per_dim": 0.05}, "hybrid": {"gamma_per_dim": 0.05},
           "eager": {"gamma_per_dim": 0.02}}


def curve(learner: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    config = RunConfig(task="quadratic", learner=learner, schedule=SCHEDULE, trials=1, seed=seed,
                       learner_options=OPTIONS.get(learner, {}), log_episodes=False,
                       progress=False)
    rows = [step.row for step in run_trial(config, 0)]
    return (np.array([r["mean_return"] for r in rows]),
            np.array([r["eval_return"] for r in rows]))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("learner", ["eager", "memory", "hybrid", "creps"])
def test_mean_return_rises_by_a_clear_margin(learner: str, seed: int) -> None:
    returns, evaluated = curve(learner, seed)
    start, end = returns[0], returns[-3:].mean()
    # The initial distribution scores about -15; the optimum is 0. Close at least half the gap
    # for the exploratory returns and for the policy mean on the held-out contexts.
    assert end > 0.5 * start, (learner, seed, start, end)
    assert evaluated[-1] > 0.5 * evaluated[0], (learner, seed, evaluated[0], evaluated[-1])
