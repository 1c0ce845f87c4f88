"""The weighted ("cost-regularised") GP policy of the eager learner.

docs/algorithms.md#sec-5.6 to 5.8 and 8.3 (paper Alg. 1: "fit global non-parametric policy").
GP regression from standardised contexts c~ to standardised parameters Y (n, D), the D outputs
independent with one shared ARD squared-exponential kernel and one noise level, sample i having
noise variance sigma_n^2 / d_i (mean-1 weights d = n p)::

    K_y = K_f + sigma_n^2 diag(1 / d) + jitter s_f^2 I,   K_f = s_f^2 exp(-1/2 sum_l dc_l^2 / l_l^2)
    NLML = 1/2 sum_j y_j^T K_y^-1 y_j + D/2 log|K_y| + nD/2 log 2 pi   (docs/algorithms.md#sec-5.7)
    mean(c*) = k_*^T K_y^-1 Y,   var(c*) = s_f^2 + sigma_n^2 - k_*^T K_y^-1 k_*

Hyperparameters xi = (log l_1..d_c, log s_f, log sigma_n). One Cholesky serves all outputs; K_y^-1
comes from LAPACK dpotri and every gradient trace is a sum of W * dK_y (no n x n x D tensor).
The jitter policy (docs/algorithms.md#sec-5.8) tries the relative jitters in turn; ``None``
means all failed.

Predictive variance (docs/algorithms.md#sec-8.3) for Q queries: exactly, V = L^-1 K_*^T by one
triangular solve, or (``variance_landmarks > 0``) with a proven bound, at a fraction of that
cost. With a Nystrom map phi of K_f (k~(x, y) = phi(x).phi(y), residual kernel E = k - k~
positive semi-definite),
B = K_y^-1 Phi and M = Phi^T B precomputed at fit time, and e = k_* - Phi phi_*::

    k_*^T K_y^-1 k_* = 2 k_*^T B phi_* - phi_*^T M phi_* + e^T K_y^-1 e,
    0 <= e^T K_y^-1 e <= e^T (E_train + N)^-1 e <= E(c*, c*) = s_f^2 - ||phi_*||^2

because K_y = Phi Phi^T + E_train + N >= E_train + N, and the last step is the non-negative
posterior variance of a GP with kernel E. So the estimate overstates the exact variance by at most
E(c*, c*); queries whose bound exceeds ``variance_tolerance`` times their variance are recomputed
exactly. The bound is returned per query.

The sparse GP (``fit_sparse_gp``, docs/algorithms.md#sec-5.13) replaces K_f in K_y by the Nystrom
approximation Q = K_nm K_mm^-1 K_mn on m inducing contexts chosen by a greedy pivoted Cholesky
of K_f (``greedy_inducing``), keeping the noise Lambda = sigma_n^2 diag(1 / d) (DTC)::

    V = L_m^-1 K_mn,   A = I + V Lambda^-1 V^T,   beta = A^-1 V Lambda^-1 Y,   v_* = L_m^-1 k_m*
    mean(c*) = v_*^T beta,   var(c*) = s_f^2 + sigma_n^2 - ||v_*||^2 + ||L_A^-1 v_*||^2

in O(n m^2) time and O(n m) memory; it is the exact GP when every training context is inducing.
Its variance exceeds the exact one by at most e_* = s_f^2 - ||v_*||^2, which ``predict`` returns
as the bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack, solve_triangular
from scipy.optimize import minimize

from npss.kernels import NystromMap, nystrom, rbf, strided_landmarks
from npss.numerics import jittered_cholesky
from npss.samples import Array

LOG_2PI = float(np.log(2.0 * np.pi))


def unpack(xi: Array) -> tuple[Array, float, float]:
    """xi (d_c + 2,) -> (lengthscales (d_c,), signal std s_f, noise std sigma_n)."""
    xi = np.asarray(xi, dtype=np.float64)
    return np.exp(xi[:-2]), float(np.exp(xi[-2])), float(np.exp(xi[-1]))


def pack(lengthscales: Array, signal_std: float, noise_std: float) -> Array:
    """The log hyperparameter vector xi (d_c + 2,)."""
    return np.log(np.r_[np.asarray(lengthscales, dtype=np.float64), signal_std, noise_std])


def cholesky_with_jitter(
    kernel: Array, noise: Array, signal_var: float, jitter_levels: tuple[float, ...]
) -> tuple[Array | None, float]:
    """Lower Cholesky factor of K_y = kernel + diag(noise) + j signal_var I for the first j of
    ``jitter_levels`` that factorises (the jitter policy, docs/algorithms.md), and that j;
    (None, nan) if none does. A leading 0 in ``jitter_levels`` means "try without jitter first"
    (which :func:`npss.numerics.jittered_cholesky` always does)."""
    k_y = kernel + np.diag(noise)
    levels = tuple(float(j) for j in jitter_levels if float(j) > 0)
    chol = jittered_cholesky(k_y[None], levels, float(signal_var))
    if chol.failed[0]:
        return None, float("nan")
    return chol.factors[0], float(chol.levels[0])


def cho_solve_lower(factor: Array, rhs: Array) -> Array:
    """K_y^-1 rhs from the lower Cholesky factor (LAPACK dpotrs)."""
    solution, info = lapack.dpotrs(factor, rhs, lower=1)
    if info != 0:
        raise ValueError(f"dpotrs failed with info={info}")
    return solution


def nlml(
    xi: Array, inputs: Array, targets: Array, weights: Array, jitter_levels: tuple[float, ...]
) -> tuple[float, Array, float]:
    """NLML summed over the D outputs, its gradient in xi (d_c + 2,), and the jitter used.

    inputs (n, d_c), targets (n, D), weights d (n,) > 0 (mean 1). Raises
    ``np.linalg.LinAlgError`` if no jitter level factorises K_y.
    """
    ell, s_f, s_n = unpack(xi)
    n, d = targets.shape
    scaled = inputs / ell
    k_f = rbf(scaled, scaled, 1.0, s_f**2)
    noise = s_n**2 / weights
    factor, jitter = cholesky_with_jitter(k_f, noise, s_f**2, jitter_levels)
    if factor is None:
        raise np.linalg.LinAlgError("K_y is not positive definite at any jitter level")
    alpha = cho_solve_lower(factor, targets)
    log_det = 2.0 * np.sum(np.log(np.diagonal(factor)))
    value = 0.5 * np.sum(targets * alpha) + 0.5 * d * log_det + 0.5 * n * d * LOG_2PI
    inverse, info = lapack.dpotri(factor, lower=1, overwrite_c=1)  # the factor is not reused
    if info != 0:
        raise np.linalg.LinAlgError(f"dpotri failed with info={info}")
    inverse = np.tril(inverse) + np.tril(inverse, -1).T
    w = d * inverse - alpha @ alpha.T  # W = D K_y^-1 - alpha alpha^T
    w_diag = np.diagonal(w).copy()
    w *= k_f  # W * K_f
    row_sums = w.sum(axis=1)
    grad = np.empty_like(np.asarray(xi, dtype=np.float64))
    # 1/2 sum_ij (W*K_f)_ij (x_il - x_jl)^2 / l_l^2 by the expansion of the squared difference
    grad[:-2] = (scaled**2).T @ row_sums - np.sum(scaled * (w @ scaled), axis=0)
    grad[-2] = row_sums.sum() + jitter * s_f**2 * w_diag.sum()
    grad[-1] = s_n**2 * np.sum(w_diag / weights)
    return float(value), grad, jitter


def subsample_indices(weights: Array, size: int) -> Array:
    """A deterministic subsample of ``size`` rows stratified by weight (sorted (size,) int):
    evenly spaced ranks of the stable weight order, so small and large weights both stay."""
    n = weights.shape[0]
    if size >= n:
        return np.arange(n)
    order = np.argsort(weights, kind="stable")
    return np.sort(order[np.unique(np.round(np.linspace(0, n - 1, size)).astype(np.int64))])


@dataclass(frozen=True)
class MLIIResult:
    """ML-II outcome: the best xi evaluated, its NLML, and the optimiser's counts and status."""

    xi: Array
    value: float
    iterations: int
    evaluations: int
    converged: bool
    message: str


