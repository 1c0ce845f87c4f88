"""Hostile inputs: damaged checkpoints and logs (fuzzed), and extreme or non-finite config values.

Every case either gives a clear refusal (CheckpointError, ReportError, ValueError: one line) or
a correct result; never an unhandled exception, a wrong state, or code run from a file.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import tiny_config
from npss.experiment.checkpoint import CheckpointError, read_checkpoint
from npss.experiment.config import RunConfig, Schedule
from npss.experiment.runner import run
from npss.registry import LEARNERS, TASKS, learner_class, make_config, task_class
from npss.report import ReportError
from npss.report.load import read_run

FUZZ = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run(tiny_config(learner="eager"), tmp_path_factory.mktemp("hostile") / "run")


def damage(data: bytes, flips: list[tuple[int, int]], cut: int | None) -> bytes:
    out = bytearray(data)
    for position, mask in flips:
        out[position % len(out)] ^= mask
    return bytes(out[:cut] if cut is not None else out)


flips = st.lists(st.tuples(st.integers(0, 10**6), st.integers(1, 255)), max_size=4)
cuts = st.one_of(st.none(), st.integers(0, 10**5))


def same_state(a: dict, b: dict) -> bool:
    return (a["iteration"] == b["iteration"] and a["stats"] == b["stats"]
            and a["learner"] == b["learner"] and a["rngs"] == b["rngs"]
            and all(np.array_equal(a["memory"][k], b["memory"][k]) for k in a["memory"]))


@FUZZ
@given(flips=flips, cut=cuts)
def test_fuzzed_checkpoints_are_refused_or_load_the_true_state(
    finished: Path, tmp_path: Path, flips: list, cut: int | None
) -> None:
    config = tiny_config(learner="eager")
    path = finished / "checkpoints" / "trial_001.npz"
    original = read_checkpoint(path, 1, config)
    data = damage(path.read_bytes(), flips, cut)
    target = tmp_path / "trial_001.npz"
    target.write_bytes(data)
    try:
        state = read_checkpoint(target, 1, config)
    except CheckpointError as error:
        assert "\n" not in str(error)
        return
    assert same_state(state, original)  # only damage outside the content (zip metadata)


@FUZZ
@given(flips=flips, cut=cuts, which=st.sampled_from(["iterations.csv", "log.mcap",
                                                       "config.yaml"]))
def test_fuzzed_logs_are_reported_or_refused_in_one_line(
    finished: Path, tmp_path: Path, flips: list, cut: int | None, which: str
) -> None:
    folder = tmp_path / "run"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    for name in ("config.yaml", "iterations.csv", "log.mcap"):
        shutil.copy(finished / name, folder / name)
    if which == "log.mcap":
        (folder / "iterations.csv").unlink()  # the MCAP is read where the CSV is missing
    (folder / which).write_bytes(damage((folder / which).read_bytes(), flips, cut))
    try:
        loaded = read_run(folder)
    except ReportError as error:
        assert str(error)
        return
    numbers = loaded.rows[["trial", "iteration", "rollouts", "mean_return"]].to_numpy()
    assert np.isfinite(numbers).all()


# -- config values at the boundary ----------------------------------------------------------------
def float_fields(cls: type) -> list[str]:
    return [f.name for f in dataclasses.fields(cls)
            if isinstance(f.default, float) and not isinstance(f.default, bool)]


FLOAT_OPTIONS = sorted(
    {("task", name, key) for name in TASKS
     for key in float_fields(task_class(name).Config)}
    | {("learner", name, key) for name in LEARNERS for key in float_fields(
        learner_class(name).Config)})


@pytest.mark.parametrize(("what", "name", "key"), FLOAT_OPTIONS)
@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan])
def test_every_non_finite_option_is_refused_naming_it(
    what: str, name: str, key: str, value: float
) -> None:
    cls = (task_class if what == "task" else learner_class)(name).Config
    with pytest.raises(ValueError, match=f"^{what}.{key} must be finite, got"):
        make_config(cls, {key: value}, what)


extreme = st.one_of(
    st.sampled_from([math.inf, -math.inf, math.nan, 0.0, -0.0, 1e-300, -1e-300, 1e300, -1e300,
                     -1.0]),
    st.floats(allow_nan=True, allow_infinity=True, width=64))
SMOKE = Schedule(initial=12, per_iteration=6, keep=12, iterations=1, eval_contexts=2)
RUN_NUMBERS = itertools.count()
LEARNER_KEYS = {name: float_fields(learner_class(name).Config) for name in LEARNERS}


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_drawn_config_values_are_refused_up_front_or_run(tmp_path: Path, data: st.DataObject
                                                          ) -> None:
    learner = data.draw(st.sampled_from(sorted(LEARNER_KEYS)))
    key = data.draw(st.sampled_from(LEARNER_KEYS[learner]))
    value = data.draw(extreme)
    out = tmp_path / f"run-{next(RUN_NUMBERS)}"  # tmp_path is shared by the examples
    try:
        config = RunConfig(task="quadratic", learner=learner, learner_options={key: value},
                           schedule=SMOKE, trials=1, progress=False, on_bad_return="drop")
    except ValueError as error:
        assert "\n" not in str(error) and key in str(error)
        assert not out.exists()
        return
    assert math.isfinite(value)
    run(config, out)
    assert (out / "checkpoints" / "trial_000.npz").exists()
