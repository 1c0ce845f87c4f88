"""The learner interface (spec algorithms.md Sec. 2, engineering.md B.2).

One loop owned by the runner serves every learner::

    proposals = learner.ask(contexts, rng)      # the query loop, batched over all Q contexts
    returns   = task.evaluate(proposals.thetas, contexts, env_rng)
    memory    = memory.append(Samples(contexts, proposals.thetas, proposals.covariances,
                                      returns)).last(n)
    diagnostics = learner.tell(memory)          # once per iteration

Before the first ``tell``, ``ask`` samples the task's initial search distribution
N(mu0, diag(sigma0^2)). ``tell`` and ``ask`` both return diagnostics: a flat dict of floats whose
keys are among the learner's ``diagnostic_keys``. The keys ``t_weighting`` and ``t_fitting`` are
the wall times (s) of the weighting and policy-fitting phases that happened in that call; a key
other than those two is reported by ``tell`` or by ``ask``, never by both.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from npss.samples import Array, Samples

TIME_KEYS = ("t_weighting", "t_fitting")


@dataclass(frozen=True)
class Proposals:
    """Parameters proposed for Q query contexts: thetas (Q, D), the covariances (Q, D, D) they
    were drawn with, and the diagnostics of the ask call."""

    thetas: Array
    covariances: Array
    diagnostics: dict[str, float] = field(default_factory=dict)


class Timer:
    """Accumulates wall time per phase: ``with timer("t_fitting"): ...``."""

    def __init__(self) -> None:
        self.times = dict.fromkeys(TIME_KEYS, 0.0)

    @contextmanager
    def __call__(self, key: str) -> Iterator[None]:
        start = time.perf_counter()
        try:
            yield
        finally:
            self.times[key] += time.perf_counter() - start


class Learner:
    """Base class: validation, the prior before the first ``tell``, diagnostics bookkeeping.

    Subclasses set ``name``, ``Config`` (a frozen dataclass of hyperparameters),
    ``diagnostic_keys``, and implement ``_tell(samples, timer) -> dict`` and
    ``_ask(contexts, rng, timer) -> (thetas, covariances, dict)``.
    """

    name: ClassVar[str]
    Config: ClassVar[type]
    diagnostic_keys: ClassVar[tuple[str, ...]] = ()

    def __init__(self, task: Any, config: Any = None) -> None:
        self.task = task
        self.config = self.Config() if config is None else config
        self.samples: Samples | None = None

    @property
    def all_diagnostic_keys(self) -> tuple[str, ...]:
        """Every key that tell or ask may report: the timing keys, then ``diagnostic_keys``."""
        return TIME_KEYS + tuple(k for k in self.diagnostic_keys if k not in TIME_KEYS)

    def tell(self, samples: Samples) -> dict[str, float]:
        """Update from the iteration's sample memory; returns diagnostics."""
        if not isinstance(samples, Samples):
            raise TypeError(f"tell expects npss.Samples, got {type(samples).__name__}")
        d, dc = self.task.param_dim, self.task.context_dim
        if samples.param_dim != d or samples.context_dim != dc:
            raise ValueError(
                f"tell: samples have D={samples.param_dim}, d_c={samples.context_dim}; "
                f"the task has D={d}, d_c={dc}"
            )
        if len(samples) < 2:
            raise ValueError(f"tell needs at least 2 samples, got {len(samples)}")
        timer = Timer()
        diagnostics = self._tell(samples, timer)
        self.samples = samples
        return {**diagnostics, **timer.times}

    def ask(self, contexts: Array, rng: np.random.Generator) -> Proposals:
        """Proposals for the query contexts (Q, d_c)."""
        contexts = np.asarray(contexts, dtype=np.float64)
        dc = self.task.context_dim
        if contexts.ndim != 2 or contexts.shape[1] != dc:
            raise ValueError(f"ask: contexts must have shape (Q, {dc}), got {contexts.shape}")
        if not np.all(np.isfinite(contexts)):
            raise ValueError("ask: contexts contain NaN or inf")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"ask needs a numpy.random.Generator, got {type(rng).__name__}")
        timer = Timer()
        if self.samples is None:
            thetas, covariances, diagnostics = self._ask_prior(contexts, rng)
        else:
            thetas, covariances, diagnostics = self._ask(contexts, rng, timer)
        return Proposals(thetas, covariances, {**diagnostics, **timer.times})

    def _ask_prior(
        self, contexts: Array, rng: np.random.Generator
    ) -> tuple[Array, Array, dict[str, float]]:
        mean, std = self.task.init_mean, self.task.init_std
        q = contexts.shape[0]
        thetas = mean + std * rng.standard_normal((q, mean.shape[0]))
        covariances = np.broadcast_to(np.diag(std**2), (q, std.shape[0], std.shape[0])).copy()
        return thetas, covariances, {}

    # -- to implement ---------------------------------------------------------------------------
    def _tell(self, samples: Samples, timer: Timer) -> dict[str, float]:
        raise NotImplementedError

    def _ask(
        self, contexts: Array, rng: np.random.Generator, timer: Timer
    ) -> tuple[Array, Array, dict[str, float]]:
        raise NotImplementedError

    # -- checkpointing --------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Learner state beyond the sample memory (e.g. warm starts), as plain numbers/arrays."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""
