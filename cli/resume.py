"""``npss-run resume=<run folder>``: the configuration a resume continues with.

A resume may change only what does not affect results (``RESUME_OPTIONS``). Settings that do
affect results may be restated on the command line when they repeat the stored values: they are
applied to the run's own command (the overrides Hydra recorded in ``.hydra/``) or, for a run
started from Python, to its stored config, and the result must equal the stored config.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from npss.cli.compose import ConfigError, boolean, compose_run_config, key_value

#: What a resume may change (nothing else that affects results may).
RESUME_OPTIONS = ("jobs", "progress")


def stored_objective(run_dir: Path) -> str:
    """The objective a resumed run writes to ``objective.json`` at its end: the one its own
    command chose (``objective=`` in Hydra's record of the overrides), else the default."""
    import yaml

    from npss.experiment.objective import DEFAULT_OBJECTIVE

    recorded = run_dir / ".hydra" / "overrides.yaml"
    if recorded.exists():
        for o in yaml.safe_load(recorded.read_text()) or []:
            prefix, key, value = key_value(str(o))
            if key == "objective" and not prefix and value:
                return value.strip("'\"")
    return DEFAULT_OBJECTIVE


def resume_config(run_dir: Path, overrides: list[str]) -> Any:
    """The RunConfig to continue ``run_dir`` with; a ConfigError if the folder cannot be
    resumed or ``overrides`` would change a result."""
    from npss.experiment.config import NON_RESULT_KEYS, RunConfig
    from npss.experiment.runner import RunError, config_differences, load_config

    try:
        stored = load_config(run_dir)
    except RunError as error:
        raise ConfigError(str(error), getattr(error, "exit_code", 1)) from None
    for o in overrides:
        prefix, key, _ = key_value(o)
        if key.split(".")[0] == "hydra" or key.startswith("hydra/"):
            raise ConfigError(f"{prefix}{key}: a run resumes in its own folder with its own "
                              f"settings; leave out hydra options when resuming {run_dir}")
    result_keys = [o for o in overrides if key_value(o)[1] not in NON_RESULT_KEYS]
    restated = _restated(run_dir, stored, result_keys) if result_keys else stored
    options = _options([o for o in overrides if o not in result_keys], stored)
    try:
        new = RunConfig.from_dict({**restated.as_dict(), **options})
    except ValueError as error:
        raise ConfigError(str(error)) from None
    differences = config_differences(stored, new)
    if differences:
        raise ConfigError(f"cannot resume {run_dir} with a changed config: {differences}")
    return new


def _options(overrides: list[str], stored: Any) -> dict[str, Any]:
    """``jobs`` and ``progress`` from ``key=value`` overrides (default: the stored run's jobs,
    and progress on)."""
    options: dict[str, Any] = {"jobs": stored.jobs, "progress": True}
    for o in overrides:
        prefix, key, value = key_value(o)
        if key not in RESUME_OPTIONS:
            raise ConfigError(f"{prefix}{key}: not used when resuming; only "
                              f"{', '.join(RESUME_OPTIONS)} may be given")
        if value is None or prefix:
            raise ConfigError(f"{o}: give it as {key}=<value> when resuming")
        if key == "jobs":
            if not value.strip().isdigit() or int(value) < 1:
                raise ConfigError(f"jobs must be an integer >= 1, got {value!r}")
            options["jobs"] = int(value)
        else:
            options["progress"] = boolean("progress", value)
    return options


def _restated(run_dir: Path, stored: Any, result_keys: list[str]) -> Any:
    recorded = run_dir / ".hydra" / "overrides.yaml"
    if recorded.exists():
        return _restated_command(recorded, result_keys)
    return _restated_config(run_dir, stored, result_keys)


def _restated_command(recorded: Path, result_keys: list[str]) -> Any:
    """The run's own command (Hydra's record of its overrides) with ``result_keys`` added."""
    import yaml

    original = yaml.safe_load(recorded.read_text()) or []
    return compose_run_config([o for o in original if not o.startswith("hydra")] + result_keys)


def _restated_config(run_dir: Path, stored: Any, result_keys: list[str]) -> Any:
    """A run started from Python (no ``.hydra/``): its stored config with plain ``key=value``
    settings applied."""
    import yaml
    from omegaconf import OmegaConf

    from npss.experiment.config import from_hydra, to_hydra_tree

    tree = OmegaConf.create(to_hydra_tree(stored))
    missing = object()
    for o in result_keys:
        prefix, key, value = key_value(o)
        if value is None or prefix or "/" in key:
            raise ConfigError(f"cannot resume {run_dir} with {o}: give plain key=value settings")
        key = f"{key}.name" if key in ("task", "learner") else key
        if OmegaConf.select(tree, key, default=missing) is missing:
            raise ConfigError(f"cannot resume {run_dir} with {o}: {key} is not a key of its "
                              "config")
        try:
            parsed = yaml.safe_load(value)  # numbers, booleans, lists and strings as Hydra reads
        except yaml.YAMLError:
            parsed = value
        OmegaConf.update(tree, key, parsed, merge=False)
    try:
        return from_hydra(tree)
    except (TypeError, ValueError) as error:
        raise ConfigError(str(error)) from None
