"""Summarise ablation run folders: one row per run, the numbers of docs/ablations.md.

    python benchmarks/ablation_summary.py RUN_FOLDER [RUN_FOLDER ...] [--markdown] [--last 10]

Per run (each an ``npss-run`` folder with ``iterations.csv``), averaged over its trials:

- ``collided``: exploratory collision rate, the mean of ``collided_mean`` over the last
  ``--last`` iterations;
- ``return0`` / ``return``: exploratory ``mean_return`` at iteration 0 (the initial distribution)
  and at the last iteration;
- ``eval_dist``, ``eval_succ``, ``eval_coll``: held-out ``eval_distance_mean``,
  ``eval_success_mean`` and ``eval_collided_mean`` of the policy mean at the last evaluation;
- ``drop``: the realised per-iteration drop of the proposals' entropy, the mean of
  ``-(entropy_mean[t] - entropy_mean[t-1])`` over the iterations from 3 on where CECER binds
  (``cecer_lambda_mean`` < 0.99; all iterations for a learner without CECER);
- ``gamma``: the bound gamma = gamma_per_dim * D (nats per iteration) of the run's config;
- ``aimed``: the mean of ``entropy_drop_mean - entropy_gap_mean`` (the drop the learner aimed
  for against its reference, averaged over the queries, gamma where CECER binds) over the same
  iterations, and ``ratio`` = drop / gamma;

Only the trials that reached the run's last iteration count (a stopped run reports the trials
it finished).
- ``t_med`` / ``t_mean``: median and mean ``t_iteration`` (s).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd

COLUMNS = ("run", "learner", "trials", "iters", "collided", "return0", "return", "eval_dist",
           "eval_succ", "eval_coll", "gamma", "drop", "aimed", "ratio", "t_med", "t_mean")


def _config(folder: Path) -> tuple[str, float]:
    """(learner name, gamma = gamma_per_dim * D) from the run's config.yaml."""
    import yaml

    path = folder / "config.yaml"
    if not path.exists():
        return "?", math.nan
    config = yaml.safe_load(path.read_text())
    options = config.get("learner_options", {})
    gamma = options.get("gamma_per_dim", math.nan)
    return config.get("learner", "?"), float(gamma)


def _last_valid(frame: pd.DataFrame, column: str) -> float:
    if column not in frame:
        return math.nan
    values = frame[column].dropna()
    return float(values.iloc[-1]) if len(values) else math.nan


def _entropy(trial: pd.DataFrame) -> tuple[float, float]:
    """(realised drop, aimed drop) per iteration over the binding iterations from 3 on."""
    if "entropy_mean" not in trial or trial["entropy_mean"].isna().all():
        return math.nan, math.nan
    frame = trial.sort_values("iteration")
    realised = -frame["entropy_mean"].diff()
    keep = frame["iteration"] >= 3
    if "cecer_lambda_mean" in frame:
        keep &= frame["cecer_lambda_mean"] < 0.99
    bound = frame["entropy_drop_mean"] if "entropy_drop_mean" in frame else realised * np.nan
    if "entropy_gap_mean" in frame:  # the "entropy" target adds the Jensen gap to the bound
        bound = bound - frame["entropy_gap_mean"].fillna(0.0)
    return float(realised[keep].mean()), float(bound[keep].mean())


def _param_dim(folder: Path) -> int:
    """D of the run's task (built from its config)."""
    from npss.experiment.runner import load_config
    from npss.tasks import make_task


    config = load_config(folder)
    return int(make_task(config.task, **config.task_options).param_dim)


def summarise(folder: Path, last: int) -> dict[str, object]:
    data = pd.read_csv(folder / "iterations.csv")
    last_iteration = data["iteration"].max()
    finished = data.groupby("trial")["iteration"].transform("max") == last_iteration
    data = data[finished]
    rows = []
    for _, trial in data.groupby("trial"):
        trial = trial.sort_values("iteration")
        drop, bound = _entropy(trial)
        rows.append({
            "iters": int(trial["iteration"].max()),
            "collided": float(trial["collided_mean"].iloc[-last:].mean())
            if "collided_mean" in trial else math.nan,
            "return0": float(trial["mean_return"].iloc[0]),
            "return": float(trial["mean_return"].iloc[-1]),
            "eval_dist": _last_valid(trial, "eval_distance_mean"),
            "eval_succ": _last_valid(trial, "eval_success_mean"),
            "eval_coll": _last_valid(trial, "eval_collided_mean"),
            "drop": drop, "aimed": bound,
        })
    per_trial = pd.DataFrame(rows)
    learner, gamma_per_dim = _config(folder)
    dim = _param_dim(folder)
    out: dict[str, object] = {"run": folder.name, "learner": learner,
                              "trials": len(rows), "iters": int(per_trial["iters"].min()),
                              "gamma": gamma_per_dim * dim}
    for key in ("collided", "return0", "return", "eval_dist", "eval_succ", "eval_coll", "drop",
                "aimed"):
        out[key] = float(per_trial[key].mean())
    out["ratio"] = out["drop"] / out["gamma"] if out["gamma"] else math.nan
    out["t_med"] = float(data["t_iteration"].median())
    out["t_mean"] = float(data["t_iteration"].mean())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--last", type=int, default=10)
    parser.add_argument("--markdown", action="store_true")
    args = parser.parse_args()
    table = pd.DataFrame([summarise(f, args.last) for f in args.folders
                          if (f / "iterations.csv").exists()], columns=list(COLUMNS))
    formats = {"collided": "{:.3f}", "return0": "{:.2f}", "return": "{:.2f}",
               "eval_dist": "{:.3f}", "eval_succ": "{:.2f}", "eval_coll": "{:.2f}",
               "gamma": "{:.2f}", "drop": "{:.3f}", "aimed": "{:.3f}", "ratio": "{:.2f}",
               "t_med": "{:.2f}", "t_mean": "{:.2f}"}
    for key, fmt in formats.items():
        table[key] = table[key].map(lambda v, f=fmt: "-" if pd.isna(v) else f.format(v))
    if args.markdown:
        print("| " + " | ".join(table.columns) + " |")
        print("|" + "---|" * len(table.columns))
        for row in table.itertuples(index=False):
            print("| " + " | ".join(str(v) for v in row) + " |")
    else:
        print(table.to_string(index=False))


if __name__ == "__main__":
    main()
