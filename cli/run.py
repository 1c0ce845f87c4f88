"""``npss-run``: the Hydra command line around :func:`npss.experiment.runner.run`.

Before Hydra creates any folder, every job of the command (one, or each combination of a
``-m`` sweep) is composed and validated; a bad key, type or value ends with one line on stderr
naming it, and exit code 2. ``resume=<run folder>`` continues an interrupted run in place;
``resume=auto`` (for re-running a sweep into the same ``hydra.sweep.dir``) continues each job
whose folder already holds a run and skips finished ones.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hydra.errors import CompactHydraException

from npss.cli.preflight import PreflightError, check_job_folder, check_sweeper_params, job_folder

EXIT_BAD_CONFIG = 2
EXIT_INTERRUPTED = 130
_INFO_FLAGS = ("--help", "-h", "--hydra-help", "--info", "-i", "--cfg", "-c",
               "--shell-completion", "-sc", "--version")


class ConfigError(ValueError):
    """A configuration problem, reported as one line."""


class JobFailed(CompactHydraException):
    """A failed job of a sweep: Hydra prints its message as one line (no traceback) after the
    sweep, and npss-run exits non-zero."""


def main() -> None:
    """Entry point of ``npss-run``."""
    from npss.experiment.config import register_schemas

    register_schemas()
    argv = sys.argv[1:]
    multirun = any(a in ("-m", "--multirun") for a in argv)
    overrides = [a for a in argv if not a.startswith("-")]
    flags = {a.split("=")[0] for a in argv}
    try:
        if flags & {"--cfg", "-c"}:  # print a config: validate it first, touch no folder
            if multirun:
                raise ConfigError("--cfg prints one job's config: leave out -m (--multirun)")
            for job in _expand([o for o in overrides if "=" in o or o.startswith("~")],
                               multirun=False):  # without the value of --cfg (job, hydra, all)
                compose_run_config(job)
        if flags & set(_INFO_FLAGS):
            _hydra_main()
            return
        resume_value = _resume_value(overrides)
        resume_dir = _resume_dir(resume_value)
        if resume_dir is not None:
            _resume(resume_dir, [o for o in overrides if not o.startswith("resume=")])
            return
        _check_results_variable()
        for num, job in enumerate(_expand(overrides, multirun=multirun)):
            config, cfg = compose_run_config(job, with_hydra=True)
            check_sweeper_params(cfg)
            folder = job_folder(cfg, num, multirun)
            if folder is not None:
                check_job_folder(folder, config, resume_value, multirun)
    except (ConfigError, PreflightError) as error:
        _fail(str(error), EXIT_BAD_CONFIG)
    _hydra_main()


def _check_results_variable() -> None:
    """An empty NPSS_RESULTS would put the results below the file system's root."""
    if "NPSS_RESULTS" in os.environ and not os.environ["NPSS_RESULTS"].strip():
        raise ConfigError("NPSS_RESULTS is set but empty: unset it (results go below ./results) "
                          "or set it to a folder")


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
                raise JobFailed("npss-run: a job of the sweep failed (see above), the others "
                                "went on; to finish the sweep, run the same command again with "
                                "resume=auto") from None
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


def _resume_value(overrides: list[str]) -> str | None:
    """The value of ``resume=`` (None if absent or null); more than one is refused."""
    values = [o.split("=", 1)[1].strip("'\"") for o in overrides if o.startswith("resume=")]
    if len(values) > 1:
        raise ConfigError(f"resume is given {len(values)} times; give it once")
    if any(o.lstrip("+~").split("=")[0] == "resume" and not o.startswith("resume=")
           for o in overrides):
        raise ConfigError("resume: give it as resume=<run folder> or resume=auto")
    return values[0] if values and values[0] not in ("", "null") else None


def _resume_dir(value: str | None) -> Path | None:
    """The run folder of ``resume=<folder>`` (None for no resume or resume=auto)."""
    if value is None or value == "auto":
        return None
    path = Path(value)
    if not (path / "config.yaml").exists():
        raise ConfigError(f"resume={value}: not an npss run folder (no config.yaml)")
    return path


#: What ``npss-run resume=<folder>`` may change (nothing else that affects results may).
RESUME_OPTIONS = ("jobs", "progress")


def _resume_options(overrides: list[str], stored: Any) -> dict[str, Any]:
    """``jobs`` and ``progress`` for a resume, from ``key=value`` overrides (or the stored run:
    its jobs, and progress on)."""
    options: dict[str, Any] = {"jobs": stored.jobs, "progress": True}
    for o in overrides:
        key, sep, value = o.partition("=")
        name = key.lstrip("+~")
        if name not in RESUME_OPTIONS:
            raise ConfigError(f"{key}: not used when resuming; only {', '.join(RESUME_OPTIONS)} "
                              "may be given")
        if not sep or key != name:
            raise ConfigError(f"{o}: give it as {name}=<value> when resuming")
        if name == "jobs":
            if not value.strip().isdigit() or int(value) < 1:
                raise ConfigError(f"jobs must be an integer >= 1, got {value!r}")
            options["jobs"] = int(value)
        else:
            if value.strip().lower() not in ("true", "false"):
                raise ConfigError(f"progress must be true or false, got {value!r}")
            options["progress"] = value.strip().lower() == "true"
    return options


