"""The learners: registry and ``make_learner``.

| name   | paper        | weighting (where)            | policy fitting (where)           |
|--------|--------------|------------------------------|----------------------------------|
| eager  | Alg. 1       | global NP-REPS dual (tell)   | weighted GP (tell)               |
| memory | Alg. 2       | local dual per query (ask)   | local linear Gaussian, CECER (ask) |
| hybrid | Alg. 3       | global NP-REPS dual (tell)   | local linear Gaussian, CECER (ask) |
| creps  | related work | global C-REPS dual (tell)    | linear-Gaussian policy (tell)    |

Other packages add learners without editing npss through the entry-point group
``npss.learners`` (``name = "package.module:LearnerClass"``); see the README.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from npss.learners.base import Learner, Proposals
from npss.tasks import load_plugins

#: name -> "module:Class"; modules are imported only when their learner is made.
LEARNERS: dict[str, str] = {
    "eager": "npss.learners.eager:EagerLearner",
    "memory": "npss.learners.memory:MemoryLearner",
    "hybrid": "npss.learners.hybrid:HybridLearner",
    "creps": "npss.learners.creps:CREPSLearner",
}
load_plugins(LEARNERS, "npss.learners")


def learner_class(name: str) -> type[Learner]:
    """The Learner subclass registered under ``name``, or a ValueError naming the choices."""
    if name not in LEARNERS:
        raise ValueError(f"unknown learner {name!r}; choose one of {sorted(LEARNERS)}")
    module, cls = LEARNERS[name].split(":")
    return getattr(import_module(module), cls)


def make_learner(name: str, task: Any, **overrides: Any) -> Learner:
    """Build learner ``name`` ("eager", "memory", "hybrid", "creps") for ``task``."""
    from npss.tasks import make_config

    cls = learner_class(name)
    return cls(task, make_config(cls.Config, overrides, "learner"))


__all__ = ["LEARNERS", "Learner", "Proposals", "learner_class", "make_learner"]
