"""``npss-run``: the Hydra command line around :func:`npss.experiment.runner.run`.

Before Hydra creates any folder, every job of the command (one, or each combination of a
``-m`` sweep) is composed and validated; a bad key, type or value ends with one line on stderr
naming it, and exit code 2. ``resume=<run folder>`` continues an interrupted run in place;
``resume=auto`` (for re-running a sweep into the same ``hydra.sweep.dir``) continues each job
whose folder already holds a run and skips finished ones.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

EXIT_BAD_CONFIG = 2
EXIT_INTERRUPTED = 130
_INFO_FLAGS = ("--help", "-h", "--hydra-help", "--info", "-i", "--cfg", "-c",
               "--shell-completion", "-sc", "--version")


class ConfigError(ValueError):
    """A configuration problem, reported as one line."""


def main() -> None:
    """Entry point of ``npss-run``."""
    from npss.experiment.config import register_schemas

    register_schemas()
    argv = sys.argv[1:]
    if any(a.split("=")[0] in _INFO_FLAGS for a in argv):
        _hydra_main()
        return
    overrides = [a for a in argv if not a.startswith("-")]
    try:
        resume_dir = _resume_dir(overrides)
        if resume_dir is not None:
            _resume(resume_dir, [o for o in overrides if not o.startswith("resume=")])
            return
        for job in _expand(overrides, multirun=any(a in ("-m", "--multirun") for a in argv)):
            compose_run_config(job)
    except ConfigError as error:
        _fail(str(error), EXIT_BAD_CONFIG)
    _hydra_main()


def _fail(message: str, code: int) -> None:
    print(f"npss-run: error: {message}", file=sys.stderr)
    sys.exit(code)


def _hydra_main() -> None:
    import hydra

    @hydra.main(version_base="1.3", config_path="pkg://npss.conf", config_name="config")
    def entry(cfg: Any) -> float:
        """One job; returns its objective (``objective=``) for a sweeper such as Optuna's."""
        from hydra.core.hydra_config import HydraConfig

        from npss.experiment.config import from_hydra
        from npss.experiment.objective import write_objective
        from npss.experiment.runner import RunError, resume, run
        from npss.experiment.trial import TaskFailure

        out_dir = Path(HydraConfig.get().runtime.output_dir)
        multirun = HydraConfig.get().mode.name == "MULTIRUN"
        config = from_hydra(cfg)
        try:
            with _reported(out_dir):
                if cfg.resume == "auto" and (out_dir / "config.yaml").exists():
                    resume(out_dir, config)  # a re-run sweep: finished jobs are skipped
                else:
                    run(config, out_dir)
        except (RunError, TaskFailure) as error:
            if multirun:  # the launcher reports the job; the sweep goes on
                overrides = " ".join(HydraConfig.get().overrides.task)
                print(f"npss-run: error in job [{overrides}]: {error}", file=sys.stderr)
                raise
            _fail(str(error), getattr(error, "exit_code", 1))
        return write_objective(out_dir, cfg.objective)

    entry()


@contextmanager
def _reported(out_dir: Path) -> Iterator[None]:
    """Ctrl-C (once: after saving; twice: at once) ends with the resume command, exit 130."""
    from npss.experiment.runner import RunInterrupted

    try:
        yield
    except KeyboardInterrupt:
        _fail(f"aborted; continue from the last checkpoint with: npss-run resume={out_dir}",
              EXIT_INTERRUPTED)
    except RunInterrupted as error:
        _fail(str(error), EXIT_INTERRUPTED)


def _resume_dir(overrides: list[str]) -> Path | None:
    for o in overrides:
        if o.startswith("resume="):
            value = o.split("=", 1)[1].strip("'\"")
            if value in ("", "null", "auto"):
                return None
            path = Path(value)
            if not (path / "config.yaml").exists():
                raise ConfigError(f"resume={value}: not an npss run folder (no config.yaml)")
            return path
    return None


