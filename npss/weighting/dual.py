"""The REPS dual in global and local form, its weights and the L-BFGS-B solver.

docs/algorithms.md#sec-3 (paper Eqs. 5-6). One function serves both forms: the reference weights
q enter only as the ``b`` weights of a log-sum-exp, carried as log q (None = uniform 1/n)::

    g(eta, v) = eta eps + v.phi_hat + eta log sum_i q_i exp(delta_i / eta)
                + sum_k lambda_k v_k^2 / 2
    delta_i   = R_i - v.phi(c_i),      phi_hat = sum_i q_i phi(c_i)
    p_i       = q_i exp(delta_i / eta) / sum_j q_j exp(delta_j / eta)                  (Eq. 5)

The v.phi_hat term, which the paper's Eq. 6 omits, is kept (docs/algorithms.md#sec-3.3): without
it the dual is unbounded below, and with it grad_v g = phi_hat - E_p[phi] (+ lambda v), i.e.
feature matching. The penalty is lambda_V ||v||^2 / 2 (scalar lambda, docs/algorithms.md#sec-5.4)
or a per-feature vector lambda_k, which is the same dual after rescaling the features (used to
precondition L-BFGS-B).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.special import logsumexp

from npss.samples import Array


@dataclass(frozen=True)
class DualSolution:
    """Result of :func:`solve_dual` with the post-solve checks of docs/algorithms.md#sec-3.8."""

    eta: float
    v: Array
    weights: Array
    """p (n,), sums to 1."""
    kl: float
    """KL(p || q)."""
    ess: float
    """1 / sum p_i^2."""
    iterations: int
    converged: bool
    message: str
    kl_ok: bool
    """|KL - epsilon| <= kl_tolerance * epsilon."""
    eta_at_bound: bool
    """eta ended on (or within 1e-9 relative of) one of its bounds: a collapse signal."""
    value: float
    """The dual value g at the solution."""


def _log_q(log_base_weights: Array | None, n: int) -> Array:
    """Normalised log reference weights (n,); None means uniform 1/n."""
    if log_base_weights is None:
        return np.full(n, -np.log(n))
    log_q = np.asarray(log_base_weights, dtype=np.float64)
    if log_q.shape != (n,):
        raise ValueError(f"log_base_weights must have shape ({n},), got {log_q.shape}")
    if np.any(np.isnan(log_q)) or not np.any(np.isfinite(log_q)) or np.any(log_q == np.inf):
        raise ValueError("log_base_weights must be finite or -inf, with at least one finite entry")
    return log_q - logsumexp(log_q)


def _check(returns: Array, features: Array) -> tuple[Array, Array]:
    returns = np.asarray(returns, dtype=np.float64)
    features = np.asarray(features, dtype=np.float64)
    if returns.ndim != 1 or returns.shape[0] < 1:
        raise ValueError(f"returns must have shape (n,) with n >= 1, got {returns.shape}")
    if features.ndim != 2 or features.shape[0] != returns.shape[0]:
        raise ValueError(
            f"features must have shape ({returns.shape[0]}, k), got {features.shape}"
        )
    if not (np.all(np.isfinite(returns)) and np.all(np.isfinite(features))):
        raise ValueError("returns and features must be finite")
    return returns, features


def _penalty(penalty: float | Array, k: int) -> float | Array:
    """A validated penalty: a scalar >= 0 or a (k,) array >= 0."""
    value = np.asarray(penalty, dtype=np.float64)
    if value.ndim == 0:
        value = float(value)
    elif value.shape != (k,):
        raise ValueError(f"penalty must be a scalar or have shape ({k},), got {value.shape}")
    if not np.all(np.asarray(value) >= 0):
        raise ValueError(f"penalty must be >= 0, got {penalty}")
    return value


def _dual(
    x: Array,
    returns: Array,
    features: Array,
    epsilon: float,
    log_q: Array,
    phi_hat: Array,
    penalty: float | Array,
) -> tuple[float, Array, Array, float, float]:
    """(g, grad, p, log-sum-exp, E_p[delta]) for normalised log q and phi_hat = q @ features."""
    eta, v = float(x[0]), x[1:]
    if not eta > 0:
        raise ValueError(f"the dual needs eta > 0, got {eta}")
    delta = returns - features @ v
    z = log_q + delta / eta
    z_max = np.max(z)
    # max subtracted: never exponentiate raw delta (docs/algorithms.md#sec-3.5)
    w = np.exp(z - z_max)
    total = w.sum()
    p = w / total
    lse = z_max + np.log(total)
    mean_delta = float(p @ delta)
    g = eta * epsilon + v @ phi_hat + eta * lse + 0.5 * np.sum(penalty * v * v)
    grad = np.empty_like(x)
    grad[0] = epsilon + lse - mean_delta / eta  # docs/algorithms.md#sec-3.6
    grad[1:] = phi_hat - features.T @ p + penalty * v
    return float(g), grad, p, float(lse), mean_delta


def reps_dual(
    x: Array,
    returns: Array,
    features: Array,
    epsilon: float,
    log_base_weights: Array | None = None,
    penalty: float | Array = 0.0,
) -> tuple[float, Array]:
    """The dual g and its gradient at x = [eta, *v] (1 + k,), for ``minimize(..., jac=True)``.

    Parameters
    ----------
    x : (1 + k,) eta > 0 followed by the multipliers v.
    returns : (n,) returns R (standardised by the learners).
    features : (n, k) context features phi(c_i); k may be 0 (plain episodic REPS).
    epsilon : the KL bound.
    log_base_weights : (n,) log q (normalised here), or None for q = 1/n (global form).
    penalty : lambda_V of the (lambda_V / 2) ||v||^2 term, or per-feature values (k,).
    """
    returns, features = _check(returns, features)
    x = np.asarray(x, dtype=np.float64)
    if x.shape != (1 + features.shape[1],):
        raise ValueError(f"x must have shape ({1 + features.shape[1]},), got {x.shape}")
    log_q = _log_q(log_base_weights, returns.shape[0])
    phi_hat = np.exp(log_q) @ features
    penalty = _penalty(penalty, features.shape[1])
    g, grad, *_ = _dual(x, returns, features, epsilon, log_q, phi_hat, penalty)
    return g, grad


