"""Contextual episodic tasks: the registry and ``make_task``.

Installed as ``npss.tasks``. Every task follows the interface of :class:`npss.tasks.base.Task`.
Other packages add tasks without editing npss through the entry-point group ``npss.tasks``
(``name = "package.module:TaskClass"``); see the README.
"""

from __future__ import annotations

import dataclasses
from importlib import import_module
from importlib.metadata import entry_points
from typing import Any

from npss.tasks.base import Episodes, Task

#: name -> "module:Class"; modules are imported only when their task is made.
TASKS: dict[str, str] = {
    "hole": "npss.tasks.hole_reaching:HoleReaching",
    "cartpole": "npss.tasks.cartpole:CartPole",
    "quadratic": "npss.tasks.quadratic:Quadratic",
}


def load_plugins(registry: dict[str, str], group: str) -> None:
    """Add the entry points of ``group`` (installed packages) to ``registry``."""
    for point in entry_points(group=group):
        registry.setdefault(point.name, point.value)


load_plugins(TASKS, "npss.tasks")


def task_class(name: str) -> type[Task]:
    """The Task subclass registered under ``name``, or a ValueError naming the choices."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of {sorted(TASKS)}")
    module, cls = TASKS[name].split(":")
    return getattr(import_module(module), cls)


def make_config(cls: type, overrides: dict[str, Any], what: str) -> Any:
    """``cls(**overrides)`` for a config dataclass, with unknown keys named in a ValueError
    (``what`` is the key prefix users see, "task" or "learner")."""
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        names = ", ".join(f"{what}.{key}" for key in unknown)
        raise ValueError(f"unknown option {names}; allowed: {', '.join(sorted(fields))}")
    return cls(**overrides)


def make_task(name: str, **overrides: Any) -> Task:
    """Build the task ``name`` ("hole", "cartpole", "quadratic") with config overrides."""
    cls = task_class(name)
    return cls(make_config(cls.Config, overrides, "task"))


__all__ = ["TASKS", "Episodes", "Task", "load_plugins", "make_config", "make_task", "task_class"]