def fit_hyperparameters(
    xi0: Array,
    inputs: Array,
    targets: Array,
    weights: Array,
    bounds: Array,
    maxiter: int,
    jitter_levels: tuple[float, ...],
    ftol: float = 1e-9,
) -> MLIIResult:
    """ML-II: L-BFGS-B on the NLML within ``bounds`` (d_c + 2, 2) of xi, from xi0 (warm start).

    The best finite point evaluated is returned, so a failing factorisation late in the search
    (value inf there) cannot lose the progress made; value is inf if no point factorised.
    """
    best = {"xi": np.asarray(xi0, dtype=np.float64).copy(), "value": np.inf}
    count = [0]

    def objective(xi: Array) -> tuple[float, Array]:
        count[0] += 1
        try:
            value, grad, _ = nlml(xi, inputs, targets, weights, jitter_levels)
        except np.linalg.LinAlgError:
            return np.inf, np.zeros_like(xi)
        if value < best["value"]:
            best.update(xi=xi.copy(), value=value)
        return value, grad

    x0 = np.clip(best["xi"], bounds[:, 0], bounds[:, 1])
    result = minimize(
        objective, x0, jac=True, method="L-BFGS-B", bounds=[tuple(b) for b in bounds],
        options={"maxiter": int(maxiter), "ftol": ftol},
    )
    return MLIIResult(best["xi"], float(best["value"]), int(result.nit), count[0],
                      bool(result.success), str(result.message))


