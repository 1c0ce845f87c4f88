"""The hybrid learner: global weights, local fit (paper Alg. 3, Sec. III-C; spec algorithms.md
Sec. 7, Sec. 8.1)::

    weighting step:           Optimize the dual function g for eta and alpha
                              Compute the global sample weights d^k
    for episode k = 1, ..., samples:
        policy fitting step:  Fit local generalizing policy pi_j(theta | c_j)
                              Sample and execute parameters from pi_j(theta | c_j)

The weighting call of the memory-based learner (Alg. 2) moves out of the query loop into ``tell``
(``npss.global_weights.GlobalWeighting``, the eager learner's global dual); ``ask`` times the
fitting step (locality, the combination u, local linear Gaussian, CECER) and ``Learner.ask``
samples theta* ~ N(mu, Sigma*) outside it. The paper does not say how the global weights d and the
locality combine; the default (spec Sec. 7) is the Nadaraya-Watson conditional of the reweighted
joint, u_j = q_j d / sum_i q_ji d_i, the memory learner's p with the local dual replaced by the
global one. Entropy control (CECER with Sigma_old(c*) from q) is kept. The per-query KL(u || q) is
not bounded by epsilon (only the global average is), so it is reported per query.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from npss.global_weights import GlobalWeighting, GlobalWeightingConfig
from npss.learners.base import Learner, Timer
from npss.local_fit import (
    FIT_DIAGNOSTICS,
    GenerationTracker,
    LocalFitConfig,
    MemoryArrays,
    fit_diagnostics,
    fit_queries,
    prepare_for_fit,
)
from npss.locality import (
    LOCALITY_DIAGNOSTICS,
    Locality,
    LocalityConfig,
    locality_diagnostics,
    reweight,
)
from npss.preprocessing import box_normalise
from npss.samples import Array, Samples

WEIGHTING_DIAGNOSTICS = ("kl_u_mean", "kl_u_max", "ess_u_min", "ess_u_median")


@dataclass(frozen=True)
class HybridConfig(LocalityConfig, LocalFitConfig, GlobalWeightingConfig):
    """Hyperparameters of the hybrid learner: the locality kernel, the local fit and the global
    dual (every value is a default, not from the paper; spec Sec. 10)."""

    entropy_reference: str = "memory"
    """As ``LocalFitConfig.entropy_reference``, but the hybrid keeps the reference over the whole
    memory by default. Measured (docs/ablations.md, hole task, 2 trials x 150 iterations): with
    "previous" and the "entropy" target the realised drop rose from 0.095 to 0.218 nats per
    iteration (of 0.6; the hybrid's less concentrated weights leave many queries with lambda = 1,
    where CECER takes S unchanged), the collisions stayed (0.230 against 0.205), but the held-out
    distance fell behind beyond the trial spread (0.399 m against 0.264 m); at gamma_per_dim
    0.01 it was 0.300 m, but cart-pole's final exploratory return fell to 489.4."""
    entropy_target: str = "covariance"
    """As ``LocalFitConfig.entropy_target``; the published rule goes with the "memory" reference
    (see ``entropy_reference``)."""


def weighting_record(locality: Locality, kl: Array, ess: Array) -> dict[str, Array]:
    """The per-query quantities (arrays) behind the ask diagnostics of some queries."""
    return {
        "ess_q": locality.ess, "widenings": locality.widenings, "bandwidth": locality.bandwidth,
        "kl_u": kl, "ess_u": ess,
    }


def weighting_diagnostics(r: dict[str, Array]) -> dict[str, float]:
    """Summaries over all queries of the ``weighting_record`` arrays (keys WEIGHTING_DIAGNOSTICS
    and LOCALITY_DIAGNOSTICS)."""
    return {
        **locality_diagnostics(r["ess_q"], r["widenings"], r["bandwidth"]),
        "kl_u_mean": float(r["kl_u"].mean()),
        "kl_u_max": float(r["kl_u"].max()),
        "ess_u_min": float(r["ess_u"].min()),
        "ess_u_median": float(np.median(r["ess_u"])),
    }


class HybridLearner(Learner):
    """Alg. 3: the global dual once per iteration, then per query a locally weighted linear
    Gaussian on u = normalise(q * d) with CECER."""

    name: ClassVar[str] = "hybrid"
    Config: ClassVar[type] = HybridConfig
    diagnostic_keys: ClassVar[tuple[str, ...]] = (
        GlobalWeighting.diagnostic_keys
        + LOCALITY_DIAGNOSTICS + WEIGHTING_DIAGNOSTICS + FIT_DIAGNOSTICS + ("generation_size",)
    )

    def __init__(self, task: Any, config: HybridConfig | None = None) -> None:
        super().__init__(task, config)
        self.memory: MemoryArrays | None = None
        self.generations = GenerationTracker()
        self.weighting = GlobalWeighting(
            self.config, task.context_low, task.context_high, task.param_dim
        )
        self.log_d: Array | None = None

    def _tell(self, samples: Samples, timer: Timer) -> dict[str, float]:
        self.memory, generation = prepare_for_fit(
            samples, self.task.context_low, self.task.context_high, self.generations, self.config)
        with timer("t_weighting"):
            d, diagnostics = self.weighting(samples.contexts, samples.returns)
        diagnostics.update(generation)
        self.log_d = np.log(np.maximum(d, np.finfo(np.float64).tiny))
        return diagnostics

    def _ask(
        self, contexts: Array, rng: np.random.Generator, timer: Timer
    ) -> tuple[Array, Array, dict[str, float]]:
        cfg, memory = self.config, self.memory
        if contexts.shape[0] == 0:
            raise ValueError("hybrid learner: ask needs at least one context")
        queries = box_normalise(contexts, self.task.context_low, self.task.context_high)
        min_ess = cfg.min_ess_q_per_dim * self.task.param_dim

        def weigh(locality: Locality) -> tuple[Array, dict[str, Array]]:
            weights, kl, ess = reweight(locality, self.log_d)
            return weights, weighting_record(locality, kl, ess)

        # Alg. 3 weights globally in tell; the locality and u = q d belong to the fit here.
        policies, records = fit_queries(memory, queries, cfg, min_ess, weigh, timer, "t_fitting")
        diagnostics = weighting_diagnostics(records)
        return policies.mean, policies.covariance, {**diagnostics, **fit_diagnostics(policies)}

    def state_dict(self) -> dict[str, Any]:
        """The global weighting's warm starts (eta, selected l_V and lambda_V, call counter)."""
        state = {f"global_{key}": value for key, value in self.weighting.state_dict().items()}
        return {**state, **self.generations.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""
        prefix = "global_"
        self.generations.load_state_dict(state)
        self.weighting.load_state_dict(
            {key[len(prefix):]: value for key, value in state.items() if key.startswith(prefix)}
        )
