"""The held-out means on a second thread (``npss.experiment.trial``): the same numbers as one
after the other, the work really beside the episodes, and errors that reach the caller."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import npss.experiment.trial as trial_module
from conftest import tiny_config
from npss.experiment.trial import run_trial
from npss.numerics import available_threads


def _rows(monkeypatch: pytest.MonkeyPatch, threads: int, learner: str) -> list[dict]:
    monkeypatch.setattr(trial_module, "available_threads", lambda: threads)
    config = tiny_config(learner=learner, log_episodes=False)
    return [step.row for step in run_trial(config, 0)]


@pytest.mark.parametrize("learner", ["memory", "hybrid", "eager", "creps"])
def test_means_beside_the_episodes_give_the_numbers_of_one_thread(
    monkeypatch: pytest.MonkeyPatch, learner: str
) -> None:
    serial, beside = _rows(monkeypatch, 1, learner), _rows(monkeypatch, 2, learner)
    assert len(serial) == len(beside) and np.isfinite(serial[-1]["eval_return"])
    for one, two in zip(serial, beside, strict=True):
        for key, value in one.items():
            if not key.startswith("t_"):
                np.testing.assert_equal(two[key], value, err_msg=key)


def test_the_means_run_on_the_second_thread_only_when_there_is_one(
    monkeypatch: pytest.MonkeyPatch
) -> None:
    names: list[str] = []
    timed = trial_module._timed

    def record(function, *args):
        names.append(threading.current_thread().name)
        return timed(function, *args)

    monkeypatch.setattr(trial_module, "_timed", record)
    _rows(monkeypatch, 2, "memory")
    assert names and all(name.startswith("npss-eval") for name in names)
    names.clear()
    _rows(monkeypatch, 1, "memory")
    assert names and not any(name.startswith("npss-eval") for name in names)


def test_an_error_of_the_means_reaches_the_caller_and_the_blas_limit_is_restored(
    monkeypatch: pytest.MonkeyPatch
) -> None:
    before = available_threads()
    monkeypatch.setattr(trial_module, "available_threads", lambda: 2)
    from npss.learners.memory import MemoryLearner

    def broken(self, contexts):
        raise RuntimeError("no means today")

    monkeypatch.setattr(MemoryLearner, "predict_mean", broken)
    with pytest.raises(RuntimeError, match="no means today"):
        list(run_trial(tiny_config(log_episodes=False), 0))
    monkeypatch.undo()
    assert available_threads() == before
