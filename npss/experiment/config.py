"""Experiment configuration: the typed ``RunConfig`` of :func:`npss.experiment.runner.run`, and its
Hydra schema.

The defaults of every learner and task live in their own ``Config`` dataclasses
(``npss.learners.*``, ``npss.tasks.*``); this module mirrors them as Hydra structured configs
(group ``schema/learner/<name>`` and ``schema/task/<name>``), so that the YAML files in
``conf/`` are validated against them: an unknown key or a wrong type is rejected by Hydra while
composing, an impossible value by the dataclass' ``__post_init__`` in :func:`from_hydra`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from typing import Any, Optional, get_type_hints

from npss.registry import LEARNERS, TASKS, learner_class, make_config, options_for_task, task_class

#: Keys that may differ between a run and its resumption: they do not change results.
NON_RESULT_KEYS = ("jobs", "progress", "resume", "objective")


@dataclass(frozen=True)
class Schedule:
    """Sample schedule (paper Sec. V): initial samples, samples per iteration, memory size."""

    initial: int = 300
    """Episodes drawn from the initial search distribution before the first update (n0)."""
    per_iteration: int = 60
    """New episodes per iteration (Q, the number of query contexts)."""
    keep: int = 300
    """Memory size n: the newest ``keep`` episodes form the FIFO sample memory."""
    iterations: int = 100
    """Policy updates after the initial batch."""
    eval_contexts: int = 100
    """Held-out test contexts on which the policy mean is evaluated (0 switches it off)."""
    eval_every: int = 1
    """Evaluate the policy mean on the held-out contexts every this many iterations."""

    @classmethod
    def paper(cls, task: str) -> Schedule:
        """The paper's schedule of ``task`` (the packaged ``schedule=paper_<task>``, which the
        command line selects with the task; ``Schedule()`` itself is the cart-pole sizes)."""
        from importlib.resources import files

        import yaml

        resource = files("npss.conf") / "schedule" / f"paper_{task}.yaml"
        if not resource.is_file():
            names = sorted(p.name[len("paper_"):-len(".yaml")]
                           for p in (files("npss.conf") / "schedule").iterdir()
                           if p.name.startswith("paper_"))
            raise ValueError(f"no paper schedule for task {task!r}; tasks with one: {names}")
        return cls(**yaml.safe_load(resource.read_text(encoding="utf-8")))

    def __post_init__(self) -> None:
        for key, low in (("initial", 2), ("per_iteration", 1), ("keep", 2), ("iterations", 0),
                         ("eval_contexts", 0), ("eval_every", 1)):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"schedule.{key} must be an integer >= {low}, got {value!r}")
        if self.keep < self.per_iteration:
            raise ValueError(
                f"schedule.keep must be >= schedule.per_iteration ({self.per_iteration}), "
                f"got {self.keep}"
            )


@dataclass(frozen=True)
class RunConfig:
    """Everything :func:`npss.experiment.runner.run` needs; built by :func:`from_hydra` or by
    hand."""

    task: str = "cartpole"
    """Task name, one of npss.tasks.TASKS."""
    learner: str = "hybrid"
    """Learner name, one of npss.learners.LEARNERS."""
    task_options: Mapping[str, Any] = field(default_factory=dict)
    """Overrides of the task's Config fields."""
    learner_options: Mapping[str, Any] = field(default_factory=dict)
    """Overrides of the learner's Config fields."""
    schedule: Schedule = field(default_factory=Schedule)
    """The sample schedule."""
    trials: int = 5
    """Independent trials; trial t uses the random streams SeedSequence(seed, spawn_key=(0, t))."""
    trial_ids: Optional[list[int]] = None
    """Run only these of the ``trials`` trials (null: all). Trial t draws from the same streams
    as in the full run, so a sweep over learner x trial_ids=[t] gives exactly the numbers of the
    full runs, split into balanced jobs; npss-report pools the runs as trials."""
    seed: int = 0
    """Base seed of every random stream of the run."""
    jobs: int = 1
    """Trials run in parallel worker processes (results are identical to jobs=1)."""
    log_episodes: bool = True
    """Write every episode's context, return and details to log.mcap (topic /episodes)."""
    checkpoint_every: int = 10
    """Write a resumable checkpoint every this many iterations (and at the end of a trial, and
    when Ctrl-C stops the run). Default 10 (measured): at hole reaching's scale a checkpoint holds
    the whole memory (3000 stored 30 x 30 covariances, 22 MB) and costs ~75 ms to write, hash and
    sync, a fifth of a memory-based iteration; every 10 iterations it costs ~8 ms per iteration,
    and a resume recomputes at most 9 iterations, with the same numbers."""
    on_bad_return: str = "stop"
    """What a NaN/inf return or a task exception does: "stop" the run, or "drop" the episode
    (counted in the column dropped_episodes)."""
    progress: bool = True
    """Show a progress bar (on a terminal; in a log file a line at most every 30 s)."""

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"task must be one of {sorted(TASKS)}, got {self.task!r}")
        if self.learner not in LEARNERS:
            raise ValueError(f"learner must be one of {sorted(LEARNERS)}, got {self.learner!r}")
        for key, low in (("trials", 1), ("seed", 0), ("jobs", 1), ("checkpoint_every", 1)):
            value = getattr(self, key)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(f"{key} must be an integer >= {low}, got {value!r}")
        if self.trial_ids is not None:
            ids = list(self.trial_ids)
            valid = all(isinstance(t, int) and not isinstance(t, bool) and 0 <= t < self.trials
                        for t in ids)
            if not ids or len(set(ids)) != len(ids) or not valid:
                raise ValueError(f"trial_ids must be distinct integers in [0, trials = "
                                 f"{self.trials}), got {self.trial_ids!r}")
        if self.on_bad_return not in ("stop", "drop"):
            raise ValueError(f"on_bad_return must be 'stop' or 'drop', got {self.on_bad_return!r}")
        if not isinstance(self.schedule, Schedule):
            raise ValueError("schedule must be an npss.experiment.config.Schedule")
        # Build both Configs once: their __post_init__ validates every option.
        make_config(task_class(self.task).Config, dict(self.task_options), "task")
        make_config(learner_class(self.learner).Config, self._learner_options(), "learner")

    def _learner_options(self) -> dict[str, Any]:
        """``learner_options`` over the learner's defaults for this task."""
        return options_for_task(self.learner, self.task, dict(self.learner_options))

    @property
    def trial_list(self) -> list[int]:
        """The trials this run executes, in order: ``trial_ids``, or all of ``range(trials)``."""
        return list(range(self.trials)) if self.trial_ids is None else list(self.trial_ids)

    def as_dict(self) -> dict[str, Any]:
        """A plain nested dict of lists and scalars (the content of config.yaml)."""
        out = dataclasses.asdict(self)
        out["task_options"] = _plain(dict(self.task_options))
        out["learner_options"] = _plain(dict(self.learner_options))
        return out

    def resolved(self) -> RunConfig:
        """The same configuration with every task and learner option spelled out (defaults
        included), so that a stored config.yaml says exactly what a run used."""
        task = make_config(task_class(self.task).Config, dict(self.task_options), "task")
        learner = make_config(learner_class(self.learner).Config, self._learner_options(),
                              "learner")
        return dataclasses.replace(
            self, task_options=_plain(dataclasses.asdict(task)),
            learner_options=_plain(dataclasses.asdict(learner)))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunConfig:
        data = dict(data)
        data["schedule"] = Schedule(**data.get("schedule", {}))
        return cls(**data)


