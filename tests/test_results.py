"""The curated reproduction in results/: REPORT.md quotes its summaries faithfully."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

RESULTS = Path(__file__).resolve().parents[1] / "results"
TASKS = ("hole", "cartpole", "hole_toolbox")
FINAL_ITERATION = {"hole": 500, "cartpole": 100, "hole_toolbox": 500}
# Rounding differences between CPUs grow by a few ulps per iteration over the first three rows;
# a change of the algorithm or of a default moves them by far more (docs/ablations.md shows
# differences of 1e-3 and up).
REPRODUCE_RTOL = 1e-10


def _g(value: float, digits: int) -> str:
    return f"{value:.{digits}g}"


def _table_rows(report: str, heading: str, span: int = 12) -> dict[str, str]:
    """learner -> table row within ``span`` lines below ``heading`` in REPORT.md (header rows,
    whose first cell is "learner" or empty, left out)."""
    lines = report.split(heading, 1)[1].splitlines()
    rows = {line.split("|")[1].strip(): line for line in lines[:span] if line.startswith("| ")}
    return {label: row for label, row in rows.items() if label not in ("", "learner")}


def _median_mean(r: pd.Series, phase: str) -> str:
    return f"{_g(r[phase + '_median_s'], 3)} ({_g(r[phase + '_mean_s'], 3)})"


def _summary(task: str) -> pd.DataFrame:
    """results/<task>/summary.csv indexed by learner; skips the test if it is not checked out."""
    path = RESULTS / task / "summary.csv"
    if not path.exists():
        pytest.skip(f"{path} not in this checkout")
    return pd.read_csv(path).set_index("learner")


@pytest.mark.parametrize("task", TASKS)
def test_report_tables_quote_the_summary(task: str) -> None:
    summary = _summary(task)
    report = (RESULTS / "REPORT.md").read_text(encoding="utf-8")
    learning = _table_rows(report, f"### {task}: learning")
    times = _table_rows(report, f"### {task}: time per iteration")
    assert set(learning) == set(times) == set(summary.index)
    for learner, r in summary.iterrows():
        expected = [f"{_g(r.final_return_mean, 4)} ± {_g(r.final_return_std, 2)}",
                    f"| {_g(r.best_return, 4)} |",
                    f"{_g(r.final_eval_return_mean, 4)} ± {_g(r.final_eval_return_std, 2)}"]
        if task.startswith("hole"):
            expected += [f"| {_g(r.final_eval_distance_mean, 3)} |",
                         f"{100 * r.final_eval_success_mean:.3g} % / "
                         f"{100 * r.final_success_mean:.3g} %"]
        for cell in expected:
            assert cell in learning[learner], (task, learner, cell)
        for phase in ("t_weighting", "t_fitting", "t_ask", "t_tell", "t_iteration"):
            assert _median_mean(r, phase) in times[learner], (task, learner, phase)
        assert f"| {_g(r.wall_time_s, 5)} |" in times[learner]
        assert r.trials == 5 and r.incomplete_trials == 0 and math.isfinite(r.wall_time_s)
        assert r.final_iteration == FINAL_ITERATION[task]


def test_report_claims_tables_quote_the_summaries() -> None:
    """The tables of the paper's claims 2 (selection time), 3 (total time), 6 (success) and 7
    (HR-F and HR-T side by side) are the summaries' numbers too."""
    summaries = {task: _summary(task) for task in TASKS}
    report = (RESULTS / "REPORT.md").read_text(encoding="utf-8")
    names = {"hole": "hole", "cart-pole": "cartpole"}
    learners = {"eager": "eager", "memory": "memory", "hybrid": "hybrid", "C-REPS": "creps"}
    selection = _table_rows(report, "### 2. Parameter-selection time", 14)
    total = _table_rows(report, "### 3. Total time", 14)
    assert len(selection) == 6 and len(total) == 8
    for label, row in selection.items():
        task, learner = label.split()
        r = summaries[names[task]].loc[learners[learner]]
        assert row == f"| {label} | {_median_mean(r, 't_weighting')} | {_median_mean(r, 't_ask')} |"
    for label, row in total.items():
        task, learner = label.split()
        r = summaries[names[task]].loc[learners[learner]]
        assert row == (f"| {label} | {_median_mean(r, 't_tell')} | {_median_mean(r, 't_ask')} | "
                       f"{_median_mean(r, 't_iteration')} | {r.wall_time_s:.0f} |")
    success = _table_rows(report, "### 6. Success rate on hole reaching")
    assert set(success) == set(learners)
    for learner, key in learners.items():
        f, t = summaries["hole"].loc[key], summaries["hole_toolbox"].loc[key]
        cells = [f.final_eval_success_mean, f.final_success_mean, t.final_eval_success_mean,
                 t.final_success_mean]
        assert success[learner] == f"| {learner} | " + " | ".join(
            f"{100 * v:.3g} %" for v in cells) + " |"
    side = report.split("### 7. HR-F and HR-T side by side", 1)[1].split("\n## ", 1)[0]
    order = ("memory", "hybrid", "eager", "creps")
    for label, column, cell in (
            ("held-out distance [m], memory / hybrid / eager / C-REPS", "final_eval_distance_mean",
             lambda v: _g(v, 3)),
            ("exploratory collided", "final_collided_mean", lambda v: f"{100 * v:.3g}"),
            ("held-out collided", "final_eval_collided_mean", lambda v: f"{100 * v:.3g}"),
            ("time per iteration, median [s]", "t_iteration_median_s", lambda v: _g(v, 3))):
        unit = " %" if "collided" in label else ""
        parts = [" / ".join(cell(summaries[task].loc[k, column]) for k in order) + unit
                 for task in ("hole", "hole_toolbox")]
        assert f"| {label} | {parts[0]} | {parts[1]} |" in side, label


