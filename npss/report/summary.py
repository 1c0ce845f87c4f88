"""Summary statistics and curves of npss run logs: the numbers behind the figures and
``summary.csv`` (definitions: :mod:`npss.report`)."""


from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

#: ddof of the std over trials (numpy's convention) [default, see the module docstring].
DDOF = 0
#: The paper's band widths in std over trials: Fig. 3 (hole reaching, both reward variants) and
#: Fig. 4 (cart-pole).
PAPER_BANDS = {"hole": 4.0, "hole_toolbox": 4.0, "cartpole": 2.0}
#: Band width for tasks the paper does not have [default: the cart-pole value].
DEFAULT_BAND = 2.0
#: Fraction of the gap between the first and the final value for ``rollouts_to_95pct``.
FINAL_FRACTION = 0.95
#: Learners with a fixed colour (C0, C1, ...); others follow in alphabetical order.
LEARNER_ORDER = ("eager", "memory", "hybrid", "creps")
#: Timed phases with a ``<phase>_median_s`` summary column. weighting / fitting / sampling are
#: the algorithmic steps wherever they run; tell (the update after a rollout batch) and ask (the
#: per-query work for the new batch) split the same work by when it happens; eval is the
#: held-out evaluation, iteration the whole iteration.
PHASES = ("t_weighting", "t_fitting", "t_sampling", "t_rollout", "t_tell", "t_ask", "t_eval",
          "t_iteration")
#: Task-detail summaries, written where the logs have the column (hole reaching's success and
#: collision rates and final tip distance): (summary column, log column, page header, is a rate).
DETAILS = (
    ("final_success_mean", "success_mean", "final success", True),
    ("final_eval_success_mean", "eval_success_mean", "final eval success", True),
    ("final_collided_mean", "collided_mean", "final collided", True),
    ("final_eval_collided_mean", "eval_collided_mean", "final eval collided", True),
    ("final_eval_distance_mean", "eval_distance_mean", "final eval distance", False),
)


#: Columns of ``curves.csv`` besides task / learner / run: what identifies a row, then the
#: logged values (those a log does not have are left out).
CURVE_KEYS = ("seed", "trial", "iteration", "rollouts")
#: Decimals of the times (seconds) in ``curves.csv`` [default: microseconds keep the table small;
#: every other value is written exactly].
TIME_DECIMALS = 6
CURVE_VALUES = ("mean_return", "std_return", "eval_return", "collided_mean", "distance_mean",
                "success_mean", "eval_collided_mean", "eval_distance_mean", "eval_success_mean",
                *PHASES)


def curves_table(df: pd.DataFrame) -> pd.DataFrame:
    """``curves.csv``: one row per task x learner label x trial x iteration, with the columns of
    CURVE_KEYS and CURVE_VALUES that the logs have, as logged (float64, written with the
    shortest representation that reads back exactly; times rounded to TIME_DECIMALS); ``run``
    is the run folder relative to the folder all runs share (so the table holds no absolute
    path)."""
    folders = [Path(run) for run in df.run.unique()]
    root = Path(os.path.commonpath(folders)) if len(folders) > 1 else folders[0].parent
    keys = [c for c in CURVE_KEYS if c in df]
    values = [c for c in CURVE_VALUES if c in df and np.isfinite(df[c].to_numpy()).any()]
    table = df.assign(run=[Path(run).relative_to(root).as_posix() for run in df.run])
    table = table[["task", "learner", "label", "run", *keys, *values]]
    order = {label: i for i, label in enumerate(ordered_labels(df))}
    table = table.assign(_order=table.label.map(order)).sort_values(
        ["task", "_order", "run", "trial", "iteration"], kind="stable")
    table = table.drop(columns=["learner", "_order"]).rename(columns={"label": "learner"})
    for key in CURVE_KEYS:
        if key in table and np.isfinite(table[key].to_numpy()).all():
            table[key] = table[key].astype(np.int64)
    times = [c for c in PHASES if c in table]
    table[times] = table[times].round(TIME_DECIMALS)  # timings differ between runs anyway
    return table.reset_index(drop=True)


def band_for(task: str, band: float | None = None) -> float:
    """k of the mean +- k std band of ``task``: ``band`` if given, else the paper's value."""
    if band is not None:
        return float(band)
    return PAPER_BANDS.get(task, DEFAULT_BAND)


def learner_rank(learner: str, others: Sequence[str]) -> int:
    """Colour index of ``learner``: its place in LEARNER_ORDER, then among the sorted others."""
    if learner in LEARNER_ORDER:
        return LEARNER_ORDER.index(learner)
    return len(LEARNER_ORDER) + sorted(others).index(learner)


def ordered_labels(df: pd.DataFrame) -> list[str]:
    """The learner labels of ``df`` in the fixed order (by learner, then by label)."""
    pairs = df[["learner", "label"]].drop_duplicates()
    others = sorted(set(pairs.learner) - set(LEARNER_ORDER))
    keys = {row.label: (learner_rank(row.learner, others), row.label)
            for row in pairs.itertuples()}
    return sorted(keys, key=keys.__getitem__)