@dataclass(frozen=True)
class WeightedGP:
    """A fitted weighted GP: ``predict(queries) -> (mean (Q, D), variance (Q,), bound (Q,))``."""

    scaled_inputs: Array
    """(n, d_c) training inputs divided by the lengthscales."""
    xi: Array
    factor: Array
    """(n, n) lower Cholesky factor of K_y (strict upper triangle not cleaned)."""
    alpha: Array
    """(n, D) = K_y^-1 Y."""
    jitter: float
    """Relative jitter that made K_y factorise (0 if none was needed)."""
    nystrom_map: NystromMap | None
    """Map of K_f on scaled inputs for the bounded variance, or None (exact variance)."""
    b_matrix: Array | None
    """(n, r) = K_y^-1 Phi."""
    m_matrix: Array | None
    """(r, r) = Phi^T K_y^-1 Phi."""
    variance_tolerance: float
    training_mean: Array
    """(n, D) posterior mean of Y at the training inputs, K_f alpha."""

    def predict(self, queries: Array) -> tuple[Array, Array, Array]:
        """Posterior mean (Q, D) of Y, predictive variance (Q,) s_f^2 + sigma_n^2 - k^T K_y^-1 k,
        and the proven bound (Q,) on its error (0 where computed exactly)."""
        ell, s_f, s_n = unpack(self.xi)
        scaled = np.asarray(queries, dtype=np.float64) / ell
        k_star = rbf(scaled, self.scaled_inputs, 1.0, s_f**2)
        d = self.alpha.shape[1]
        prior = s_f**2 + s_n**2
        if self.nystrom_map is None:
            mean = k_star @ self.alpha
            exact = np.ones(scaled.shape[0], dtype=bool)
            variance, bound = np.empty(scaled.shape[0]), np.zeros(scaled.shape[0])
        else:
            phi = self.nystrom_map.features(scaled)
            products = k_star @ np.hstack([self.alpha, self.b_matrix])
            mean = products[:, :d]
            quad = 2.0 * np.sum(products[:, d:] * phi, axis=1)
            quad -= np.sum((phi @ self.m_matrix) * phi, axis=1)
            variance = prior - quad
            bound = np.maximum(s_f**2 - np.sum(phi**2, axis=1), 0.0) + 1e-12 * s_f**2
            exact = bound > self.variance_tolerance * (variance - bound)
        if np.any(exact):
            v = solve_triangular(self.factor, k_star[exact].T, lower=True, check_finite=False)
            variance[exact] = prior - np.einsum("ij,ij->j", v, v)
            bound[exact] = 0.0
        return mean, np.maximum(variance, s_n**2), bound


