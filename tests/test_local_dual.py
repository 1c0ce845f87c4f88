"""npss.weighting.local_duals: the batched Newton against per-query scipy.optimize.minimize of the
dual written with scipy.special.logsumexp(..., b=q), and the optimality conditions
(docs/algorithms.md#sec-3)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize
from scipy.special import logsumexp

import npss
from npss.preprocessing import linear_features, standardise_returns
from npss.weighting.local_duals import (
    GaussianLocality,
    LocalDualConfig,
    capped_epsilon,
    seed_rows,
    solve_local_duals,
    warm_starts,
)
from npss.weighting.locality import LocalityConfig, adaptive_locality


def scipy_dual(x: np.ndarray, q: np.ndarray, returns: np.ndarray, phi: np.ndarray, eps: float):
    """g(eta, nu) = eta eps + nu.phi_hat + eta log sum_i q_i exp((R_i - nu.phi_i) / eta)."""
    eta, nu = x[0], x[1:]
    return eta * eps + nu @ (q @ phi) + eta * logsumexp((returns - phi @ nu) / eta, b=q)


def local_problem(seed: int, n: int = 400, queries: int = 6, dc: int = 2):
    rng = np.random.default_rng(seed)
    contexts = rng.uniform(size=(n, dc))
    raw = np.sin(3 * contexts[:, 0]) + contexts[:, -1] ** 2 + 0.5 * rng.normal(size=n)
    returns, _ = standardise_returns(raw)
    locality = adaptive_locality(rng.uniform(size=(queries, dc)), contexts, LocalityConfig(), 40)
    return locality, returns, linear_features(contexts)


def test_batched_newton_equals_per_query_scipy() -> None:
    locality, returns, phi = local_problem(0)
    eps = capped_epsilon(1.0, locality.ess)
    sol = solve_local_duals(locality.log_q, returns, phi, eps, LocalDualConfig())
    assert sol.converged.all() and sol.iterations.max() <= 12
    for j in range(locality.q.shape[0]):
        ref = minimize(scipy_dual, np.r_[1.0, np.zeros(phi.shape[1])],
                       args=(locality.q[j], returns, phi, eps[j]), method="L-BFGS-B",
                       bounds=[(1e-6, 1e6)] + [(None, None)] * phi.shape[1],
                       options=dict(ftol=1e-15, gtol=1e-10, maxiter=5000))
        ours = scipy_dual(np.r_[sol.eta[j], sol.nu[j]], locality.q[j], returns, phi, eps[j])
        assert ours <= ref.fun + 1e-10
        np.testing.assert_allclose(np.r_[sol.eta[j], sol.nu[j]], ref.x, rtol=2e-4, atol=2e-4)
        delta = (returns - phi @ sol.nu[j]) / sol.eta[j]
        p = locality.q[j] * np.exp(delta - logsumexp(delta, b=locality.q[j]))
        np.testing.assert_allclose(sol.weights[j], p, rtol=1e-9, atol=1e-300)


def test_optimum_meets_the_kl_bound_and_matches_features() -> None:
    locality, returns, phi = local_problem(1, queries=20, dc=3)
    eps = capped_epsilon(1.0, locality.ess)
    sol = solve_local_duals(locality.log_q, returns, phi, eps, LocalDualConfig(), q=locality.q)
    p = sol.weights
    kl = np.sum(np.where(p > 0, p * (np.log(np.where(p > 0, p, 1)) - locality.log_q), 0), axis=1)
    np.testing.assert_allclose(kl, eps, atol=1e-7)
    np.testing.assert_allclose(sol.kl, kl, atol=1e-9)
    np.testing.assert_allclose(p @ phi, locality.q @ phi, atol=1e-7)
    np.testing.assert_allclose(p.sum(axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(sol.ess, 1.0 / np.sum(p**2, axis=1), rtol=1e-12)
    assert not sol.eta_at_bound.any()


def test_fifo_mixture_of_generations_converges() -> None:
    """Five generations of shrinking policies in one memory give skewed standardised returns;
    without the eta shrink cap some Newton runs overshoot to tiny eta and stall."""
    task = npss.make_task("quadratic", param_dim=30, context_dim=3)
    rng = np.random.default_rng(3)
    contexts = task.sample_contexts(600, rng)
    generation = (np.arange(600) * 5 // 600)[:, None]
    thetas = (task.optimum(contexts) + 0.6 * 0.8**generation * rng.normal(size=(600, 30))
              + 0.5 * 0.7**generation * np.cos(contexts @ rng.normal(size=(3, 30))))
    returns, _ = standardise_returns(task.evaluate(thetas, contexts))
    normalised = (contexts + 1.0) / 2.0
    locality = adaptive_locality(rng.uniform(size=(200, 3)), normalised, LocalityConfig(), 120)
    eps = capped_epsilon(1.0, locality.ess)
    sol = solve_local_duals(locality.log_q, returns, linear_features(normalised), eps,
                            LocalDualConfig())
    assert sol.converged.all() and sol.iterations.max() <= 10
    np.testing.assert_allclose(sol.kl, eps, atol=1e-7)


def test_returns_tied_at_their_cap_stop_at_the_eta_bound_with_matched_features() -> None:
    """When the returns tied at their maximum (cart-pole's cap of 500) hold so much of q's mass
    that KL(p || q) < eps even as eta -> 0, the bound cannot bind: eta stops at its lower bound
    (dg/deta > 0 there) and Newton solves for nu alone. Every dual converges on the projected
    gradient, p matches the features and keeps KL <= eps, and a bounded scipy solve finds no
    lower dual value than the rest of the way to eta_min gives; before, most of these duals ran
    50 iterations without converging, some with p one-hot and KL > eps."""
    rng = np.random.default_rng(0)
    n = 300
    contexts = rng.uniform(size=(n, 2))
    raw = np.where(rng.uniform(size=n) < 0.6, 500.0, rng.uniform(100.0, 499.0, size=n))
    returns, _ = standardise_returns(raw)
    locality = adaptive_locality(rng.uniform(size=(60, 2)), contexts, LocalityConfig(), 24)
    eps = capped_epsilon(1.0, locality.ess)
    phi = linear_features(contexts)
    config = LocalDualConfig()
    sol = solve_local_duals(locality.log_q, returns, phi, eps, config, q=locality.q)
    top = raw == raw.max()
    bound = sol.eta_at_bound
    assert bound.sum() >= 30  # the case under test, for most queries
    # Near eta_min the exponents delta / eta are ~1e6, and their rounding can stop the line
    # search just short of the tolerance: on an AVX-512 CPU one of these 60 duals stalls at a
    # projected gradient of 2.3e-7 (tolerance 1e-7), on others none. The failure this guards
    # against ran 50 iterations with p one-hot and KL > eps.
    assert np.count_nonzero(~sol.converged) <= 2 and np.all(sol.grad_norm < 10 * config.newton_tol)
    assert sol.iterations.max() <= 30
    assert np.all(sol.eta[bound] <= 2 * config.eta_min)
    assert np.all(sol.kl[bound] < eps[bound])  # the bound cannot bind: KKT with dg/deta > 0
    np.testing.assert_allclose(sol.kl[~bound], eps[~bound], atol=1e-7)  # the others: it binds
    np.testing.assert_allclose(sol.weights @ phi, locality.q @ phi, atol=1e-6)
    assert np.all(sol.weights[bound][:, ~top].sum(axis=1) < 1e-12)  # p lives on the tied returns
    for j in np.flatnonzero(bound)[:6]:
        x = np.r_[sol.eta[j], sol.nu[j]]
        ours = scipy_dual(x, locality.q[j], returns, phi, eps[j])
        refs = [minimize(scipy_dual, start, args=(locality.q[j], returns, phi, eps[j]),
                         method="L-BFGS-B", bounds=[(config.eta_min, 1e6)] + [(None, None)] * 2,
                         options=dict(ftol=1e-15, gtol=1e-12, maxiter=5000))
                for start in (x, np.r_[1.0, 0.0, 0.0])]  # from our optimum, and cold
        # eta stops within 2x of eta_min, where g still falls by (eps - KL) per unit of eta
        best = min(ref.fun for ref in refs)
        assert ours - (eps[j] - sol.kl[j]) * (sol.eta[j] - config.eta_min) <= best + 1e-10
        np.testing.assert_allclose(refs[0].x[0], config.eta_min)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), tied=st.floats(0.2, 0.95), cap=st.floats(1.0, 1e3))
def test_every_dual_converges_within_its_budget_whatever_share_of_returns_ties(
    seed: int, tied: float, cap: float
) -> None:
    """Any share of returns tied at their maximum, any return scale: every local dual converges
    (on the projected gradient where eta rests on its lower bound), keeps KL(p || q) <= eps and
    matches the features. At eta ~ eta_min a nu-gradient of ~1e-6 can be the end: the decrease
    a further step would bring, ~||grad||^2 eta / Var_p(phi), is below the float64 resolution of
    the dual's value, and Armijo stops the row (measured over 300 such problems: 34 rows of 7200,
    at 1.1e-7 to 1.1e-6; the solver before the active bound left gradients of 0.1-0.3)."""
    rng = np.random.default_rng(seed)
    contexts = rng.uniform(size=(200, 2))
    raw = np.where(rng.uniform(size=200) < tied, cap, cap * rng.uniform(0.0, 0.99, size=200))
    returns, degenerate = standardise_returns(raw)
    if degenerate:
        return
    locality = adaptive_locality(rng.uniform(size=(24, 2)), contexts, LocalityConfig(), 24)
    eps = capped_epsilon(1.0, locality.ess)
    phi = linear_features(contexts)
    sol = solve_local_duals(locality.log_q, returns, phi, eps, LocalDualConfig(), q=locality.q)
    assert np.all(sol.converged | (sol.eta_at_bound & (sol.grad_norm < 1e-5)))
    assert np.all(sol.kl <= eps + 1e-7)
    np.testing.assert_allclose(sol.weights @ phi, locality.q @ phi, atol=1e-5)


def test_warm_starts_from_the_nearest_seed_match_cold_starts() -> None:
    """Seeds (every stride-th query) start cold, every query from its nearest seed's solution
    (docs/algorithms.md#sec-6.3): the same optimum to the Newton tolerance, fewer iterations,
    deterministic."""
    rng = np.random.default_rng(4)
    contexts = rng.uniform(size=(1500, 3))
    raw = np.sin(3 * contexts[:, 0]) + contexts[:, 2] ** 2 + 0.3 * rng.normal(size=1500)
    returns, _ = standardise_returns(raw)
    queries = rng.uniform(size=(160, 3))
    locality = adaptive_locality(queries, contexts, LocalityConfig(), 120)
    eps = capped_epsilon(1.0, locality.ess)
    phi = linear_features(contexts)
    config = LocalDualConfig()
    cold = solve_local_duals(locality.log_q, returns, phi, eps, config, q=locality.q)
    seeds = seed_rows(160, config.dual_seed_stride)
    assert seeds.tolist() == list(range(0, 160, 8)) and seed_rows(160, 1).size == 0
    seeded = solve_local_duals(locality.log_q[seeds], returns, phi, eps[seeds], config)
    start = warm_starts(queries, queries[seeds], seeded)
    np.testing.assert_array_equal(start[seeds], np.c_[seeded.eta, seeded.nu])
    warm = solve_local_duals(locality.log_q, returns, phi, eps, config, q=locality.q, start=start)
    again = solve_local_duals(locality.log_q, returns, phi, eps, config, q=locality.q, start=start)
    assert cold.converged.all() and warm.converged.all()
    assert warm.iterations.mean() < 0.7 * cold.iterations.mean()
    assert warm.iterations[seeds].max() <= 1
    np.testing.assert_allclose(warm.eta, cold.eta, rtol=1e-5)
    np.testing.assert_allclose(warm.weights, cold.weights, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(warm.kl, cold.kl, atol=1e-7)
    np.testing.assert_allclose(warm.ess, cold.ess, rtol=1e-6)
    for field in ("eta", "nu", "weights", "iterations"):
        np.testing.assert_array_equal(getattr(again, field), getattr(warm, field))
    # seeds that did not converge are never used; none usable: cold starts
    stuck = dataclasses.replace(seeded, converged=np.zeros(seeds.size, dtype=bool))
    assert warm_starts(queries, queries[seeds], stuck) is None


def test_closed_form_gaussian_locality_gives_the_same_duals() -> None:
    """log q in closed form (the kernel's row coefficients in the exponent GEMM) instead of the
    (Q, n) array: the same duals to the Newton tolerance, including widened bandwidths
    (docs/algorithms.md#sec-8.2)."""
    rng = np.random.default_rng(7)
    contexts = rng.uniform(size=(800, 3))
    returns, _ = standardise_returns(np.cos(4 * contexts[:, 1]) + 0.3 * rng.normal(size=800))
    queries = np.r_[rng.uniform(size=(30, 3)), [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]]]
    locality = adaptive_locality(queries, contexts, LocalityConfig(), 120)
    assert locality.widenings.max() > 0
    np.testing.assert_allclose(
        locality.log_normaliser,
        logsumexp(-0.5 * cdist_squared(queries, contexts) / locality.bandwidth[:, None] ** 2,
                  axis=1), rtol=1e-12)
    eps = capped_epsilon(1.0, locality.ess)
    phi = linear_features(contexts)
    kernel = GaussianLocality(queries - contexts.mean(axis=0), locality.bandwidth,
                              locality.log_normaliser)
    plain = solve_local_duals(locality.log_q, returns, phi, eps, LocalDualConfig(), q=locality.q)
    closed = solve_local_duals(locality.log_q, returns, phi, eps, LocalDualConfig(), q=locality.q,
                               kernel=kernel)
    assert plain.converged.all() and closed.converged.all()
    np.testing.assert_allclose(closed.eta, plain.eta, rtol=1e-5)
    np.testing.assert_allclose(closed.weights, plain.weights, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(closed.kl, plain.kl, atol=1e-7)
    np.testing.assert_allclose(closed.kl, eps, atol=1e-7)
    np.testing.assert_allclose(closed.ess, plain.ess, rtol=1e-6)


def cdist_squared(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return ((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2)


def test_epsilon_cap() -> None:
    np.testing.assert_allclose(capped_epsilon(1.0, np.array([1.0, 4.0, 1e6])),
                               [0.0, 0.5 * np.log(4.0), 1.0])


def test_one_point_neighbourhoods_do_not_crash_and_are_flagged() -> None:
    rng = np.random.default_rng(2)
    n = 100
    returns, _ = standardise_returns(rng.normal(size=n))
    phi = linear_features(rng.uniform(size=(n, 2)))
    log_w = np.full((3, n), -60.0)
    log_w[0, 5] = 0.0  # q nearly one-hot on sample 5
    log_w[1, :2] = 0.0  # two neighbours
    log_w[2, 7] = 0.0
    log_w[2, 8] = -3.0  # one dominant neighbour and a weak second one
    log_q = log_w - logsumexp(log_w, axis=1, keepdims=True)
    ess_q = 1.0 / np.sum(np.exp(log_q) ** 2, axis=1)
    eps = capped_epsilon(1.0, ess_q)
    assert eps[0] < 1e-20 and eps[1] == pytest.approx(0.5 * np.log(2))
    sol = solve_local_duals(log_q, returns, phi, eps, LocalDualConfig())
    assert np.all(np.isfinite(sol.weights)) and np.all(np.isfinite(sol.eta))
    np.testing.assert_allclose(sol.weights.sum(axis=1), 1.0)
    assert np.all(sol.kl <= eps + 1e-6)
    assert sol.weights[0, 5] == pytest.approx(1.0)
    # every row either converged or says why it did not
    assert np.all(sol.converged | sol.eta_at_bound | (sol.iterations == 50))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), shift=st.floats(-5.0, 5.0))
def test_weights_are_invariant_to_a_return_shift(seed: int, shift: float) -> None:
    locality, returns, phi = local_problem(seed, n=150, queries=3)
    eps = capped_epsilon(0.7, locality.ess)
    base = solve_local_duals(locality.log_q, returns, phi, eps, LocalDualConfig())
    shifted = solve_local_duals(locality.log_q, returns + shift, phi, eps, LocalDualConfig())
    np.testing.assert_allclose(shifted.weights, base.weights, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(shifted.eta, base.eta, rtol=1e-6)


@pytest.mark.parametrize(
    ("key", "value"),
    [("epsilon", 0.0), ("eta_min", -1.0), ("eta0", 1e7), ("newton_tol", 0.0),
     ("eta_max_shrink", 1.0),
     ("newton_max_iter", 0), ("fraction_to_boundary", 1.0), ("armijo", 0.6),
     ("max_backtracks", 0), ("dual_seed_stride", -1)],
)
def test_config_validation_names_the_key(key: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"learner.{key}"):
        LocalDualConfig(**{key: value})
