"""The task interface shared by all contextual episodic tasks (docs/tasks.md#sec-1).

A task is a contextual black-box objective: ``evaluate(thetas, contexts, rng) -> returns`` over a
batch of episodes, higher is better. ``rollout`` returns the same returns plus per-episode
details (steps executed, collision flags, ...) for logs and plots. Every task is configured by a
frozen dataclass ``Config`` whose fields are plain numbers, strings and lists, so that the same
dataclass serves as the Hydra schema of the task's config group.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: Contexts may lie outside the box by at most this much (relative to the box width); larger
#: excursions raise, smaller ones (rounding) are clipped onto the box, so a context is never
#: moved by more than this.
CONTEXT_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Episodes:
    """Results of a batch of n episodes: ``returns`` (n,) float64 and ``details``, a dict of
    (n,) arrays whose keys are the task's ``detail_names`` (e.g. ``steps``, ``collided``)."""

    returns: Array
    details: dict[str, NDArray[Any]]


class Task(ABC):
    """Base class: context box, initial search distribution, input validation.

    Subclasses set ``name``, ``Config``, ``detail_names``, and implement ``_rollout`` and the
    properties ``context_low``, ``context_high``, ``init_mean``, ``init_std``; bounded parameters
    override ``param_low`` and ``param_high`` (default: unbounded).
    """

    name: ClassVar[str]
    Config: ClassVar[type]
    detail_names: ClassVar[tuple[str, ...]] = ("steps",)
    #: Whether two ``rollout`` calls on one instance may run at once on two threads (the task
    #: keeps no state between calls). Then a trial rolls out the held-out evaluation's episodes
    #: on its second thread, beside the iteration's own (``npss.experiment.trial``); the numbers
    #: are the same either way. Off unless a task says so; every built-in task does.
    thread_safe_rollouts: ClassVar[bool] = False

    def __init__(self, config: Any = None) -> None:
        self.config = self.Config() if config is None else config

    # -- the box and the initial search distribution -------------------------------------------
    @property
    @abstractmethod
    def context_low(self) -> Array:
        """Lower corner (d_c,) of the context box."""

    @property
    @abstractmethod
    def context_high(self) -> Array:
        """Upper corner (d_c,) of the context box."""

    @property
    @abstractmethod
    def init_mean(self) -> Array:
        """Mean mu0 (D,) of the initial search distribution N(mu0, diag(init_std**2))."""

    @property
    @abstractmethod
    def init_std(self) -> Array:
        """Per-parameter std sigma0 (D,) of the initial search distribution."""

    @property
    def param_low(self) -> Array:
        """Lower corner (D,) of the parameter box. Default: -inf everywhere, theta is unbounded
        (every finite theta is a valid policy; the search distribution is Gaussian). A task whose
        parameters are bounded overrides this and ``param_high``."""
        return np.full(self.param_dim, -np.inf)

    @property
    def param_high(self) -> Array:
        """Upper corner (D,) of the parameter box. Default: +inf everywhere (see ``param_low``)."""
        return np.full(self.param_dim, np.inf)

    @property
    def context_dim(self) -> int:
        return int(self.context_low.shape[0])

    @property
    def param_dim(self) -> int:
        return int(self.init_mean.shape[0])

    # -- sampling and evaluation ----------------------------------------------------------------
    def sample_contexts(self, n: int, rng: np.random.Generator) -> Array:
        """n i.i.d. contexts, uniform in the box: (n, context_dim)."""
        if not isinstance(n, int | np.integer) or n < 0:
            raise ValueError(f"sample_contexts needs a count n >= 0, got {n!r}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"sample_contexts needs a numpy.random.Generator (e.g. "
                            f"numpy.random.default_rng(0)), got {rng!r}")
        return rng.uniform(self.context_low, self.context_high, size=(int(n), self.context_dim))

    def evaluate(
        self, thetas: Array, contexts: Array, rng: np.random.Generator | None = None, **kwargs: Any
    ) -> Array:
        """Returns (n,) float64 of the episodes (thetas[i], contexts[i]); higher is better."""
        return self.rollout(thetas, contexts, rng, **kwargs).returns

    def rollout(
        self, thetas: Array, contexts: Array, rng: np.random.Generator | None = None, **kwargs: Any
    ) -> Episodes:
        """Returns and per-episode details of the episodes (thetas[i], contexts[i])."""
        thetas, contexts = self.check_inputs(thetas, contexts)
        return self._rollout(thetas, contexts, rng, **kwargs)

    @abstractmethod
    def _rollout(
        self, thetas: Array, contexts: Array, rng: np.random.Generator | None, **kwargs: Any
    ) -> Episodes:
        """The episodes of validated inputs: returns (n,) and ``detail_names`` arrays."""

    def check_inputs(self, thetas: Any, contexts: Any) -> tuple[Array, Array]:
        """Validated float64 copies of thetas (n, D) and contexts (n, d_c), or a ValueError."""
        thetas = np.asarray(thetas, dtype=np.float64)
        contexts = np.asarray(contexts, dtype=np.float64)
        d, dc = self.param_dim, self.context_dim
        if thetas.ndim != 2 or thetas.shape[1] != d:
            raise ValueError(f"{self.name}: thetas must have shape (n, {d}), got {thetas.shape}")
        if contexts.ndim != 2 or contexts.shape[1] != dc:
            raise ValueError(
                f"{self.name}: contexts must have shape (n, {dc}), got {contexts.shape}"
            )
        if thetas.shape[0] != contexts.shape[0]:
            raise ValueError(
                f"{self.name}: {thetas.shape[0]} thetas but {contexts.shape[0]} contexts"
            )
        if not np.all(np.isfinite(thetas)):
            rows = np.flatnonzero(~np.all(np.isfinite(thetas), axis=1))
            raise ValueError(f"{self.name}: thetas contain NaN or inf (rows {rows[:5].tolist()})")
        if not np.all(np.isfinite(contexts)):
            rows = np.flatnonzero(~np.all(np.isfinite(contexts), axis=1))
            raise ValueError(
                f"{self.name}: contexts contain NaN or inf (rows {rows[:5].tolist()})"
            )
        return thetas, self.check_contexts(contexts)

    def check_contexts(self, contexts: Array) -> Array:
        """Contexts inside the box (clipped within CONTEXT_TOLERANCE), else a ValueError."""
        low, high = self.context_low, self.context_high
        slack = CONTEXT_TOLERANCE * (high - low)
        outside = np.any((contexts < low - slack) | (contexts > high + slack), axis=1)
        if np.any(outside):
            i = int(np.flatnonzero(outside)[0])
            raise ValueError(
                f"{self.name}: context {contexts[i].tolist()} (row {i}) is outside the box "
                f"low={low.tolist()} high={high.tolist()}"
            )
        return np.clip(contexts, low, high)
