"""The scalar objective of a run, for hyperparameter sweepers (Hydra's Optuna sweeper, or any
script): one number computed from the run's ``iterations.csv`` after it finished.

| ``objective=``         | what (mean over the run's trials)                          | direction |
|------------------------|------------------------------------------------------------|-----------|
| ``final_eval_return``  | held-out return of the policy mean, last evaluated iteration | maximize |
| ``mean_eval_return``   | held-out return averaged over the evaluated iterations >= 1 | maximize  |
|                        | (the area under the held-out curve: rewards learning fast) |           |
| ``final_return``       | average exploratory return at the last iteration           | maximize  |
| ``final_eval_distance`` | held-out distance: hole reaching (tip, m), quadratic     | minimize  |
| ``final_eval_success`` | hole reaching: the policy mean's held-out success rate     | maximize  |

The default is ``final_eval_return``. The value and its direction are also written to the run
folder as ``objective.json`` (``{"objective", "value", "direction", "trials"}``), so that a
sweep's jobs can be compared later without recomputing anything.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from npss.experiment.runlog import CSV_NAME, read_iterations, write_atomic

OBJECTIVE_NAME = "objective.json"
DEFAULT_OBJECTIVE = "final_eval_return"


@dataclass(frozen=True)
class Objective:
    """How to read one scalar from the rows of a run: ``column`` of ``iterations.csv``, at the last
    (evaluated) iteration of each trial or averaged over the trial's iterations, then averaged
    over the trials; ``needs`` names the task detail it relies on (None: every task has it)."""

    column: str
    direction: str
    reduce: Callable[[np.ndarray, np.ndarray], float]
    needs: str | None = None


def _last(iterations: np.ndarray, values: np.ndarray) -> float:
    return float(values[np.argmax(iterations)])


def _mean_after_start(iterations: np.ndarray, values: np.ndarray) -> float:
    later = iterations >= 1
    return float(np.mean(values[later] if later.any() else values))


OBJECTIVES: dict[str, Objective] = {
    "final_eval_return": Objective("eval_return", "maximize", _last),
    "mean_eval_return": Objective("eval_return", "maximize", _mean_after_start),
    "final_return": Objective("mean_return", "maximize", _last),
    "final_eval_distance": Objective("eval_distance_mean", "minimize", _last, "distance"),
    "final_eval_success": Objective("eval_success_mean", "maximize", _last, "success"),
}


def check_objective(name: str, detail_names: tuple[str, ...]) -> None:
    """ValueError (one line, naming ``objective`` and the choices) unless ``name`` is a known
    objective that the task can provide."""
    if name not in OBJECTIVES:
        raise ValueError(f"objective must be one of {sorted(OBJECTIVES)}, got {name!r}")
    needs = OBJECTIVES[name].needs
    if needs is not None and needs not in detail_names:
        usable = sorted(k for k, o in OBJECTIVES.items() if o.needs in (None, *detail_names))
        raise ValueError(f"objective={name} needs the task detail {needs!r}, which this task "
                         f"does not log; choose one of {usable}")


def objective_value(out_dir: Path | str, name: str = DEFAULT_OBJECTIVE) -> tuple[float, int]:
    """(value, number of trials) of objective ``name`` for the finished run in ``out_dir``.
    A trial whose column holds no finite value is left out; NaN if no trial has one."""
    if name not in OBJECTIVES:
        raise ValueError(f"objective must be one of {sorted(OBJECTIVES)}, got {name!r}")
    objective = OBJECTIVES[name]
    per_trial: dict[str, list[tuple[int, float]]] = {}
    for row in read_iterations(Path(out_dir) / CSV_NAME):
        try:
            value = float(row.get(objective.column, "nan"))
            iteration = int(row["iteration"])
        except (TypeError, ValueError):
            continue
        if math.isfinite(value):
            per_trial.setdefault(row["trial"], []).append((iteration, value))
    values = []
    for points in per_trial.values():
        iterations, column = (np.array(x) for x in zip(*points, strict=True))
        values.append(objective.reduce(iterations, column))
    return (float(np.mean(values)) if values else math.nan), len(values)


def write_objective(out_dir: Path | str, name: str = DEFAULT_OBJECTIVE) -> float:
    """Compute objective ``name`` of the finished run in ``out_dir``, write ``objective.json``
    there atomically, and return the value."""
    value, trials = objective_value(out_dir, name)
    record = {"objective": name, "value": value if math.isfinite(value) else None,
              "direction": OBJECTIVES[name].direction, "trials": trials}
    write_atomic(Path(out_dir) / OBJECTIVE_NAME, json.dumps(record, indent=1) + "\n")
    return value


__all__ = ["DEFAULT_OBJECTIVE", "OBJECTIVES", "OBJECTIVE_NAME", "Objective", "check_objective",
           "objective_value", "write_objective"]