def _plain(value: Any) -> Any:
    """Tuples become lists (recursively), so that YAML and comparisons see one spelling."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


# -- Hydra structured-config schemas ------------------------------------------------------------
def mutable_schema(
    cls: type, name: str, leading: list[tuple[str, Any, Any]], exclude: tuple[str, ...] = ()
) -> type:
    """A non-frozen dataclass with ``leading`` fields followed by ``cls``'s fields and defaults
    (type hints resolved; ``exclude`` left out), for OmegaConf."""
    hints = get_type_hints(cls)
    specs: list[tuple[str, Any, Any]] = list(leading)
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        if f.default is not dataclasses.MISSING:
            default = field(default=f.default)
        else:
            default = field(default_factory=f.default_factory)
        specs.append((f.name, hints[f.name], default))
    return dataclasses.make_dataclass(name, specs)


ScheduleSchema = mutable_schema(Schedule, "ScheduleSchema", [])


#: The composed configuration of npss-run (conf/config.yaml): RunConfig's top-level keys, with
#: the learner and task as config-group nodes, ``resume`` and ``objective`` (the value a job
#: returns to a sweeper, :mod:`npss.experiment.objective`) for the CLI.
RunSchema = mutable_schema(
    RunConfig, "RunSchema",
    [("learner", Any, field(default=None)), ("task", Any, field(default=None)),
     ("schedule", ScheduleSchema, field(default_factory=ScheduleSchema)),
     ("resume", Optional[str], field(default=None)),
     ("objective", str, field(default="final_eval_return"))],
    exclude=("task", "learner", "task_options", "learner_options", "schedule"),
)


def register_schemas() -> None:
    """Store the schemas in Hydra's ConfigStore (called by the CLI before composing)."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    store.store(name="npss_schema", node=RunSchema)
    conf = resources.files("npss.conf")
    for group, registry, get_class in (("task", TASKS, task_class),
                                       ("learner", LEARNERS, learner_class)):
        for name in registry:
            schema = mutable_schema(
                get_class(name).Config, f"{group}_{name}_schema",
                [("name", str, field(default=name))],
            )
            store.store(group=f"schema/{group}", name=name, node=schema)
            if not conf.joinpath(group, f"{name}.yaml").is_file():  # a plugin: no YAML needed
                store.store(group=group, name=name, node=schema)
    # The learners' task-specific defaults (Learner.task_defaults), one node per pair, chosen by
    # conf/config.yaml's "optional learner_task: ${learner}_${task}" after the learner's node.
    for name in LEARNERS:
        for task, values in learner_class(name).task_defaults.items():
            store.store(group="learner_task", name=f"{name}_{task}", node=dict(values),
                        package="learner")


