"""Checks of ``npss-run``'s output folders (and sweeper parameters) before Hydra starts.

Hydra writes ``.hydra/`` (and a sweep's ``multirun.yaml``) into a job's folder before the job
runs, so a command that npss would refuse must be refused before Hydra touches anything: a
folder that is a file or cannot be written, a run folder that already holds a run (without
``resume``), and a job of ``resume=auto`` whose stored run has a different configuration. The
folders are Hydra's own (``hydra.run.dir``, or ``hydra.sweep.dir`` / ``hydra.sweep.subdir`` per
job), resolved from the composed config of each job; a folder that depends on Hydra's runtime
(the time stamp of the default folders) names a new folder, and only its writability is checked.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any


class PreflightError(ValueError):
    """An output folder (or a sweeper parameter) that npss-run cannot use, reported as one
    line."""


def job_folder(cfg: Any, num: int, multirun: bool) -> Path | None:
    """The folder Hydra will give job ``num`` of a composed config (with ``hydra``), or None if
    it cannot be resolved before Hydra runs."""
    from omegaconf import OmegaConf, open_dict

    if multirun:
        with open_dict(cfg):
            cfg.hydra.job.num = num
        base = OmegaConf.select(cfg, "hydra.sweep.dir", throw_on_resolution_failure=False)
        sub = OmegaConf.select(cfg, "hydra.sweep.subdir", throw_on_resolution_failure=False)
        return Path(str(base)) / str(sub) if base and sub is not None else None
    folder = OmegaConf.select(cfg, "hydra.run.dir", throw_on_resolution_failure=False)
    return Path(str(folder)) if folder else None


#: Bytes the writability probe writes: about what Hydra's ``.hydra/`` files and the run's first
#: logs need before a run's own errors can be reported as one line (a full disk found later stops
#: the run with its resume command, ``npss.experiment.runner``).
PROBE_BYTES = 64 * 1024


def check_writable(folder: Path, key: str) -> None:
    """PreflightError unless ``folder`` exists as a folder or can be created and takes a file of
    ``PROBE_BYTES`` (probed with a temporary folder in its nearest existing parent, removed
    again)."""
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise PreflightError(f"{key}={folder}: {existing} is a file, not a folder")
    if existing == folder and not os.access(folder, os.W_OK | os.X_OK):
        raise PreflightError(f"{key}={folder}: the folder is not writable")
    try:
        probe = tempfile.TemporaryDirectory(dir=existing, prefix=".npss-probe-")
    except OSError as error:
        raise PreflightError(f"{key}={folder}: cannot create folders in {existing} "
                             f"({error.strerror or type(error).__name__})") from None
    try:
        with probe as name, open(Path(name) / "probe", "wb") as f:
            f.write(bytes(PROBE_BYTES))
    except OSError as error:
        raise PreflightError(f"{key}={folder}: cannot write files in {existing} "
                             f"({error.strerror or type(error).__name__})") from None


def check_job_folder(folder: Path, config: Any, resume: str | None, multirun: bool) -> None:
    """PreflightError if the job's run ``config`` cannot run in ``folder``: it holds a run and
    ``resume`` is not "auto", or it holds a run whose stored config differs (``resume=auto``)."""
    from npss.experiment.runner import (
        CONFIG_NAME,
        RunError,
        config_differences,
        holds_run,
        load_config,
    )

    key = "hydra.sweep.dir" if multirun else "hydra.run.dir"
    check_writable(folder, key)
    if resume == "auto":
        if not (folder / CONFIG_NAME).exists():
            return
        try:
            stored = load_config(folder)
        except RunError as error:
            raise PreflightError(str(error)) from None
        differences = config_differences(stored, config)
        if differences:
            raise PreflightError(f"resume=auto: {folder} holds a run with another config "
                                 f"({differences}); use a new {key}")
        return
    if holds_run(folder):
        if not (folder / CONFIG_NAME).exists():
            hint = "it has no config.yaml, so it cannot be continued; use a new folder"
        elif multirun:
            hint = "re-run the sweep with resume=auto to continue its jobs"
        else:
            hint = f"continue it with npss-run resume={folder}"
        raise PreflightError(f"{folder} already holds a run; {hint}")


def check_sweeper_params(cfg: Any) -> None:
    """PreflightError for a sweeper parameter (``hydra.sweeper.params``, e.g. of the
    tpe presets) that is not a key of the composed job config, an optimisation direction
    (``hydra.sweeper.direction``) against the objective's, or fewer than one sweeper trial."""
    from omegaconf import OmegaConf

    _check_optimisation(cfg)
    params = OmegaConf.select(cfg, "hydra.sweeper.params", throw_on_resolution_failure=False)
    if not params:
        return
    for key in params:
        if str(key).startswith("hydra"):
            continue
        if OmegaConf.select(cfg, str(key), default="<missing>") == "<missing>":
            raise PreflightError(f"hydra.sweeper.params: {key} is not a key of learner="
                                 f"{cfg.learner.name} task={cfg.task.name}; the sweeper would "
                                 "fail in its first job")


def _check_optimisation(cfg: Any) -> None:
    """An Optuna-style sweeper must optimise the job's ``objective`` the way it is meant
    (npss.experiment.objective), and run at least one trial."""
    from omegaconf import OmegaConf

    from npss.experiment.objective import OBJECTIVES

    direction = OmegaConf.select(cfg, "hydra.sweeper.direction", default=None,
                                 throw_on_resolution_failure=False)
    objective = OmegaConf.select(cfg, "objective", default=None)
    if isinstance(direction, str) and objective in OBJECTIVES:
        wanted = OBJECTIVES[objective].direction
        if direction.lower() != wanted:
            raise PreflightError(f"hydra.sweeper.direction={direction}, but objective="
                                 f"{objective} is to {wanted}: add hydra.sweeper.direction="
                                 f"{wanted}")
    if direction is not None and objective in OBJECTIVES and OBJECTIVES[
            objective].column.startswith("eval_") and cfg.schedule.eval_contexts == 0:
        raise PreflightError(f"objective={objective} reads the held-out evaluation, which "
                             "schedule.eval_contexts=0 turns off: the sweeper would get no "
                             "value; use objective=final_return or held-out contexts")
    n_trials = OmegaConf.select(cfg, "hydra.sweeper.n_trials", default=None,
                                throw_on_resolution_failure=False)
    if isinstance(n_trials, int) and n_trials < 1:
        raise PreflightError(f"hydra.sweeper.n_trials must be >= 1, got {n_trials}")
