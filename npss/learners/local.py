"""The shared base of the two locally weighted learners, memory-based (paper Alg. 2) and hybrid
(Alg. 3); docs/algorithms.md, sections 6, 7 and 8.1.

Both answer every query context c* the same way: the adaptive locality q over the memory, fit
weights P, a locally weighted Gaussian regression of theta on the context (linear, with the
squares of the context coordinates, or the full quadratic: ``local_features``) with CECER
(:mod:`npss.fitting.local_fit`).
They differ only where the paper says they differ:

| learner | fit weights P per query                | where they are computed                     |
|---------|----------------------------------------|---------------------------------------------|
| memory  | a local REPS dual per query (p)        | in ``ask`` (timed as ``t_weighting``)       |
| hybrid  | u = q d / sum q d, one global dual's d | d in ``tell``, u in ``ask`` (``t_fitting``) |

A subclass sets ``weighting_phase`` and implements ``_fit_weights`` and
``_weighting_diagnostics``; the hybrid learner also overrides ``_weigh_globally``.
"""

from __future__ import annotations

import dataclasses
from abc import abstractmethod
from concurrent.futures import wait
from typing import Any, ClassVar

import numpy as np

from npss.fitting.local_fit import (
    GenerationTracker,
    MemoryArrays,
    fit_diagnostics,
    fit_queries,
    fit_query_means,
    prepare_for_fit,
)
from npss.learners.base import Learner, Timer
from npss.numerics import available_threads, blas_threads, kept_pool
from npss.samples import Array, Samples
from npss.weighting.locality import Locality, locality_coordinates


