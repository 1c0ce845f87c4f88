"""Batched weighted linear-Gaussian fit: the policy-fitting step of local CECER, the hybrid and
C-REPS (docs/algorithms.md#sec-4, docs/algorithms.md#sec-6.3 steps 3-4, docs/algorithms.md#sec-8.1
steps 3-4, docs/algorithms.md#sec-8.2).

For each of Q weightings p_j (the rows of ``weights``, normalised to sum to 1) of the same n
samples (x_i, theta_i)::

    beta_j = (X^T P_j X + rho_j J)^{-1} X^T P_j Theta,     P_j = diag(p_j),  J = diag(penalise)
    S_j    = sum_i p_ji r_ji r_ji^T,   r_ji = theta_i - beta_j^T x_i    (ML, around the new fit)

All Q fits share one GEMM ``weights @ features`` over the memory (the moment form of
docs/algorithms.md#sec-8.1). The targets are centred globally, theta~ = theta - mean(theta), and
augmented with a column of ones, y = [theta~, 1], so that the moment expansion S = E[y y^T] - beta^T
B - B^T beta + beta^T G beta does not cancel catastrophically (docs/algorithms.md#sec-8.2) and is
exact for any inputs: the fit of the ones column, m = A^{-1} X^T p, is e_0 when X has an unpenalised
constant column, and in general carries the part of the mean that the inputs do not absorb. S is
symmetrised; rows that fail the check lambda_min(S) >= -tol tr(S) are recomputed exactly from
residuals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from npss.numerics import negligible_columns, packed_products, unpack
from npss.samples import Array

#: Default (not from the paper), docs/algorithms.md#sec-10 "S PSD check": relative tolerance on
#: lambda_min(S).
PSD_TOLERANCE = 1e-10


@dataclass(frozen=True)
class Design:
    """Query-independent arrays of a batched weighted fit over n samples.

    inputs (n, k); centred targets theta~ (n, D); their mean (D,); ``features`` (n, F), the
    per-sample products [vec(x x^T) | vec(x y^T) | packed(y y^T)] with y = [theta~, 1] (n, D+1).
    With ``steps_share`` = a > 0 the theta-theta block of packed(y y^T) is (1 - a) theta~
    theta~^T + a s s^T for the exploration steps s (n, D) (``steps``), so that ``solve_moments``
    returns (1 - a) S + a sum_i p_i s_i s_i^T from the same GEMM.
    """

    inputs: Array
    centred: Array
    mean: Array
    features: Array
    steps: Array | None = None
    steps_share: float = 0.0


@dataclass(frozen=True)
class Moments:
    """Weighted moments per query: G = E_p[x x^T] (Q,k,k), B = E_p[x y^T] (Q,k,D+1),
    M = E_p[y y^T] (Q,D+1,D+1) (None if only the mean is wanted), and the row sums of the
    unnormalised weights (Q,)."""

    gram: Array
    cross: Array
    second: Array | None
    row_sums: Array


@dataclass(frozen=True)
class LinearGaussianFit:
    """beta (Q,k,D), covariance (Q,D,D), and which rows failed the PSD check of the moment form
    and were recomputed exactly (Q,) bool."""

    beta: Array
    covariance: Array
    recomputed: np.ndarray


def prepare_design(
    inputs: Array, targets: Array, steps: Array | None = None, steps_share: float = 0.0
) -> Design:
    """The query-independent part of the fit: inputs (n, k), targets (n, D) -> Design; with
    ``steps_share`` = a in (0, 1] the theta-theta second moments blend in the steps (n, D)."""
    inputs = np.asarray(inputs, dtype=np.float64)
    targets = np.asarray(targets, dtype=np.float64)
    if inputs.ndim != 2 or targets.ndim != 2 or inputs.shape[0] != targets.shape[0]:
        raise ValueError(
            f"regression: inputs must be (n, k) and targets (n, D) with the same n, got "
            f"{inputs.shape} and {targets.shape}"
        )
    if not (np.all(np.isfinite(inputs)) and np.all(np.isfinite(targets))):
        raise ValueError("regression: inputs and targets must be finite")
    share = float(steps_share)
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"regression: steps_share must lie in [0, 1], got {steps_share}")
    if share > 0.0:
        steps = np.asarray(steps, dtype=np.float64)
        if steps.shape != targets.shape or not np.all(np.isfinite(steps)):
            raise ValueError(f"regression: steps must be finite with the targets' shape "
                             f"{targets.shape}, got {steps.shape}")
    n, k = inputs.shape
    mean = targets.mean(axis=0)
    centred = targets - mean
    augmented = np.concatenate([centred, np.ones((n, 1))], axis=1)
    width = augmented.shape[1]
    # written in place, column block by column block: no temporaries and no concatenation
    # (the same products; 6.2 ms instead of 7.9 ms at n = 3000, k = 4, D = 30, measured)
    features = np.empty((n, k * k + k * width + width * (width + 1) // 2))
    for a in range(k):
        np.multiply(inputs[:, a:a + 1], inputs, out=features[:, a * k:(a + 1) * k])
        start = k * k + a * width
        np.multiply(inputs[:, a:a + 1], augmented, out=features[:, start:start + width])
    second = features[:, k * k + k * width:]
    packed_products(augmented, out=second)
    if share == 0.0:
        return Design(inputs, centred, mean, features)
    # theta~ theta~^T -> theta~ theta~^T + a (s s^T - theta~ theta~^T), row block by row block of
    # the packed layout: block i holds (i, i..D-1) and then (i, D), the constant's entry, which
    # stays as it is (3x faster than with full-width temporaries and a mask, the same numbers)
    start = 0
    for i in range(width - 1):
        block = second[:, start:start + width - 1 - i]
        block += share * (steps[:, i:i + 1] * steps[:, i:] - block)
        start += width - i
    return Design(inputs, centred, mean, features, steps, share)


#: ``weighted_moments(second=False)`` multiplies whole blocks of this many leading design columns.
#: Measured on the study's machine (OpenBLAS 0.3.31, AVX-512): the first 266 columns of a hole
#: memory's 762 alone differed from the full product in the last bits for 13 query rows, 272 and
#: every wider multiple of 16 did not; 64 leaves room for kernels with wider tiles.
MEAN_COLUMN_BLOCK = 64


def weighted_moments(
    design: Design, weights: Array, second: bool = True, column_floor: float = 0.0
) -> Moments:
    """Moments of the design under each row of weights (Q, n) (non-negative, any positive sum);
    with ``second=False`` only G and B, the moments the mean needs (``Moments.second`` is then
    None), from the leading columns of ``design.features``, their count rounded up to a multiple
    of ``MEAN_COLUMN_BLOCK``: a narrower product rounded some of its last columns differently
    (1e-14, at widths that end inside a tile of the BLAS kernel), while with whole blocks and
    one BLAS thread the kernel computes the leading columns as in the full product, bit for bit
    (tested, ``tests/test_regression.py``; the held-out means then cost a third of the full
    product). On several BLAS threads the split of the work depends on the width, and the last
    bits may differ (2e-16 measured).

    ``column_floor`` > 0 leaves the samples out of the GEMM whose weight is at most
    ``column_floor`` times the smallest row sum in every row (``npss.numerics.
    negligible_columns``), when they are at least ``SKIP_MIN_SHARE`` of the memory: each
    normalised moment then changes by at most (samples left out) * column_floor *
    max_i |features_i| (docs/algorithms.md#sec-8.2)."""
    weights = np.asarray(weights, dtype=np.float64)
    n, k = design.inputs.shape
    if weights.ndim != 2 or weights.shape[1] != n:
        raise ValueError(f"regression: weights must have shape (Q, {n}), got {weights.shape}")
    row_sums = weights.sum(axis=1)
    if not np.all(np.isfinite(row_sums)) or np.min(weights, initial=0.0) < 0:
        raise ValueError("regression: weights must be finite and non-negative")
    if not np.all(row_sums > 0):
        raise ValueError("regression: every row of weights needs a positive sum")
    q, width = weights.shape[0], design.centred.shape[1] + 1
    split = k * k + k * width
    # Moments are linear in the weights: normalise the (Q, F) result, not the (Q, n) weights.
    columns = design.features.shape[1]
    if not second:
        columns = min(columns, -(-split // MEAN_COLUMN_BLOCK) * MEAN_COLUMN_BLOCK)
    features = design.features[:, :columns]
    keep = negligible_columns(weights, row_sums, column_floor)
    if keep is not None:
        weights, features = np.compress(keep, weights, axis=1), features[keep]
    moments = (weights @ features) / row_sums[:, None]
    return Moments(
        gram=moments[:, : k * k].reshape(q, k, k),
        cross=moments[:, k * k : split].reshape(q, k, width),
        second=unpack(moments[:, split:], width) if second else None,
        row_sums=row_sums,
    )


def _solve(matrices: Array, rhs: Array) -> Array:
    """Batched solve of (Q,k,k) systems; exactly singular stacks fall back to the pseudo-inverse
    (the minimum-norm solution, e.g. ridge 0 with a one-point neighbourhood)."""
    try:
        return np.linalg.solve(matrices, rhs)
    except np.linalg.LinAlgError:
        return np.linalg.pinv(matrices, hermitian=True) @ rhs


def _exact_covariance(design: Design, weights: Array, beta_aug: Array) -> Array:
    """S for one query from its residuals r = y - beta^T x (n, D+1) folded back to theta: (D, D)
    (blended with the steps' second moment as in the design)."""
    d = design.centred.shape[1]
    residuals = design.centred - design.inputs @ beta_aug[:, :d]
    residuals += (1.0 - design.inputs @ beta_aug[:, d])[:, None] * design.mean
    p = weights / weights.sum()
    exact = (p[:, None] * residuals).T @ residuals
    if design.steps_share == 0.0:
        return exact
    steps = design.steps
    return (1.0 - design.steps_share) * exact + design.steps_share * (p[:, None] * steps).T @ steps


def _fails_psd_check(covariance: Array, tolerance: float) -> np.ndarray:
    """(Q,) bool: lambda_min(S) < -tolerance tr(S). One batched Cholesky of S + tolerance tr(S) I
    decides for all rows at once when it succeeds (the usual case); eigvalsh only otherwise."""
    shift = tolerance * np.abs(np.trace(covariance, axis1=1, axis2=2))
    shift = np.where(shift == 0, np.finfo(np.float64).tiny, shift)  # zero S passes
    try:
        np.linalg.cholesky(covariance + shift[:, None, None] * np.eye(covariance.shape[1]))
        return np.zeros(covariance.shape[0], dtype=bool)
    except np.linalg.LinAlgError:
        return np.linalg.eigvalsh(covariance)[:, 0] < -shift


def _augmented_beta(moments: Moments, ridge: Array, penalise: np.ndarray) -> Array:
    """[beta~ | m] (Q, k, D+1) from G and B: the normal equations with the slope ridge."""
    q, k = moments.gram.shape[:2]
    ridge = np.asarray(ridge, dtype=np.float64)
    if ridge.shape not in ((), (q,)):
        raise ValueError(
            f"regression: ridge must be a scalar or have shape ({q},), got {ridge.shape}"
        )
    ridge = np.broadcast_to(ridge, (q,))
    penalise = np.asarray(penalise, dtype=bool)
    if penalise.shape != (k,):
        raise ValueError(f"regression: penalise must be a ({k},) bool mask, got {penalise.shape}")
    if not np.all(np.isfinite(ridge)) or np.any(ridge < 0):
        raise ValueError("regression: ridge values must be finite and >= 0")
    system = moments.gram + ridge[:, None, None] * np.diag(penalise.astype(np.float64))
    return _solve(system, moments.cross)


def _fold_beta(design: Design, beta_aug: Array) -> Array:
    """beta (Q, k, D) on the uncentred targets from [beta~ | m]."""
    d = design.centred.shape[1]
    return beta_aug[:, :, :d] + beta_aug[:, :, d:] * design.mean


def solve_mean(design: Design, moments: Moments, ridge: Array, penalise: np.ndarray) -> Array:
    """beta (Q, k, D) alone, from G and B (no covariance): the same arithmetic as the beta of
    ``solve_moments``."""
    return _fold_beta(design, _augmented_beta(moments, ridge, penalise))


def _folded(block: Array, tilt: Array, corner: Array, mean: Array) -> Array:
    """The second moment on the uncentred targets from the augmented one's blocks (Q, D, D),
    (Q, D) and (Q,): block + tilt mean^T + mean tilt^T + corner mean mean^T."""
    return (block + tilt[:, :, None] * mean[None, None, :] + mean[None, :, None] * tilt[:, None, :]
            + corner[:, None, None] * np.outer(mean, mean))


def solve_moments(
    design: Design,
    moments: Moments,
    weights: Array,
    ridge: Array,
    penalise: np.ndarray,
    psd_tolerance: float = PSD_TOLERANCE,
) -> LinearGaussianFit:
    """The Q fits from their moments. ridge (Q,) absolute values (or a scalar), penalise (k,) bool
    mask of the ridge-penalised input columns; weights (Q, n) are needed for exact recomputes."""
    d = design.centred.shape[1]
    beta_aug = _augmented_beta(moments, ridge, penalise)  # (Q, k, D+1): [beta~ | m]
    b_t = np.swapaxes(beta_aug, 1, 2)
    cross_term = b_t @ moments.cross
    mean = design.mean
    share = design.steps_share
    if share == 0.0:
        s_aug = moments.second - cross_term - np.swapaxes(cross_term, 1, 2)
        s_aug += b_t @ moments.gram @ beta_aug
        # s_aug[:, :d, d] = E_p[r~ s]: zero when the inputs absorb the mean
        covariance = _folded(s_aug[:, :d, :d], s_aug[:, :d, d], s_aug[:, d, d], mean)
    else:  # the blended block is M_a = (1 - a) E[theta~ theta~^T] + a E[s s^T]: scale the rest
        rest = b_t @ moments.gram @ beta_aug - cross_term - np.swapaxes(cross_term, 1, 2)
        covariance = moments.second[:, :d, :d] + (1.0 - share) * _folded(
            rest[:, :d, :d], moments.second[:, :d, d] + rest[:, :d, d],
            moments.second[:, d, d] + rest[:, d, d], mean)
    covariance = 0.5 * (covariance + np.swapaxes(covariance, 1, 2))
    recomputed = _fails_psd_check(covariance, psd_tolerance)
    for j in np.flatnonzero(recomputed):  # rare: only rows that failed the PSD check
        exact = _exact_covariance(design, weights[j], beta_aug[j])
        covariance[j] = 0.5 * (exact + exact.T)
    return LinearGaussianFit(_fold_beta(design, beta_aug), covariance, recomputed)


def weighted_linear_gaussian(
    inputs: Array, targets: Array, weights: Array, ridge: Array, penalise: np.ndarray
) -> tuple[Array, Array]:
    """Batched weighted linear-Gaussian fit (shared API).

    Parameters
    ----------
    inputs : (n, k) regression inputs x_i (e.g. [1, c^_i - c-bar]).
    targets : (n, D) thetas.
    weights : (Q, n) non-negative weights per query; each row is normalised to sum to 1.
    ridge : (Q,) absolute ridge values rho_j (a scalar is broadcast).
    penalise : (k,) bool mask of the input columns the ridge applies to (J = diag(penalise)).

    Returns
    -------
    beta : (Q, k, D), the mean map theta ~ beta_j^T x.
    covariance : (Q, D, D), the ML residual covariance around the new fit.
    """
    design = prepare_design(inputs, targets)
    weights = np.asarray(weights, dtype=np.float64)
    fit = solve_moments(design, weighted_moments(design, weights), weights, ridge, penalise)
    return fit.beta, fit.covariance
