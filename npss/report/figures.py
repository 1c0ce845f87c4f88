"""The figures of ``npss-report``: one function per panel of the paper's Figs. 3 and 4 (Sec. V;
): learning curves against rollouts, phase times per iteration on a log
axis, each the mean over trials with a band of mean +- k std over trials.

matplotlib is imported lazily with the Agg backend (no display needed, deterministic output).
On a log axis a band edge at or below zero cannot be drawn; lower edges are clipped to half the
smallest positive mean of the panel.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from npss.report.summary import curve, log_curve, ordered_labels

#: y-axis label per task (returns are sums of per-step rewards; their unit is the task's).
RETURN_LABELS = {
    "cartpole": "return [time steps balanced]",
    "hole": "return [-] (negative cost)",
}
DPI = 120
BAND_ALPHA = 0.25
#: Characters per line of the band caption of a one-panel figure (7 inches wide).
CAPTION_WIDTH = 80


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curves(
    ax: Any, curves: pd.DataFrame, x: str, band_k: float,
    styles: dict[str, tuple[str, str]], trials: dict[str, str], log_y: bool = False,
    limits: tuple[float, float] | None = None,
) -> None:
    """Draw each label's mean against column ``x`` with a band of mean +- band_k std; an empty
    frame gives a note instead of curves.

    With ``log_y`` the curves are :func:`npss.report.summary.log_curve` statistics: the line is
    the geometric mean over trials and the band exp(mean +- band_k std) of the log values, so it
    stays positive and symmetric on the log axis (a band of the raw values would reach below
    zero and fill the axis down to its floor). ``limits`` clips the band (rates: [0, 1])."""
    if curves.empty:
        ax.text(0.5, 0.5, "not in the logs", ha="center", va="center", transform=ax.transAxes)
        return
    for label in [lab for lab in styles if lab in curves.index.get_level_values("label")]:
        c = curves.loc[label].reset_index()
        color, linestyle = styles[label]
        spread = band_k * c["std"].fillna(0.0).to_numpy()
        centre = c["mean"].to_numpy()
        lower, upper = centre - spread, centre + spread
        if log_y:
            centre, lower, upper = np.exp(centre), np.exp(lower), np.exp(upper)
        if limits is not None:
            lower, upper = np.clip(lower, *limits), np.clip(upper, *limits)
        ax.plot(c[x].to_numpy(), centre, color=color, linestyle=linestyle,
                label=f"{label} ({trials[label]})")
        ax.fill_between(c[x].to_numpy(), lower, upper, color=color, alpha=BAND_ALPHA,
                        linewidth=0)
    if log_y:
        ax.set_yscale("log")
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize="small")


def _band_text(band_k: float, ddof: int, log_y: bool = False, rates: bool = False) -> str:
    convention = {0: "numpy ddof=0", 1: "pandas ddof=1"}.get(ddof, f"ddof={ddof}")
    text = f"band: mean ± {band_k:g} std over trials ({convention})"
    if log_y:
        text += "; log axes: geometric mean, band exp(mean ± k std) of the logs"
    if rates:
        text += "; rates clipped to [0, 1]"
    return text


def returns_figure(
    df: pd.DataFrame, task: str, band_k: float, ddof: int,
    styles: dict[str, tuple[str, str]], trials: dict[str, str],
) -> Any:
    """Fig. 3/4 left: average return of the exploratory episodes, and the held-out return of
    the policy mean, against the number of rollouts."""
    plt = _pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5))
    ylabel = RETURN_LABELS.get(task, "return [task units]")
    for ax, column, title in (
        (left, "mean_return", "average return of the exploratory episodes"),
        (right, "eval_return", "held-out return of the policy mean"),
    ):
        plot_curves(ax, curve(df, column), "rollouts", band_k, styles, trials)
        ax.set(title=title, xlabel="rollouts [episodes]", ylabel=ylabel)
    fig.suptitle(f"{task}: learning curves\n{_band_text(band_k, ddof)}")
    return fig


def time_figure(
    df: pd.DataFrame, task: str, columns: tuple[str, ...], title: str, band_k: float,
    ddof: int, styles: dict[str, tuple[str, str]], trials: dict[str, str],
) -> Any:
    """Fig. 3/4 centre and right: seconds per iteration in ``columns`` (summed), log axis,
    against the iteration (iterations >= 1)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    rows = df[df.iteration >= 1]
    rows = rows.assign(seconds=rows[list(columns)].sum(axis=1, min_count=len(columns)))
    plot_curves(ax, log_curve(rows, "seconds"), "iteration", band_k, styles, trials, log_y=True)
    caption = "\n".join(textwrap.wrap(_band_text(band_k, ddof, log_y=True), CAPTION_WIDTH))
    fig.suptitle(f"{task}: {title}")
    ax.set_title(caption, fontsize="small")
    ax.set(xlabel="iteration", ylabel="seconds per iteration (log scale)")
    return fig