def fit_gp(
    xi: Array,
    inputs: Array,
    targets: Array,
    weights: Array,
    jitter_levels: tuple[float, ...],
    variance_landmarks: int = 0,
    variance_tolerance: float = 1e-4,
) -> WeightedGP | None:
    """Factorise K_y at xi with the jitter policy and precompute the predictor; None if K_y
    does not factorise at any jitter level. ``variance_landmarks`` = 0 means exact variances, and
    so does a Nystrom map whose bound fails at most training contexts (then most queries would
    be recomputed exactly anyway)."""
    ell, s_f, s_n = unpack(xi)
    scaled = np.asarray(inputs, dtype=np.float64) / ell
    k_f = rbf(scaled, scaled, 1.0, s_f**2)
    factor, jitter = cholesky_with_jitter(k_f, s_n**2 / weights, s_f**2, jitter_levels)
    if factor is None:
        return None
    alpha = cho_solve_lower(factor, targets)
    nmap = b_matrix = m_matrix = None
    if variance_landmarks > 0:
        landmarks = scaled[strided_landmarks(scaled.shape[0], variance_landmarks)]
        nmap = nystrom(landmarks, 1.0, s_f**2)
        phi = nmap.features(scaled)
        residual = s_f**2 - np.sum(phi**2, axis=1)  # the bound at the training contexts
        if np.mean(residual > variance_tolerance * s_n**2) > 0.5:
            nmap = None  # most queries would fail the bound (short lengthscales): stay exact
        else:
            b_matrix = cho_solve_lower(factor, phi)
            m_matrix = phi.T @ b_matrix
            m_matrix = 0.5 * (m_matrix + m_matrix.T)
    return WeightedGP(scaled, np.asarray(xi, dtype=np.float64).copy(), factor, alpha, jitter,
                      nmap, b_matrix, m_matrix, float(variance_tolerance), k_f @ alpha)


#: Inducing points chosen per block of the greedy selection, and the candidates per block (the
#: largest residuals) among which the block's points are chosen exactly greedily.
INDUCING_BLOCK = 32
INDUCING_CANDIDATES = 4 * INDUCING_BLOCK
#: Residual prior variance (relative to s_f^2) below which a context is never chosen: the pivots
#: of L_m stay >= 1e-10 s_f^2, so L_m is well conditioned whatever the tolerance.
INDUCING_FLOOR = 1e-10


def greedy_inducing(
    scaled: Array, signal_var: float, size: int, precision: Array | None = None,
    tolerance: float = 0.0,
) -> tuple[Array, Array, Array]:
    """Inducing points for the sparse GP: a block-greedy pivoted Cholesky of K_f over the training
    inputs (docs/algorithms.md#sec-5.13). Returns the pivots (m,) (indices into ``scaled``, in
    selection order), the rows V (m, n) of the partial factor, V^T V = Q_nn = K_nm K_mm^-1 K_mn
    and V[:, pivots] = L_m^T with L_m L_m^T = K_mm, and the residuals r = s_f^2 - diag(Q_nn) (n,).

    Per block of INDUCING_BLOCK points: the INDUCING_CANDIDATES inputs with the largest residual
    (ties by index) are candidates, their residual covariance is factorised by LAPACK's pivoted
    Cholesky (dpstrf: exactly greedy among them) and its first pivots are taken; their rows of V
    for all n inputs are one GEMM and one triangular solve. Selection stops at ``size`` points,
    when no residual exceeds INDUCING_FLOOR s_f^2, or (checked before each block) when
    max_i r_i precision_i <= ``tolerance``: every residual is below that fraction of its point's
    noise variance. Deterministic: no rng.
    """
    n = scaled.shape[0]
    size = min(int(size), n)
    floor = INDUCING_FLOOR * signal_var
    rows = np.empty((size, n))
    residual = np.full(n, float(signal_var))
    pivots = np.empty(size, dtype=np.int64)
    done = 0
    while done < size:
        if precision is not None and np.max(residual * precision) <= tolerance:
            break
        candidates = np.argsort(-residual, kind="stable")[:min(n, INDUCING_CANDIDATES)]
        candidates = candidates[residual[candidates] > floor]  # chosen points have residual 0
        if candidates.size == 0:
            break
        cross = rbf(scaled[candidates], scaled[candidates], 1.0, signal_var)
        if done:
            old = rows[:done, candidates]
            cross -= old.T @ old
        factor, order, rank, info = lapack.dpstrf(cross, tol=floor, lower=1)
        take = min(INDUCING_BLOCK, size - done, int(rank)) if info >= 0 else 0
        if take == 0:
            break
        chosen = candidates[order[:take] - 1]
        new = rbf(scaled[chosen], scaled, 1.0, signal_var)
        if done:
            new -= rows[:done, chosen].T @ rows[:done]
        new = solve_triangular(np.tril(factor[:take, :take]), new, lower=True,
                               check_finite=False)
        rows[done:done + take] = new
        pivots[done:done + take] = chosen
        residual -= np.einsum("ij,ij->j", new, new)
        np.maximum(residual, 0.0, out=residual)
        residual[chosen] = 0.0
        done += take
    return pivots[:done], rows[:done], residual


