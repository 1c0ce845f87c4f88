"""The one registry of npss's plugins: task and learner names, their classes, and their configs.

``TASKS`` and ``LEARNERS`` map a name to ``"module:Class"``; a module is imported only when its
class is needed, so ``import npss`` stays cheap. Other packages add tasks and learners without
editing npss through the entry-point groups ``npss.tasks`` and ``npss.learners``
(``name = "package.module:Class"``, see the README). Every task and learner is configured by a
frozen dataclass ``Config``; :func:`make_config` builds one from user options and names unknown
keys with the prefix the user typed (``task.`` or ``learner.``) and refuses values of the wrong
type and non-finite numbers (:func:`npss.validation.check_types`,
:func:`npss.validation.check_finite`) before the dataclass checks its ranges.
"""

from __future__ import annotations

import dataclasses
from importlib import import_module
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, Any

from npss.validation import check_finite, check_types

if TYPE_CHECKING:
    from npss.learners.base import Learner
    from npss.tasks.base import Task

#: task name -> "module:Class".
TASKS: dict[str, str] = {
    "hole": "npss.tasks.hole_reaching:HoleReaching",
    "hole_toolbox": "npss.tasks.hole_toolbox:HoleReachingToolbox",
    "cartpole": "npss.tasks.cartpole:CartPole",
    "quadratic": "npss.tasks.quadratic:Quadratic",
}

#: learner name -> "module:Class".
LEARNERS: dict[str, str] = {
    "eager": "npss.learners.eager:EagerLearner",
    "memory": "npss.learners.memory:MemoryLearner",
    "hybrid": "npss.learners.hybrid:HybridLearner",
    "creps": "npss.learners.creps:CREPSLearner",
}


def load_plugins(registry: dict[str, str], group: str) -> None:
    """Add the entry points of ``group`` (installed packages) to ``registry``; built-in names
    win over a plugin of the same name."""
    for point in entry_points(group=group):
        registry.setdefault(point.name, point.value)


load_plugins(TASKS, "npss.tasks")
load_plugins(LEARNERS, "npss.learners")


def _load(registry: dict[str, str], name: str, what: str) -> Any:
    if name not in registry:
        raise ValueError(f"unknown {what} {name!r}; choose one of {sorted(registry)}")
    module, cls = registry[name].split(":")
    return getattr(import_module(module), cls)


def task_class(name: str) -> type[Task]:
    """The Task subclass registered under ``name``, or a ValueError naming the choices."""
    return _load(TASKS, name, "task")


def learner_class(name: str) -> type[Learner]:
    """The Learner subclass registered under ``name``, or a ValueError naming the choices."""
    return _load(LEARNERS, name, "learner")


def make_config(cls: type, overrides: dict[str, Any], what: str) -> Any:
    """``cls(**overrides)`` for a config dataclass, with unknown keys named in a ValueError
    (``what`` is the key prefix users see, "task" or "learner")."""
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        names = ", ".join(f"{what}.{key}" for key in unknown)
        raise ValueError(f"unknown option {names}; allowed: {', '.join(sorted(fields))}")
    check_types(cls, overrides, what)
    check_finite(overrides, what)
    return cls(**overrides)


def options_for_task(name: str, task: str, overrides: dict[str, Any]) -> dict[str, Any]:
    """The options of learner ``name`` on task ``task``: its ``task_defaults`` for that task,
    then ``overrides`` (the user's options win)."""
    return {**learner_class(name).task_defaults.get(task, {}), **overrides}


def make_task(name: str, **overrides: Any) -> Task:
    """Build the task ``name`` (e.g. "hole", "cartpole", "quadratic") with config overrides."""
    cls = task_class(name)
    return cls(make_config(cls.Config, overrides, "task"))


def make_learner(name: str, task: Task, **overrides: Any) -> Learner:
    """Build learner ``name`` ("eager", "memory", "hybrid", "creps") for ``task``, with the
    learner's defaults for that task (``Learner.task_defaults``) under ``overrides``."""
    cls = learner_class(name)
    if not hasattr(task, "param_dim") or not hasattr(task, "context_dim"):
        raise TypeError(f"make_learner needs a task object, e.g. npss.make_task({task!r}), "
                        f"got {task!r}")
    options = options_for_task(name, getattr(task, "name", ""), overrides)
    return cls(task, make_config(cls.Config, options, "learner"))


__all__ = ["LEARNERS", "TASKS", "learner_class", "load_plugins", "make_config", "make_learner",
           "make_task", "options_for_task", "task_class"]
