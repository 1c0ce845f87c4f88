"""The curated reproduction in results/: REPORT.md quotes its summaries faithfully."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

RESULTS = Path(__file__).resolve().parents[1] / "results"
TASKS = ("hole", "cartpole")


def _g(value: float, digits: int) -> str:
    return f"{value:.{digits}g}"


def _table_rows(report: str, heading: str) -> dict[str, str]:
    """learner -> table row below ``heading`` in REPORT.md."""
    lines = report.split(heading, 1)[1].splitlines()
    rows = [line for line in lines[:12]
            if line.startswith("| ") and not line.startswith("| learner")]
    return {row.split("|")[1].strip(): row for row in rows}


@pytest.mark.parametrize("task", TASKS)
def test_report_tables_quote_the_summary(task: str) -> None:
    summary_path = RESULTS / task / "summary.csv"
    if not summary_path.exists():
        pytest.skip(f"{summary_path} not in this checkout")
    summary = pd.read_csv(summary_path).set_index("learner")
    report = (RESULTS / "REPORT.md").read_text(encoding="utf-8")
    learning = _table_rows(report, f"### {task}: learning")
    times = _table_rows(report, f"### {task}: time per iteration")
    assert set(learning) == set(times) == set(summary.index)
    for learner, r in summary.iterrows():
        expected = [f"{_g(r.final_return_mean, 4)} ± {_g(r.final_return_std, 2)}",
                    f"| {_g(r.best_return, 4)} |",
                    f"{_g(r.final_eval_return_mean, 4)} ± {_g(r.final_eval_return_std, 2)}"]
        if task == "hole":
            expected += [f"| {_g(r.final_eval_distance_mean, 3)} |",
                         f"{100 * r.final_eval_success_mean:.3g} % / "
                         f"{100 * r.final_success_mean:.3g} %"]
        for cell in expected:
            assert cell in learning[learner], (task, learner, cell)
        for phase in ("t_weighting", "t_fitting", "t_ask", "t_tell", "t_iteration"):
            cell = (f"{_g(r[phase + '_median_s'], 3)} ({_g(r[phase + '_mean_s'], 3)})")
            assert cell in times[learner], (task, learner, phase)
        assert f"| {_g(r.wall_time_s, 5)} |" in times[learner]
        assert r.trials == 5 and r.incomplete_trials == 0 and math.isfinite(r.wall_time_s)
        assert r.final_iteration == {"hole": 500, "cartpole": 100}[task]
