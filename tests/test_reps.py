"""npss.weighting.dual: the dual against a naive scipy formula, its gradient against finite
differences, the solver's optimality conditions, and the invariances of
docs/algorithms.md#sec-3.7."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import check_grad
from scipy.special import logsumexp
from scipy.stats import entropy

from npss.weighting.dual import (
    effective_sample_size,
    kl_divergence,
    reps_dual,
    reps_weights,
    solve_dual,
)


def problem(rng: np.random.Generator, n: int = 60, k: int = 3, local: bool = False):
    returns = rng.normal(size=n)
    features = rng.normal(size=(n, k))
    log_q = rng.normal(size=n) if local else None
    return returns, features, log_q


def naive_dual(x, returns, features, epsilon, q, penalty):
    """Spec docs/algorithms.md#sec-3.2 typed directly, with scipy's weighted logsumexp."""
    eta, v = x[0], x[1:]
    phi_hat = q @ features
    lse = logsumexp((returns - features @ v) / eta, b=q)
    return eta * epsilon + v @ phi_hat + eta * lse + 0.5 * np.sum(penalty * v**2)


@pytest.mark.parametrize("local", [False, True])
@pytest.mark.parametrize("penalty", [0.0, 0.3, np.array([0.1, 0.0, 2.0])])
def test_value_matches_naive_formula(rng, local, penalty):
    returns, features, log_q = problem(rng, local=local)
    q = np.full(60, 1 / 60) if log_q is None else np.exp(log_q) / np.exp(log_q).sum()
    for _ in range(5):
        x = np.r_[rng.uniform(0.2, 3.0), rng.normal(size=3)]
        g, _ = reps_dual(x, returns, features, 0.5, log_q, penalty)
        assert g == pytest.approx(naive_dual(x, returns, features, 0.5, q, penalty), rel=1e-12)


@pytest.mark.parametrize("local", [False, True])
def test_gradient_matches_finite_differences(rng, local):
    returns, features, log_q = problem(rng, local=local)
    penalty = np.array([0.1, 0.0, 2.0])
    for _ in range(5):
        x = np.r_[rng.uniform(0.3, 3.0), rng.normal(size=3)]
        err = check_grad(lambda y: reps_dual(y, returns, features, 0.7, log_q, penalty)[0],
                         lambda y: reps_dual(y, returns, features, 0.7, log_q, penalty)[1], x)
        assert err < 1e-5 * max(1.0, np.linalg.norm(reps_dual(x, returns, features, 0.7,
                                                              log_q, penalty)[1]))


@pytest.mark.parametrize("local", [False, True])
def test_optimum_binds_kl_and_matches_features(rng, local):
    returns, features, log_q = problem(rng, n=400, local=local)
    sol = solve_dual(returns, features, 0.5, log_base_weights=log_q, gtol=1e-9, ftol=1e-15)
    q = np.full(400, 1 / 400) if log_q is None else np.exp(log_q - logsumexp(log_q))
    assert sol.converged and not sol.eta_at_bound and sol.kl_ok
    assert sol.kl == pytest.approx(0.5, abs=1e-6)
    assert entropy(sol.weights, q) == pytest.approx(sol.kl, abs=1e-9)  # independent KL
    np.testing.assert_allclose(sol.weights @ features, q @ features, atol=1e-7)  # Eq. 3
    np.testing.assert_allclose(
        sol.weights, reps_weights(sol.eta, sol.v, returns, features, log_q), rtol=1e-12)
    assert sol.ess == pytest.approx(1.0 / np.sum(sol.weights**2))


def test_weights_follow_eq5(rng):
    returns, features, log_q = problem(rng, local=True)
    v = rng.normal(size=3)
    naive = np.exp(log_q) * np.exp((returns - features @ v) / 0.8)
    np.testing.assert_allclose(reps_weights(0.8, v, returns, features, log_q),
                               naive / naive.sum(), rtol=1e-12)


def test_penalised_optimum_is_stationary(rng):
    returns, features, _ = problem(rng, n=300, k=5)
    sol = solve_dual(returns, features, 0.5, penalty=0.2, gtol=1e-9, ftol=1e-15)
    residual = features.mean(axis=0) - sol.weights @ features + 0.2 * sol.v
    np.testing.assert_allclose(residual, 0.0, atol=1e-7)


def test_constant_feature_is_a_flat_direction(rng):
    """With the v.phi_hat term a constant feature cannot lower g (docs/algorithms.md#sec-3.3)."""
    returns, features, _ = problem(rng)
    features = np.column_stack([features, np.ones(60)])
    x = np.r_[0.9, rng.normal(size=4)]
    shifted = x.copy()
    shifted[-1] += 25.0
    assert reps_dual(shifted, returns, features, 0.5)[0] == pytest.approx(
        reps_dual(x, returns, features, 0.5)[0], rel=1e-12)


