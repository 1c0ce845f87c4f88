"""Contextual REPS with hand-chosen features: the parametric baseline (docs/algorithms.md#sec-4).

``tell``: the global C-REPS dual (weighting phase; ``npss.weighting.global_weighting`` with
quadratic context features by default), then the linear-Gaussian policy theta ~ N(W^T psi(c), Sigma)
with psi(c) = [1, c^] on the box-normalised context (fitting phase)::

    W = (Psi^T P Psi + rho J)^-1 Psi^T P Theta,   J = diag(0, 1, ..., 1)  (no ridge on the bias)
    Sigma = sum_i p_i r_i r_i^T,                  r_i = theta_i - W^T psi_i  (around the new W)

both by ``npss.fitting.regression.weighted_linear_gaussian`` with Q = 1. If Sigma is not numerically
positive definite, the smallest jitter delta I, delta = level tr(Sigma) / D, that makes its Cholesky
succeed is added and reported. ``ask`` returns the distribution at each context; the base class
samples it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from npss.fitting.regression import weighted_linear_gaussian
from npss.learners.base import Learner, Timer
from npss.numerics import JITTER_LEVELS, blas_threads, jittered_cholesky
from npss.preprocessing import box_normalise
from npss.samples import Array, Samples
from npss.weighting.global_weighting import GlobalWeighting, GlobalWeightingConfig


@dataclass(frozen=True)
class CREPSConfig(GlobalWeightingConfig):
    """The global-dual fields (inherited, features quadratic) and the policy fit."""

    features: str = "quadratic"
    """C-REPS dual features: quadratic in c^ (docs/algorithms.md#sec-10; < 0.01 s, 8 L-BFGS
    iterations)."""
    ridge: float = 1e-4
    """rho on the non-bias columns of the mean fit; default 1e-4, bolero's ridge
    (docs/algorithms.md#sec-4)."""
    covariance_jitter_levels: tuple[float, ...] = JITTER_LEVELS
    """delta / (tr(Sigma) / D) tried in turn if Sigma's Cholesky fails; default
    (docs/algorithms.md#sec-9 item 7)."""
    fit_threads: int = 1
    """BLAS threads of the policy fit and of ``ask`` (0: the BLAS default). Default 1 (not from
    the paper): the matrices are small, and a fixed count keeps the numbers the same whatever
    the launcher (measured: with the BLAS default a standalone run and a joblib worker differed
    by 1e-14 in the returns of iteration 1)."""

    def __post_init__(self) -> None:
        self._validate_global_weighting()
        if not float(self.ridge) >= 0:
            raise ValueError(f"learner.ridge must be >= 0, got {self.ridge!r}")
        levels = tuple(self.covariance_jitter_levels)
        if not levels or not all(float(x) > 0 for x in levels):
            raise ValueError("learner.covariance_jitter_levels must be a non-empty list of values"
                             f" > 0, got {self.covariance_jitter_levels!r}")
        if not (isinstance(self.fit_threads, int | np.integer) and self.fit_threads >= 0):
            raise ValueError(f"learner.fit_threads must be an integer >= 0, got "
                             f"{self.fit_threads!r}")


def positive_definite(covariance: Array, levels: tuple[float, ...]) -> tuple[Array, float]:
    """covariance (D, D) itself if its Cholesky succeeds, else + delta I for the first level that
    works, delta = level * max(tr / D, tiny); returns (matrix, delta used)."""
    covariance = 0.5 * (covariance + covariance.T)
    d = covariance.shape[0]
    scale = max(float(np.trace(covariance)) / d, np.finfo(np.float64).tiny)
    chol = jittered_cholesky(covariance[None], tuple(levels), scale)
    if chol.failed[0]:  # pathological (e.g. all-zero) Sigma: a unit floor
        delta = float(levels[-1]) * scale + 1.0
        return covariance + delta * np.eye(d), delta
    return chol.matrices[0], float(chol.levels[0]) * scale


class CREPSLearner(Learner):
    """C-REPS: global weights on quadratic context features and a linear-Gaussian policy."""

    name: ClassVar[str] = "creps"
    Config: ClassVar[type] = CREPSConfig
    diagnostic_keys: ClassVar[tuple[str, ...]] = (
        GlobalWeighting.diagnostic_keys + ("covariance_jitter", "covariance_trace")
    )

    def __init__(self, task: Any, config: CREPSConfig | None = None) -> None:
        super().__init__(task, config)
        self.weighting = GlobalWeighting(self.config, task.context_low, task.context_high,
                                         task.param_dim)
        self.mean_map: Array | None = None
        self.covariance: Array | None = None

    def design(self, contexts: Array) -> Array:
        """psi(c) = [1, c^] (n, 1 + d_c)."""
        normalised = box_normalise(contexts, self.task.context_low, self.task.context_high)
        return np.column_stack([np.ones(normalised.shape[0]), normalised])

    def _tell(self, samples: Samples, timer: Timer) -> dict[str, float]:
        cfg = self.config
        with timer("t_weighting"):
            p, diagnostics = self.weighting(samples.contexts, samples.returns)
        with timer("t_fitting"), blas_threads(cfg.fit_threads):
            inputs = self.design(samples.contexts)
            penalise = np.ones(inputs.shape[1], dtype=bool)
            penalise[0] = False
            beta, covariance = weighted_linear_gaussian(
                inputs, samples.thetas, p[None, :], np.array([float(cfg.ridge)]), penalise)
            self.mean_map = beta[0]
            self.covariance, jitter = positive_definite(
                covariance[0], tuple(cfg.covariance_jitter_levels))
        diagnostics.update(covariance_jitter=jitter,
                           covariance_trace=float(np.trace(self.covariance)))
        return diagnostics

    def _ask(
        self, contexts: Array, rng: np.random.Generator, timer: Timer
    ) -> tuple[Array, Array, dict[str, float]]:
        with blas_threads(self.config.fit_threads):
            means = self.design(contexts) @ self.mean_map
        covariances = np.broadcast_to(self.covariance, (means.shape[0], *self.covariance.shape))
        return means, covariances.copy(), {}

    def state_dict(self) -> dict[str, Any]:
        """The global weighting's warm starts (the policy is refitted by every tell)."""
        return self.weighting.prefixed_state()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""
        self.weighting.load_prefixed_state(state)
