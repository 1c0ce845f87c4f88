"""npss.fitting.regression against numpy.linalg.lstsq, the ridge normal equations and numpy.cov."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from npss.fitting.regression import (
    prepare_design,
    solve_moments,
    weighted_linear_gaussian,
    weighted_moments,
)
from npss.numerics import negligible_columns


def problem(seed: int, n: int = 40, k: int = 3, d: int = 4, q: int = 5, offset: float = 0.0):
    """Inputs [1, c] (n, k), targets (n, d) with a mean offset, weights (q, n) summing to 1."""
    rng = np.random.default_rng(seed)
    inputs = np.concatenate([np.ones((n, 1)), rng.uniform(size=(n, k - 1))], axis=1)
    targets = offset + inputs @ rng.normal(size=(k, d)) + 0.3 * rng.normal(size=(n, d))
    weights = rng.exponential(size=(q, n)) ** 3
    return inputs, targets, weights / weights.sum(axis=1, keepdims=True)


def test_ridge_zero_equals_lstsq_on_scaled_rows_and_np_cov() -> None:
    inputs, targets, weights = problem(0, offset=50.0)
    penalise = np.array([False, True, True])
    beta, cov = weighted_linear_gaussian(inputs, targets, weights, np.zeros(5), penalise)
    for j, p in enumerate(weights):
        root = np.sqrt(p)[:, None]
        expected = np.linalg.lstsq(root * inputs, root * targets, rcond=None)[0]
        np.testing.assert_allclose(beta[j], expected, rtol=1e-10, atol=1e-10)
        residuals = targets - inputs @ expected
        np.testing.assert_allclose(
            cov[j], np.cov(residuals.T, aweights=p, ddof=0), rtol=1e-9, atol=1e-12
        )


def test_ridge_equals_the_normal_equations_per_query() -> None:
    inputs, targets, weights = problem(1)
    ridge = np.array([0.0, 1e-3, 0.1, 1.0, 10.0])
    penalise = np.array([False, True, True])
    beta, cov = weighted_linear_gaussian(inputs, targets, weights, ridge, penalise)
    for j, p in enumerate(weights):
        gram = inputs.T @ (p[:, None] * inputs) + ridge[j] * np.diag([0.0, 1.0, 1.0])
        expected = np.linalg.solve(gram, inputs.T @ (p[:, None] * targets))
        np.testing.assert_allclose(beta[j], expected, rtol=1e-10, atol=1e-12)
        residuals = targets - inputs @ expected
        exact = (p[:, None] * residuals).T @ residuals  # around the ridge fit, ML normaliser
        np.testing.assert_allclose(cov[j], exact, rtol=1e-9, atol=1e-12)


def test_inputs_without_a_constant_column() -> None:
    rng = np.random.default_rng(2)
    inputs = rng.uniform(1.0, 2.0, size=(30, 2))
    targets = 7.0 + rng.normal(size=(30, 3))
    weights = rng.uniform(size=(2, 30))
    beta, cov = weighted_linear_gaussian(inputs, targets, weights, 0.0, np.array([True, True]))
    for j, w in enumerate(weights):
        p = w / w.sum()
        root = np.sqrt(p)[:, None]
        expected = np.linalg.lstsq(root * inputs, root * targets, rcond=None)[0]
        residuals = targets - inputs @ expected
        np.testing.assert_allclose(beta[j], expected, rtol=1e-9)
        np.testing.assert_allclose(cov[j], (p[:, None] * residuals).T @ residuals, rtol=1e-8)


def test_uniform_weights_give_ols() -> None:
    inputs, targets, _ = problem(3)
    weights = np.full((1, 40), 1.0 / 40)
    beta, _ = weighted_linear_gaussian(inputs, targets, weights, 0.0, np.zeros(3, dtype=bool))
    np.testing.assert_allclose(beta[0], np.linalg.lstsq(inputs, targets, rcond=None)[0], rtol=1e-10)


def test_large_offset_keeps_the_local_covariance() -> None:
    """Global centring: a mean of 1e6 must not swamp a residual variance of ~1e-6
    (docs/algorithms.md#sec-8.2)."""
    inputs, targets, weights = problem(4, offset=1e6)
    targets = 1e6 + inputs @ np.ones((3, 4)) + 1e-3 * np.random.default_rng(0).normal(size=(40, 4))
    _, cov = weighted_linear_gaussian(inputs, targets, weights, 0.0, np.array([0, 1, 1], bool))
    for j, p in enumerate(weights):
        root = np.sqrt(p)[:, None]
        fit = np.linalg.lstsq(root * inputs, root * (targets - 1e6), rcond=None)[0]
        residuals = (targets - 1e6) - inputs @ fit
        reference = np.cov(residuals.T, aweights=p, ddof=0)
        # relative to the matrix's scale: an off-diagonal entry 1000x below the diagonal carries
        # that much less relative precision, and its last digits depend on the CPU's BLAS kernel
        np.testing.assert_allclose(cov[j], reference, rtol=1e-6,
                                   atol=1e-6 * np.abs(reference).max())


def test_failing_psd_check_recomputes_exactly() -> None:
    inputs, targets, weights = problem(5)
    design = prepare_design(inputs, targets)
    moments = weighted_moments(design, weights)
    penalise = np.array([False, True, True])
    usual = solve_moments(design, moments, weights, 0.01, penalise)
    assert not usual.recomputed.any()
    # A tolerance of -1 demands lambda_min >= tr(S): every row fails and is recomputed exactly.
    forced = solve_moments(design, moments, weights, 0.01, penalise, psd_tolerance=-1.0)
    assert forced.recomputed.all()
    np.testing.assert_allclose(forced.covariance, usual.covariance, rtol=1e-9, atol=1e-14)


@pytest.mark.parametrize("share", [0.3, 1.0])
def test_steps_share_blends_the_steps_into_the_residual_covariance(share: float) -> None:
    """S_a = (1 - a) S + a sum_i p_i s_i s_i^T from the blended design, the same in the moment
    form and in the exact recompute of rows that fail the PSD check; the fit's beta is the
    unblended one."""
    inputs, targets, weights = problem(7, offset=3.0)
    steps = np.random.default_rng(8).normal(size=targets.shape)
    penalise = np.array([False, True, True])
    plain = prepare_design(inputs, targets)
    blended = prepare_design(inputs, targets, steps, share)
    usual = solve_moments(plain, weighted_moments(plain, weights), weights, 0.01, penalise)
    fit = solve_moments(blended, weighted_moments(blended, weights), weights, 0.01, penalise)
    forced = solve_moments(blended, weighted_moments(blended, weights), weights, 0.01, penalise,
                           psd_tolerance=-1.0)
    assert forced.recomputed.all() and not fit.recomputed.any()
    for j, p in enumerate(weights):
        expected = (1 - share) * usual.covariance[j] + share * (p[:, None] * steps).T @ steps
        np.testing.assert_allclose(fit.covariance[j], expected, rtol=1e-9, atol=1e-13)
        np.testing.assert_allclose(forced.covariance[j], expected, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(fit.beta, usual.beta, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="steps must be finite with the targets' shape"):
        prepare_design(inputs, targets, steps[:, :2], share)
    with pytest.raises(ValueError, match=r"steps_share must lie in \[0, 1\]"):
        prepare_design(inputs, targets, steps, 1.5)


def test_cancellation_is_detected_and_repaired() -> None:
    """Targets spread 1e7 across contexts with residuals ~1e-5: the moment form cancels."""
    rng = np.random.default_rng(6)
    inputs = np.concatenate([np.ones((200, 1)), rng.uniform(size=(200, 1))], axis=1)
    targets = 1e7 * inputs[:, 1:] * np.ones(3) + 1e-5 * rng.normal(size=(200, 3))
    weights = rng.uniform(size=(20, 200))
    design = prepare_design(inputs, targets)
    fit = solve_moments(design, weighted_moments(design, weights), weights, 0.0,
                        np.array([False, True]))
    assert fit.recomputed.any()
    eigenvalues = np.linalg.eigvalsh(fit.covariance)
    traces = np.trace(fit.covariance, axis1=1, axis2=2)
    assert np.all(eigenvalues[:, 0] >= -1e-10 * traces)
    for j in np.flatnonzero(fit.recomputed):
        p = weights[j] / weights[j].sum()
        residuals = targets - inputs @ fit.beta[j]
        np.testing.assert_allclose(fit.covariance[j], (p[:, None] * residuals).T @ residuals,
                                   rtol=1e-6, atol=1e-14)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.floats(1e-6, 1e6), ridge=st.floats(0.0, 1.0))
def test_weight_scale_and_permutation_invariance(seed: int, scale: float, ridge: float) -> None:
    inputs, targets, weights = problem(seed, q=2)
    penalise = np.array([False, True, True])
    beta, cov = weighted_linear_gaussian(inputs, targets, weights, ridge, penalise)
    beta_s, cov_s = weighted_linear_gaussian(inputs, targets, scale * weights, ridge, penalise)
    np.testing.assert_allclose(beta_s, beta, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(cov_s, cov, rtol=1e-8, atol=1e-12)
    order = np.random.default_rng(seed).permutation(inputs.shape[0])
    beta_p, cov_p = weighted_linear_gaussian(
        inputs[order], targets[order], weights[:, order], ridge, penalise
    )
    np.testing.assert_allclose(beta_p, beta, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(cov_p, cov, rtol=1e-8, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(cov) >= -1e-12)


def test_one_point_weights_with_zero_ridge_do_not_crash() -> None:
    inputs, targets, _ = problem(7)
    weights = np.zeros((1, 40))
    weights[0, 3] = 1.0
    beta, cov = weighted_linear_gaussian(inputs, targets, weights, 0.0, np.array([0, 1, 1], bool))
    np.testing.assert_allclose(inputs[3] @ beta[0], targets[3], atol=1e-8)
    np.testing.assert_allclose(cov[0], 0.0, atol=1e-10)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(weights=-np.ones((2, 40))), "non-negative"),
        (dict(weights=np.zeros((2, 40))), "positive sum"),
        (dict(weights=np.ones((2, 39))), "weights must have shape"),
        (dict(ridge=np.array([-1.0, 0.0])), "ridge values"),
        (dict(ridge=np.zeros(3)), "ridge must be a scalar"),
        (dict(penalise=np.ones(2, dtype=bool)), "penalise"),
        (dict(targets=np.full((40, 2), np.nan)), "finite"),
        (dict(targets=np.ones((39, 2))), "same n"),
    ],
)
def test_bad_input_raises(change: dict, message: str) -> None:
    inputs, targets, weights = problem(8, q=2)
    args = dict(inputs=inputs, targets=targets, weights=weights, ridge=np.zeros(2),
                penalise=np.array([False, True, True]))
    args.update(change)
    with pytest.raises(ValueError, match=message):
        weighted_linear_gaussian(**args)


