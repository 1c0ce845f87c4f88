"""Composing ``npss-run``'s configuration: the job overrides of a command (a sweep expanded as
Hydra expands it), each composed from conf/ into the validated RunConfig, and every composition
error turned into one line (``ConfigError``) naming the key."""

from __future__ import annotations

from typing import Any

EXIT_BAD_CONFIG = 2


class ConfigError(ValueError):
    """A problem reported as one line; ``exit_code`` 2 (a bad configuration) unless given."""

    def __init__(self, message: str, exit_code: int = EXIT_BAD_CONFIG) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def key_value(override: str) -> tuple[str, str, str | None]:
    """(prefix "+", "~" or "", key, value or None) of a command-line override."""
    prefix = override[0] if override[:1] in ("+", "~") else ""
    key, sep, value = override[len(prefix):].partition("=")
    return prefix, key, value if sep else None


def boolean(key: str, value: str) -> bool:
    """A command-line true/false (any case); anything else is a ConfigError naming ``key``."""
    if value.strip().lower() not in ("true", "false"):
        raise ConfigError(f"{key} must be true or false, got {value!r}")
    return value.strip().lower() == "true"


def expand(overrides: list[str], multirun: bool) -> list[list[str]]:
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
    from npss.registry import make_learner, make_task, task_class

    if not with_hydra:
        overrides = [o for o in overrides if not o.lstrip("+~").startswith("hydra")]
    for prefix, key, _ in map(key_value, overrides):
        if prefix == "~" and not key.startswith("hydra"):
            raise ConfigError(f"~{key}: removing a key is not supported; set it, e.g. "
                              f"{key}=<value>")
    GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module="npss.conf", version_base="1.3"):
            try:
                cfg = compose(config_name="config", overrides=overrides,
                              return_hydra_config=with_hydra)
            except (ValueError, TypeError) as error:  # e.g. an index into a list that is a word
                culprit = _culprit(compose, overrides, with_hydra)
                raise ConfigError(f"{culprit}: {error}" if culprit else str(error)) from None
        _check_booleans(cfg, overrides)
        config = from_hydra(_without_hydra(cfg) if with_hydra else cfg)
        check_objective(cfg.objective, task_class(config.task).detail_names)
        # Checks that need the task (e.g. one learner.bandwidth_scales value per context
        # dimension) run when the learner is built for it: cheap (milliseconds), and before
        # Hydra creates a run folder.
        make_learner(config.learner, make_task(config.task, **config.task_options),
                     **config.learner_options)
        return (config, cfg) if with_hydra else config
    except ConfigError:
        raise
    except (HydraException, OmegaConfBaseException) as error:
        raise ConfigError(_describe(error)) from None
    except (ValueError, TypeError) as error:
        raise ConfigError(str(error)) from None
    finally:
        GlobalHydra.instance().clear()


def _culprit(compose: Any, overrides: list[str], with_hydra: bool) -> str | None:
    """The override that makes ``compose`` raise a ValueError or TypeError (messages, e.g. from
    OmegaConf's list indexing, that name no key): each dotted override is composed alone with
    the top-level ones (the group choices such as ``task=hole``); None if none fails so."""
    top = [o for o in overrides if "." not in key_value(o)[1]]
    for override in overrides:
        if override in top:
            continue
        try:
            compose(config_name="config", overrides=[*top, override],
                    return_hydra_config=with_hydra)
        except (ValueError, TypeError):
            return override
        except Exception:  # noqa: BLE001, S112 - another error is not this one's culprit
            continue
    return None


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

    for _, key, value in map(key_value, overrides):
        if value is None or key.startswith("hydra") or "/" in key:
            continue
        parent, _, leaf = key.rpartition(".")
        node = OmegaConf.select(cfg, parent) if parent else cfg
        node = node._get_node(leaf) if hasattr(node, "_get_node") else None
        if isinstance(node, BooleanNode):
            boolean(key, value)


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
        if isinstance(cause, ConfigKeyError | ConfigAttributeError) and cause.full_key:
            return unknown_key(str(cause.full_key), getattr(cause, "parent_node", None))
        message = _first_line(cause.msg or type(cause).__name__)
        return f"{cause.full_key}: {message}" if cause.full_key else message
    return _first_line(str(error)) or type(error).__name__


#: Keys a misspelt key is never matched against: Hydra's own and a group's ``name``.
HIDDEN_KEYS = frozenset({"hydra", "name"})
#: A group with at most this many keys has them all listed when none is close to a misspelt key.
LISTED_KEYS = 16


def unknown_key(full_key: str, parent: Any) -> str:
    """One line for a key the schema does not have: the group it was looked for in (e.g.
    ``learner=memory``), the closest existing keys (difflib), or all of them when few and none is
    close, and where to see every key."""
    import difflib

    prefix, _, key = full_key.rpartition(".")
    keys = sorted(str(k) for k in parent if k not in HIDDEN_KEYS) if hasattr(parent, "keys") else []
    name = parent.get("name") if prefix and hasattr(parent, "get") else None
    where = f" for {prefix}={name}" if name else (f" in {prefix}" if prefix else "")

    def dotted(names: list[str]) -> list[str]:
        return [f"{prefix}.{k}" if prefix else k for k in names]

    close = difflib.get_close_matches(key, keys, n=3, cutoff=0.6)
    if close:
        hint = "; did you mean " + " or ".join(dotted(close)) + "?"
    elif keys and len(keys) <= LISTED_KEYS:
        hint = "; allowed: " + ", ".join(dotted(keys))
    else:
        hint = ""
    return f"{full_key}: no such key{where}{hint} (npss-run --cfg job lists every key)"