def learner_styles(df: pd.DataFrame) -> dict[str, tuple[str, str]]:
    """label -> (colour, line style): one colour per learner everywhere, line styles for the
    option variants of one learner."""
    pairs = df[["learner", "label"]].drop_duplicates()
    others = sorted(set(pairs.learner) - set(LEARNER_ORDER))
    styles, used = {}, {}
    for label in ordered_labels(df):
        learner = pairs.loc[pairs.label == label, "learner"].iloc[0]
        n = used[learner] = used.get(learner, -1) + 1
        styles[label] = (f"C{learner_rank(learner, others) % 10}", ("-", "--", ":", "-.")[n % 4])
    return styles


def curve(df: pd.DataFrame, column: str) -> pd.DataFrame:
    """Trial statistics of ``column`` per (label, iteration): rollouts (mean over trials), mean,
    std (ddof DDOF) and n, over the rows where ``column`` is finite."""
    rows = df[np.isfinite(df[column].to_numpy())]
    groups = rows.groupby(["label", "iteration"], sort=True)
    return pd.DataFrame({
        "rollouts": groups["rollouts"].mean(),
        "mean": groups[column].mean(),
        "std": groups[column].std(ddof=DDOF),
        "n": groups[column].size(),
    })


def log_curve(df: pd.DataFrame, column: str) -> pd.DataFrame:
    """Like :func:`curve`, over the logarithm of ``column`` (rows where it is finite and > 0):
    ``mean`` and ``std`` of log(column), for geometric means and bands on log axes."""
    values = df[column].to_numpy()
    with np.errstate(divide="ignore", invalid="ignore"):
        rows = df[np.isfinite(values) & (values > 0)].assign(_log=lambda d: np.log(d[column]))
    groups = rows.groupby(["label", "iteration"], sort=True)
    return pd.DataFrame({
        "rollouts": groups["rollouts"].mean(),
        "mean": groups["_log"].mean(),
        "std": groups["_log"].std(ddof=DDOF),
        "n": groups["_log"].size(),
    })


def rollouts_to_fraction(
    rollouts: np.ndarray, means: np.ndarray, fraction: float = FINAL_FRACTION
) -> float:
    """First rollout count (T,) at which the trial-mean curve (T,) closes ``fraction`` of the gap
    between its first and its final value: the first i with m_i >= m_0 + f (m_T - m_0) if the
    curve rises (m_T >= m_0), or m_i <= that threshold if it falls; signs of the returns do not
    matter. NaN for an empty curve.

    >>> rollouts_to_fraction(np.array([10., 20., 30.]), np.array([-100., -6., -5.]))
    20.0
    """
    if len(means) == 0:
        return math.nan
    threshold = means[0] + fraction * (means[-1] - means[0])
    reached = means >= threshold if means[-1] >= means[0] else means <= threshold
    return float(rollouts[np.argmax(reached)])


def _final_stats(group: pd.DataFrame, column: str) -> tuple[float, float, float]:
    """(iteration, mean, std) over trials of ``column`` at the last iteration where it is
    finite (NaNs if it never is)."""
    rows = group[np.isfinite(group[column].to_numpy())]
    if rows.empty:
        return math.nan, math.nan, math.nan
    last = rows[rows.iteration == rows.iteration.max()][column]
    return float(rows.iteration.max()), float(last.mean()), float(last.std(ddof=DDOF))


def summarize_group(group: pd.DataFrame, details: Sequence[str]) -> dict[str, float]:
    """The summary columns (module docstring) of one task x learner label."""
    last_iterations = group.groupby(["run", "trial"]).iteration.max()
    final_iteration = last_iterations.max()
    final = group[group.iteration == final_iteration]
    returns = curve(group, "mean_return")
    updates = group[group.iteration >= 1]
    _, eval_mean, eval_std = _final_stats(group, "eval_return")
    out = {
        "runs": group.run.nunique(),
        "trials": len(last_iterations),
        "incomplete_trials": int((last_iterations < final_iteration).sum()),
        "final_iteration": int(final_iteration),
        "final_rollouts": final.rollouts.mean(),
        "final_return_mean": final.mean_return.mean(),
        "final_return_std": final.mean_return.std(ddof=DDOF),
        "best_return": returns["mean"].max(),
        "rollouts_to_95pct": rollouts_to_fraction(returns["rollouts"].to_numpy(),
                                                  returns["mean"].to_numpy()),
        **{f"{phase}_median_s": updates[phase].median() for phase in PHASES},
        **{f"{phase}_mean_s": updates[phase].mean() for phase in PHASES},
        "wall_time_s": group.t_iteration.sum(min_count=1),
        "final_eval_return_mean": eval_mean,
        "final_eval_return_std": eval_std,
    }
    for name, column, _, _ in DETAILS:
        if name not in details:
            continue
        if column not in group:
            out[name] = math.nan
        elif column.startswith("eval_"):
            out[name] = _final_stats(group, column)[1]
        else:
            out[name] = final[column].mean()
    return out


def summarize(df: pd.DataFrame) -> pd.DataFrame:
    """One row per task x learner label (tasks sorted, learners in the fixed order)."""
    details = [name for name, column, _, _ in DETAILS
               if column in df and np.isfinite(df[column].to_numpy()).any()]
    records = []
    for task in sorted(df.task.unique()):
        rows = df[df.task == task]
        for label in ordered_labels(rows):
            group = rows[rows.label == label]
            records.append({"task": task, "learner": label, **summarize_group(group, details)})
    return pd.DataFrame.from_records(records)