def test_negligible_columns_leave_the_moments_unchanged_within_their_bound() -> None:
    """Samples below column_floor x the row sum in every row are left out of the moment GEMM;
    the moments match the full GEMM to rounding (the bound n_left_out x floor x max|F| is far
    below it), also for the mean-only columns, and a small floor or share changes nothing."""
    inputs, targets, weights = problem(3, n=60, q=7, offset=5.0)
    weights[:, 10:35] *= 1e-40  # a block of negligible samples in every row (40 % of them)
    weights /= weights.sum(axis=1, keepdims=True)
    design = prepare_design(inputs, targets)
    keep = negligible_columns(weights, weights.sum(axis=1), 1e-30)
    np.testing.assert_array_equal(keep, ~np.isin(np.arange(60), np.arange(10, 35)))
    full, skipped = weighted_moments(design, weights), weighted_moments(design, weights,
                                                                       column_floor=1e-30)
    for name in ("gram", "cross", "second", "row_sums"):
        np.testing.assert_allclose(getattr(skipped, name), getattr(full, name), rtol=1e-13,
                                   atol=1e-15)
    mean_only = weighted_moments(design, weights, second=False, column_floor=1e-30)
    np.testing.assert_array_equal(mean_only.cross, skipped.cross)
    assert negligible_columns(weights, weights.sum(axis=1), 0.0) is None
    assert negligible_columns(weights, weights.sum(axis=1), 1e-50) is None  # nothing that small
    few = weights.copy()
    few[:, 10:35] = weights[:, 40:41]  # only 2 of 60 samples left below the floor: below 25 %
    few[:, 10:12] *= 1e-40
    assert negligible_columns(few, few.sum(axis=1), 1e-30) is None


@pytest.mark.parametrize("rows", [1, 7, 13, 40, 100, 300])
@pytest.mark.parametrize("inputs_count", [4, 7, 10])
def test_mean_only_moments_equal_the_full_product_bit_for_bit(rows: int, inputs_count: int) -> None:
    """``second=False`` multiplies whole blocks of leading columns, and on one BLAS thread (the
    local fit's default) its G and B are those of the full product bit for bit at the hole
    task's sizes (D = 30, n = 3000; linear, squares and quadratic inputs), so the held-out
    means equal those of ``ask``."""
    from npss.numerics import blas_threads

    rng = np.random.default_rng(rows * inputs_count)
    inputs = np.concatenate([np.ones((3000, 1)), rng.random((3000, inputs_count - 1))], axis=1)
    design = prepare_design(inputs, rng.standard_normal((3000, 30)))
    weights = np.exp(-20.0 * rng.random((rows, 3000)))
    with blas_threads(1):
        full = weighted_moments(design, weights)
        mean_only = weighted_moments(design, weights, second=False)
    assert mean_only.second is None
    np.testing.assert_array_equal(mean_only.gram, full.gram)
    np.testing.assert_array_equal(mean_only.cross, full.cross)