def from_hydra(cfg: Any) -> RunConfig:
    """The typed RunConfig of a composed Hydra config (raises ValueError on impossible values)."""
    from omegaconf import OmegaConf

    data = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(data, dict)
    data.pop("hydra", None)
    data.pop("resume", None)
    data.pop("objective", None)
    task = dict(data.pop("task"))
    learner = dict(data.pop("learner"))
    allowed = {f.name for f in dataclasses.fields(RunConfig)} - {"task_options",
                                                                "learner_options"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        keys = ", ".join(sorted(allowed | {"resume", "objective"}))
        raise ValueError(f"unknown key {', '.join(unknown)}; allowed top-level keys: {keys}")
    return RunConfig(
        task=task.pop("name"),
        learner=learner.pop("name"),
        task_options=task,
        learner_options=learner,
        schedule=Schedule(**data.pop("schedule")),
        **data,
    )


def to_hydra_tree(config: RunConfig) -> dict[str, Any]:
    """The nesting of a composed Hydra config for ``config`` (the inverse of
    :func:`from_hydra`): ``task`` and ``learner`` are groups holding ``name`` and the options."""
    data = config.as_dict()
    return {"task": {"name": data.pop("task"), **data.pop("task_options")},
            "learner": {"name": data.pop("learner"), **data.pop("learner_options")}, **data}


__all__ = ["NON_RESULT_KEYS", "RunConfig", "RunSchema", "Schedule", "from_hydra",
           "register_schemas", "to_hydra_tree"]
