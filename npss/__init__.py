"""npss: contextual policy search with eager, memory-based and hybrid non-parametric
stochastic search (Barbaros, van Hoof, Abdolmaleki, Meger).

>>> import numpy as np, npss
>>> task = npss.make_task("quadratic")
>>> learner = npss.make_learner("memory", task)
>>> rng = np.random.default_rng(0)
>>> contexts = task.sample_contexts(5, rng)
>>> proposals = learner.ask(contexts, rng)
>>> proposals.thetas.shape
(5, 10)
"""

from npss.learners.base import Learner, Proposals
from npss.registry import LEARNERS, TASKS, make_learner, make_task
from npss.samples import Samples
from npss.tasks.base import Episodes, Task

__version__ = "0.1.0"

__all__ = [
    "LEARNERS",
    "TASKS",
    "Episodes",
    "Learner",
    "Proposals",
    "Samples",
    "Task",
    "make_learner",
    "make_task",
]
