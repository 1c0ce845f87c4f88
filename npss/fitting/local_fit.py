"""The policy-fitting step shared by the memory-based and hybrid learners: steps 3-6 of local
CECER for all Q queries (Alg. 2 and 3 "Fit local generalizing policy"; docs/algorithms.md#sec-6.3
steps 3-6, docs/algorithms.md#sec-7, docs/algorithms.md#sec-8.1 steps 3-6, docs/algorithms.md#sec-9
items 6-7). Step 7, theta* ~ N(mu, Sigma*) with the jitter policy of docs/algorithms.md#sec-9 item
7, is done for every learner by ``Learner.ask``.

Given fit weights P (Q, n) (the local REPS weights p for the memory learner, u = q d / sum for the
hybrid) and the locality q (Q, n)::

    x_i = [1, c^_i - c-bar],  beta = (X^T P X + rho J)^{-1} X^T P Theta,  mu(c*) = beta^T x*
    rho = ridge_scale tr(sum_i p_i (c^_i - c^*)(c^_i - c^*)^T) / d_c      (slope only)
    S = sum_i p_i r_i r_i^T around the new fit,  Sigma_old(c*) = sum_i q_i Sigma_i
    Sigma* = CECER(S, Sigma_old(c*), gamma)

The query-independent rows x_i give the same slope and mean as the query-centred form because the
intercept is not penalised (docs/algorithms.md#sec-6.3 step 3), so every moment is one GEMM shared
by all queries.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from npss.fitting.cecer import BISECTION_STEPS, cecer
from npss.fitting.regression import (
    PSD_TOLERANCE,
    Design,
    prepare_design,
    solve_moments,
    weighted_moments,
)
from npss.numerics import jittered_cholesky, pack, unpack
from npss.preprocessing import box_normalise, linear_features, standardise_returns
from npss.samples import Array, Samples
from npss.weighting.locality import Locality, adaptive_locality


@dataclass(frozen=True)
class LocalFitConfig:
    """Local linear-Gaussian fit and CECER (docs/algorithms.md#sec-6.3 steps 3-7 and
    docs/algorithms.md#sec-10)."""

    gamma_per_dim: float = 0.02
    """CECER entropy reduction per update, gamma = gamma_per_dim * D nats (0.6 for the 30-D hole
    task, 0.08 for the 4-D cart-pole policy). Default (not from the paper), measured: the bound is
    relative to Sigma_old(c*) = sum_i q_i Sigma_i, which averages the covariances of all
    keep / per_iteration = 5 generations in the memory and so lags the current policy; at the
    earlier 0.005 per dimension the searched entropy fell by only ~0.04 nats per iteration on the
    hole task (sigma / 2 over 500 iterations, not the intended / 12), exploration noise kept
    ~35 % of the episodes colliding and the tip distance fell from 2.0 m to 1.0 m in 85
    iterations. At 0.02 it falls ~0.115 nats per iteration (2.0 -> 0.24 m in 110 iterations);
    cart-pole (3 trials x 100 iterations) learned as fast or faster."""
    ridge_scale: float = 1e-4
    """Slope ridge rho = ridge_scale * tr(G_slope) / d_c. Default (not from the paper): scale-aware,
    keeps the 1 + d_c normal equations regular for collinear neighbourhoods
    (docs/algorithms.md#sec-9 item 6)."""
    query_chunk: int = 600
    """Queries processed together; bounds memory at ~5 (query_chunk x n) float64 arrays. Default
    (not from the paper): all 600 hole-reaching queries at once (14 MB per array at n = 3000)."""
    jitter_scale: float = 1e-10
    """Jitter delta = jitter_scale * tr(Sigma_old) / D, only if the Cholesky of Sigma_old(c*) fails.
    Default (not from the paper), docs/algorithms.md#sec-9 item 7 (Sigma* is jittered by
    Learner.ask)."""
    psd_tolerance: float = PSD_TOLERANCE
    """Recompute S exactly if lambda_min(S) < -psd_tolerance tr(S). Default (not from the paper):
    docs/algorithms.md#sec-8.2, guards the cancellation of the moment form."""
    cecer_bisection_steps: int = BISECTION_STEPS
    """Bisection steps for the CECER lambda on [0, 1 - 1e-12]. Default (not from the paper):
    50 halvings resolve lambda to ~1e-15 (docs/algorithms.md#sec-10)."""
    fit_threads: int = 1
    """BLAS threads of the local fit (0: the BLAS default). Default (not from the paper):
    measured on this 2-core machine, 2 threads made the memory learner's ask ~10 % faster when
    the machine was idle but ~40 % slower while one other process ran (e.g. parallel trials)."""

    def __post_init__(self) -> None:
        for key in ("gamma_per_dim", "ridge_scale", "jitter_scale", "psd_tolerance"):
            if not float(getattr(self, key)) >= 0:
                raise ValueError(f"learner.{key} must be >= 0, got {getattr(self, key)}")
        for key in ("query_chunk", "cecer_bisection_steps"):
            if int(getattr(self, key)) < 1:
                raise ValueError(f"learner.{key} must be >= 1, got {getattr(self, key)}")
        if int(self.fit_threads) < 0:
            raise ValueError(f"learner.fit_threads must be >= 0, got {self.fit_threads}")
        parent = getattr(super(), "__post_init__", None)
        if parent is not None:
            parent()


@dataclass(frozen=True)
class MemoryArrays:
    """Query-independent arrays of the memory (computed in ``tell``): box-normalised contexts c^
    (n, d_c), their mean c-bar (d_c,), dual features phi = c^ - c-bar (n, d_c), standardised
    returns (n,) and whether they were degenerate, the regression design on x = [1, c^ - c-bar],
    and the stored covariances packed (n, D (D + 1) / 2)."""

    contexts: Array
    centre: Array
    features: Array
    returns: Array
    degenerate: bool
    design: Design
    packed_covariances: Array


@dataclass(frozen=True)
class LocalPolicies:
    """Local Gaussians for m queries: mean (m, D), covariance Sigma* (m, D, D), CECER lambda,
    entropy and old entropy (m,), old_jittered (Sigma_old(c*) needed jitter) and psd_recomputed
    (m,) bool, and the slope ridge (m,)."""

    mean: Array
    covariance: Array
    lam: Array
    entropy: Array
    old_entropy: Array
    old_jittered: np.ndarray
    psd_recomputed: np.ndarray
    ridge: Array


def prepare_memory(samples: Samples, low: Array, high: Array) -> MemoryArrays:
    """The query-independent precomputation over the memory (cheap, done once per ``tell``)."""
    contexts = box_normalise(samples.contexts, low, high)
    features = linear_features(contexts)
    returns, degenerate = standardise_returns(samples.returns)
    inputs = np.concatenate([np.ones((len(samples), 1)), features], axis=1)
    return MemoryArrays(
        contexts=contexts,
        centre=contexts.mean(axis=0),
        features=features,
        returns=returns,
        degenerate=degenerate,
        design=prepare_design(inputs, samples.thetas),
        packed_covariances=pack(samples.covariances),
    )


def query_chunks(count: int, size: int) -> list[slice]:
    """Consecutive slices of at most ``size`` queries covering range(count)."""
    return [slice(start, min(start + size, count)) for start in range(0, count, size)]


def old_cholesky(cov: Array, jitter_scale: float, tries: int = 8) -> tuple[Array, Array, Array]:
    """Lower Cholesky factors of Sigma_old (m, D, D); a failing row gets jitter delta I, delta =
    jitter_scale tr / D, growing x100 per retry. Returns (chol, covariance used, jittered (m,))."""
    chol = jittered_cholesky(cov, tuple(jitter_scale * 100.0**k for k in range(tries + 1)))
    if chol.failed.any():
        j = int(np.flatnonzero(chol.failed)[0])
        raise ValueError(f"covariance of query {j} is not positive definite even with jitter")
    return chol.factors, chol.matrices, chol.levels > 0


def slope_ridge(gram: Array, offsets: Array, ridge_scale: float) -> Array:
    """rho (m,) = ridge_scale tr(E_p[(c^ - c^*)(c^ - c^*)^T]) / d_c from G = E_p[x x^T] (m, k, k)
    on x = [1, c^ - c-bar] and the query offsets c^* - c-bar (m, d_c)."""
    second = np.trace(gram[:, 1:, 1:], axis1=1, axis2=2)
    first = np.einsum("mk,mk->m", gram[:, 0, 1:], offsets)
    spread = second - 2.0 * first + np.einsum("mk,mk->m", offsets, offsets)
    return ridge_scale * np.maximum(spread, 0.0) / offsets.shape[1]


def fit_local(
    memory: MemoryArrays, weights: Array, q: Array, queries: Array, config: LocalFitConfig
) -> LocalPolicies:
    """Steps 3-6 of docs/algorithms.md#sec-6.3 for m queries: fit weights (m, n), locality q (m, n),
    box-normalised
    queries c^* (m, d_c) -> LocalPolicies."""
    with threadpool_limits(int(config.fit_threads) or None, user_api="blas"):
        return _fit_local(memory, weights, q, queries, config)


def _fit_local(
    memory: MemoryArrays, weights: Array, q: Array, queries: Array, config: LocalFitConfig
) -> LocalPolicies:
    design = memory.design
    offsets = queries - memory.centre
    moments = weighted_moments(design, weights)
    ridge = slope_ridge(moments.gram, offsets, config.ridge_scale)
    penalise = np.arange(design.inputs.shape[1]) > 0
    fit = solve_moments(design, moments, weights, ridge, penalise, config.psd_tolerance)
    x_star = np.concatenate([np.ones((offsets.shape[0], 1)), offsets], axis=1)
    mean = np.einsum("mk,mkd->md", x_star, fit.beta)
    dim = mean.shape[1]
    old_cov = unpack(q @ memory.packed_covariances, dim)
    old_chol, old_cov, old_jittered = old_cholesky(old_cov, config.jitter_scale)
    result = cecer(fit.covariance, old_cov, config.gamma_per_dim * dim, old_chol,
                   config.cecer_bisection_steps)
    return LocalPolicies(
        mean=mean,
        covariance=result.covariance,
        lam=result.lam,
        entropy=result.entropy,
        old_entropy=result.old_entropy,
        old_jittered=old_jittered,
        psd_recomputed=fit.recomputed,
        ridge=ridge,
    )


def concatenate_policies(parts: list[LocalPolicies]) -> LocalPolicies:
    """The LocalPolicies of consecutive query chunks joined along the query axis."""
    return LocalPolicies(
        **{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(parts[0])}
    )


def fit_queries(
    memory: MemoryArrays,
    queries: Array,
    config: Any,
    min_ess: float,
    weigh: Callable[[Locality], tuple[Array, dict[str, Array]]],
    timer: Callable[[str], AbstractContextManager[None]],
    weighting_phase: str,
) -> tuple[LocalPolicies, dict[str, Array]]:
    """The per-query part of the memory-based and hybrid learners for box-normalised queries
    (Q, d_c), ``config.query_chunk`` at a time: the adaptive locality and the learner's fit
    weights ``weigh(locality) -> (P (m, n), per-query diagnostic arrays)``, timed as
    ``weighting_phase``, then the local fit, timed as ``t_fitting``. The two learners differ only
    in ``weigh`` (a local dual, or the global weights times the locality) and in where that
    step counts. Returns the joined policies and the per-query arrays joined over the chunks."""
    parts, records = [], []
    for rows in query_chunks(queries.shape[0], config.query_chunk):
        with timer(weighting_phase):
            locality = adaptive_locality(queries[rows], memory.contexts, config, min_ess)
            weights, record = weigh(locality)
        with timer("t_fitting"):
            parts.append(fit_local(memory, weights, locality.q, queries[rows], config))
        records.append(record)
    joined = {key: np.concatenate([record[key] for record in records]) for key in records[0]}
    return concatenate_policies(parts), joined


FIT_DIAGNOSTICS = (
    "cecer_lambda_mean", "cecer_lambda_min", "entropy_mean", "entropy_drop_mean",
    "old_jitter_count", "psd_recomputed", "ridge_median",
)


def fit_diagnostics(policies: LocalPolicies) -> dict[str, float]:
    """Per-query summaries of the fitting step (keys FIT_DIAGNOSTICS)."""
    return {
        "cecer_lambda_mean": float(policies.lam.mean()),
        "cecer_lambda_min": float(policies.lam.min()),
        "entropy_mean": float(policies.entropy.mean()),
        "entropy_drop_mean": float((policies.old_entropy - policies.entropy).mean()),
        "old_jitter_count": float(policies.old_jittered.sum()),
        "psd_recomputed": float(policies.psd_recomputed.sum()),
        "ridge_median": float(np.median(policies.ridge)),
    }
