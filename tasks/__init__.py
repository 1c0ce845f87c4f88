"""Contextual episodic tasks: the registry and ``make_task``.

Installed as ``npss.tasks``. Every task follows the interface of :class:`npss.tasks.base.Task`.
"""

from __future__ import annotations

import dataclasses
from importlib import import_module
from typing import Any

from npss.tasks.base import Episodes, Task

#: name -> "module:Class"; modules are imported only when their task is made.
TASKS: dict[str, str] = {
    "hole": "npss.tasks.hole_reaching:HoleReaching",
    "cartpole": "npss.tasks.cartpole:CartPole",
    "quadratic": "npss.tasks.quadratic:Quadratic",
}


def task_class(name: str) -> type[Task]:
    """The Task subclass registered under ``name``, or a ValueError naming the choices."""
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; choose one of {sorted(TASKS)}")
    module, cls = TASKS[name].split(":")
    return getattr(import_module(module), cls)


def make_config(cls: type, overrides: dict[str, Any], what: str) -> Any:
    """``cls(**overrides)`` for a config dataclass, with unknown keys named in a ValueError."""
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown {what} option(s) {unknown}; allowed: {sorted(fields)}")
    return cls(**overrides)


def make_task(name: str, **overrides: Any) -> Task:
    """Build the task ``name`` ("hole", "cartpole", "quadratic") with config overrides."""
    cls = task_class(name)
    return cls(make_config(cls.Config, overrides, f"{name} task"))


__all__ = ["TASKS", "Episodes", "Task", "make_config", "make_task", "task_class"]
