"""``npss-run``: the Hydra command line around :func:`npss.experiment.runner.run`.

Before Hydra creates any folder, every job of the command (one, or each combination of a
``-m`` sweep) is composed and validated (``npss.cli.compose``) and its output folder checked
(``npss.cli.preflight``); a bad key, type or value, or a folder npss cannot use, ends with one
line on stderr naming it, and exit code 2. ``resume=<run folder>`` continues an interrupted run
in place (``npss.cli.resume``); ``resume=auto`` (for re-running a sweep into the same
``hydra.sweep.dir``) continues each job whose folder already holds a run and skips finished ones.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

from hydra.errors import CompactHydraException

from npss.cli.compose import (
    EXIT_BAD_CONFIG,
    ConfigError,
    compose_run_config,
    expand,
    key_value,
)
from npss.cli.preflight import PreflightError, check_job_folder, check_sweeper_params, job_folder
from npss.cli.resume import resume_config, stored_objective

EXIT_INTERRUPTED = 130
_INFO_FLAGS = ("--help", "-h", "--hydra-help", "--info", "-i", "--cfg", "-c",
               "--shell-completion", "-sc", "--version")
#: Hydra's flags that take a value (the next word, unless written flag=value), and the optional
#: values of --info.
_VALUE_FLAGS = ("--cfg", "-c", "--package", "-p", "--config-path", "-cp", "--config-name",
                "-cn", "--config-dir", "-cd", "--experimental-rerun", "--shell-completion",
                "-sc")
_INFO_VALUES = ("all", "config", "defaults", "defaults-tree", "plugins", "searchpath")


class JobFailed(CompactHydraException):
    """A failed job of a sweep: Hydra prints its message as one line (no traceback) after the
    sweep, and npss-run exits non-zero."""


def main() -> None:
    """Entry point of ``npss-run``."""
    from npss.experiment.config import register_schemas

    register_schemas()
    flags, overrides = _split_argv(sys.argv[1:])
    multirun = bool(flags & {"-m", "--multirun"})
    run_dir = None
    try:
        if flags & set(_INFO_FLAGS):
            if flags & {"--cfg", "-c"}:  # print a config: validate it first, touch no folder
                _check_printed(overrides, multirun)
        else:
            resume_value = _resume_value(overrides)
            run_dir = _resume_dir(resume_value)
            if run_dir is not None:
                config = resume_config(run_dir, [o for o in overrides
                                                 if key_value(o)[1] != "resume"])
            else:
                _preflight(overrides, multirun, resume_value)
    except (ConfigError, PreflightError) as error:
        _fail(str(error), getattr(error, "exit_code", EXIT_BAD_CONFIG))
    if run_dir is not None:
        _resume_run(run_dir, config)
    else:
        _hydra_main()


def _split_argv(argv: list[str]) -> tuple[set[str], list[str]]:
    """(Hydra's flags, the overrides) of a command line; a flag's value is neither."""
    flags: set[str] = set()
    overrides: list[str] = []
    skip = False
    for word, following in zip(argv, [*argv[1:], None], strict=True):
        if skip:
            skip = False
        elif not word.startswith("-"):
            overrides.append(word)
        else:
            name, sep, _ = word.partition("=")
            flags.add(name)
            skip = not sep and (name in _VALUE_FLAGS or (
                name in ("--info", "-i") and following in _INFO_VALUES))
    return flags, overrides


def _check_printed(overrides: list[str], multirun: bool) -> None:
    """``--cfg`` prints one job's config: it must compose and validate like a run."""
    if multirun:
        raise ConfigError("--cfg prints one job's config: leave out -m (--multirun)")
    resume_value = _resume_value(overrides)
    if resume_value not in (None, "auto"):
        raise ConfigError(f"--cfg prints a new run's config; the run in {resume_value} "
                          f"continues with its own, {Path(resume_value) / 'config.yaml'}")
    for job in expand(overrides, multirun=False):
        compose_run_config(job)


def _preflight(overrides: list[str], multirun: bool, resume_value: str | None) -> None:
    """Compose and validate every job, and check the folder Hydra will give it."""
    _check_results_variable()
    if resume_value == "auto" and not multirun and not any(
            key_value(o)[1] == "hydra.run.dir" for o in overrides):
        raise ConfigError("resume=auto continues the jobs of a sweep run again (-m) or a run "
                          "in a given hydra.run.dir; to continue a run, give its folder: "
                          "npss-run resume=<run folder>")
    jobs = list(expand(overrides, multirun=multirun))
    common = set.intersection(*(set(job) for job in jobs)) if len(jobs) > 1 else set()
    for num, job in enumerate(jobs):
        try:
            config, cfg = compose_run_config(job, with_hydra=True)
        except ConfigError as error:
            if len(jobs) == 1:
                raise
            varying = " ".join(o for o in job if o not in common)  # what names this job
            raise ConfigError(f"job {num} [{varying}]: {error}",
                              getattr(error, "exit_code", EXIT_BAD_CONFIG)) from None
        check_sweeper_params(cfg)
        folder = job_folder(cfg, num, multirun)
        if folder is not None:
            check_job_folder(folder, config, resume_value, multirun)


def _check_results_variable() -> None:
    """An empty NPSS_RESULTS would put the results below the file system's root."""
    if "NPSS_RESULTS" in os.environ and not os.environ["NPSS_RESULTS"].strip():
        raise ConfigError("NPSS_RESULTS is set but empty: unset it (results go below ./results) "
                          "or set it to a folder")


def _fail(message: str, code: int) -> NoReturn:
    print(f"npss-run: error: {message}", file=sys.stderr)
    sys.exit(code)


def _hydra_main() -> None:
    import hydra

    @hydra.main(version_base="1.3", config_path="pkg://npss.conf", config_name="config")
    def entry(cfg: Any) -> float:
        """One job; returns its objective (``objective=``) for a sweeper such as Optuna's."""
        from hydra.core.hydra_config import HydraConfig

        from npss.experiment.config import from_hydra
        from npss.experiment.runner import CONFIG_NAME, RunError, resume, run
        from npss.experiment.trial import TaskFailure

        out_dir = Path(HydraConfig.get().runtime.output_dir)
        multirun = HydraConfig.get().mode.name == "MULTIRUN"
        config = from_hydra(cfg)
        try:
            with _reported(out_dir, sweep=multirun):
                if cfg.resume == "auto" and (out_dir / CONFIG_NAME).exists():
                    resume(out_dir, config)  # a re-run sweep: finished jobs are skipped
                else:
                    run(config, out_dir)
        except (RunError, TaskFailure) as error:
            if multirun:  # the launcher reports the job; the sweep goes on
                overrides = " ".join(HydraConfig.get().overrides.task)
                print(f"npss-run: error in job [{overrides}]: {error}", file=sys.stderr)
                raise JobFailed("npss-run: a job of the sweep failed (see above), the others "
                                "went on; to finish the sweep, run the same command again with "
                                "resume=auto") from None
            _fail(str(error), getattr(error, "exit_code", 1))
        value = _write_objective(out_dir, cfg.objective)
        if value != value:  # NaN: say why objective.json holds no value
            reason = (" (schedule.eval_contexts=0: no held-out evaluation)"
                      if cfg.schedule.eval_contexts == 0 else "")
            print(f"npss-run: note: objective {cfg.objective} has no value{reason}; "
                  f"{out_dir / 'objective.json'} records null", file=sys.stderr)
        return value

    entry()


@contextmanager
def _reported(out_dir: Path, sweep: bool = False) -> Iterator[None]:
    """Ctrl-C or SIGTERM (once: after saving; twice: at once) ends with the resume command,
    exit 130 (143 after SIGTERM); in a sweep, the command that finishes every job (its own
    resume would leave the others)."""
    from npss.experiment.runner import RunInterrupted

    hint = (f"to finish the sweep (this job, {out_dir.name}, from its last checkpoint, and the "
            "jobs not started), run the same command again with resume=auto" if sweep else
            f"continue from the last checkpoint with: npss-run resume={out_dir}")
    try:
        yield
    except KeyboardInterrupt:
        _fail(f"aborted; {hint}", EXIT_INTERRUPTED)
    except RunInterrupted as error:  # exit 130 after Ctrl-C, 143 after SIGTERM
        _fail(f"interrupted; every finished iteration is saved; {hint}" if sweep else str(error),
              error.exit_code)


def _resume_value(overrides: list[str]) -> str | None:
    """The value of ``resume=`` (None if absent or null); more than one is refused."""
    given = [(prefix, value) for prefix, key, value in map(key_value, overrides)
             if key == "resume"]
    if len(given) > 1:
        raise ConfigError(f"resume is given {len(given)} times; give it once")
    if any(prefix or value is None for prefix, value in given):
        raise ConfigError("resume: give it as resume=<run folder> or resume=auto")
    values = [value.strip("'\"") for _, value in given]
    return values[0] if values and values[0] not in ("", "null") else None


def _resume_dir(value: str | None) -> Path | None:
    """The run folder of ``resume=<folder>`` (None for no resume or resume=auto)."""
    from npss.experiment.runner import CONFIG_NAME

    if value is None or value == "auto":
        return None
    path = Path(value)
    if path.name == CONFIG_NAME and path.is_file():
        raise ConfigError(f"resume={value}: give the run folder, resume={path.parent}")
    if not (path / CONFIG_NAME).exists():
        raise ConfigError(f"resume={value}: not an npss run folder (no config.yaml)")
    return path


def _resume_run(run_dir: Path, config: Any) -> None:
    """Continue ``run_dir`` with the checked ``config``, then write its ``objective.json`` as
    a CLI run does at its end; run errors end as one line."""
    from npss.experiment.runner import RunError, resume
    from npss.experiment.trial import TaskFailure

    try:
        with _reported(run_dir):
            resume(run_dir, config)
    except (RunError, TaskFailure) as error:
        _fail(str(error), getattr(error, "exit_code", 1))
    _write_objective(run_dir, stored_objective(run_dir))


def _write_objective(out_dir: Path, name: str) -> float:
    """``objective.json`` of a finished run; a folder that cannot take it (read-only, full)
    ends as one line that says the run itself is complete."""
    from npss.experiment.objective import OBJECTIVE_NAME, write_objective

    try:
        return write_objective(out_dir, name)
    except OSError as error:
        _fail(f"the run is complete, but {out_dir / OBJECTIVE_NAME} cannot be written: "
              f"{error.strerror or error}", 1)


if __name__ == "__main__":
    main()
