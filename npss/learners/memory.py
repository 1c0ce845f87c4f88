"""The memory-based learner: local CECER (paper Alg. 2, Sec. III-B; docs/algorithms.md#sec-6,
docs/algorithms.md#sec-8.1)::

    for episode j = 1, ..., samples:
        weighting step:       Compute locality weightings w_j^k
                              Optimize local dual function g_j for eta and nu
                              Compute the local sample weights d_j^k
        policy fitting step:  Fit local generalizing policy pi_j(theta | c_j)
                              Sample and execute parameters from pi_j(theta | c_j)

All episodes of an iteration read the memory as it stood at the iteration's start
(docs/algorithms.md#sec-2), so the episode loop runs batched over the queries, in chunks of
``query_chunk``. ``tell`` keeps the memory and its query-independent arrays (untimed: no weighting
or fitting happens there); ``ask`` times the weighting step (locality, local duals) and the fitting
step (local linear Gaussian, CECER); ``Learner.ask`` samples theta* ~ N(mu, Sigma*) outside both.
The paper leaves open the kernel, the features of the local dual and all values: the kernel is a
Gaussian on box-normalised contexts with an adaptive bandwidth (``LocalityConfig``), the local dual
uses linear features phi = c^ - c-bar (``LocalDualConfig``). Before its chunks, an ``ask`` solves
the duals of every ``dual_seed_stride``-th query from a cold start; every dual then starts from
the solution of its nearest seed (docs/algorithms.md#sec-6.3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from npss.fitting.local_fit import (
    FIT_DIAGNOSTICS,
    LocalFitConfig,
    MemoryArrays,
)
from npss.learners.base import Timer
from npss.learners.local import LocallyWeightedLearner
from npss.samples import Array, Samples
from npss.weighting.global_weighting import scheduled_epsilon
from npss.weighting.local_duals import (
    LocalDualConfig,
    LocalDualSolution,
    capped_epsilon,
    closed_form_locality,
    reference_solution,
    seed_rows,
    solve_local_duals,
    warm_starts,
)
from npss.weighting.locality import (
    LOCALITY_DIAGNOSTICS,
    Locality,
    LocalityConfig,
    adaptive_locality,
    locality_diagnostics,
)

WEIGHTING_DIAGNOSTICS = (
    "eta_median", "eta_min", "kl_mean", "kl_max", "kl_error_max", "epsilon_min", "ess_p_min",
    "ess_p_median", "dual_iters_mean", "dual_iters_max", "dual_unconverged", "eta_at_bound",
    "degenerate_returns", "dual_seed_iters_mean",
)


@dataclass(frozen=True)
class MemoryConfig(LocalityConfig, LocalDualConfig, LocalFitConfig):
    """Hyperparameters of the memory-based learner: the locality kernel, the local dual and the
    local fit (every value is a default, not from the paper; docs/algorithms.md#sec-10)."""

    gamma_per_dim: float = 0.04
    """As ``LocalFitConfig.gamma_per_dim`` (0.02), doubled for the memory-based learner with the
    published entropy rule. Measured (docs/ablations.md, section 9): on cart-pole (2 trials x 100
    iterations) the final exploratory return was 477.4 / 488.7 at 0.02 and 489.3 / 499.8 at 0.04;
    on the hole task (2 seeds x 500 iterations) the held-out distance was 0.036 / 0.042 m at 0.02
    and 0.048 / 0.052 m at 0.04, against 0.088 / 0.134 m with the previous-policy rule at 0.02."""
    epsilon: float = 0.5
    """As ``LocalDualConfig.epsilon`` (1.0), the KL bound of each local dual, halved together with
    ``local_features`` = "squares". Measured (docs/ablations.md#sec-12, 2 trials x 500
    iterations): on hole reaching the pair gave a held-out distance of 0.031 / 0.038 m against
    0.059 / 0.047 m for epsilon 1.0 with linear features, held-out collisions 0.03 / 0.01
    against 0.05 / 0.04, held-out return -3.0 / -1.0 against -5.0 / -4.0 and exploratory
    collisions 0.21 / 0.23 against 0.23 / 0.24; on ``hole_toolbox`` exploratory collisions 0.23 /
    0.22 against 0.38 / 0.33 at about the same held-out distance; on cart-pole (5 trials) a final
    exploratory return of 490.4 against 493.4. Either change alone was worse: epsilon 0.5 with
    linear features slowed the mean (0.113 / 0.148 m), squares at epsilon 1.0 made the held-out
    collisions swing between 5 % and 54 % late in the run. The 5-trial studies (results/): hole
    held-out distance 0.043 m against 0.050 m, held-out collisions 3 % against 4.8 %, held-out
    return -3.0 against -4.8; hole_toolbox exploratory collisions 20 % against 35 %, held-out
    collisions 3.4 % against 12.4 %, but held-out distance 0.079 m against 0.067 m."""
    local_features: str = "squares"
    """As ``LocalFitConfig.local_features`` ("linear"); "squares" for the memory-based learner,
    with ``epsilon`` 0.5 (the measured pair, see ``epsilon``)."""


def local_weights(
    memory: MemoryArrays, locality: Locality, config: MemoryConfig, epsilon: float,
    start: Array | None = None,
) -> LocalDualSolution:
    """Alg. 2 weighting step after the locality: the local duals with the KL bound ``epsilon``
    (``MemoryLearner.epsilon``) capped per query, from ``start`` per query or cold; or p = q for
    degenerate returns (docs/algorithms.md#sec-9 item 13)."""
    epsilon = capped_epsilon(epsilon, locality.ess)
    if memory.degenerate:
        return reference_solution(
            locality.q, locality.ess, epsilon, config.eta_max, memory.features.shape[1]
        )
    return solve_local_duals(locality.log_q, memory.returns, memory.features, epsilon, config,
                             q=locality.q, start=start,
                             kernel=closed_form_locality(locality, memory.centre))


@dataclass(frozen=True)
class Seeds:
    """The seed queries of one ask (s, d_c), box-normalised, and their cold-started duals: the
    warm starts of every query of that ask (docs/algorithms.md#sec-6.3)."""

    queries: Array
    solution: LocalDualSolution


def solve_seeds(
    memory: MemoryArrays, queries: Array, config: MemoryConfig, min_ess: float, epsilon: float
) -> Seeds | None:
    """The duals of every ``config.dual_seed_stride``-th query of the ask from eta0, nu = 0, with
    the bound ``epsilon`` (None: no warm starts, for stride <= 1, degenerate returns or a single
    query)."""
    rows = seed_rows(queries.shape[0], config.dual_seed_stride)
    if rows.size == 0 or memory.degenerate:
        return None
    locality = adaptive_locality(queries[rows], memory.contexts, config, min_ess)
    return Seeds(queries[rows], local_weights(memory, locality, config, epsilon))


def weighting_record(locality: Locality, dual: LocalDualSolution) -> dict[str, Array]:
    """The per-query quantities (arrays) behind the weighting diagnostics of some queries."""
    return {
        "ess_q": locality.ess, "widenings": locality.widenings, "bandwidth": locality.bandwidth,
        "eta": dual.eta, "kl": dual.kl, "epsilon": dual.epsilon, "ess_p": dual.ess,
        "iterations": dual.iterations, "converged": dual.converged,
        "eta_at_bound": dual.eta_at_bound,
    }


def weighting_diagnostics(r: dict[str, Array], degenerate: bool) -> dict[str, float]:
    """Summaries over all queries of the ``weighting_record`` arrays (keys WEIGHTING_DIAGNOSTICS
    and LOCALITY_DIAGNOSTICS)."""
    return {
        **locality_diagnostics(r["ess_q"], r["widenings"], r["bandwidth"]),
        "eta_median": float(np.median(r["eta"])),
        "eta_min": float(r["eta"].min()),
        "kl_mean": float(r["kl"].mean()),
        "kl_max": float(r["kl"].max()),
        "kl_error_max": float(np.abs(r["kl"] - r["epsilon"]).max()) if not degenerate else 0.0,
        "epsilon_min": float(r["epsilon"].min()),
        "ess_p_min": float(r["ess_p"].min()),
        "ess_p_median": float(np.median(r["ess_p"])),
        "dual_iters_mean": float(r["iterations"].mean()),
        "dual_iters_max": float(r["iterations"].max()),
        "dual_unconverged": float(np.count_nonzero(~r["converged"])),
        "eta_at_bound": float(np.count_nonzero(r["eta_at_bound"])),
        "degenerate_returns": float(degenerate),
    }


#: The memory learner's defaults on both hole-reaching tasks (``MemoryLearner.task_defaults``).
HOLE_DEFAULTS: dict[str, Any] = {"epsilon": 1.0, "epsilon_final": 0.15}
#: On ``hole_toolbox`` only, a quarter of CECER's sample covariance comes from the exploration
#: steps (``LocalFitConfig.steps_share``), as for the hybrid on ``hole``. Without it the memory
#: learner missed the ``hole_toolbox`` check of 150 iterations (the held-out distance 10x closer):
#: trials 0 / 1, 8.4x / 6.9x; with it 14.2x / 11.1x, the exploration colliding less at the end
#: than at the start (a marginal pass on other seeds: 9.9-10.2x in trials 2-4, 11.6x / 8.7x with
#: seed 1). At 500 iterations (5 trials) its means end 2.7x closer (0.0229 m against 0.063 m) and
#: succeed 8x as often (12.8 % against 1.6 %), but more of them collide (1.2 % against 0.8 %;
#: docs/ablations.md, sections 47 and 49).
TOOLBOX_STEPS_SHARE = 0.25


class MemoryLearner(LocallyWeightedLearner):
    """Alg. 2: per query, locality, local dual in (eta, nu), local Gaussian regression (squares of
    the context by default, ``MemoryConfig.local_features``) with CECER."""

    name: ClassVar[str] = "memory"
    Config: ClassVar[type] = MemoryConfig
    #: On both hole-reaching tasks every local KL bound falls from 1.0 to 0.15 over 500 weighting
    #: steps (docs/ablations.md#sec-20), as the hybrid's global bound does there. Measured, trials
    #: 0 and 1 x 500 iterations against the generic defaults (a constant 0.5): on ``hole``
    #: exploratory collisions (last 10 iterations) 0.107 / 0.102 against 0.206 / 0.227, held-out
    #: collisions 0 / 0 against 0.03 / 0.01, held-out return -0.008 / -0.0035 against -3.0 / -1.0,
    #: held-out distance 0.049 / 0.033 m against 0.031 / 0.038 m (0.098 / 0.103 m against 0.209 /
    #: 0.213 m at iteration 150). A bound falling from 0.5 instead stalled the means (0.085 /
    #: 0.104 m). The 5-trial studies (results/): on ``hole`` exploratory collisions 0.092
    #: against 0.220, held-out collisions 0.008 against 0.030, held-out distance 0.0372 m
    #: against 0.0426 m; on ``hole_toolbox`` 0.107 against 0.202, 0.008 against 0.034, 0.063 m
    #: against 0.079 m. Not on cart-pole, whose 100 iterations keep the generic constant bound.
    task_defaults: ClassVar[dict[str, dict[str, Any]]] = {
        "hole": HOLE_DEFAULTS,
        "hole_toolbox": {**HOLE_DEFAULTS, "steps_share": TOOLBOX_STEPS_SHARE},
    }
    diagnostic_keys: ClassVar[tuple[str, ...]] = (
        LOCALITY_DIAGNOSTICS + WEIGHTING_DIAGNOSTICS + FIT_DIAGNOSTICS
        + ("generation_size", "epsilon")
    )
    weighting_phase: ClassVar[str] = "t_weighting"

    def __init__(self, task: Any, config: MemoryConfig | None = None) -> None:
        super().__init__(task, config)
        self.seeds: Seeds | None = None
        #: Weighting steps so far, one per tell; the local bound follows from it (``epsilon``).
        self.weighting_steps = 0

    @property
    def epsilon(self) -> float:
        """The local KL bound of every ask until the next tell: that of weighting step
        ``weighting_steps - 1`` (``MemoryConfig.epsilon_final``: it falls from ``epsilon``)."""
        cfg = self.config
        return scheduled_epsilon(cfg.epsilon, cfg.epsilon_final, cfg.epsilon_decay_iterations,
                                 self._schedule_step())

    def _schedule_step(self) -> int:
        return max(self.weighting_steps - 1, 0)

    def _weigh_globally(self, samples: Samples, timer: Timer) -> dict[str, float]:
        """No global weights: only the next step of the local bound's schedule (logged as
        ``epsilon``)."""
        self.weighting_steps += 1
        return {"epsilon": self.epsilon}

    def _prepare_queries(self, queries: Array, min_ess: float) -> None:
        """Solve the seed queries of this ask, the warm starts of all its duals."""
        self.seeds = solve_seeds(self.memory, queries, self.config, min_ess, self.epsilon)

    def _fit_weights(self, locality: Locality) -> tuple[Array, dict[str, Array]]:
        start = None
        if self.seeds is not None:
            start = warm_starts(locality.queries, self.seeds.queries, self.seeds.solution)
        dual = local_weights(self.memory, locality, self.config, self.epsilon, start)
        return dual.weights, weighting_record(locality, dual)

    def _weighting_diagnostics(self, records: dict[str, Array]) -> dict[str, float]:
        # the seeds of this ask (every ask solves its own before its chunks)
        seeds = self.seeds.solution.iterations if self.seeds is not None else np.zeros(1)
        return {**weighting_diagnostics(records, self.memory.degenerate),
                "dual_seed_iters_mean": float(seeds.mean())}

    def state_dict(self) -> dict[str, Any]:
        """The generation marker and the step of the local bound's schedule."""
        return {**super().state_dict(), "weighting_steps": float(self.weighting_steps)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned (a checkpoint without the step, written before
        the bound could fall, keeps the step at 0)."""
        super().load_state_dict(state)
        self.weighting_steps = int(state.get("weighting_steps", 0))