def test_report_quotes_the_speed_benchmark() -> None:
    """The floor table of REPORT.md is results/speed.csv (``benchmarks/speed.py --csv``)."""
    speed_path = RESULTS / "speed.csv"
    if not speed_path.exists():
        pytest.skip(f"{speed_path} not in this checkout")
    speed = pd.read_csv(speed_path)
    report = (RESULTS / "REPORT.md").read_text(encoding="utf-8")
    rows = _table_rows(report, "## Time per iteration against the arithmetic floor", span=30)
    assert set(rows) == set(speed.learner)
    for _, r in speed.iterrows():
        cells = [_g(r[key], 3) for key in ("tell_s", "ask_s", "selection_per_iteration_s",
                                            "iteration_s", "floor_s", "x_floor")]
        assert rows[r.learner] == f"| {r.learner} | " + " | ".join(cells) + f" | {r.counts} |"


@pytest.mark.slow
@pytest.mark.parametrize("learner", ["eager", "memory", "hybrid", "creps"])
@pytest.mark.parametrize("task", TASKS)
def test_curves_reproduce_the_first_iterations(task: str, learner: str) -> None:
    """A fresh trial 0 with the default configuration (what ``npss-run learner=L task=T
    trials=1 schedule.iterations=2`` runs) repeats the first iterations of the committed study
    in results/<task>/curves.csv (timings aside): number for number on the machine that ran the
    study, and to within ``REPRODUCE_RTOL`` on another CPU, where numpy's vectorised exp/sin/cos
    and OpenBLAS pick other kernels and the last bits of a sum differ (4e-16 relative measured
    on an AMD EPYC against the study's Intel Xeon)."""
    from npss.cli.run import compose_run_config
    from npss.experiment.config import register_schemas
    from npss.experiment.trial import run_trial

    register_schemas()
    curves_path = RESULTS / task / "curves.csv"
    if not curves_path.exists():
        pytest.skip(f"{curves_path} not in this checkout")
    curves = pd.read_csv(curves_path)
    committed = curves[(curves.learner == learner) & (curves.trial == 0)
                       & (curves.iteration <= 2)].reset_index(drop=True)
    assert len(committed) == 3, (task, learner)
    config = compose_run_config([f"learner={learner}", f"task={task}", "trials=1",
                                 "schedule.iterations=2"])
    config = dataclasses.replace(config, log_episodes=False, progress=False)
    rows = pd.DataFrame([step.row for step in run_trial(config, 0)])
    for column in committed.columns:
        if column.startswith("t_") or column in ("task", "learner", "run"):
            continue
        np.testing.assert_allclose(
            rows[column].to_numpy(dtype=float), committed[column].to_numpy(dtype=float),
            rtol=REPRODUCE_RTOL, atol=0.0,
            err_msg=f"{task}/{learner}: {column} differs from results/{task}/curves.csv; "
                    "rerun the study (results/README.md) if the change is intended")