def _resume(run_dir: Path, overrides: list[str]) -> None:
    """Continue ``run_dir``; overrides may only change keys that do not affect results
    (``RESUME_OPTIONS``); keys that do are accepted when they repeat the stored values."""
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
        new = _restated(run_dir, stored, result_keys)
    options = _resume_options([o for o in overrides if o not in result_keys], stored)
    try:
        new = RunConfig.from_dict({**new.as_dict(), **options})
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


def _restated(run_dir: Path, stored: Any, result_keys: list[str]) -> Any:
    """The config of the run's own command with ``result_keys`` applied: from the overrides
    Hydra recorded for it, or, for a run started from Python (no ``.hydra/``), from its stored
    config with plain ``key=value`` overrides applied."""
    recorded = run_dir / ".hydra" / "overrides.yaml"
    if recorded.exists():
        import yaml

        original = yaml.safe_load(recorded.read_text()) or []
        original = [o for o in original if not o.startswith("hydra")]
        return compose_run_config(original + result_keys)
    from omegaconf import OmegaConf

    from npss.experiment.config import RunConfig

    data = stored.as_dict()
    tree = OmegaConf.create({
        "task": {"name": data.pop("task"), **data.pop("task_options")},
        "learner": {"name": data.pop("learner"), **data.pop("learner_options")}, **data})
    missing = object()
    for o in result_keys:
        key, sep, value = o.partition("=")
        if not sep or key.startswith(("+", "~")) or "/" in key:
            raise ConfigError(f"cannot resume {run_dir} with {o}: give plain key=value settings")
        key = f"{key}.name" if key in ("task", "learner") else key
        if OmegaConf.select(tree, key, default=missing) is missing:
            raise ConfigError(f"cannot resume {run_dir} with {o}: {key} is not a key of its "
                              "config")
        OmegaConf.update(tree, key, _parsed(value), merge=False)
    data = OmegaConf.to_container(tree)
    task, learner = dict(data.pop("task")), dict(data.pop("learner"))
    try:
        return RunConfig.from_dict({**data, "task": task.pop("name"), "task_options": task,
                                    "learner": learner.pop("name"), "learner_options": learner})
    except (TypeError, ValueError) as error:
        raise ConfigError(str(error)) from None


def _parsed(value: str) -> Any:
    """A command-line value as YAML reads it (numbers, booleans, lists, strings)."""
    import yaml

    try:
        return yaml.safe_load(value)
    except yaml.YAMLError:
        return value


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


def compose_run_config(overrides: list[str], with_hydra: bool = False) -> Any:
    """Compose conf/ with ``overrides`` and build the validated RunConfig (ConfigError if not).
    With ``with_hydra``, the ``hydra`` overrides are composed (and so checked) too, and the
    result is (RunConfig, the composed config with its ``hydra`` node); otherwise they are left
    out and the result is the RunConfig."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from npss.experiment.config import from_hydra
    from npss.experiment.objective import check_objective
    from npss.registry import task_class

    if not with_hydra:
        overrides = [o for o in overrides if not o.lstrip("+~").startswith("hydra")]
    for o in overrides:
        if o.startswith("~") and not o[1:].startswith("hydra"):
            name = o[1:].split("=")[0]
            raise ConfigError(f"~{name}: removing a key is not supported; set it, e.g. "
                              f"{name}=<value>")
    GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module="npss.conf", version_base="1.3"):
            cfg = compose(config_name="config", overrides=overrides,
                          return_hydra_config=with_hydra)
        _check_booleans(cfg, overrides)
        config = from_hydra(_without_hydra(cfg) if with_hydra else cfg)
        check_objective(cfg.objective, task_class(config.task).detail_names)
        return (config, cfg) if with_hydra else config
    except (HydraException, OmegaConfBaseException) as error:
        raise ConfigError(_describe(error)) from None
    except (ValueError, TypeError) as error:
        raise ConfigError(str(error)) from None
    finally:
        GlobalHydra.instance().clear()


def _without_hydra(cfg: Any) -> Any:
    """A copy of a composed config without its ``hydra`` node (whose job fields, e.g. the
    ``hydra.job.num`` of a sweep's subdir, resolve only when Hydra runs)."""
    from omegaconf import open_dict

    copy = cfg.copy()
    with open_dict(copy):
        del copy["hydra"]
    return copy


def _check_booleans(cfg: Any, overrides: list[str]) -> None:
    """OmegaConf turns any number into a bool (``progress=2`` is true); a boolean key set on the
    command line must read true or false."""
    from omegaconf import OmegaConf
    from omegaconf.nodes import BooleanNode

    for o in overrides:
        key, sep, value = o.lstrip("+").partition("=")
        if not sep or key.startswith("hydra") or "/" in key:
            continue
        parent, _, leaf = key.rpartition(".")
        node = OmegaConf.select(cfg, parent) if parent else cfg
        node = node._get_node(leaf) if hasattr(node, "_get_node") else None
        if isinstance(node, BooleanNode) and value.strip().lower() not in ("true", "false"):
            raise ConfigError(f"{key} must be true or false, got {value!r}")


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