@pytest.mark.parametrize("local", [False, True])
@pytest.mark.parametrize("epsilon", [1e300, 1e6])
def test_a_bound_no_p_can_reach_is_the_greedy_limit(rng, local, epsilon):
    """KL(p || q) <= -log q_min: a larger bound cannot bind; the dual then takes the greedy
    limit (the weights concentrate on the best return) instead of overflowing."""
    returns, features, log_q = problem(rng, local=local)
    sol = solve_dual(returns, features[:, :0], epsilon, log_base_weights=log_q)
    assert np.all(np.isfinite(sol.weights)) and np.isfinite(sol.value)
    assert sol.weights.max() > 0.99 and np.argmax(sol.weights) == np.argmax(returns)
    q = np.full(returns.size, 1 / returns.size) if log_q is None else np.exp(
        log_q - logsumexp(log_q))
    assert sol.kl <= -np.log(q.min()) + 1e-9


def test_kl_and_ess_against_scipy(rng):
    p, q = rng.dirichlet(np.ones(30)), rng.dirichlet(np.ones(30))
    p[3] = 0.0
    p /= p.sum()
    assert kl_divergence(p, q) == pytest.approx(entropy(p, q), rel=1e-12)
    assert effective_sample_size(p) == pytest.approx(1 / np.sum(p**2))
    with pytest.raises(ValueError, match="infinite"):
        kl_divergence(np.r_[0.5, 0.5], np.r_[1.0, 0.0])


def test_bad_inputs_raise(rng):
    returns, features, _ = problem(rng)
    with pytest.raises(ValueError, match="eta > 0"):
        reps_dual(np.r_[0.0, 0, 0, 0], returns, features, 0.5)
    with pytest.raises(ValueError, match="shape"):
        reps_dual(np.r_[1.0, 0, 0], returns, features, 0.5)
    with pytest.raises(ValueError, match="features"):
        solve_dual(returns, features[:-1], 0.5)
    with pytest.raises(ValueError, match="finite"):
        solve_dual(np.r_[returns[:-1], np.nan], features, 0.5)
    with pytest.raises(ValueError, match="epsilon"):
        solve_dual(returns, features, 0.0)
    with pytest.raises(ValueError, match="penalty"):
        solve_dual(returns, features, 0.5, penalty=-1.0)
    with pytest.raises(ValueError, match="log_base_weights"):
        solve_dual(returns, features, 0.5, log_base_weights=np.zeros(3))


returns_strategy = arrays(np.float64, 20, elements=st.floats(-3, 3))
shift = st.floats(-50, 50)


@settings(max_examples=40, deadline=None)
@given(returns_strategy, shift, st.floats(0.2, 5.0))
def test_return_shift_shifts_g_and_keeps_weights(returns, k, eta):
    features = np.linspace(-1, 1, 40).reshape(20, 2)
    x = np.r_[eta, 0.3, -0.2]
    log_q = np.linspace(-1, 0, 20)
    g0, _ = reps_dual(x, returns, features, 0.5, log_q)
    g1, _ = reps_dual(x, returns + k, features, 0.5, log_q)
    assert g1 == pytest.approx(g0 + k, abs=1e-9 * (1 + abs(k)))
    np.testing.assert_allclose(reps_weights(eta, x[1:], returns + k, features, log_q),
                               reps_weights(eta, x[1:], returns, features, log_q), atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(returns_strategy, arrays(np.float64, 2, elements=st.floats(-10, 10)))
def test_feature_shift_changes_nothing(returns, const):
    features = np.linspace(-1, 1, 40).reshape(20, 2) ** 3
    x = np.r_[0.7, 0.5, -1.0]
    g0, grad0 = reps_dual(x, returns, features, 0.5)
    g1, grad1 = reps_dual(x, returns, features + const, 0.5)
    assert g1 == pytest.approx(g0, abs=1e-9 * (1 + abs(g0)))
    np.testing.assert_allclose(grad1, grad0, atol=1e-9)


@settings(max_examples=20, deadline=None)
@given(returns_strategy, st.sampled_from([1e6, 1e7, 1e8, 1e9]))
def test_finite_for_huge_returns(returns, scale):
    features = np.linspace(-1, 1, 40).reshape(20, 2)
    g, grad = reps_dual(np.r_[1.0, 0.0, 0.0], scale * returns, features, 0.5)
    p = reps_weights(1.0, np.zeros(2), scale * returns, features)
    assert np.isfinite(g) and np.all(np.isfinite(grad)) and np.all(np.isfinite(p))
    assert p.sum() == pytest.approx(1.0)
