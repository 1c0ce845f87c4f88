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


def _rollout_threads(monkeypatch: pytest.MonkeyPatch, thread_safe: bool) -> set[str]:
    """The names of the threads that rolled out held-out episodes (the quadratic task, 2
    threads), with the task's ``thread_safe_rollouts`` set as given."""
    from npss.tasks.quadratic import Quadratic

    names: set[str] = set()
    rollout = Quadratic.rollout

    def record(self, thetas, contexts, rng, **kwargs):
        if thetas.shape[0] == tiny_config().schedule.eval_contexts:
            names.add(threading.current_thread().name)
        return rollout(self, thetas, contexts, rng, **kwargs)

    monkeypatch.setattr(Quadratic, "rollout", record)
    monkeypatch.setattr(Quadratic, "thread_safe_rollouts", thread_safe)
    _rows(monkeypatch, 2, "memory")
    return names


def test_the_held_out_episodes_run_beside_only_for_a_thread_safe_task(
    monkeypatch: pytest.MonkeyPatch
) -> None:
    beside = _rollout_threads(monkeypatch, True)
    assert beside and all(name.startswith("npss-eval") for name in beside)
    serial = _rollout_threads(monkeypatch, False)
    assert serial and not any(name.startswith("npss-eval") for name in serial)


@pytest.mark.parametrize("thread_safe", [True, False])
def test_held_out_episodes_beside_or_after_give_the_same_numbers(
    monkeypatch: pytest.MonkeyPatch, thread_safe: bool
) -> None:
    from npss.tasks.quadratic import Quadratic

    monkeypatch.setattr(Quadratic, "thread_safe_rollouts", thread_safe)
    serial, beside = _rows(monkeypatch, 1, "hybrid"), _rows(monkeypatch, 2, "hybrid")
    for one, two in zip(serial, beside, strict=True):
        for key, value in one.items():
            if not key.startswith("t_"):
                np.testing.assert_equal(two[key], value, err_msg=key)


def test_every_built_in_task_allows_two_rollouts_at_once() -> None:
    import npss

    for name in ("hole", "hole_toolbox", "cartpole", "quadratic"):
        assert npss.make_task(name).thread_safe_rollouts, name
