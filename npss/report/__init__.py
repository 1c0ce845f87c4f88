"""``npss-report``: the paper's figures (Sec. V, Figs. 3 and 4) and a summary table, from run logs
only (reading: :mod:`npss.report.load`; the logs: docs/logs.md).

Written to the output folder, per task:

- ``returns.png``/``.pdf``: left, the average return of each iteration's exploratory episodes
  (``mean_return``) against the number of rollouts; right, the held-out return of the policy
  mean (``eval_return``). Both are the mean over trials with a band of mean +- k std over trials.
- ``selection_time.png``/``.pdf``: seconds per iteration in the weighting phase (``t_weighting``,
  the paper's "parameter selection"), log axis; ``total_time.png``/``.pdf``: weighting plus
  policy fitting (``t_weighting + t_fitting``), log axis; ``query_time.png``/``.pdf``: seconds
  per iteration in ``ask`` (``t_ask``: everything done per query context for the new batch, the
  other reading of "parameter selection"); all against the iteration, mean with the same band,
  iterations >= 1 (iteration 0 is the initial batch, without an update).
- ``details.png``/``.pdf``, where the logs have them (hole reaching): collision rates of the
  exploratory episodes and of the policy mean, the policy mean's final tip distance and its
  success rate, against rollouts.

- ``curves.csv``: the logged numbers behind the curves, one row per learner x trial x
  iteration (:func:`npss.report.summary.curves_table`): returns, held-out return, the task
  details, the per-phase times; a rerun of a trial's first iterations can be compared with it
  exactly.

With a single task the files have these plain names; with several tasks each name gets the task
as a suffix (``returns_hole.png``, ``returns_cartpole.png``, ``curves_hole.csv``). For all tasks
together: ``summary.csv``, ``summary.md`` and ``index.html`` (a self-contained page, see
:mod:`npss.report.page`).

Conventions (defaults not from the paper are marked):

- std over trials with numpy's ddof=0 (``DDOF``) [default: the logs' ``std_return`` also uses
  ddof 0, and a single trial gives a zero band instead of NaN];
- band k: 4 for ``hole`` and ``hole_toolbox`` and 2 for ``cartpole`` as in the paper,
  ``DEFAULT_BAND`` = 2 for other tasks [default: the cart-pole value]; ``--band K`` sets k for
  every task;
- a trial is a (run folder, trial) pair; curves average the trials present at each iteration.

Summary columns, per task x learner (``learner``: the label of
:func:`npss.report.load.variant_labels`): ``runs``, ``trials``, ``incomplete_trials`` (trials
that stop before ``final_iteration``, the last iteration any trial reached), ``final_rollouts``;
``final_return_mean``/``_std``: over the trials at ``final_iteration`` of their
``mean_return``; ``best_return``: the maximum over iterations of the trial-mean curve of
``mean_return``; ``rollouts_to_95pct``: see :func:`rollouts_to_fraction`;
``<phase>_median_s`` / ``<phase>_mean_s``: median / mean over all trials and iterations >= 1 (a
mean well above the median shows spikes); ``wall_time_s``: the sum of
``t_iteration`` over all rows; ``final_eval_return_mean``/``_std``: over the trials at the last
iteration with a held-out evaluation; where logged, ``final_success_mean`` (``success_mean`` at
``final_iteration``) and ``final_eval_success_mean`` (at the last evaluated iteration), and in
the same way ``final_collided_mean``, ``final_eval_collided_mean`` and
``final_eval_distance_mean`` (hole reaching: collision rates and the policy mean's final tip
distance in metres).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from npss.report import figures as report_figures
from npss.report import page as report_page
from npss.report.load import ReportError, load_runs
from npss.report.summary import (
    DDOF,
    band_for,
    curve,
    curves_table,
    learner_styles,
    ordered_labels,
    rollouts_to_fraction,
    summarize,
)


@dataclass(frozen=True)
class Report:
    """What :func:`write_report` produced: the folder, its files, and the warnings."""

    out_dir: Path
    files: tuple[Path, ...]
    warnings: tuple[str, ...]


def figure_stems(tasks: Sequence[str]) -> dict[str, str]:
    """task -> file-name suffix: '' for a single task, '_<task>' for several."""
    return {task: "" if len(tasks) == 1 else f"_{task}" for task in tasks}


def write_report(
    paths: Sequence[Path | str], out_dir: Path | str | None = None, band: float | None = None
) -> Report:
    """Read the logs below ``paths`` and write figures, summary and page to ``out_dir``
    (default ``<paths[0]>/report``)."""
    if isinstance(paths, str | Path):  # one folder, not a sequence of one-letter paths
        paths = [paths]
    if not paths:
        raise ReportError("no PATH given")
    if band is not None and not (math.isfinite(band) and band > 0):
        raise ReportError(f"--band must be a positive number, got {band}")
    df, warnings = load_runs(paths)
    out = Path(out_dir) if out_dir is not None else Path(paths[0]) / "report"
    stage: Path | None = None
    try:
        out.mkdir(parents=True, exist_ok=True)
        # Every file is written into a hidden folder inside ``out`` first and moved into place
        # only when all are written, so a report that fails (e.g. on a full disk) leaves the
        # previous one as it was, with no half-written file.
        stage = Path(tempfile.mkdtemp(dir=out, prefix=".npss-report-"))
        summary = summarize(df)
        styles = learner_styles(df)
        tasks = sorted(df.task.unique())
        figures: dict[str, list[Path]] = {}
        tables: list[Path] = []
        for task, suffix in figure_stems(tasks).items():
            k = band_for(task, band)
            figures[task] = report_figures.write_task_figures(
                df[df.task == task], task, k, DDOF, styles, stage, suffix)
            tables.append(stage / f"curves{suffix}.csv")
            curves_table(df[df.task == task]).to_csv(tables[-1], index=False)
        summary.to_csv(stage / "summary.csv", index=False)
        bands = {task: band_for(task, band) for task in tasks}
        pages = report_page.write_pages(summary, figures, bands, DDOF, stage)
        staged = [*(p for task in tasks for p in figures[task]), *tables, stage / "summary.csv",
                  *pages]
        for path in staged:
            os.replace(path, out / path.name)
    except OSError as error:
        raise ReportError(f"{out}: cannot write the report: {error}") from None
    finally:
        if stage is not None:
            shutil.rmtree(stage, ignore_errors=True)
    return Report(out, tuple(out / p.name for p in staged), tuple(warnings))


__all__ = ["Report", "ReportError", "band_for", "curve", "curves_table", "learner_styles",
           "load_runs", "ordered_labels", "rollouts_to_fraction", "summarize", "write_report"]