@dataclass(frozen=True)
class SparseGP:
    """A fitted sparse (DTC) weighted GP: ``predict(queries) -> (mean (Q, D), variance (Q,),
    bound (Q,))``; docs/algorithms.md#sec-5.13."""

    inducing: Array
    """(m, d_c) inducing inputs divided by the lengthscales."""
    xi: Array
    factor: Array
    """(m, m) lower Cholesky factor L_m of K_mm (inducing points in selection order)."""
    a_factor: Array
    """(m, m) lower Cholesky factor of A = I + V diag(d / sigma_n^2) V^T (+ jitter)."""
    beta: Array
    """(m, D) = A^-1 V diag(d / sigma_n^2) Y, so that mean(c*) = v_*^T beta, v_* = L_m^-1 k_m*."""
    jitter: float
    """Relative jitter (times tr(A) / m) that made A factorise (0 if none was needed)."""
    residual_max: float
    """max_i (s_f^2 - q_ii) d_i / sigma_n^2: the largest training residual of the inducing
    approximation relative to that point's noise variance."""
    training_mean: Array
    """(n, D) DTC posterior mean of Y at the training inputs, V^T beta."""

    @property
    def size(self) -> int:
        """m, the number of inducing points."""
        return int(self.inducing.shape[0])

    def predict(self, queries: Array) -> tuple[Array, Array, Array]:
        """DTC posterior mean (Q, D) of Y, predictive variance (Q,) s_f^2 + sigma_n^2 - ||v_*||^2
        + ||L_A^-1 v_*||^2 (floored at sigma_n^2), and e_* = s_f^2 - ||v_*||^2 (Q,), the proven
        bound by which the variance can exceed the exact GP's."""
        ell, s_f, s_n = unpack(self.xi)
        scaled = np.asarray(queries, dtype=np.float64) / ell
        v = solve_triangular(self.factor, rbf(self.inducing, scaled, 1.0, s_f**2), lower=True,
                             check_finite=False)
        w = solve_triangular(self.a_factor, v, lower=True, check_finite=False)
        explained = np.einsum("ij,ij->j", v, v)
        residual = np.maximum(s_f**2 - explained, 0.0)
        variance = residual + s_n**2 + np.einsum("ij,ij->j", w, w)
        return v.T @ self.beta, np.maximum(variance, s_n**2), residual


def fit_sparse_gp(
    xi: Array,
    inputs: Array,
    targets: Array,
    weights: Array,
    jitter_levels: tuple[float, ...],
    inducing_points: int,
    inducing_tolerance: float = 0.0,
) -> SparseGP | None:
    """The sparse weighted GP at xi (docs/algorithms.md#sec-5.13): at most ``inducing_points``
    greedy inducing points (fewer once every residual is below ``inducing_tolerance`` times its
    point's noise variance sigma_n^2 / d_i), then A = I + V Lambda^-1 V^T (Lambda = sigma_n^2
    diag(1 / d)) factorised with the jitter policy (:func:`npss.numerics.jittered_cholesky`,
    relative to tr(A) / m); None if A is not finite or does not factorise at any jitter level.
    Cost O(n m^2); no n x n matrix is formed."""
    ell, s_f, s_n = unpack(xi)
    scaled = np.asarray(inputs, dtype=np.float64) / ell
    with np.errstate(over="ignore", invalid="ignore"):
        precision = np.asarray(weights, dtype=np.float64) / s_n**2  # Lambda^-1 = d / sigma_n^2
    if not np.all(np.isfinite(precision)):
        return None
    pivots, rows, residual = greedy_inducing(scaled, s_f**2, inducing_points, precision,
                                             inducing_tolerance)
    if pivots.size == 0:
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        scaled_rows = rows * np.sqrt(precision)
        a_matrix = scaled_rows @ scaled_rows.T
    if not np.all(np.isfinite(a_matrix)):
        return None
    a_matrix[np.diag_indices_from(a_matrix)] += 1.0
    levels = tuple(float(j) for j in jitter_levels if float(j) > 0)
    chol = jittered_cholesky(a_matrix[None], levels)
    if chol.failed[0]:
        return None
    a_factor = chol.factors[0]
    beta = cho_solve_lower(a_factor, rows @ (precision[:, None] * targets))
    return SparseGP(scaled[pivots], np.asarray(xi, dtype=np.float64).copy(),
                    np.tril(rows[:, pivots].T), a_factor, beta, float(chol.levels[0]),
                    float(np.max(residual * precision)), rows.T @ beta)