def _resume(run_dir: Path, overrides: list[str]) -> None:
    """Continue ``run_dir``; overrides may only change keys that do not affect results."""
    from npss.experiment.config import NON_RESULT_KEYS, RunConfig
    from npss.experiment.runner import RunError, config_differences, load_config, resume
    from npss.experiment.trial import TaskFailure

    try:
        stored = load_config(run_dir)
    except RunError as error:
        _fail(str(error), getattr(error, "exit_code", 1))
    new = stored
    result_keys = [o for o in overrides if o.split("=")[0].lstrip("+~") not in NON_RESULT_KEYS]
    if result_keys:
        recorded = run_dir / ".hydra" / "overrides.yaml"
        if not recorded.exists():
            raise ConfigError(f"cannot resume {run_dir} with changed settings {result_keys}")
        import yaml

        original = yaml.safe_load(recorded.read_text()) or []
        original = [o for o in original if not o.startswith("hydra")]
        new = compose_run_config(original + result_keys)
    rest = {o.split("=")[0]: o.split("=", 1)[1] for o in overrides if o not in result_keys}
    try:
        new = RunConfig.from_dict({**new.as_dict(),
                                   "jobs": int(rest.get("jobs", stored.jobs)),
                                   "progress": rest.get("progress", "true").lower() == "true"})
    except ValueError as error:
        raise ConfigError(str(error)) from error
    differences = config_differences(stored, new)
    if differences:
        raise ConfigError(f"cannot resume {run_dir} with a changed config: {differences}")
    try:
        with _reported(run_dir):
            resume(run_dir, new)
    except (RunError, TaskFailure) as error:
        _fail(str(error), getattr(error, "exit_code", 1))


def _expand(overrides: list[str], multirun: bool) -> list[list[str]]:
    """Every job's override list, expanded by Hydra's own sweeper machinery (the cartesian
    product of the sweep overrides, in Hydra's order)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        parsed = OverridesParser.create().parse_overrides(overrides)
    except HydraException as error:
        raise ConfigError(_first_line(str(error))) from None
    sweeps = [o for o in parsed if o.is_sweep_override()]
    if sweeps and not multirun:
        raise ConfigError(f"{sweeps[0].input_line}: a sweep needs -m (--multirun)")
    return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]


def compose_run_config(overrides: list[str]) -> Any:
    """Compose conf/ with ``overrides`` and build the validated RunConfig (ConfigError if not)."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from npss.experiment.config import from_hydra
    from npss.experiment.objective import check_objective
    from npss.registry import task_class

    overrides = [o for o in overrides if not o.lstrip("+~").startswith("hydra")]
    GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module="npss.conf", version_base="1.3"):
            cfg = compose(config_name="config", overrides=overrides)
        config = from_hydra(cfg)
        check_objective(cfg.objective, task_class(config.task).detail_names)
        return config
    except (HydraException, OmegaConfBaseException) as error:
        raise ConfigError(_describe(error)) from None
    except (ValueError, TypeError) as error:
        raise ConfigError(str(error)) from None
    finally:
        GlobalHydra.instance().clear()


def _first_line(text: str) -> str:
    return text.strip().splitlines()[0] if text.strip() else text


def _describe(error: BaseException) -> str:
    """One line for a Hydra/OmegaConf composition error, from the exception's type and fields."""
    from hydra.errors import ConfigCompositionException, MissingConfigException
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException

    if isinstance(error, MissingConfigException) and error.options:
        group, _, name = (error.missing_cfg_file or "").rpartition("/")
        return (f"{group}={name}: no such {group or 'config'}; available: "
                f"{', '.join(sorted(error.options))}")
    cause = error
    if isinstance(error, ConfigCompositionException) and error.__cause__ is not None:
        cause = error.__cause__
    if isinstance(cause, OmegaConfBaseException):
        message = _first_line(cause.msg or type(cause).__name__)
        if isinstance(cause, ConfigKeyError | ConfigAttributeError):
            message += " (check the spelling; npss-run --cfg job lists every key)"
        return f"{cause.full_key}: {message}" if cause.full_key else message
    return _first_line(str(error)) or type(error).__name__


if __name__ == "__main__":
    main()
