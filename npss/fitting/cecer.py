"""Covariance Estimation with Controlled Entropy Reduction (CECER), batched over Q queries
(Abdolmaleki et al., Humanoids 2015, paper ref. 15 via IROS 2016; docs/algorithms.md#sec-6.2,
docs/algorithms.md#sec-8.1 step 6, docs/algorithms.md#sec-9 item 7).

The new covariance is the convex combination of the weighted ML sample covariance S and the old
covariance whose entropy is a target below the old one::

    Sigma(lambda) = lambda S + (1 - lambda) Sigma_old,    H_tgt = H(Sigma_old) - gamma
    lambda = 1 if H(S) >= H_tgt, else the root of H(Sigma(lambda)) = H_tgt in (0, 1)

In the eigenvalue form (docs/algorithms.md#sec-6.2; L L^T = Sigma_old, tau_k the eigenvalues of L^-1
S L^-T, clipped at 0) the entropy change is 1/2 sum_k log(1 + lambda (tau_k - 1)), concave in lambda
and 0 at lambda = 0, so the root is unique; it is found by vectorised bisection over (Q, D). A
singular S (tau_k = 0) gives lambda < 1 and Sigma stays positive definite.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dtrtri

from npss.samples import Array

#: Default (not from the paper), docs/algorithms.md#sec-10 "CECER solve": bisection steps and
#: upper end.
BISECTION_STEPS = 50
LAMBDA_MAX = 1.0 - 1e-12


@dataclass(frozen=True)
class CecerResult:
    """lam (Q,), the new covariance (Q, D, D), its entropy H = 1/2 log det(2 pi e Sigma) (Q,),
    and the entropy of the old covariance (Q,)."""

    lam: Array
    covariance: Array
    entropy: Array
    old_entropy: Array


def gaussian_entropy(log_det: Array, dim: int) -> Array:
    """H = 1/2 D log(2 pi e) + 1/2 log det Sigma, from log det Sigma (Q,)."""
    return 0.5 * dim * np.log(2.0 * np.pi * np.e) + 0.5 * log_det


def triangular_inverse(lower: Array) -> Array:
    """L^-1 for lower-triangular L (Q, D, D). numpy has no batched triangular inverse, and one
    LAPACK dtrtri call per matrix beat the batched general inverse: 4 ms vs 16-20 ms for
    Q = 600, D = 30 (measured), so this loop over queries is the faster batched form."""
    inverse = np.empty_like(lower)
    for j, matrix in enumerate(lower):
        inverse[j], info = dtrtri(matrix, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"triangular factor {j} is singular")
    return inverse


def whitened_eigenvalues(sample_cov: Array, old_chol: Array) -> Array:
    """tau (Q, D): eigenvalues of L^-1 S L^-T (clipped >= 0) for S (Q,D,D), L (Q,D,D) lower."""
    inverse = triangular_inverse(old_chol)
    whitened = inverse @ sample_cov @ np.swapaxes(inverse, 1, 2)
    whitened = 0.5 * (whitened + np.swapaxes(whitened, 1, 2))
    return np.maximum(np.linalg.eigvalsh(whitened), 0.0)


def clip_expansion(
    sample_cov: Array, old_chol: Array, max_expansion: float
) -> tuple[Array, Array]:
    """(S', tau') with the whitened eigenvalues of S clipped at ``max_expansion``:
    S' = L U diag(min(tau, max_expansion)) U^T L^T, so that no direction of Sigma(lambda) grows
    by more than that factor (in variance) over Sigma_old; 1 = shrink-only."""
    inverse = triangular_inverse(old_chol)
    whitened = inverse @ sample_cov @ np.swapaxes(inverse, 1, 2)
    whitened = 0.5 * (whitened + np.swapaxes(whitened, 1, 2))
    tau, vectors = np.linalg.eigh(whitened)
    tau = np.clip(tau, 0.0, max_expansion)
    root = old_chol @ vectors
    clipped = (root * tau[:, None, :]) @ np.swapaxes(root, 1, 2)
    return 0.5 * (clipped + np.swapaxes(clipped, 1, 2)), tau


def entropy_change(lam: Array, tau: Array) -> Array:
    """H(Sigma(lambda)) - H(Sigma_old) = 1/2 sum_k log(1 + lambda (tau_k - 1)): lam (Q,), tau
    (Q, D) -> (Q,)."""
    with np.errstate(divide="ignore"):
        return 0.5 * np.log1p(lam[:, None] * (tau - 1.0)).sum(axis=1)


def cecer_lambda(tau: Array, gamma: Array, steps: int = BISECTION_STEPS) -> Array:
    """lambda (Q,) from whitened eigenvalues tau (Q, D) and entropy reductions gamma (Q,) >= 0."""
    gamma = np.broadcast_to(np.asarray(gamma, dtype=np.float64), (tau.shape[0],))
    done = entropy_change(np.ones(tau.shape[0]), tau) + gamma >= 0  # H(S) >= H_tgt
    low = np.zeros(tau.shape[0])
    high = np.full(tau.shape[0], LAMBDA_MAX)
    for _ in range(int(steps)):  # the entropy change is concave: f >= 0 exactly on [0, root]
        mid = 0.5 * (low + high)
        above = entropy_change(mid, tau) + gamma >= 0
        low = np.where(above, mid, low)
        high = np.where(above, high, mid)
    return np.where(done, 1.0, low)


def cecer(
    sample_cov: Array,
    old_cov: Array,
    gamma: Array,
    old_chol: Array | None = None,
    steps: int = BISECTION_STEPS,
    max_expansion: float = np.inf,
) -> CecerResult:
    """CECER for Q queries.

    Parameters
    ----------
    sample_cov : (Q, D, D) weighted ML sample covariances S (PSD, possibly singular).
    old_cov : (Q, D, D) old covariances Sigma_old (positive definite).
    gamma : (Q,) or scalar entropy reduction per update, nats, >= 0.
    old_chol : (Q, D, D) lower Cholesky factors of old_cov, if the caller has them.
    steps : bisection steps on [0, 1 - 1e-12].
    max_expansion : if finite, S is replaced by S' of ``clip_expansion`` (the whitened
        eigenvalues clipped at this factor) before the interpolation.
    """
    sample_cov = np.asarray(sample_cov, dtype=np.float64)
    old_cov = np.asarray(old_cov, dtype=np.float64)
    if sample_cov.ndim != 3 or sample_cov.shape != old_cov.shape:
        raise ValueError(
            f"cecer: sample_cov and old_cov must both be (Q, D, D), got {sample_cov.shape} and "
            f"{old_cov.shape}"
        )
    gamma = np.asarray(gamma, dtype=np.float64)
    if not np.all(np.isfinite(gamma)) or np.any(gamma < 0):
        raise ValueError(f"cecer: gamma must be finite and >= 0, got {gamma}")
    if old_chol is None:
        try:
            old_chol = np.linalg.cholesky(old_cov)
        except np.linalg.LinAlgError as error:
            raise ValueError("cecer: old_cov must be positive definite") from error
    if np.isfinite(max_expansion):
        sample_cov, tau = clip_expansion(sample_cov, old_chol, float(max_expansion))
    else:
        tau = whitened_eigenvalues(sample_cov, old_chol)
    lam = cecer_lambda(tau, gamma, steps)
    covariance = lam[:, None, None] * sample_cov + (1.0 - lam)[:, None, None] * old_cov
    covariance = 0.5 * (covariance + np.swapaxes(covariance, 1, 2))
    dim = sample_cov.shape[1]
    old_log_det = 2.0 * np.log(np.diagonal(old_chol, axis1=1, axis2=2)).sum(axis=1)
    return CecerResult(
        lam=lam,
        covariance=covariance,
        entropy=gaussian_entropy(old_log_det + 2.0 * entropy_change(lam, tau), dim),
        old_entropy=gaussian_entropy(old_log_det, dim),
    )
