"""The job's scalar objective (npss.experiment.objective) and the Optuna sweeper presets."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from conftest import TINY
from npss.experiment.config import RunConfig
from npss.experiment.objective import OBJECTIVES, check_objective, objective_value, write_objective
from npss.experiment.runner import run


@pytest.fixture(scope="module")
def quadratic_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    config = RunConfig(task="quadratic", learner="memory", schedule=TINY, trials=2,
                       progress=False)
    return run(config, tmp_path_factory.mktemp("run") / "run")


def test_objectives_equal_pandas_on_the_csv(quadratic_run: Path) -> None:
    df = pd.read_csv(quadratic_run / "iterations.csv")
    last = df[df.iteration == df.iteration.max()]
    expected = {
        "final_eval_return": last.eval_return.mean(),
        "final_return": last.mean_return.mean(),
        "mean_eval_return": df[df.iteration >= 1].groupby("trial").eval_return.mean().mean(),
        "final_eval_distance": last.eval_distance_mean.mean(),
    }
    for name, value in expected.items():
        got, trials = objective_value(quadratic_run, name)
        assert trials == 2
        np.testing.assert_allclose(got, value, rtol=1e-12, err_msg=name)


def test_the_objective_is_written_into_the_run_folder(quadratic_run: Path) -> None:
    value = write_objective(quadratic_run, "final_return")
    record = json.loads((quadratic_run / "objective.json").read_text())
    assert record == {"objective": "final_return", "value": value, "direction": "maximize",
                      "trials": 2}


def test_a_resumed_cli_run_writes_the_objective_its_command_chose(tmp_path: Path) -> None:
    """``npss-run resume=<folder>`` ends like a run: objective.json, with the objective of the
    run's own command, both after recomputing iterations and for a run already finished."""
    out = tmp_path / "run"
    command = [sys.executable, "-m", "npss.cli.run", "task=quadratic", "learner=memory",
               "schedule=smoke", "trials=1", "objective=final_return", f"hydra.run.dir={out}"]
    assert subprocess.run(command, capture_output=True, timeout=300).returncode == 0
    original = json.loads((out / "objective.json").read_text())
    assert original["objective"] == "final_return"
    resume = [sys.executable, "-m", "npss.cli.run", f"resume={out}", "progress=false"]
    for torn in (True, False):  # an interrupted last iteration, then a finished run
        (out / "objective.json").unlink()
        if torn:
            newest = out / "checkpoints" / "trial_000.npz"
            newest.write_bytes(newest.read_bytes()[:100])
        done = subprocess.run(resume, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        assert json.loads((out / "objective.json").read_text()) == original


def test_an_objective_that_cannot_be_written_is_one_line_after_a_complete_run(
    tmp_path: Path
) -> None:
    """A folder that cannot take objective.json (read-only, full; here its temporary name is
    taken by a folder) ends the run, or its resume, with one line that says the run is complete,
    exit 1, and no traceback."""
    out = tmp_path / "run"
    (out / "objective.json.tmp").mkdir(parents=True)
    args = ("task=quadratic", "learner=creps", "schedule=smoke", "trials=1", "progress=false")
    for result in (npss_run(*args, f"hydra.run.dir={out}", cwd=tmp_path),
                   npss_run(f"resume={out}", "progress=false", cwd=tmp_path)):
        assert result.returncode == 1, result.stderr
        assert "Traceback" not in result.stderr
        errors = [line for line in result.stderr.splitlines() if "error" in line]
        assert errors == [f"npss-run: error: the run is complete, but {out / 'objective.json'} "
                          "cannot be written: Is a directory"], result.stderr
    assert (out / "iterations.csv").exists() and not (out / "objective.json").exists()


def test_a_run_without_held_out_evaluation_says_why_its_objective_is_null(
    tmp_path: Path
) -> None:
    result = npss_run("task=quadratic", "learner=creps", "schedule=smoke", "trials=1",
                      "progress=false", "schedule.eval_contexts=0",
                      f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "no value (schedule.eval_contexts=0" in result.stderr
    assert json.loads((tmp_path / "run" / "objective.json").read_text())["value"] is None


def test_unknown_or_unavailable_objectives_are_refused() -> None:
    with pytest.raises(ValueError, match="objective must be one of"):
        check_objective("best", ("steps",))
    with pytest.raises(ValueError, match="needs the task detail 'distance'"):
        check_objective("final_eval_distance", ("steps",))
    check_objective("final_eval_success", ("steps", "distance", "success"))
    assert {o.direction for o in OBJECTIVES.values()} == {"maximize", "minimize"}


def npss_run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "npss.cli.run", *args], cwd=cwd, capture_output=True, text=True,
        env={**os.environ, "NPSS_RESULTS": str(cwd / "results")}, timeout=600)


def test_a_bad_objective_stops_the_cli_before_any_folder(tmp_path: Path) -> None:
    result = npss_run("task=cartpole", "objective=final_eval_distance", cwd=tmp_path)
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "objective=" in result.stderr
    assert not (tmp_path / "results").exists()


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_optuna_sweeper") is None,
                    reason="the optuna extra is not installed (pip install -e '.[optuna]')")
def test_the_tpe_preset_is_reproducible(tmp_path: Path) -> None:
    results = []
    for attempt in ("a", "b"):
        folder = tmp_path / attempt
        folder.mkdir()
        result = npss_run("-m", "hydra/sweeper=tpe", "hydra.sweeper.n_trials=3",
                          "learner=hybrid", "task=quadratic", "schedule=smoke", "trials=1",
                          "progress=false", f"hydra.sweep.dir={folder / 'sweep'}", cwd=folder)
        assert result.returncode == 0, result.stderr
        best = yaml.safe_load((folder / "sweep" / "optimization_results.yaml").read_text())
        jobs = sorted((folder / "sweep").glob("*/objective.json"))
        assert len(jobs) == 3
        values = [json.loads(p.read_text())["value"] for p in jobs]
        configs = [yaml.safe_load((p.parent / "config.yaml").read_text())["learner_options"]
                   for p in jobs]
        results.append((best, values, [(c["epsilon"], c["gamma_per_dim"], c["bandwidth"])
                                       for c in configs]))
        assert best["best_value"] == max(values)
    assert results[0] == results[1]  # same seed, same trials, same numbers


@pytest.mark.skipif(importlib.util.find_spec("hydra_plugins.hydra_optuna_sweeper") is None,
                    reason="the optuna extra is not installed (pip install -e '.[optuna]')")
@pytest.mark.parametrize(("args", "words"), [
    (["objective=final_eval_distance"], ("direction=maximize", "direction=minimize")),
    (["hydra.sweeper.direction=minimize"], ("final_eval_return", "direction=maximize")),
    (["hydra.sweeper.n_trials=0"], ("hydra.sweeper.n_trials", ">= 1")),
    (["schedule.eval_contexts=0"], ("eval_contexts=0", "objective=final_return")),
])
def test_a_sweeper_against_its_objective_is_one_line_before_any_folder(
    tmp_path: Path, args: list[str], words: tuple[str, ...]
) -> None:
    result = npss_run("-m", "hydra/sweeper=tpe", "learner=hybrid", "task=quadratic",
                      "schedule=smoke", *args, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and all(w in lines[0] for w in words), result.stderr
    assert not (tmp_path / "results").exists()
