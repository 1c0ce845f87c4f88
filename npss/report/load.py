"""Reading run logs for ``npss-report``: find the run folders, read their configuration and
iterations, and check that the runs of one task can be compared.

Only the logs are read (``config.yaml``, ``iterations.csv``, ``log.mcap``, formats in the
README, section "Logs"); no learner or task is imported.

- A *run folder* is any folder holding ``config.yaml``, ``iterations.csv`` or ``log.mcap``. A
  PATH may be a run folder or any folder below which run folders lie (a Hydra multirun folder,
  a results tree); hidden folders (Hydra's ``.hydra/``) and ``checkpoints/`` are skipped.
- The iterations come from ``iterations.csv`` (a partial last line and lines of another field
  count are dropped, with a warning), or from the ``/iterations`` topic of ``log.mcap`` where
  the CSV is missing or holds no finished row (a truncated MCAP gives its
  finished iterations). The configuration comes from ``config.yaml``, or from the MCAP metadata
  record ``config`` where it is missing.
- Runs of the same task x learner are pooled; a trial is identified by (run folder, trial). If
  the runs of one learner differ in their learner options, each variant gets its own label
  (e.g. ``hybrid epsilon=1.0``). Runs of one task must share the schedule and the task options
  (an option a run does not set is taken to be at its default, see :func:`check_comparable`).
- A truncated or unfinished log is reported as a warning; a folder without logs or without a
  single finished iteration, an unreadable config or mixed schedules raise ReportError.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from npss.experiment.runlog import CSV_NAME, MCAP_NAME, read_iterations, read_mcap

CONFIG_NAME = "config.yaml"
#: Columns every iterations log must have.
REQUIRED = ("trial", "iteration", "rollouts", "mean_return")
#: Columns the report uses where present (missing ones become NaN).
OPTIONAL = ("eval_return", "t_weighting", "t_fitting", "t_sampling", "t_rollout", "t_tell",
            "t_ask", "t_eval", "t_iteration")
#: Config keys that must agree between all runs of one task.
COMPARED = ("schedule", "task_options")
#: Options named at most in a learner label [default: keeps legends readable].
LABEL_KEYS = 3
_SKIPPED_DIRS = ("checkpoints",)


class ReportError(ValueError):
    """Logs that cannot be reported; the message names the folder (shown as one line)."""


@dataclass(frozen=True)
class Run:
    """One run folder: its configuration, its iteration rows and what was wrong with it."""

    folder: Path
    config: dict[str, Any]
    rows: pd.DataFrame
    source: str
    warnings: tuple[str, ...]


def find_run_folders(paths: Sequence[Path | str]) -> list[Path]:
    """Every run folder at or below ``paths`` (resolved, sorted per path, without repeats)."""
    found: dict[Path, None] = {}
    for path in map(Path, paths):
        if not path.is_dir():
            what = "not a folder (give the run folder)" if path.exists() else "no such folder"
            raise ReportError(f"{path}: {what}")
        below = []
        for root, dirs, files in os.walk(path):
            dirs[:] = sorted(d for d in dirs if not d.startswith(".") and d not in _SKIPPED_DIRS)
            if {CONFIG_NAME, CSV_NAME, MCAP_NAME} & set(files):
                below.append(Path(root).resolve())
        if not below:
            raise ReportError(f"{path}: no npss run logs ({CSV_NAME} or {MCAP_NAME}) in it or "
                              "below it")
        found.update(dict.fromkeys(sorted(below)))
    return list(found)


def read_run(folder: Path) -> Run:
    """The configuration and the finished iterations of one run folder."""
    csv_path, mcap_path = folder / CSV_NAME, folder / MCAP_NAME
    if not csv_path.exists() and not mcap_path.exists():
        raise ReportError(f"{folder}: no logs ({CSV_NAME} or {MCAP_NAME})")
    warnings: list[str] = []
    messages: dict[str, list[dict[str, Any]]] = {}
    metadata: dict[str, str] = {}
    rows = pd.DataFrame()
    if csv_path.exists():
        source = CSV_NAME
        try:
            with open(csv_path, "rb") as f:
                data = f.read()
            rows = pd.DataFrame(read_iterations(csv_path))
        except (OSError, UnicodeDecodeError, csv.Error) as error:
            raise ReportError(f"{folder}: cannot read {CSV_NAME}: {error}") from None
        partial = bool(data) and not data.endswith(b"\n")
        if partial and not rows.empty:
            warnings.append(f"{CSV_NAME} ends in a partial line (dropped)")
        malformed = max(data.count(b"\n") - 1 - len(rows), 0)  # complete lines after the header
        if malformed:
            warnings.append(f"{malformed} malformed line(s) of {CSV_NAME} dropped (a field "
                            "count other than the header's)")
        if rows.empty and mcap_path.exists():
            warnings.append(f"{CSV_NAME} holds no finished iteration; using {MCAP_NAME}")
    if rows.empty and (not csv_path.exists() or mcap_path.exists()):
        source = MCAP_NAME
        messages, metadata, complete = read_mcap(mcap_path)
        rows = pd.DataFrame(messages.get("/iterations", []))
        if not complete:
            warnings.append(f"{MCAP_NAME} is truncated; using its {len(rows)} finished "
                            "iterations")
    config = _read_config(folder, metadata)
    rows = _numeric_rows(folder, source, rows)
    trial_ids = config.get("trial_ids")
    count = len(trial_ids) if isinstance(trial_ids, list) and trial_ids else config["trials"]
    expected = count * (config["schedule"]["iterations"] + 1)
    if len(rows) < expected:
        warnings.append(f"{len(rows)} of {expected} iterations logged (the run was stopped or "
                        "is still running)")
    return Run(folder, config, rows, source, tuple(warnings))


def _read_config(folder: Path, metadata: dict[str, str]) -> dict[str, Any]:
    """The run configuration: config.yaml, else the MCAP metadata record ``config``."""
    path = folder / CONFIG_NAME
    if path.exists():
        text, where = _read_text(folder, path), CONFIG_NAME
    else:
        if not metadata and (folder / MCAP_NAME).exists():
            _, metadata, _ = read_mcap(folder / MCAP_NAME)
        text, where = metadata.get("yaml", ""), f"the config record of {MCAP_NAME}"
        if not text:
            raise ReportError(f"{folder}: no {CONFIG_NAME} and no config record in {MCAP_NAME}")
    try:
        config = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ReportError(f"{folder}: cannot parse {where}: {' '.join(str(error).split())}"
                          ) from None
    ok = (isinstance(config, dict) and isinstance(config.get("task"), str)
          and isinstance(config.get("learner"), str) and isinstance(config.get("schedule"), dict)
          and isinstance(config.get("trials"), int)
          and isinstance(config["schedule"].get("iterations"), int))
    if not ok:
        raise ReportError(f"{folder}: {where} is not an npss run configuration (needs task, "
                          "learner, trials and schedule.iterations)")
    return config


def _read_text(folder: Path, path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ReportError(f"{folder}: cannot read {path.name}: {error}") from None


def _numeric_rows(folder: Path, source: str, rows: pd.DataFrame) -> pd.DataFrame:
    """The rows as float64 columns (NaN for missing values), sorted by trial and iteration."""
    if rows.empty:
        raise ReportError(f"{folder}: {source} holds no finished iteration")
    missing = [c for c in REQUIRED if c not in rows.columns]
    if missing:
        raise ReportError(f"{folder}: {source} lacks the columns {', '.join(missing)}")
    numeric = rows.apply(lambda column: pd.to_numeric(column, errors="coerce")).astype("float64")
    bad = [c for c in REQUIRED if numeric[c].isna().any()]
    if bad:
        raise ReportError(f"{folder}: {source} has missing or non-numeric values in "
                          f"{', '.join(bad)}")
    infinite = [c for c in (*REQUIRED, *OPTIONAL)
                if c in numeric.columns and np.isinf(numeric[c].to_numpy()).any()]
    if infinite:
        raise ReportError(f"{folder}: {source} has infinite values in {', '.join(infinite)}")
    for column in OPTIONAL:
        if column not in numeric.columns:
            numeric[column] = float("nan")
    numeric = numeric.drop_duplicates(["trial", "iteration"], keep="last")
    return numeric.sort_values(["trial", "iteration"]).reset_index(drop=True)


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def check_comparable(runs: Iterable[Run]) -> None:
    """ReportError unless the runs of each task agree on every key of COMPARED that they set.

    ``npss-run`` writes every option to config.yaml, :func:`npss.experiment.runner.run` only the
    overrides of a hand-made RunConfig; a key one run lacks is taken to be at its default, which
    cannot be checked without importing the task (the report reads the logs only)."""
    known: dict[tuple[str, str, str], tuple[str, Path]] = {}
    for run in runs:
        task = run.config["task"]
        for section in COMPARED:
            for key, value in (run.config.get(section) or {}).items():
                first = known.setdefault((task, section, key), (_canonical(value), run.folder))
                if first[0] != _canonical(value):
                    raise ReportError(
                        f"{run.folder}: cannot be compared with {first[1]} (task {task}, "
                        f"different {section}: {key}={value!r} vs {json.loads(first[0])!r}); "
                        "report them separately")


def variant_labels(runs: Sequence[Run]) -> list[str]:
    """The learner label of each run: the name, plus the options whose values differ between
    runs of the same task x learner (``hybrid epsilon=1.0``), at most LABEL_KEYS of them.

    Unlike :func:`check_comparable`, an option a run does not set counts as its own value
    (``epsilon=default``): two runs are pooled only if they are known to be the same learner."""
    options: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for run in runs:
        key = (run.config["task"], run.config["learner"])
        options.setdefault(key, []).append(run.config.get("learner_options") or {})
    labels = []
    for run in runs:
        group = options[(run.config["task"], run.config["learner"])]
        keys = sorted({k for o in group for k in o})
        varying = [k for k in keys if len({_canonical(o.get(k, "default")) for o in group}) > 1]
        mine = run.config.get("learner_options") or {}
        shown = [f"{k}={mine.get(k, 'default')}" for k in varying[:LABEL_KEYS]]
        if len(varying) > LABEL_KEYS:
            shown.append(f"+{len(varying) - LABEL_KEYS} more")
        labels.append(" ".join([run.config["learner"], *shown]))
    return labels


def _repeated_trials(runs: Sequence[Run], labels: Sequence[str]
                     ) -> tuple[list[str], list[set[int]]]:
    """Trials that repeat a trial of another run (same configuration, seed and trial index:
    the same numbers, e.g. a folder passed twice, or a killed run next to its rerun): each is
    kept once, in the run that logged the most of its iterations, and left out elsewhere with a
    warning. Returns the warnings and, per run, the trials to leave out. Runs that split one
    study by ``trial_ids`` do not overlap."""
    owners: dict[tuple[str, str, Any, int], list[tuple[int, int]]] = {}
    for index, (run, label) in enumerate(zip(runs, labels, strict=True)):
        if "trial" not in run.rows:
            continue
        counts = run.rows["trial"].astype(int).value_counts()
        for trial, count in counts.items():
            key = (run.config["task"], label, run.config.get("seed"), int(trial))
            owners.setdefault(key, []).append((index, int(count)))
    left_out: list[set[int]] = [set() for _ in runs]
    warnings = []
    for (_, _, seed, trial), holders in owners.items():
        if len(holders) < 2:
            continue
        keep = max(holders, key=lambda h: h[1])[0]  # the first of the longest
        for index, _ in holders:
            if index != keep:
                left_out[index].add(trial)
                warnings.append(f"{runs[index].folder}: same configuration, seed {seed} and "
                                f"trial {trial} as {runs[keep].folder}; left out (the same "
                                "numbers would count twice)")
    return warnings, left_out


def load_runs(paths: Sequence[Path | str]) -> tuple[pd.DataFrame, list[str]]:
    """All finished iterations below ``paths`` as one tidy frame, and the warnings.

    Columns: ``run`` (folder), ``task``, ``learner``, ``label`` and the logged columns (float64).
    """
    runs = [read_run(folder) for folder in find_run_folders(paths)]
    check_comparable(runs)
    labels = variant_labels(runs)
    warnings = [f"{run.folder}: {'; '.join(run.warnings)}" for run in runs if run.warnings]
    repeated, left_out = _repeated_trials(runs, labels)
    warnings += repeated
    frames = [
        run.rows[~run.rows["trial"].astype(int).isin(skip)] if skip else run.rows
        for run, skip in zip(runs, left_out, strict=True)
    ]
    frames = [
        rows.assign(run=str(run.folder), task=run.config["task"],
                    learner=run.config["learner"], label=label)
        for rows, run, label in zip(frames, runs, labels, strict=True)
    ]
    return pd.concat(frames, ignore_index=True), warnings


__all__ = ["ReportError", "Run", "find_run_folders", "load_runs", "read_run"]