def reps_weights(
    eta: float,
    v: Array,
    returns: Array,
    features: Array,
    log_base_weights: Array | None = None,
) -> Array:
    """Eq. 5: p_i proportional to q_i exp((R_i - v.phi_i) / eta), normalised by log-sum-exp."""
    returns, features = _check(returns, features)
    if not eta > 0:
        raise ValueError(f"reps_weights needs eta > 0, got {eta}")
    z = _log_q(log_base_weights, returns.shape[0]) + (returns - features @ np.asarray(v)) / eta
    return np.exp(z - logsumexp(z))


def kl_divergence(p: Array, q: Array) -> float:
    """KL(p || q) = sum p_i log(p_i / q_i), with 0 log 0 = 0; p and q (n,) each sum to 1."""
    p, q = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 1:
        raise ValueError(f"p and q must be 1-D of equal shape, got {p.shape} and {q.shape}")
    support = p > 0
    if np.any(q[support] <= 0):
        raise ValueError("KL(p || q) is infinite: p > 0 where q = 0")
    return float(np.sum(p[support] * (np.log(p[support]) - np.log(q[support]))))


def effective_sample_size(p: Array) -> float:
    """ESS = (sum p)^2 / sum p^2, i.e. 1 / sum p_i^2 for normalised weights
    (docs/algorithms.md#sec-3.4)."""
    p = np.asarray(p, dtype=np.float64)
    return float(p.sum() ** 2 / np.sum(p**2))


def solve_dual(
    returns: Array,
    features: Array,
    epsilon: float,
    *,
    penalty: float | Array = 0.0,
    log_base_weights: Array | None = None,
    eta0: float = 1.0,
    v0: Array | None = None,
    eta_bounds: tuple[float, float] = (1e-6, 1e6),
    maxiter: int = 1000,
    gtol: float = 1e-6,
    ftol: float = 1e-12,
    kl_tolerance: float = 0.1,
) -> DualSolution:
    """Minimise the dual with L-BFGS-B and the analytic gradient, from x0 = [eta0, v0 (or 0)].

    ``gtol`` and ``ftol`` are scipy's L-BFGS-B tolerances (projected gradient, relative
    reduction). The checks of docs/algorithms.md#sec-3.8 are reported, never enforced: kl_ok,
    eta_at_bound.
    """
    returns, features = _check(returns, features)
    if not epsilon > 0:
        raise ValueError(f"epsilon must be > 0, got {epsilon}")
    low, high = (float(b) for b in eta_bounds)
    if not 0 < low < high:
        raise ValueError(f"eta_bounds must satisfy 0 < low < high, got {eta_bounds}")
    n, k = features.shape
    penalty = _penalty(penalty, k)
    log_q = _log_q(log_base_weights, n)
    phi_hat = np.exp(log_q) @ features
    # No p can be further from q than a point mass on its least likely sample, KL = -log q_min:
    # a larger bound cannot bind, and taken as it is (e.g. 1e300) it overflows the dual.
    largest = float(np.max(-log_q[np.isfinite(log_q)]))
    epsilon = min(float(epsilon), largest) if largest > 0 else float(epsilon)
    # The solver works on y = [log eta, v] (docs/algorithms.md#sec-3.8): the same minimum, but when
    # the KL bound cannot bind (e.g. most returns tied at the maximum, late in cart-pole) eta runs
    # to its lower bound in a few steps instead of crawling there in thousands.
    y0 = np.zeros(1 + k)
    y0[0] = np.log(min(max(float(eta0), low), high))
    if v0 is not None:
        y0[1:] = np.asarray(v0, dtype=np.float64).reshape(k)

    def fun(y: Array) -> tuple[float, Array]:
        x = np.concatenate([[np.exp(y[0])], y[1:]])
        g, grad, *_ = _dual(x, returns, features, epsilon, log_q, phi_hat, penalty)
        grad = grad.copy()
        grad[0] *= x[0]  # dg/dlog(eta) = eta dg/deta
        return g, grad

    result = minimize(
        fun,
        y0,
        jac=True,
        method="L-BFGS-B",
        bounds=[(np.log(low), np.log(high))] + [(None, None)] * k,
        options={"maxiter": int(maxiter), "gtol": gtol, "ftol": ftol},
    )
    x = np.concatenate([[np.exp(result.x[0])], result.x[1:]])
    eta = float(x[0])
    g, _, p, lse, mean_delta = _dual(x, returns, features, epsilon, log_q, phi_hat, penalty)
    kl = max(mean_delta / eta - lse, 0.0)  # log p_i = log q_i + delta_i / eta - lse
    return DualSolution(
        eta=eta,
        v=x[1:].copy(),
        weights=p,
        kl=kl,
        ess=effective_sample_size(p),
        iterations=int(result.nit),
        converged=bool(result.success),
        message=str(result.message),
        kl_ok=bool(abs(kl - epsilon) <= kl_tolerance * epsilon),
        eta_at_bound=bool(eta <= low * (1 + 1e-9) or eta >= high * (1 - 1e-9)),
        value=g,
    )
