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

#: The hybrid's defaults on both hole-reaching tasks (``HybridLearner.task_defaults``).
HOLE_DEFAULTS: dict[str, Any] = {"local_features": "squares", "epsilon": 1.0,
                                 "epsilon_final": 0.15}
#: On ``hole`` only, the locality kernel is 3x wider along the hole's width (context dimension
#: 0, box units) and 0.65x along its position and depth, so that ESS_q stays that of the
#: isotropic kernel (docs/ablations.md#sec-25).
HOLE_BANDWIDTH_SCALES: tuple[float, ...] = (3.0, 0.65, 0.65)
#: On ``hole`` only, a quarter of CECER's sample covariance comes from the exploration steps
#: (``LocalFitConfig.steps_share``): 5 trials x 500 iterations, held-out success 0.162 against
#: 0.094 (more in every trial), held-out distance 0.0098 against 0.0109 m, held-out collisions
#: 1.0 % as before; shares 0.5 and 0.75 succeed more (0.172, 0.192) but 1.2 % and 1.4 % of their
#: held-out means collide (docs/ablations.md#sec-47).
HOLE_STEPS_SHARE = 0.25
#: On ``hole_toolbox`` only, a faster start: the bound starts at 1.5 and reaches 0.15 by weighting
#: step 250 (not 500), CECER contracts 0.04 nats per parameter at first and 0.02 from tell 250 on
#: (``gamma_per_dim_final``, linear), and a quarter of S comes from the steps as on ``hole``.
#: The defaults of ``hole`` missed the ``hole_toolbox`` check of 150 iterations (the held-out
#: distance 10x closer, the exploration colliding less at the end than at the start): trials 0 /
#: 1, 6.5x / 6.7x with the collisions rising; with these values 44x / 35x with them falling
#: (11.8-26.9x in trials 2-4, 23.9x / 14.8x with seed 1). At 500 iterations (5 trials) the
#: means end as close (0.0129 m against 0.0131 m) and collide less (exploratory 9.8 % against
#: 11.3 %, held-out 0 % as before), but succeed less (13.6 % against 16.8 %), and the held-out
#: return is 8 % worse (docs/ablations.md, sections 21, 48 and 49).
TOOLBOX_FAST_START: dict[str, Any] = {
    "epsilon": 1.5, "epsilon_decay_iterations": 250, "gamma_per_dim": 0.04,
    "gamma_per_dim_final": 0.02, "gamma_decay_iterations": 250, "steps_share": HOLE_STEPS_SHARE}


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
    #: On both hole-reaching tasks the local regression bends with the context (squares) and the
    #: global bound falls from 1.0 to 0.15 over 500 weighting steps (docs/ablations.md#sec-16).
    #: Measured, 5 trials x 500 iterations against the generic defaults (linear, a constant 0.5):
    #: on ``hole`` held-out distance 0.020 m against 0.061 m, exploratory collisions 0.100 against
    #: 0.154, held-out collisions 0.004 against 0.020; on ``hole_toolbox`` 0.013 m against 0.051 m,
    #: 0.115 against 0.175, held-out success 0.17 against 0.02, held-out return -4.1e3 against
    #: -1.1e4. Squares with the bound falling from 0.5 (5 trials each) ended at 0.031 m and 0.028 m;
    #: the start at 1.0 moves the mean 4-5x faster early, at more collisions in mid-run (0.21
    #: against 0.17 of the exploration over a ``hole`` run). Not generic: on cart-pole squares and
    #: a falling bound bring the hybrid below 490 (485.4).
    #: On ``hole`` the kernel is also anisotropic (``bandwidth_scales``, docs/ablations.md#sec-25):
    #: the target moves with the hole's position and depth, hardly with its width, so a kernel
    #: narrower along those two and wider along the width leaves the local regression less
    #: misfit at the same ESS_q. Measured, 5 trials x 500 iterations against the isotropic
    #: kernel (results/hole/): held-out distance 0.0143 m against 0.0201 m (closer in every
    #: trial), exploratory collisions 0.096 against 0.100, held-out collisions 0.002 against
    #: 0.004, held-out return -0.20 against -0.40. Not on ``hole_toolbox``, where the same kernel
    #: ended as close, with fewer held-out successes (trials 0 and 1: 0.27 / 0.02 against 0.35 /
    #: 0.09).
    #: On ``hole`` the local regression is also the full quadratic in the context (the squares
    #: and the three products, ``local_features`` = "quadratic", docs/ablations.md#sec-33): with
    #: the anisotropic kernel its mean bends with the hole's position and depth together. Measured,
    #: 5 trials x 500 iterations against squares (the studies at 4eb35e9; iteration 500, then the
    #: mean over iterations 401-500): held-out success 0.094 against 0.002 (0.090 against
    #: 0.0016), held-out distance 0.0109 m against 0.0144 m (0.0111 against 0.0130), exploratory
    #: collisions 0.091 against 0.102 (0.104 against 0.121), exploratory return -9.1 against
    #: -10.2, at the price of more held-out collisions, 0.010 against 0.002 (0.0086 against
    #: 0.0030), and a held-out return of -1.0 against -0.20 (-0.86 against -0.30). Not on
    #: ``hole_toolbox`` (trials 0 and 1: 4.1x / 4.6x closer at iteration 150 against 6.5x / 6.7x,
    #: as close at 500 with held-out collisions 0.008 / 0.016 against 0.005 / 0.006 over the
    #: last 100 iterations), nor for the memory learner (0.094 / 0.144 m at 500 against 0.049 /
    #: 0.033 m).
    #: On ``cartpole`` CECER's bound is the memory learner's generic 0.04 nats per parameter
    #: (``gamma_per_dim``, against the generic 0.02; docs/ablations.md#sec-40): the final
    #: exploratory return measures the exploration noise left after 100 iterations. Measured, 4
    #: seeds x 5 trials: 497.4, 489.0, 496.1, 498.4 against 489.3, 486.2, 492.2, 491.1 (higher
    #: with every seed), held-out 497.6-500.0 against 497.9-499.9.
    task_defaults: ClassVar[dict[str, dict[str, Any]]] = {
        "hole": {**HOLE_DEFAULTS, "bandwidth_scales": HOLE_BANDWIDTH_SCALES,
                 "local_features": "quadratic", "steps_share": HOLE_STEPS_SHARE},
        "hole_toolbox": {**HOLE_DEFAULTS, **TOOLBOX_FAST_START},
        "cartpole": {"gamma_per_dim": 0.04},
    }
    diagnostic_keys: ClassVar[tuple[str, ...]] = (
        GlobalWeighting.diagnostic_keys
        + LOCALITY_DIAGNOSTICS + WEIGHTING_DIAGNOSTICS + FIT_DIAGNOSTICS + ("generation_size",)
    )
    # Alg. 3 weights globally in tell; the locality and u = q d belong to the fit here.
    weighting_phase: ClassVar[str] = "t_fitting"
    global_step: ClassVar[bool] = True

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

    def _schedule_step(self) -> int:
        return max(self.weighting.iteration - 1, 0)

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
