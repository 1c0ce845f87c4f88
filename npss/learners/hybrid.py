"""The hybrid learner: global weights, local fit (paper Alg. 3, Sec. III-C;
docs/algorithms.md#sec-7, docs/algorithms.md#sec-8.1)::

    weighting step:           Optimize the dual function g for eta and alpha
                              Compute the global sample weights d^k
    for episode k = 1, ..., samples:
        policy fitting step:  Fit local generalizing policy pi_j(theta | c_j)
                              Sample and execute parameters from pi_j(theta | c_j)

The weighting call of the memory-based learner (Alg. 2) moves out of the query loop into ``tell``
(``npss.weighting.global_weighting.GlobalWeighting``, the eager learner's global dual); ``ask``
times the fitting step (locality, the combination u, local linear Gaussian, CECER) and
``Learner.ask`` samples theta* ~ N(mu, Sigma*) outside it. The paper does not say how the global
weights d and the locality combine; the default (docs/algorithms.md#sec-7) is the Nadaraya-Watson
conditional of the reweighted joint, u_j = q_j d / sum_i q_ji d_i, the memory learner's p with the
local dual replaced by the global one. Entropy control (CECER with Sigma_old(c*) from q) is kept.
The per-query KL(u || q) is not bounded by epsilon (only the global average is), so it is reported
per query.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from npss.fitting.local_fit import (
    FIT_DIAGNOSTICS,
    LocalFitConfig,
)
from npss.learners.base import Timer
from npss.learners.local import LocallyWeightedLearner
from npss.samples import Array, Samples
from npss.weighting.global_weighting import GlobalWeighting, GlobalWeightingConfig
from npss.weighting.locality import (
    LOCALITY_DIAGNOSTICS,
    Locality,
    LocalityConfig,
    locality_diagnostics,
    reweight,
)

WEIGHTING_DIAGNOSTICS = ("kl_u_mean", "kl_u_max", "ess_u_min", "ess_u_median")


@dataclass(frozen=True)
class HybridConfig(LocalityConfig, LocalFitConfig, GlobalWeightingConfig):
    """Hyperparameters of the hybrid learner: the locality kernel, the local fit and the global
    dual (every value is a default, not from the paper; docs/algorithms.md#sec-10)."""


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


class HybridLearner(LocallyWeightedLearner):
    """Alg. 3: the global NP-REPS weights d in ``tell``; per query, the locally weighted linear
    Gaussian on u = normalise(q * d) with CECER."""

    name: ClassVar[str] = "hybrid"
    Config: ClassVar[type] = HybridConfig
    #: On both hole-reaching tasks the local regression bends with the context and the global
    #: bound falls to 0.15 over 500 weighting steps. Measured (docs/ablations.md#sec-16,
    #: 5 trials x 500 iterations against the generic defaults): on ``hole`` held-out distance
    #: 0.031 m against 0.059 m, exploratory collisions 0.104 against 0.157, held-out collisions
    #: 0.00 against 0.02, exploratory return -10.5 against -15.8, held-out return -0.002 against
    #: -1.6; on ``hole_toolbox`` held-out distance 0.028 m against 0.051 m and exploratory
    #: collisions 0.106 against 0.178 (each better in 5 of 5 trials), exploratory return -6.4e4
    #: against -1.1e5, held-out return better in 4 of 5 trials (mean -1.5e4 against -1.1e4 at the
    #: last iteration, one trial's means colliding in 3 of 100 contexts there; -9.2e3 against
    #: -1.1e4 over the last 50 iterations). Not generic: on cart-pole either change brings the
    #: hybrid below 490 (485.4 with both).
    #: The bound starts at 1.0 there (section 16, 2 trials per task x 500 iterations against
    #: 0.5 -> 0.15): the mean moves 4-5x faster early (held-out distance at iteration 150 0.058 /
    #: 0.063 m against 0.234 / 0.312 on ``hole``, 0.305 / 0.302 against 0.674 / 0.645 on
    #: ``hole_toolbox``) and ends closer (0.020 / 0.024 against 0.032 / 0.035; 0.010 / 0.013
    #: against 0.022 / 0.043, held-out success 0.35 / 0.09 against 0.04 / 0), with the same
    #: exploratory collisions at the end (0.105 / 0.111; 0.112 / 0.123) but more in between
    #: (over the run 0.21 against 0.17 on ``hole``, 0.18 against 0.14 on ``hole_toolbox``).
    task_defaults: ClassVar[dict[str, dict[str, Any]]] = {
        "hole": {"local_features": "squares", "epsilon": 1.0, "epsilon_final": 0.15},
        "hole_toolbox": {"local_features": "squares", "epsilon": 1.0, "epsilon_final": 0.15},
    }
    diagnostic_keys: ClassVar[tuple[str, ...]] = (
        GlobalWeighting.diagnostic_keys
        + LOCALITY_DIAGNOSTICS + WEIGHTING_DIAGNOSTICS + FIT_DIAGNOSTICS + ("generation_size",)
    )
    # Alg. 3 weights globally in tell; the locality and u = q d belong to the fit here.
    weighting_phase: ClassVar[str] = "t_fitting"

    def __init__(self, task: Any, config: HybridConfig | None = None) -> None:
        super().__init__(task, config)
        self.weighting = GlobalWeighting(
            self.config, task.context_low, task.context_high, task.param_dim
        )
        self.log_d: Array | None = None

    def _weigh_globally(self, samples: Samples, timer: Timer) -> dict[str, float]:
        with timer("t_weighting"):
            d, diagnostics = self.weighting(samples.contexts, samples.returns)
        self.log_d = np.log(np.maximum(d, np.finfo(np.float64).tiny))
        return diagnostics

    def _fit_weights(self, locality: Locality) -> tuple[Array, dict[str, Array]]:
        weights, kl, ess = reweight(locality, self.log_d)
        return weights, weighting_record(locality, kl, ess)

    def _weighting_diagnostics(self, records: dict[str, Array]) -> dict[str, float]:
        return weighting_diagnostics(records)

    def state_dict(self) -> dict[str, Any]:
        """The generation marker and the global weighting's warm starts (eta, selected l_V and
        lambda_V, call counter)."""
        return {**super().state_dict(), **self.weighting.prefixed_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""
        super().load_state_dict(state)
        self.weighting.load_prefixed_state(state)
