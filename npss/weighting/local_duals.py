"""The local REPS duals of the memory-based learner, all Q queries in one batched damped Newton
(Alg. 2 "Optimize local dual function g_j for eta and nu"; docs/algorithms.md#sec-3,
docs/algorithms.md#sec-6.3 step 2, docs/algorithms.md#sec-8.1 step 2, docs/algorithms.md#sec-8.2,
docs/algorithms.md#sec-9 item 4).

For query j with locality q_j (a row of log q), standardised returns R~ and the linear features
phi = c^ - mean(c^) (no constant; the constant is redundant with sum p = 1)::

    delta_i = R~_i - nu^T phi_i,     phi-hat_j = sum_i q_ji phi_i
    g_j(eta, nu) = eta eps_j + nu^T phi-hat_j + eta log sum_i q_ji exp(delta_i / eta)
    p_ji = q_ji exp(delta_i / eta) / sum_k q_jk exp(delta_k / eta)

with eps_j = min(eps, 1/2 log ESS_q,j) so that no single neighbour can absorb the KL budget
(docs/algorithms.md#sec-9 item 4). Gradient and Hessian are the moments of (delta / eta^{3/2}, phi /
eta^{1/2}) under p (docs/algorithms.md#sec-3.6), one GEMM of p with the per-sample moments of z =
[R~, phi]. Each Newton step is limited by a fraction-to-boundary rule so that eta_min < eta <
eta_max and by a cap on how far eta may shrink in one step, and Armijo backtracking runs only on the
rows that are still active. Near eta_min the bound is an active constraint (``at_lower_bound``):
eta stays and Newton solves for nu alone, the optimality test uses the projected gradient.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from npss.numerics import EXP_FLOOR, blas_threads, flush_tiny, packed_indices, packed_products
from npss.preprocessing import RETURN_TRANSFORMS
from npss.samples import Array
from npss.weighting.global_weighting import check_epsilon_final
from npss.weighting.locality import Locality, gaussian_coefficients, squared_distances


@dataclass(frozen=True)
class LocalDualConfig:
    """The local dual and its Newton solver (docs/algorithms.md#sec-6.3 step 2 and
    docs/algorithms.md#sec-10)."""

    epsilon: float = 1.0
    """Local KL bound eps (capped per query at 1/2 log ESS_q). Default (not from the paper):
    measured ESS_p median 48 at eps = 1 (docs/algorithms.md#sec-10, range 0.5-1.5). With
    ``epsilon_final`` > 0 it is the bound of the first weighting step only."""
    epsilon_final: float = 0.0
    """The local KL bound after ``epsilon_decay_iterations`` weighting steps (one per ``tell``):
    every query's bound falls geometrically from ``epsilon`` to it and then stays, as the global
    dual's (``npss.weighting.global_weighting.scheduled_epsilon``), before the per-query cap; 0
    keeps ``epsilon`` constant, as in the paper. Default (not from the paper): 0; the memory
    learner's hole defaults use it (``npss.learners.memory``, docs/ablations.md#sec-20)."""
    epsilon_decay_iterations: int = 500
    """The weighting steps over which the local bound falls from ``epsilon`` to
    ``epsilon_final``; default 500, the length of the paper's hole schedules."""
    eta0: float = 1.0
    """Start value of eta of the seed queries (every query if ``dual_seed_stride`` <= 1), every
    iteration. Default (not from the paper): eta is O(1) on standardised returns
    (docs/algorithms.md#sec-10). Warm-starting every query from the previous iteration's median
    eta was measured to need more Newton steps (4-9 instead of 3-6)."""
    dual_seed_stride: int = 8
    """Per-query warm starts within one ask (docs/algorithms.md#sec-6.3): every
    ``dual_seed_stride``-th query of the ask (a seed) is solved first from eta0, nu = 0; every
    query then starts from the solution (eta, nu) of the nearest converged seed in c^. 0 or 1:
    every query starts from eta0, nu = 0. Default (not from the paper), measured on a hole memory
    (n = 3000, Q = 600, iteration 30): 8.8 mean (max 14) Newton iterations cold; warm-started 3.4
    (max 7) at stride 8, 2.8 (max 9) at 4, 3.8 (max 15) at 16, plus the seeds' 8.8; the 600 duals
    took 0.10-0.12 s instead of 0.15-0.20 s (3 interleaved pairs of medians of 7, 2 busy cores);
    eta agrees to 2e-7 (relative), the weights to 2e-8."""
    eta_min: float = 1e-6
    """Lower bound of eta. Default (not from the paper): reaching it means that the KL bound
    cannot bind (returns tied at their best hold enough of q's mass, ``at_lower_bound``) or, if
    the dual then does not converge, a collapse."""
    eta_max: float = 1e6
    """Upper bound of eta. Default (not from the paper): eta in [1e-6, 1e6], as for the global
    dual."""
    newton_tol: float = 1e-7
    """Stop a query when ||grad g|| < newton_tol. Default (not from the paper),
    docs/algorithms.md#sec-10."""
    newton_max_iter: int = 50
    """Newton iteration cap. Default (not from the paper): ~7x the measured 7 iterations."""
    fraction_to_boundary: float = 0.99
    """A step moves eta at most this fraction of the way to its bound. Default (not from the
    paper), docs/algorithms.md#sec-8.2: keeps eta > eta_min without a log transform."""
    eta_max_shrink: float = 5.0
    """A Newton step divides eta by at most this factor. Default (not from the paper): the
    quadratic model underestimates the curvature Var_p(delta) / eta^3 below the current eta, and
    an overshoot to tiny eta makes p one-hot and the Hessian vanish. Measured on 600 queries over
    FIFO-like synthetic memories (n = 300-3000, D = 30): 8-36 stalled duals and 7.6-9.5 mean
    iterations without the cap; none and 4.3-5.1 mean iterations with 5 (3: 5.7-5.9, 10: 4.6-6.4).
    """
    armijo: float = 1e-4
    """Armijo sufficient-decrease constant. Default (not from the paper): the textbook value."""
    max_backtracks: int = 30
    """Step halvings before a query is declared stalled. Default (not from the paper)."""
    return_transform: str = "none"
    """Monotone transform of the returns before they are standardised for the dual: "none",
    "rank" or "clip" (``npss.preprocessing.transform_returns``). Default (not from the paper):
    see docs/ablations.md for the measured effect of the hole task's -100 collision cliff."""
    dual_threads: int = 1
    """BLAS threads while solving the local duals (0: the BLAS default). Default (not from the
    paper): their GEMMs are thin (k = 1 + d_c) and the time goes to elementwise exp; measured on
    this 2-core machine, 2 threads were ~10 % faster when idle but ~3x slower while one other
    process ran (e.g. parallel trials)."""

    def __post_init__(self) -> None:
        for key in ("epsilon", "eta0", "eta_min", "newton_tol"):
            if not float(getattr(self, key)) > 0:
                raise ValueError(f"learner.{key} must be > 0, got {getattr(self, key)}")
        if not self.eta_min < self.eta0 < self.eta_max:
            raise ValueError(
                f"learner.eta0 must lie in (eta_min, eta_max) = ({self.eta_min}, {self.eta_max}),"
                f" got {self.eta0}"
            )
        if not self.eta_max_shrink > 1:
            raise ValueError(f"learner.eta_max_shrink must be > 1, got {self.eta_max_shrink}")
        if not 0 < self.fraction_to_boundary < 1 or not 0 < self.armijo < 0.5:
            raise ValueError(
                "learner.fraction_to_boundary must be in (0, 1) and learner.armijo in (0, 0.5), "
                f"got {self.fraction_to_boundary} and {self.armijo}"
            )
        if int(self.dual_seed_stride) < 0:
            raise ValueError(f"learner.dual_seed_stride must be >= 0, got {self.dual_seed_stride}")
        check_epsilon_final(self.epsilon_final)
        for key in ("newton_max_iter", "max_backtracks", "epsilon_decay_iterations"):
            if int(getattr(self, key)) < 1:
                raise ValueError(f"learner.{key} must be >= 1, got {getattr(self, key)}")
        if int(self.dual_threads) < 0:
            raise ValueError(f"learner.dual_threads must be >= 0, got {self.dual_threads}")
        if int(getattr(self, "query_threads", 1)) > 1 and int(self.dual_threads) != 1:
            raise ValueError("learner.query_threads > 1 runs every query chunk on one BLAS thread:"
                             f" learner.dual_threads must then be 1, got {self.dual_threads}")
        if self.return_transform not in RETURN_TRANSFORMS:
            raise ValueError(f"learner.return_transform must be one of {RETURN_TRANSFORMS}, "
                             f"got {self.return_transform!r}")
        parent = getattr(super(), "__post_init__", None)
        if parent is not None:
            parent()


@dataclass(frozen=True)
class LocalDualSolution:
    """Per query (Q rows): eta (Q,), nu (Q, d_c), weights p (Q, n), KL(p||q) (Q,), ESS_p (Q,),
    the bound eps_j used (Q,), Newton iterations (Q,) int, converged / eta_at_bound (Q,) bool and
    the final gradient norm (Q,)."""

    eta: Array
    nu: Array
    weights: Array
    kl: Array
    ess: Array
    epsilon: Array
    iterations: np.ndarray
    converged: np.ndarray
    eta_at_bound: np.ndarray
    grad_norm: Array


def capped_epsilon(epsilon: float, ess_q: Array) -> Array:
    """eps_j = min(eps, 1/2 log ESS_q,j) (Q,): then max_i q_ji <= exp(-eps_j)
    (docs/algorithms.md#sec-9 item 4)."""
    return np.minimum(float(epsilon), 0.5 * np.log(np.maximum(ess_q, 1.0)))


@dataclass(frozen=True)
class GaussianLocality:
    """The locality of Q queries in closed form, log q_ji = -||phi_i - o_j||^2 / (2 h_j^2) - log Z_j
    with the offsets o_j = c^*_j - c-bar (Q, d_c) in the coordinates of the features phi, the
    bandwidths h (Q,) and the log normalisers log Z (Q,) (``Locality.log_normaliser``). The duals
    then form delta / eta + log q in the one exponent GEMM (k + 1 deep) and never read or gather
    a (Q, n) log q (docs/algorithms.md#sec-8.2)."""

    offsets: Array
    bandwidth: Array
    log_normaliser: Array


def closed_form_locality(locality: Locality, centre: Array) -> GaussianLocality | None:
    """The Gaussian kernel of ``locality`` in the duals' coordinates (features centred on
    ``centre``), or None if the locality did not record its queries and normalisers."""
    if locality.queries is None or locality.log_normaliser is None:
        return None
    return GaussianLocality(locality.queries - centre, locality.bandwidth,
                            locality.log_normaliser)


@dataclass(frozen=True)
class _Problem:
    """The data of the duals: z = [R~, phi] (n, k), its moment columns [z, packed z z^T], and log q:
    an explicit (Q, n) array, or the Gaussian kernel as row coefficients (Q, k) of the basis
    [R~, phi, ||phi||^2] (n, k + 1) and a row constant (Q,)."""

    z: Array
    z_moments: Array
    log_q: Array | None
    basis: Array | None = None
    kernel: Array | None = None
    shift: Array | None = None

    def exponents(self, rows: np.ndarray | None, scaled: Array) -> tuple[Array, Array | None]:
        """delta / eta + log q - c (m, n) for ``rows`` (None: all) and the row constants c (m,)
        (None: 0), from scaled = [1, -nu] / eta (m, k)."""
        if self.kernel is None:
            ell = scaled @ self.z.T  # delta / eta (m, n) in one GEMM
            ell += self.log_q if rows is None else self.log_q[rows]
            return ell, None
        kernel = self.kernel if rows is None else self.kernel[rows]
        coefficients = np.concatenate([scaled, kernel[:, -1:]], axis=1)
        coefficients[:, 1:-1] += kernel[:, :-1]
        return coefficients @ self.basis.T, self.shift if rows is None else self.shift[rows]


def _problem(
    returns: Array, features: Array, log_q: Array | None, kernel: GaussianLocality | None = None
) -> _Problem:
    z = np.concatenate([returns[:, None], features], axis=1)
    z_moments = np.concatenate([z, packed_products(z)], axis=1)
    if kernel is None:
        return _Problem(z, z_moments, log_q)
    linear, constant, quadratic = gaussian_coefficients(kernel.offsets, kernel.bandwidth)
    coefficients = np.concatenate([linear, quadratic[:, None]], axis=1)
    shift = constant - kernel.log_normaliser
    basis = np.concatenate([z, np.einsum("ij,ij->i", features, features)[:, None]], axis=1)
    return _Problem(z, z_moments, None, basis, coefficients, shift)


def _evaluate(
    x: Array, rows: np.ndarray | None, problem: _Problem, phi_hat: Array, eps: Array
) -> tuple:
    """Dual value (m,), gradient (m, k), Hessian (m, k, k), unnormalised weights
    q exp(delta / eta - peak) (m, n), their row sums (m,) and KL (m,) at x = [eta, nu] (m, k)
    for the ``rows`` of the problem (None: all; phi_hat and eps are those rows'); k = 1 + d_c."""
    eta, nu = x[:, 0], x[:, 1:]
    direction = np.concatenate([np.ones((x.shape[0], 1)), -nu], axis=1)  # delta = direction . z
    ell, shift = problem.exponents(rows, direction / eta[:, None])
    peak = ell.max(axis=1)
    ell -= peak[:, None]
    np.maximum(ell, EXP_FLOOR, out=ell)  # underflowing exps are slow; they are flushed anyway
    np.exp(ell, out=ell)
    flush_tiny(ell)  # every row keeps its maximum, 1; subnormals would slow the GEMMs down
    total = ell.sum(axis=1)
    log_partition = peak + np.log(total)  # log sum_i q_i exp(delta_i / eta)
    if shift is not None:
        log_partition += shift
    moments = (ell @ problem.z_moments) / total[:, None]  # E_p of [z, z z^T]
    k = x.shape[1]
    mean_z = moments[:, :k]
    cov_z = moments[:, k:][:, packed_indices(k)[2]] - mean_z[:, :, None] * mean_z[:, None, :]
    mean_delta = np.einsum("mk,mk->m", direction, mean_z)
    cov_delta_z = np.einsum("mkl,ml->mk", cov_z, direction)
    var_delta = np.einsum("mk,mk->m", cov_delta_z, direction)
    kl = mean_delta / eta - log_partition
    value = eta * eps + np.einsum("mk,mk->m", nu, phi_hat) + eta * log_partition
    grad = np.concatenate([(eps - kl)[:, None], phi_hat - mean_z[:, 1:]], axis=1)
    hess = np.empty((x.shape[0], k, k))
    hess[:, 0, 0] = var_delta / eta**3
    hess[:, 0, 1:] = hess[:, 1:, 0] = cov_delta_z[:, 1:] / eta[:, None] ** 2
    hess[:, 1:, 1:] = cov_z[:, 1:, 1:] / eta[:, None, None]
    return value, grad, hess, ell, total, kl


def _newton_direction(grad: Array, hess: Array, fixed: np.ndarray | None = None) -> Array:
    """-(H + mu I)^{-1} grad with a small relative damping mu; gradient descent if singular. The
    ``fixed`` rows (m,) bool keep eta: their step solves the nu block alone (step_eta = 0)."""
    if fixed is not None and fixed.any():
        grad, hess = grad.copy(), hess.copy()
        grad[fixed, 0] = 0.0
        hess[fixed, 0, :] = hess[fixed, :, 0] = 0.0
        hess[fixed, 0, 0] = 1.0
    k = grad.shape[1]
    mu = 1e-10 * np.trace(hess, axis1=1, axis2=2) / k + 1e-12
    try:
        step = -np.linalg.solve(hess + mu[:, None, None] * np.eye(k), grad[:, :, None])[..., 0]
    except np.linalg.LinAlgError:
        step = -grad
    bad = ~np.all(np.isfinite(step), axis=1) | (np.einsum("mk,mk->m", step, grad) >= 0)
    step[bad] = -grad[bad]
    return step


def at_lower_bound(grad: Array, eta: Array, eta_min: float, tol: float) -> np.ndarray:
    """The duals (m,) whose eta stays where it is for the next Newton step, which then solves for
    nu alone (docs/algorithms.md#sec-6.3): eta within 2x of eta_min (``eta_at_bound``) while
    dg/deta = eps - KL > 0 still asks for a smaller eta (the bound is active: the KL bound cannot
    bind, as when, late on cart-pole, the returns tied at the cap of 500 hold so much of q's mass
    that KL(p || q) < eps even in the limit eta -> 0), or while nu has not converged there yet
    (eta raced to its bound ahead of nu, whose tilt nu / eta then makes p one-hot; nu first, then
    the sign of dg/deta decides)."""
    near = eta <= 2.0 * eta_min
    if not near.any():
        return near
    return near & ((grad[:, 0] > 0) | (np.linalg.norm(grad[:, 1:], axis=1) >= tol))


def projected_gradient_norm(grad: Array, fixed: np.ndarray) -> Array:
    """||grad g|| (m,) with the eta component left out on the ``fixed`` rows (``at_lower_bound``):
    the optimality measure of the bounded dual, zero at a KKT point."""
    if not fixed.any():
        return np.linalg.norm(grad, axis=1)
    free = grad.copy()
    free[fixed, 0] = 0.0
    return np.linalg.norm(free, axis=1)


def _max_step(eta: Array, step_eta: Array, config: LocalDualConfig) -> Array:
    """Step lengths (m,) keeping eta inside (eta_min, eta_max) by the fraction-to-boundary rule
    and above eta / eta_max_shrink."""
    frac = config.fraction_to_boundary
    lowest = np.maximum(eta / config.eta_max_shrink, eta - frac * (eta - config.eta_min))
    with np.errstate(divide="ignore", invalid="ignore"):
        down = np.where(step_eta < 0, (eta - lowest) / -step_eta, np.inf)
        up = np.where(step_eta > 0, frac * (config.eta_max - eta) / step_eta, np.inf)
    return np.minimum(1.0, np.minimum(down, up))


@dataclass
class _Iterates:
    """The Newton iterates x = [eta, nu] (Q, k) of all duals and their evaluations, updated in
    place row by row: value, grad, hess, unnormalised weights, their row sums, KL."""

    x: Array
    value: Array
    grad: Array
    hess: Array
    weights: Array
    totals: Array
    kl: Array

    def accept(self, rows: np.ndarray, trial: Array, evaluation: tuple, ok: np.ndarray) -> None:
        names = ("x", "value", "grad", "hess", "weights", "totals", "kl")
        if ok.all() and rows.size == self.x.shape[0]:  # every row moved: take the new arrays
            for name, new in zip(names, (trial, *evaluation), strict=True):
                setattr(self, name, new)
            return
        keep = slice(None) if ok.all() else ok  # avoid copying (m, n) arrays twice
        for name, new in zip(names, (trial, *evaluation), strict=True):
            getattr(self, name)[rows[keep]] = new[keep]


def _armijo(
    it: _Iterates, rows: np.ndarray, step: Array, problem: _Problem, phi_hat: Array,
    epsilon: Array, config: LocalDualConfig,
) -> np.ndarray:
    """Backtracking from the longest admissible step along ``step`` (m, k) for ``rows``,
    evaluating only the still-pending rows; returns the rows that found no acceptable step."""
    alpha = _max_step(it.x[rows, 0], step[:, 0], config)
    slope = np.einsum("mk,mk->m", it.grad[rows], step)
    pending = np.arange(rows.size)
    for _ in range(int(config.max_backtracks)):
        r = rows[pending]
        trial = it.x[r] + alpha[pending, None] * step[pending]
        # all rows pending (the first trial of the first steps): no (m, n) gather of log q
        evaluation = _evaluate(trial, None if r.size == it.x.shape[0] else r, problem,
                               phi_hat[r], epsilon[r])
        decrease = it.value[r] + config.armijo * alpha[pending] * slope[pending]
        ok = np.isfinite(evaluation[0]) & (evaluation[0] <= decrease)
        it.accept(r, trial, evaluation, ok)
        pending = pending[~ok]
        alpha[pending] *= 0.5
        if pending.size == 0:
            break
    return rows[pending]


def solve_local_duals(
    log_q: Array,
    returns: Array,
    features: Array,
    epsilon: Array,
    config: LocalDualConfig,
    q: Array | None = None,
    start: Array | None = None,
    kernel: GaussianLocality | None = None,
) -> LocalDualSolution:
    """Solve the Q local duals. log_q (Q, n) row-normalised, returns R~ (n,), features phi (n, d_c)
    centred, epsilon (Q,) per-query bounds (already capped), q = exp(log q) (Q, n) if the caller
    has it already, start x = [eta, nu] (Q, 1 + d_c) per query (e.g. from ``warm_starts``); without
    it every dual starts at eta = config.eta0, nu = 0. ``kernel``: log q in closed form (the
    Gaussian locality of the same queries), used in place of log_q inside the Newton method
    (the same duals up to rounding, without the (Q, n) reads and gathers of log q)."""
    with blas_threads(config.dual_threads):
        problem = _problem(np.asarray(returns, dtype=np.float64),
                           np.asarray(features, np.float64), log_q, kernel)
        phi_hat = (np.exp(log_q) if q is None else q) @ problem.z[:, 1:]
        if start is None:
            x = np.zeros((log_q.shape[0], problem.z.shape[1]))
            x[:, 0] = config.eta0
        else:
            x = np.array(start, dtype=np.float64)
        return _solve(problem, phi_hat, epsilon, config, x)


def seed_rows(count: int, stride: int) -> np.ndarray:
    """The seed queries of the warm starts among ``count`` queries: every ``stride``-th one
    (none if stride <= 1, docs/algorithms.md#sec-6.3)."""
    return np.arange(0, count, int(stride)) if int(stride) > 1 and count > 1 else np.arange(0)


def warm_starts(queries: Array, seeds: Array, solution: LocalDualSolution) -> Array | None:
    """Start points x = [eta, nu] (m, 1 + d_c) for box-normalised queries (m, d_c): the solution of
    the nearest of the seed queries (s, d_c) that ``solution`` solved and that converged
    (docs/algorithms.md#sec-6.3); ties go to the first seed. None (cold starts) if no seed
    converged."""
    usable = np.flatnonzero(solution.converged & ~solution.eta_at_bound)
    if usable.size == 0:
        return None
    nearest = usable[np.argmin(squared_distances(queries, seeds[usable]), axis=1)]
    return np.concatenate([solution.eta[nearest, None], solution.nu[nearest]], axis=1)


def _optimality(it: _Iterates, config: LocalDualConfig) -> tuple[np.ndarray, Array]:
    """The rows whose eta rests on its lower bound (``at_lower_bound``) and every row's projected
    gradient norm, the stopping measure of the Newton method."""
    fixed = at_lower_bound(it.grad, it.x[:, 0], config.eta_min, config.newton_tol)
    return fixed, projected_gradient_norm(it.grad, fixed)


def _solve(
    problem: _Problem, phi_hat: Array, epsilon: Array, config: LocalDualConfig, x: Array
) -> LocalDualSolution:
    """The damped Newton method for every row of the problem from x = [eta, nu] (m, k)."""
    epsilon = np.asarray(epsilon, dtype=np.float64)
    it = _Iterates(x, *_evaluate(x, None, problem, phi_hat, epsilon))
    iterations = np.zeros(x.shape[0], dtype=np.int64)
    stalled = np.zeros(x.shape[0], dtype=bool)
    for _ in range(int(config.newton_max_iter)):
        fixed, grad_norm = _optimality(it, config)
        rows = np.flatnonzero((grad_norm >= config.newton_tol) & ~stalled)
        if rows.size == 0:
            break
        iterations[rows] += 1
        step = _newton_direction(it.grad[rows], it.hess[rows], fixed[rows])
        stalled[_armijo(it, rows, step, problem, phi_hat, epsilon, config)] = True
    grad_norm = _optimality(it, config)[1]
    eta = it.x[:, 0]
    weights = it.weights
    weights /= it.totals[:, None]  # the solver's own array: normalise in place
    return LocalDualSolution(
        eta=eta,
        nu=it.x[:, 1:],
        weights=weights,
        kl=it.kl,
        ess=1.0 / np.einsum("ij,ij->i", weights, weights),
        epsilon=epsilon,
        iterations=iterations,
        converged=grad_norm < config.newton_tol,
        eta_at_bound=(eta <= 2.0 * config.eta_min) | (eta >= 0.5 * config.eta_max),
        grad_norm=grad_norm,
    )


def reference_solution(
    q: Array, ess_q: Array, epsilon: Array, eta_max: float, context_dim: int
) -> LocalDualSolution:
    """p = q (Q, n) without solving, for degenerate (all-equal) returns (docs/algorithms.md#sec-9
    item 13); eta is reported as eta_max, the limit in which the dual's weights equal q, and
    nu = 0."""
    count = q.shape[0]
    zeros = np.zeros(count)
    return LocalDualSolution(
        eta=np.full(count, float(eta_max)), nu=np.zeros((count, context_dim)), weights=q, kl=zeros,
        ess=np.asarray(ess_q, dtype=np.float64), epsilon=np.asarray(epsilon, dtype=np.float64),
        iterations=np.zeros(count, dtype=np.int64), converged=np.ones(count, dtype=bool),
        eta_at_bound=np.zeros(count, dtype=bool), grad_norm=zeros,
    )
