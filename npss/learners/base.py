"""The learner interface (docs/algorithms.md#sec-2).

One loop owned by the runner serves every learner::

    proposals = learner.ask(contexts, rng)      # the query loop, batched over all Q contexts
    returns   = task.evaluate(proposals.thetas, contexts, env_rng)
    memory    = memory.append(Samples(contexts, proposals.thetas, proposals.covariances,
                                      returns)).last(n)
    diagnostics = learner.tell(memory)          # once per iteration

Before the first ``tell``, ``ask`` samples the task's initial search distribution
N(mu0, diag(sigma0^2)). Subclasses compute the search distribution at the query contexts, i.e.
``_ask`` returns the **means** (Q, D) and covariances (Q, D, D); the base class draws
``thetas = means + chol(covariances) @ z`` (one batched Cholesky, with a jitter policy for
covariances that are not numerically positive definite), so that the held-out evaluation can use
the means and every learner samples the same way.

``tell`` and ``ask`` both return diagnostics: a flat dict of floats whose keys are among the
learner's ``diagnostic_keys``. The keys ``t_weighting`` and ``t_fitting`` are the wall times
(s) of the weighting and policy-fitting phases that happened in that call; a key other than
those two is reported by ``tell`` or by ``ask``, never by both.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from npss.numerics import JITTER_LEVELS, jittered_cholesky
from npss.samples import Array, Samples

TIME_KEYS = ("t_weighting", "t_fitting")
SAMPLING_KEYS = ("sample_jitter",)


#: Jitter factors (times tr(Sigma)/D) tried in turn when a proposal covariance is not
#: numerically positive definite; default (not from the paper), docs/algorithms.md#sec-9 item 7.
SAMPLING_JITTER = (0.0, *JITTER_LEVELS)


@dataclass(frozen=True)
class Proposals:
    """Parameters proposed for Q query contexts: thetas (Q, D) drawn from N(means, covariances),
    the means (Q, D), the covariances (Q, D, D) they were drawn with, and the diagnostics."""

    thetas: Array
    means: Array
    covariances: Array
    diagnostics: dict[str, float] = field(default_factory=dict)


def sample_gaussians(
    means: Array, covariances: Array, rng: np.random.Generator
) -> tuple[Array, Array, int]:
    """theta_j ~ N(means_j, covariances_j) for all j at once: returns (thetas (Q, D), the
    covariances actually used (symmetrised, jittered where needed), number of jittered rows).
    A covariance that no jitter level makes positive definite has its eigenvalues clipped at
    1e-4 tr / D."""
    q, d = means.shape
    covariances = 0.5 * (covariances + np.swapaxes(covariances, 1, 2))
    chol = jittered_cholesky(covariances, SAMPLING_JITTER[1:])
    factors, covariances = chol.factors, chol.matrices
    failed = chol.failed
    if failed.any():  # pathological: clip the eigenvalues
        covariances = covariances.copy()
        scale = np.trace(covariances[failed], axis1=1, axis2=2) / d
        scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
        values, vectors = np.linalg.eigh(covariances[failed])
        floor = 1e-4 * scale[:, None]
        fixed = (vectors * np.maximum(values, floor)[:, None, :]) @ np.swapaxes(vectors, 1, 2)
        covariances[failed] = fixed
        factors[failed] = np.linalg.cholesky(fixed)
    z = rng.standard_normal((q, d))
    thetas = means + np.einsum("qij,qj->qi", factors, z)
    return thetas, covariances, int(np.count_nonzero(chol.levels != 0))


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

    def add(self, times: dict[str, float]) -> None:
        """Add phase times measured elsewhere (s per key)."""
        for key, seconds in times.items():
            self.times[key] += seconds


class Learner(ABC):
    """Base class: validation, the prior before the first ``tell``, diagnostics bookkeeping.

    Subclasses set ``name``, ``Config`` (a frozen dataclass of hyperparameters),
    ``diagnostic_keys``, and implement ``_tell(samples, timer) -> dict`` and
    ``_ask(contexts, rng, timer) -> (means, covariances, dict)``; ``ask`` then samples.
    ``task_defaults`` holds the Config values that differ on some task (none by default).
    """

    name: ClassVar[str]
    Config: ClassVar[type]
    diagnostic_keys: ClassVar[tuple[str, ...]] = ()
    #: Task-specific defaults: task name -> {Config field: value}, applied before the user's
    #: options by ``npss.make_learner``, ``RunConfig`` and ``npss-run`` (the Hydra group
    #: ``learner_task``); each one documented, with its measured reason, in the learner's module.
    task_defaults: ClassVar[Mapping[str, Mapping[str, Any]]] = {}

    def __init__(self, task: Any, config: Any = None) -> None:
        self.task = task
        self.config = self.Config() if config is None else config
        self.samples: Samples | None = None

    @property
    def all_diagnostic_keys(self) -> tuple[str, ...]:
        """Every key that tell or ask may report: the timing keys, then ``diagnostic_keys``."""
        extra = tuple(k for k in self.diagnostic_keys if k not in TIME_KEYS + SAMPLING_KEYS)
        return TIME_KEYS + extra + SAMPLING_KEYS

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

    def _check_contexts(self, contexts: Array) -> Array:
        """The query contexts as a finite float64 (Q, d_c) array inside the task's box (as given,
        not clipped), or a ValueError."""
        contexts = np.asarray(contexts, dtype=np.float64)
        dc = self.task.context_dim
        if contexts.ndim != 2 or contexts.shape[1] != dc:
            raise ValueError(f"ask: contexts must have shape (Q, {dc}), got {contexts.shape}")
        if not np.all(np.isfinite(contexts)):
            raise ValueError("ask: contexts contain NaN or inf")
        try:  # the task's own test (and tolerance): its episodes could not run there either
            self.task.check_contexts(contexts)
        except ValueError as error:
            raise ValueError(f"ask: {error}") from None
        return contexts

    def predict_mean(self, contexts: Array) -> Array:
        """The means of the search distribution at the contexts (Q, D), what the held-out
        evaluation runs: ``ask(contexts, default_rng(0)).means`` here; a learner may override it
        with a cheaper path that gives the same numbers (the locally weighted learners skip the
        covariances)."""
        return self.ask(contexts, np.random.default_rng(0)).means

    def ask(self, contexts: Array, rng: np.random.Generator) -> Proposals:
        """Proposals for the query contexts (Q, d_c)."""
        contexts = self._check_contexts(contexts)
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"ask needs a numpy.random.Generator, got {type(rng).__name__}")
        timer = Timer()
        if self.samples is None:
            means, covariances, diagnostics = self._ask_prior(contexts)
        else:
            means, covariances, diagnostics = self._ask(contexts, rng, timer)
        thetas, covariances, jittered = sample_gaussians(means, covariances, rng)
        diagnostics = {**diagnostics, **timer.times, "sample_jitter": float(jittered)}
        return Proposals(thetas, means, covariances, diagnostics)

    def _ask_prior(self, contexts: Array) -> tuple[Array, Array, dict[str, float]]:
        """The initial search distribution N(mu0, diag(sigma0^2)) at every context."""
        mean, std = self.task.init_mean, self.task.init_std
        q, d = contexts.shape[0], mean.shape[0]
        means = np.broadcast_to(mean, (q, d)).copy()
        covariances = np.broadcast_to(np.diag(std**2), (q, d, d)).copy()
        return means, covariances, {}

    # -- to implement ---------------------------------------------------------------------------
    @abstractmethod
    def _tell(self, samples: Samples, timer: Timer) -> dict[str, float]:
        """Update from the memory; the weighting/fitting phases wrapped in ``timer``."""

    @abstractmethod
    def _ask(
        self, contexts: Array, rng: np.random.Generator, timer: Timer
    ) -> tuple[Array, Array, dict[str, float]]:
        """(means (Q, D), covariances (Q, D, D), diagnostics) of the search distribution at the
        query contexts; ``rng`` is for learners whose fit is itself random (most ignore it)."""

    # -- checkpointing --------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Learner state beyond the sample memory (e.g. warm starts), as plain numbers/arrays."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:  # noqa: B027 - stateless default
        """Restore what ``state_dict`` returned."""
