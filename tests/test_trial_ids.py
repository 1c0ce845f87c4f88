"""trial_ids: a run of chosen trials draws the same numbers as those trials of the full run,
and npss-report pools such runs as one study (balanced learner x trial sweeps)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest

from conftest import tiny_config
from npss.experiment.runner import resume, run
from npss.report import write_report

TIMINGS = ("t_",)


def _numbers(path: Path) -> pd.DataFrame:
    df = pd.read_csv(path / "iterations.csv")
    return df[[c for c in df.columns if not c.startswith(TIMINGS)]]


def test_chosen_trials_equal_the_full_run_and_pool_in_the_report(tmp_path: Path) -> None:
    full = run(tiny_config(trials=3), tmp_path / "full")
    parts = [run(tiny_config(trials=3, trial_ids=[t]), tmp_path / f"sweep/part_{t}")
             for t in (2, 0, 1)]
    expected = _numbers(full)
    pooled = pd.concat([_numbers(p) for p in parts]).sort_values(["trial", "iteration"])
    pd.testing.assert_frame_equal(pooled.reset_index(drop=True), expected.reset_index(drop=True))
    report = write_report([tmp_path / "sweep"], tmp_path / "report")
    assert not report.warnings  # disjoint trials of one seed are no repetition
    summary = pd.read_csv(tmp_path / "report" / "summary.csv")
    assert summary.trials.tolist() == [3] and summary.runs.tolist() == [3]
    again = write_report([tmp_path / "full", tmp_path / "sweep"], tmp_path / "both")
    assert sum("left out" in w for w in again.warnings) == 3  # each trial counts once
    assert pd.read_csv(tmp_path / "both" / "summary.csv").trials.tolist() == [3]


def test_a_run_of_chosen_trials_resumes(tmp_path: Path) -> None:
    config = tiny_config(trials=4, trial_ids=[3, 1])
    out = run(config, tmp_path / "run")
    assert sorted(pd.read_csv(out / "iterations.csv").trial.unique()) == [1, 3]
    resume(out)  # finished: nothing to do, nothing changes
    assert sorted(p.name for p in (out / "checkpoints").glob("trial_*.npz")
                  if ".prev" not in p.name) == ["trial_001.npz", "trial_003.npz"]


@pytest.mark.parametrize("ids", [[], [4], [-1], [1, 1], [True]])
def test_bad_trial_ids_are_refused(ids: list) -> None:
    with pytest.raises(ValueError, match="trial_ids must be distinct integers"):
        replace(tiny_config(trials=4), trial_ids=ids)
