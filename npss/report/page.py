"""The text outputs of ``npss-report`` (docs/logs.md describes the logs it reads): ``summary.md``
(the summary table, formatted, with the definitions of its columns) and ``index.html`` (one
self-contained page: every PNG embedded as a base64 data URI, links to the PDFs, the same table and
notes).
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd

from npss.report.summary import DETAILS, FINAL_FRACTION

TITLE = "npss report"


def _number(value: float, digits: int = 4) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}g}"


def _rate(value: float) -> str:
    return f"{_number(100 * value, 3)} %" if math.isfinite(value) else "–"


def _pm(mean: float, std: float, trials: int) -> str:
    """mean ± std; with one trial there is no spread to show (not a spread of 0)."""
    if not math.isfinite(mean):
        return "–"
    return f"{_number(mean)} ± {_number(std, 2) if trials > 1 else '– (1 trial)'}"


def table_rows(summary: pd.DataFrame) -> tuple[list[str], list[list[str]]]:
    """Header and formatted cells of the summary table (one row per task x learner)."""
    header = ["task", "learner", "trials", "final return", "best return",
              f"rollouts to {FINAL_FRACTION:.0%}", "weighting [s/it]", "fitting [s/it]",
              "sampling [s/it]", "rollout [s/it]", "wall time [s]", "final eval return"]
    details = [(name, rate) for name, _, _, rate in DETAILS if name in summary]
    header += [title for name, _, title, _ in DETAILS if name in summary]
    rows = []
    for r in summary.itertuples(index=False):
        trials = f"{r.trials}" + (f" ({r.incomplete_trials} incomplete)"
                                  if r.incomplete_trials else "")
        cells = [r.task, r.learner, f"{trials} in {r.runs} run{'s' * (r.runs > 1)}",
                 _pm(r.final_return_mean, r.final_return_std, r.trials), _number(r.best_return),
                 _number(r.rollouts_to_95pct, 6),
                 *(_number(getattr(r, f"{p}_median_s"), 3)
                   for p in ("t_weighting", "t_fitting", "t_sampling", "t_rollout")),
                 _number(r.wall_time_s, 4),
                 _pm(r.final_eval_return_mean, r.final_eval_return_std, r.trials)]
        cells += [_rate(getattr(r, name)) if rate else _number(getattr(r, name), 3)
                  for name, rate in details]
        rows.append(cells)
    return header, rows


def notes(bands: Mapping[str, float], ddof: int) -> list[str]:
    """The definitions shown under the table."""
    band_text = ", ".join(f"{task}: ±{k:g} std" for task, k in bands.items())
    return [
        f"mean ± std over trials, std with numpy's convention ddof={ddof}; a trial is a "
        "(run folder, trial) pair, and runs of the same task x learner are pooled. "
        f"Figure bands: {band_text}.",
        "final return: the trials' mean_return (the average return of the iteration's new, "
        "exploratory episodes) at the last iteration reached (final_iteration in summary.csv); "
        "best return: the maximum over iterations of the trial-mean curve.",
        f"rollouts to {FINAL_FRACTION:.0%}: the first rollout count at which the trial-mean "
        f"curve closes {FINAL_FRACTION:.0%} of the gap between its first value m0 and its final "
        f"value mT, i.e. m >= m0 + {FINAL_FRACTION}(mT - m0) for a rising curve (<= for a "
        "falling one); this holds for negative returns too.",
        "[s/it]: median seconds per iteration over all trials and iterations >= 1 (iteration 0 "
        "is the initial batch); weighting and fitting are counted wherever they happen (tell "
        "or ask); wall time: the sum of t_iteration over all trials and iterations.",
        "final eval return: the held-out return of the policy mean at the last evaluated "
        "iteration; success and collision rates (hole reaching): the trial mean of "
        "success_mean / collided_mean at the final iteration and of eval_success_mean / "
        "eval_collided_mean at the last evaluated iteration; final eval distance: the policy "
        "mean's final tip-to-target distance, eval_distance_mean at that iteration.",
    ]


def markdown(summary: pd.DataFrame, bands: Mapping[str, float], ddof: int) -> str:
    """summary.md: the formatted table and its notes."""
    header, rows = table_rows(summary)
    lines = [f"# {TITLE}: summary", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cells) + " |" for cells in rows]
    lines += [""] + [f"- {note}" for note in notes(bands, ddof)]
    return "\n".join(lines) + "\n"


def _figure_html(png: Path) -> str:
    data = base64.b64encode(png.read_bytes()).decode("ascii")
    pdf = png.with_suffix(".pdf").name
    name = html.escape(png.name)
    return (f'<figure><img src="data:image/png;base64,{data}" alt="{name}">'
            f'<figcaption>{name} (<a href="{html.escape(pdf)}">PDF</a>)</figcaption></figure>')


def page(
    summary: pd.DataFrame, figures: Mapping[str, Sequence[Path]], bands: Mapping[str, float],
    ddof: int,
) -> str:
    """index.html: a section of figures per task, then the table and the notes."""
    header, rows = table_rows(summary)
    sections = []
    for task, paths in figures.items():
        pngs = [_figure_html(p) for p in paths if p.suffix == ".png"]
        sections.append(f"<h2>{html.escape(task)}</h2>\n" + "\n".join(pngs))
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "\n".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>"
                     for cells in rows)
    items = "\n".join(f"<li>{html.escape(n)}</li>" for n in notes(bands, ddof))
    style = ("body{font-family:sans-serif;margin:2em;max-width:90em}"
             "img{max-width:100%}figure{display:inline-block;margin:0 1em 1em 0}"
             "table{border-collapse:collapse}td,th{border:1px solid #999;padding:.2em .5em}"
             "td{text-align:right}td:nth-child(-n+2){text-align:left}")
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{TITLE}</title><style>{style}</style></head><body>\n<h1>{TITLE}</h1>\n"
            + "\n".join(sections)
            + f'\n<h2>summary</h2>\n<p><a href="summary.csv">summary.csv</a></p>\n'
            f"<table><thead><tr>{head}</tr></thead><tbody>\n{body}\n</tbody></table>\n"
            f"<ul>\n{items}\n</ul>\n</body></html>\n")


def write_pages(
    summary: pd.DataFrame, figures: Mapping[str, Sequence[Path]], bands: Mapping[str, float],
    ddof: int, out_dir: Path,
) -> list[Path]:
    """Write summary.md and index.html into ``out_dir``; returns their paths."""
    paths = [out_dir / "summary.md", out_dir / "index.html"]
    paths[0].write_text(markdown(summary, bands, ddof), encoding="utf-8")
    paths[1].write_text(page(summary, figures, bands, ddof), encoding="utf-8")
    return paths