#: Panels of the task-detail figure: (log column, title, log axis); drawn where logged.
DETAIL_PANELS = (
    ("collided_mean", "collision rate of the exploratory episodes", False),
    ("eval_collided_mean", "collision rate of the policy mean (held-out)", False),
    ("eval_distance_mean", "final distance of the policy mean to the target (held-out)", True),
    ("eval_success_mean", "success rate of the policy mean (held-out)", False),
)


def has_details(df: pd.DataFrame) -> bool:
    """Whether the logs have any of the DETAIL_PANELS columns (hole reaching has all; the
    quadratic task logs a distance)."""
    return any(column in df and np.isfinite(df[column].to_numpy()).any()
               for column, _, _ in DETAIL_PANELS)


def details_figure(
    df: pd.DataFrame, task: str, band_k: float, ddof: int,
    styles: dict[str, tuple[str, str]], trials: dict[str, str],
) -> Any:
    """Task details against rollouts: collision rates (exploratory and held-out), the held-out
    distance to the target (hole reaching: the tip's, in metres; log axis) and success rate.
    On hole reaching one collision costs 100 and a perfect reach ~0.003, so the return curves
    alone hide how close the policy gets. A column missing from the logs gives an empty
    panel."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    for ax, (column, title, log_y) in zip(axes.ravel(), DETAIL_PANELS, strict=True):
        statistics = log_curve if log_y else curve
        curves = statistics(df, column) if column in df else pd.DataFrame()
        plot_curves(ax, curves, "rollouts", band_k, styles, trials, log_y=log_y,
                    limits=None if log_y else (0.0, 1.0))
        ax.set(title=title, xlabel="rollouts [episodes]")
    fig.suptitle(f"{task}: task details\n{_band_text(band_k, ddof, log_y=True, rates=True)}")
    return fig


def save_figure(fig: Any, stem: Path) -> list[Path]:
    """Write ``stem``.png (DPI) and ``stem``.pdf (without a creation date, so that the same logs
    give the same files), close the figure; returns both paths."""
    plt = _pyplot()
    paths = [stem.with_name(stem.name + ".png"), stem.with_name(stem.name + ".pdf")]
    try:
        fig.tight_layout()  # once, not on every savefig as constrained layout would
        fig.savefig(paths[0], dpi=DPI)
        fig.savefig(paths[1], metadata={"CreationDate": None})  # the same bytes on a rerun
    finally:
        plt.close(fig)
    return paths


def trial_counts(df: pd.DataFrame) -> dict[str, str]:
    """The legend's trial count per label: "5 trials", "1 trial", or "2 trials, 1 ending
    early" when trials stop before the label's last iteration (a killed run: from there on the
    curve and its band rest on fewer trials)."""
    last = df.groupby(["label", "run", "trial"]).iteration.max()
    counts = {}
    for label, ends in last.groupby(level="label"):
        early = int((ends < ends.max()).sum())
        counts[label] = (f"{len(ends)} trial{'s' * (len(ends) != 1)}"
                         + (f", {early} ending early" if early else ""))
    return counts


def write_task_figures(
    df: pd.DataFrame, task: str, band_k: float, ddof: int,
    styles: dict[str, tuple[str, str]], out_dir: Path, suffix: str,
) -> list[Path]:
    """The figures of one task (file names ``<name><suffix>.png/.pdf``): returns,
    selection_time, total_time, query_time, and details where the logs have task details."""
    present = {label: styles[label] for label in ordered_labels(df)}
    trials = trial_counts(df)
    figures = {
        "returns": returns_figure(df, task, band_k, ddof, present, trials),
        "selection_time": time_figure(
            df, task, ("t_weighting",), "parameter selection (weighting) time", band_k, ddof,
            present, trials),
        "total_time": time_figure(
            df, task, ("t_weighting", "t_fitting"), "weighting + policy fitting time", band_k,
            ddof, present, trials),
        "query_time": time_figure(
            df, task, ("t_ask",), "per-query time (ask: parameters for the new contexts)",
            band_k, ddof, present, trials),
    }
    if has_details(df):
        figures["details"] = details_figure(df, task, band_k, ddof, present, trials)
    return [path for name, fig in figures.items()
            for path in save_figure(fig, out_dir / f"{name}{suffix}")]


__all__ = ["details_figure", "has_details", "plot_curves", "returns_figure", "save_figure",
           "time_figure", "write_task_figures"]