class LocallyWeightedLearner(Learner):
    """``tell`` keeps the memory's query-independent arrays, with the newest generation (the
    reference of the entropy bound, found by a ``GenerationTracker``), and, for hybrid, the global
    weights; ``ask`` runs the per-query loop of :func:`npss.fitting.local_fit.fit_queries`."""

    #: The timer phase of the per-query fit weights: "t_weighting" or "t_fitting".
    weighting_phase: ClassVar[str]
    #: Whether ``_weigh_globally`` solves a dual (the hybrid's), beside which ``tell`` then
    #: prepares the memory's arrays on a second query thread.
    global_step: ClassVar[bool] = False

    def __init__(self, task: Any, config: Any = None) -> None:
        super().__init__(task, config)
        scales, dims = self.config.bandwidth_scales, len(self.task.context_low)
        if scales is not None and len(scales) != dims:
            raise ValueError(f"learner.bandwidth_scales must have one value per context "
                             f"dimension ({dims} for this task), got {list(scales)}")
        if int(self.config.query_threads) == 0:
            self.config = dataclasses.replace(self.config, query_threads=self._auto_threads())
        self.memory: MemoryArrays | None = None
        self.generations = GenerationTracker()

    def _auto_threads(self) -> int:
        """``query_threads`` = 0 resolved: the threads this process may keep busy
        (``available_threads``), or 1 if a chunk's own BLAS calls may use several."""
        single = int(self.config.fit_threads) == 1 and int(getattr(self.config, "dual_threads",
                                                                       1)) == 1
        return available_threads() if single else 1

    def _tell(self, samples: Samples, timer: Timer) -> dict[str, float]:
        def prepare() -> tuple[MemoryArrays, dict[str, float]]:
            return prepare_for_fit(samples, self.task.context_low, self.task.context_high,
                                   self.generations, self.config)

        if not (self.global_step and int(self.config.query_threads) > 1):
            self.memory, diagnostics = prepare()
            return {**self._weigh_globally(samples, timer), **diagnostics}
        # The memory's arrays on a second thread beside the global dual: the same numbers (the
        # two share no state); docs/algorithms.md#sec-8.2 "The hybrid's memory arrays".
        future = kept_pool("npss-chunk", 1).submit(prepare)
        try:
            weighed = self._weigh_globally(samples, timer)
        finally:
            wait([future])  # nothing outlives the tell, whatever happened to the dual
        self.memory, diagnostics = future.result()
        return {**weighed, **diagnostics}

    def _weigh_globally(self, samples: Samples, timer: Timer) -> dict[str, float]:
        """The once-per-iteration step of ``tell``: the hybrid's global dual; the memory-based
        learner only moves its local bound's schedule on (its weighting is per query, in ask)."""
        return {}

    @abstractmethod
    def _schedule_step(self) -> int:
        """The step of the bounds' schedules for the asks until the next tell: the tells so far
        minus one (0 before the first)."""

    def _fit_config(self) -> Any:
        """The config of this ask's fit: ``gamma_per_dim`` moved on to this step when
        ``gamma_per_dim_final`` > 0 (``LocalFitConfig.gamma_at``), else the config itself."""
        if float(self.config.gamma_per_dim_final) <= 0:
            return self.config
        return dataclasses.replace(self.config,
                                   gamma_per_dim=self.config.gamma_at(self._schedule_step()))

    def _prepare_queries(self, queries: Array, min_ess: float) -> None:  # noqa: B027
        """Work shared by all queries of one ask before its chunks (timed with the weighting
        phase; the memory learner's warm-start seeds, none for the hybrid)."""

    @abstractmethod
    def _fit_weights(self, locality: Locality) -> tuple[Array, dict[str, Array]]:
        """Fit weights P (m, n) for the queries of ``locality`` and their per-query records."""

    @abstractmethod
    def _weighting_diagnostics(self, records: dict[str, Array]) -> dict[str, float]:
        """Summaries over all queries of the records of ``_fit_weights``."""

    def _queries(self, contexts: Array, caller: str) -> tuple[Array, float]:
        """Box-normalised query contexts (Q, d_c) and the ESS_q target of the locality, for
        ``ask`` and ``predict_mean`` (a ValueError names ``caller`` if there is no context)."""
        if contexts.shape[0] == 0:
            raise ValueError(f"{self.name} learner: {caller} needs at least one context")
        queries = locality_coordinates(contexts, self.task.context_low, self.task.context_high,
                                       self.config.bandwidth_scales)
        return queries, self.config.min_ess_q_per_dim * self.task.param_dim

    def _ask(
        self, contexts: Array, rng: np.random.Generator, timer: Timer
    ) -> tuple[Array, Array, dict[str, float]]:
        queries, min_ess = self._queries(contexts, "ask")
        # The whole per-query loop on fit_threads BLAS threads (the duals set their own): BLAS
        # calls outside a limit (e.g. the hybrid's u @ log d) ran on 2 threads, whose spinning
        # workers then slowed every following numpy pass (measured: reweight 44 ms, 10 ms on 1).
        with blas_threads(self.config.fit_threads):
            with timer(self.weighting_phase):
                self._prepare_queries(queries, min_ess)
            policies, records, times = fit_queries(self.memory, queries, self._fit_config(),
                                                   min_ess, self._fit_weights,
                                                   self.weighting_phase)
        timer.add(times)
        diagnostics = self._weighting_diagnostics(records)
        return policies.mean, policies.covariance, {**diagnostics, **fit_diagnostics(policies)}

    def predict_mean(self, contexts: Array) -> Array:
        """The policy means at the contexts (Q, D), as ``ask(contexts, rng).means`` (the same
        numbers), without the covariance work: the local means only (no Sigma_old, CECER or
        sampling)."""
        contexts = self._check_contexts(contexts)
        if self.samples is None:
            return self._ask_prior(contexts)[0]
        queries, min_ess = self._queries(contexts, "predict_mean")
        with blas_threads(self.config.fit_threads):
            self._prepare_queries(queries, min_ess)
            return fit_query_means(self.memory, queries, self.config, min_ess, self._fit_weights)

    def state_dict(self) -> dict[str, Any]:
        """The newest-generation marker of the entropy reference."""
        return self.generations.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""
        self.generations.load_state_dict(state)
