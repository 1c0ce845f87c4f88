"""npss.weighting.global_weighting: the eager/hybrid weighting step against a direct solve_dual, the
optimality conditions on Nystrom features, the held-out selection, degenerate inputs, state."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from npss.kernels import strided_landmarks
from npss.preprocessing import box_normalise, linear_features, standardise_returns
from npss.weighting.dual import solve_dual
from npss.weighting.global_weighting import (
    GlobalWeighting,
    GlobalWeightingConfig,
    heldout_dual,
    scheduled_epsilon,
)

LOW, HIGH = np.array([0.0, -1.0, 2.0]), np.array([1.0, 1.0, 5.0])


def memory(rng, n=300):
    contexts = rng.uniform(LOW, HIGH, size=(n, 3))
    c_hat = box_normalise(contexts, LOW, HIGH)
    returns = -np.sum((rng.normal(size=(n, 2)) - c_hat[:, :2]) ** 2, axis=1) + 5 * c_hat[:, 2]
    return contexts, 1e3 * returns - 7.0


def test_linear_features_equal_a_direct_dual(rng):
    contexts, returns = memory(rng)
    config = GlobalWeightingConfig(features="linear", dual_gtol=1e-10, dual_ftol=0.0)
    p, diagnostics = GlobalWeighting(config, LOW, HIGH)(contexts, returns)
    standard, _ = standardise_returns(returns)
    phi = linear_features(box_normalise(contexts, LOW, HIGH))
    direct = solve_dual(standard, phi, 0.5, gtol=1e-10, ftol=0.0)
    np.testing.assert_allclose(p, direct.weights, rtol=1e-6, atol=1e-12)
    assert diagnostics["eta"] == pytest.approx(direct.eta, rel=1e-6)
    np.testing.assert_allclose(p @ phi, phi.mean(axis=0), atol=1e-8)
    assert diagnostics["kl"] == pytest.approx(0.5, abs=1e-6)
    assert diagnostics["cv_ran"] == 0.0 and diagnostics["v_lengthscale"] == 0.0


def test_nystrom_weights_satisfy_the_penalised_optimality_conditions(rng):
    contexts, returns = memory(rng)
    config = GlobalWeightingConfig(cv_every=0, dual_gtol=1e-9, dual_ftol=0.0)
    weighting = GlobalWeighting(config, LOW, HIGH, param_dim=3)
    p, diagnostics = weighting(contexts, returns)
    assert p.sum() == pytest.approx(1.0) and np.all(p > 0)
    assert diagnostics["kl"] == pytest.approx(0.5, abs=1e-5) and diagnostics["kl_ok"] == 1.0
    assert diagnostics["ess"] == pytest.approx(1.0 / np.sum(p**2))
    assert diagnostics["ess_ok"] == float(diagnostics["ess"] >= 30)
    phi = weighting.features(contexts)
    assert diagnostics["feature_rank"] == phi.shape[1]
    # the unpreconditioned dual on the same features reaches the same weights
    standard, _ = standardise_returns(returns)
    direct = solve_dual(standard, phi, 0.5, penalty=1e-3, gtol=1e-9, ftol=0.0, maxiter=20000)
    np.testing.assert_allclose(p, direct.weights, rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize("v_lengthscale", [0.5, 2.0])
def test_pivoted_landmarks_keep_the_weights_of_all_landmarks(rng, v_lengthscale):
    """The default nystrom_pivot_tol = 1e-6 against the map on every landmark (0): fewer features
    (l_V = 2: 130 of 188), the same weights to 1e-4 of the largest (measured 2.7e-5 at a tight dual
    tolerance; 4.6e-6 at a pivot tolerance of 1e-7, 1.0e-4 at 1e-5), also at the default dual
    tolerance."""
    contexts, returns = memory(rng, n=1500)
    for gtol, atol in ((1e-9, 1e-4), (GlobalWeightingConfig.dual_gtol, 2e-4)):
        weights, ranks = [], []
        for tol in (0.0, 1e-6):
            config = GlobalWeightingConfig(cv_every=0, v_lengthscale=v_lengthscale, dual_gtol=gtol,
                                           dual_ftol=0.0, nystrom_pivot_tol=tol)
            p, diagnostics = GlobalWeighting(config, LOW, HIGH)(contexts, returns)
            weights.append(p)
            ranks.append(diagnostics["feature_rank"])
        assert ranks[1] <= ranks[0]
        np.testing.assert_allclose(weights[1], weights[0], rtol=0, atol=atol * weights[0].max())
    if v_lengthscale == 2.0:
        assert ranks[1] < ranks[0]


def test_heldout_dual_matches_its_formula(rng):
    contexts, returns = memory(rng, n=100)
    standard, _ = standardise_returns(returns)
    phi = rng.normal(size=(100, 4))
    sol = solve_dual(standard, phi, 0.5, penalty=1e-2)
    eta, v = sol.eta, sol.v
    expected = (eta * 0.5 + phi.mean(0) @ v
                + eta * logsumexp((standard - phi @ v) / eta, b=np.full(100, 0.01)))
    assert heldout_dual(sol, standard, phi, 0.5) == pytest.approx(expected, rel=1e-12)


def test_cross_validation_schedule_and_selection(rng):
    contexts, returns = memory(rng, n=200)
    config = GlobalWeightingConfig(cv_every=2, v_lengthscale_grid=(0.5, 1.0),
                                   v_penalty_grid=(1e-2, 1e-3))
    weighting = GlobalWeighting(config, LOW, HIGH)
    ran = [weighting(contexts, returns)[1]["cv_ran"] for _ in range(4)]
    assert ran == [1.0, 0.0, 1.0, 0.0]
    ell, penalty, score = weighting.select(contexts, standardise_returns(returns)[0])
    assert ell in (0.5, 1.0) and penalty in (1e-2, 1e-3) and np.isfinite(score)
    assert (weighting.v_lengthscale, weighting.v_penalty) == (ell, penalty)
    never = GlobalWeighting(GlobalWeightingConfig(cv_every=0), LOW, HIGH)
    diagnostics = never(contexts, returns)[1]
    assert diagnostics["cv_ran"] == 0.0
    assert (diagnostics["v_lengthscale"], diagnostics["v_penalty"]) == (1.0, 1e-3)


def test_cross_validation_subsample_is_the_strided_subset(rng):
    """cv_subsample = m scores exactly what the full selection scores on the strided m rows."""
    contexts, returns = memory(rng, n=300)
    standard = standardise_returns(returns)[0]
    grids = dict(v_lengthscale_grid=(0.5, 2.0), v_penalty_grid=(1e-2, 1e-4), cv_folds=3)
    sub = GlobalWeighting(GlobalWeightingConfig(cv_subsample=120, **grids), LOW, HIGH)
    full = GlobalWeighting(GlobalWeightingConfig(cv_subsample=0, **grids), LOW, HIGH)
    rows = strided_landmarks(300, 120)
    assert sub.select(contexts, standard) == full.select(contexts[rows], standard[rows])
    assert sub.select(contexts, standard) != full.select(contexts, standard)


EXHAUSTIVE = dict(cv_gtol=1e-6, cv_maxiter=200, cv_race_margin=0.0, cv_nystrom_size=500)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_selection_picks_the_pair_of_the_exhaustive_one(seed):
    """The held-out selection with the loose selection tolerance, fewer landmarks and racing
    chooses the (l_V, lambda_V) of the exhaustive selection (tight duals, all landmarks, every
    pair on every fold), and its winning score is within 1e-2 of the exhaustive one."""
    contexts, returns = memory(np.random.default_rng(seed), n=1000)
    standard = standardise_returns(returns)[0]
    fast = GlobalWeighting(GlobalWeightingConfig(), LOW, HIGH).select(contexts, standard)
    full = GlobalWeighting(GlobalWeightingConfig(**EXHAUSTIVE), LOW, HIGH).select(
        contexts, standard)
    assert fast[:2] == full[:2]
    assert fast[2] == pytest.approx(full[2], abs=1e-2)


def test_racing_drops_clearly_worse_pairs_only(rng):
    """A pair dropped by racing scores inf; with racing off every pair is scored."""
    contexts, returns = memory(rng, n=400)
    standard = standardise_returns(returns)[0]
    grids = dict(v_lengthscale_grid=(0.05, 1.0), v_penalty_grid=(1e-2,), cv_folds=3)
    weighting = GlobalWeighting(GlobalWeightingConfig(cv_race_folds=1, **grids), LOW, HIGH)
    calls = []
    solve = weighting.solve
    weighting.solve = lambda *a, **k: calls.append(a[1].shape[1]) or solve(*a, **k)
    ell, _, score = weighting.select(contexts, standard)
    assert ell == 1.0 and np.isfinite(score)
    off = GlobalWeighting(GlobalWeightingConfig(cv_race_margin=0.0, **grids), LOW, HIGH)
    assert off.select(contexts, standard)[0] == 1.0
    assert len(calls) < 2 * 3  # the short lengthscale was dropped after its first fold


def test_state_dict_resumes_bit_identically(rng):
    contexts, returns = memory(rng, n=150)
    config = GlobalWeightingConfig(cv_every=3, v_lengthscale_grid=(0.5, 2.0),
                                   v_penalty_grid=(1e-2, 1e-3), cv_folds=3)
    first = GlobalWeighting(config, LOW, HIGH)
    first(contexts, returns)
    state = first.state_dict()
    second = GlobalWeighting(config, LOW, HIGH)
    second.load_state_dict(state)
    for _ in range(3):  # includes the next CV call
        p1, d1 = first(contexts, returns[::-1].copy())
        p2, d2 = second(contexts, returns[::-1].copy())
        np.testing.assert_array_equal(p1, p2)
        assert d1 == d2


def test_scheduled_epsilon_falls_geometrically_then_stays():
    steps = np.arange(12)
    eps = np.array([scheduled_epsilon(0.5, 0.05, 10, int(t)) for t in steps])
    np.testing.assert_allclose(eps[:11], 0.5 * 0.1 ** (steps[:11] / 10), rtol=1e-15)
    assert eps[0] == 0.5 and eps[10] == pytest.approx(0.05) and eps[11] == eps[10]
    assert np.all(np.diff(eps[:11]) < 0)
    assert [scheduled_epsilon(0.5, 0.0, 10, t) for t in (0, 5, 50)] == [0.5] * 3


def test_each_weighting_step_meets_its_scheduled_bound(rng):
    contexts, returns = memory(rng)
    config = GlobalWeightingConfig(features="linear", epsilon=0.8, epsilon_final=0.1,
                                   epsilon_decay_iterations=3, dual_gtol=1e-10, dual_ftol=0.0)
    weighting = GlobalWeighting(config, LOW, HIGH)
    standard, _ = standardise_returns(returns)
    phi = linear_features(box_normalise(contexts, LOW, HIGH))
    for step in range(5):
        p, diagnostics = weighting(contexts, returns)
        epsilon = scheduled_epsilon(0.8, 0.1, 3, step)
        assert diagnostics["epsilon"] == epsilon
        assert diagnostics["kl"] == pytest.approx(epsilon, abs=1e-6)
        direct = solve_dual(standard, phi, epsilon, gtol=1e-10, ftol=0.0)
        np.testing.assert_allclose(p, direct.weights, rtol=1e-6, atol=1e-12)
    assert diagnostics["epsilon"] == pytest.approx(0.1)
    resumed = GlobalWeighting(config, LOW, HIGH)
    resumed.load_state_dict(weighting.state_dict())
    assert resumed(contexts, returns)[1]["epsilon"] == weighting(contexts, returns)[1]["epsilon"]


def test_degenerate_returns_give_uniform_weights(rng):
    contexts, _ = memory(rng, n=50)
    for returns in (np.full(50, 3.0), np.full(50, -2e9)):
        p, diagnostics = GlobalWeighting(GlobalWeightingConfig(), LOW, HIGH)(contexts, returns)
        np.testing.assert_array_equal(p, np.full(50, 1 / 50))
        assert diagnostics["degenerate_returns"] == 1.0 and diagnostics["cv_ran"] == 0.0


def test_duplicated_contexts_and_huge_returns_stay_finite(rng):
    contexts, returns = memory(rng, n=60)
    contexts = np.repeat(contexts[:6], 10, axis=0)
    for scaled in (returns, 1e9 * returns, np.r_[returns[:-1], 1e12]):
        p, diagnostics = GlobalWeighting(GlobalWeightingConfig(), LOW, HIGH)(contexts, scaled)
        assert np.all(np.isfinite(p)) and p.sum() == pytest.approx(1.0)
        assert all(np.isfinite(v) for v in diagnostics.values())


@pytest.mark.parametrize("change, key", [
    ({"features": "cubic"}, "learner.features"),
    ({"epsilon": 0.0}, "learner.epsilon"),
    ({"cv_folds": 1}, "learner.cv_folds"),
    ({"cv_subsample": -1}, "learner.cv_subsample"),
    ({"v_penalty_grid": ()}, "learner.v_penalty_grid"),
    ({"eta_bounds": (1.0, 0.5)}, "learner.eta_bounds"),
    ({"nystrom_size": 2.5}, "learner.nystrom_size"),
    ({"nystrom_pivot_tol": -1e-6}, "learner.nystrom_pivot_tol"),
    ({"epsilon_final": -0.1}, "learner.epsilon_final"),
    ({"epsilon_decay_iterations": 0}, "learner.epsilon_decay_iterations"),
])
def test_config_validation_names_the_key(change, key):
    with pytest.raises(ValueError, match=key):
        GlobalWeightingConfig(**change)


def test_bad_inputs_raise(rng):
    weighting = GlobalWeighting(GlobalWeightingConfig(), LOW, HIGH)
    contexts, returns = memory(rng, n=20)
    with pytest.raises(ValueError, match="contexts"):
        weighting(contexts[:, :2], returns)
    with pytest.raises(ValueError, match="finite"):
        weighting(contexts, np.r_[returns[:-1], np.nan])
    with pytest.raises(ValueError, match="context_high"):
        GlobalWeighting(GlobalWeightingConfig(), HIGH, LOW)
