"""Contextual episodic tasks, installed as ``npss.tasks``.

Every task follows the interface of :class:`npss.tasks.base.Task`; the names and ``make_task``
live in :mod:`npss.registry` and are re-exported here.
"""

from npss.registry import TASKS, make_config, make_task, task_class
from npss.tasks.base import Episodes, Task

__all__ = ["TASKS", "Episodes", "Task", "make_config", "make_task", "task_class"]
