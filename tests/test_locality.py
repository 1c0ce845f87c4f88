"""npss.weighting.locality against scipy.spatial.distance.cdist and scipy.special.logsumexp."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.distance import cdist
from scipy.special import logsumexp
from scipy.stats import entropy

from npss.weighting.locality import (
    Locality,
    LocalityConfig,
    adaptive_locality,
    locality_coordinates,
    normalise_log_weights,
    reweight,
    squared_distances,
)

unit = st.floats(0.0, 1.0, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(queries=arrays(np.float64, st.tuples(st.integers(1, 6), st.just(3)), elements=unit),
       contexts=arrays(np.float64, st.tuples(st.integers(1, 30), st.just(3)), elements=unit))
def test_squared_distances_equal_cdist(queries: np.ndarray, contexts: np.ndarray) -> None:
    expected = cdist(queries, contexts, "sqeuclidean")
    np.testing.assert_allclose(squared_distances(queries, contexts), expected, atol=1e-12)


def reference_log_q(queries: np.ndarray, contexts: np.ndarray, h: np.ndarray) -> np.ndarray:
    log_w = -0.5 * cdist(queries, contexts, "sqeuclidean") / h[:, None] ** 2
    return log_w - logsumexp(log_w, axis=1, keepdims=True)


def test_fixed_bandwidth_matches_the_reference() -> None:
    rng = np.random.default_rng(0)
    contexts, queries = rng.uniform(size=(300, 3)), rng.uniform(size=(20, 3))
    config = LocalityConfig(bandwidth=0.2, adapt_bandwidth=False)
    result = adaptive_locality(queries, contexts, config, min_ess=1e9)
    expected = reference_log_q(queries, contexts, np.full(20, 0.2))
    np.testing.assert_allclose(result.log_q, expected, atol=1e-10)
    np.testing.assert_allclose(result.q, np.exp(expected), rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(result.ess, 1.0 / np.sum(np.exp(expected) ** 2, axis=1))
    assert np.all(result.widenings == 0)


def test_bandwidth_scales_give_the_anisotropic_kernel() -> None:
    """In the coordinates of ``locality_coordinates`` the isotropic kernel with bandwidth h is
    exp(-1/2 sum_k (c^_k - c^*_k)^2 / (h s_k)^2) on the box-normalised contexts c^."""
    rng = np.random.default_rng(3)
    low, high, scales = np.array([0.1, 0.5, 0.5]), np.array([0.4, 2.5, 1.5]), (3.0, 0.7, 0.7)
    contexts = low + (high - low) * rng.uniform(size=(200, 3))
    queries = low + (high - low) * rng.uniform(size=(7, 3))
    normalised = (contexts - low) / (high - low)
    np.testing.assert_array_equal(locality_coordinates(contexts, low, high), normalised)
    config = LocalityConfig(bandwidth=0.15, adapt_bandwidth=False, bandwidth_scales=scales)
    result = adaptive_locality(locality_coordinates(queries, low, high, scales),
                               locality_coordinates(contexts, low, high, scales), config, 1e9)
    h = 0.15 * np.asarray(scales)
    log_w = -0.5 * np.sum(((queries[:, None] - low) / (high - low) - normalised[None]) ** 2
                          / h**2, axis=2)
    np.testing.assert_allclose(result.log_q, log_w - logsumexp(log_w, axis=1, keepdims=True),
                               atol=1e-10)


def test_huge_bandwidth_gives_uniform_q() -> None:
    rng = np.random.default_rng(1)
    contexts, queries = rng.uniform(size=(50, 2)), rng.uniform(size=(4, 2))
    config = LocalityConfig(bandwidth=1e8, adapt_bandwidth=False)
    result = adaptive_locality(queries, contexts, config, min_ess=1.0)
    np.testing.assert_allclose(result.q, 1.0 / 50, rtol=1e-12)
    np.testing.assert_allclose(result.ess, 50.0, rtol=1e-10)


def test_widening_only_touches_rows_below_the_target() -> None:
    rng = np.random.default_rng(2)
    contexts = rng.uniform(size=(3000, 3))
    queries = np.array([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0], [1.0, 0.0, 1.0]])
    config = LocalityConfig()
    result = adaptive_locality(queries, contexts, config, min_ess=120.0)
    assert result.widenings[0] == 0 and result.bandwidth[0] == 0.15
    assert np.all(result.widenings[1:] >= 1) and np.all(result.ess[1:] >= 120.0)
    # the widened rows equal a fresh computation at their final bandwidth
    expected = reference_log_q(queries, contexts, result.bandwidth)
    np.testing.assert_allclose(result.log_q, expected, atol=1e-10)
    # the previous bandwidth did not reach the target
    previous = reference_log_q(queries[1:], contexts, result.bandwidth[1:] / 1.2)
    assert np.all(1.0 / np.sum(np.exp(previous) ** 2, axis=1) < 120.0)


def test_widening_respects_the_caps() -> None:
    rng = np.random.default_rng(3)
    contexts, queries = rng.uniform(size=(20, 2)), rng.uniform(size=(5, 2))
    result = adaptive_locality(queries, contexts, LocalityConfig(), min_ess=1e6)
    assert np.all(result.widenings == 5)
    np.testing.assert_allclose(result.bandwidth, 0.15 * 1.2**5)
    capped = adaptive_locality(
        queries, contexts, LocalityConfig(bandwidth_max=0.2), min_ess=1e6
    )
    assert np.all(capped.bandwidth == 0.2) and np.all(capped.widenings == 2)


def test_far_queries_stay_normalised() -> None:
    """All raw weights underflow (log w ~ -1e6): the log domain still gives a normalised q."""
    contexts = np.array([[0.0, 0.0], [0.1, 0.0], [0.3, 0.0]])
    queries = np.array([[50.0, 0.0]])
    result = adaptive_locality(queries, contexts, LocalityConfig(adapt_bandwidth=False), 1.0)
    assert np.all(np.exp(-0.5 * 2500 / 0.15**2) == 0.0)
    assert np.all(np.isfinite(result.log_q))
    assert result.q.sum() == pytest.approx(1.0)
    assert result.q[0, 2] == pytest.approx(1.0) and result.ess[0] == pytest.approx(1.0)


def test_reweight_is_the_normalised_product() -> None:
    rng = np.random.default_rng(4)
    log_w = rng.normal(size=(3, 40)) * 3
    log_q, q, ess = normalise_log_weights(log_w)
    d = rng.dirichlet(np.ones(40))
    locality = Locality(log_q, q, ess, np.ones(3), np.zeros(3, dtype=np.int64))
    u, kl, ess_u = reweight(locality, np.log(d))
    expected = q * d / (q * d).sum(axis=1, keepdims=True)
    np.testing.assert_allclose(u, expected, rtol=1e-10)
    np.testing.assert_allclose(kl, [entropy(a, b) for a, b in zip(expected, q, strict=True)],
                               rtol=1e-8)
    np.testing.assert_allclose(ess_u, 1.0 / np.sum(expected**2, axis=1), rtol=1e-10)


def test_reweight_survives_global_weights_that_underflow_in_the_neighbourhood() -> None:
    contexts = np.linspace(0.0, 1.0, 50)[:, None]
    queries = np.array([[0.0], [1.0]])
    config = LocalityConfig(bandwidth=0.01, adapt_bandwidth=False)
    locality = adaptive_locality(queries, contexts, config, 1.0)
    log_d = np.where(contexts[:, 0] < 0.5, -800.0, 0.0)  # d = exp(-800) = 0 near query 0,
    log_d = log_d - logsumexp(log_d)  # and q = exp(-1250) = 0 where d is not negligible
    assert np.sum(locality.q[0] * np.exp(log_d)) == 0.0
    u, kl, ess_u = reweight(locality, log_d)
    log_u = locality.log_q + log_d
    log_u -= logsumexp(log_u, axis=1, keepdims=True)
    np.testing.assert_allclose(u, np.exp(log_u), rtol=1e-9, atol=1e-200)
    np.testing.assert_allclose(kl, np.sum(np.exp(log_u) * (log_u - locality.log_q), axis=1),
                               rtol=1e-9, atol=1e-12)
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(ess_u))


@pytest.mark.parametrize(
    ("key", "value"),
    [("bandwidth", 0.0), ("bandwidth_growth", 1.0), ("bandwidth_max_widenings", -1),
     ("bandwidth_max", -1.0), ("min_ess_q_per_dim", 0.0)],
)
def test_config_validation_names_the_key(key: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"learner.{key}"):
        LocalityConfig(**{key: value})


def test_one_gemm_locality_matches_logsumexp_tightly_with_shifted_rows() -> None:
    """The locality's log weights come from one GEMM of row coefficients and are normalised
    without a shift where the row sum allows it (``SHIFT_FREE_TOTAL``); far queries in the same
    batch take the logsumexp path. Both agree with cdist + logsumexp to 1e-13 (log q, the log
    normalisers, relative to the largest |log w|) and 1e-12 (q, relative, near rows), with
    widened rows among them."""
    rng = np.random.default_rng(5)
    contexts = rng.uniform(size=(2000, 3))
    queries = np.r_[rng.uniform(size=(40, 3)), [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]],
                    [[40.0, 40.0, 40.0], [-30.0, 0.5, 0.5]]]  # corners widen, the last 2 shift
    result = adaptive_locality(queries, contexts, LocalityConfig(), min_ess=120.0)
    assert result.widenings[40:42].min() > 0
    log_w = -0.5 * cdist(queries, contexts, "sqeuclidean") / result.bandwidth[:, None] ** 2
    assert np.exp(log_w[42:]).sum() < 1e-10 < np.exp(log_w[:42]).sum(axis=1).min()
    expected = log_w - logsumexp(log_w, axis=1, keepdims=True)
    np.testing.assert_allclose(result.log_q, expected, rtol=0, atol=1e-13 * np.abs(log_w).max())
    np.testing.assert_allclose(result.q[:42], np.exp(expected[:42]), rtol=1e-12, atol=1e-300)
    # far rows: |log w| ~ 1e4, so log q carries ~1e-12 absolute, as with any logsumexp
    np.testing.assert_allclose(result.q[42:], np.exp(expected[42:]), rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(result.log_normaliser, logsumexp(log_w, axis=1), rtol=1e-13)
    np.testing.assert_allclose(result.q.sum(axis=1), 1.0, rtol=1e-14)
    np.testing.assert_allclose(result.ess, 1.0 / np.sum(np.exp(expected) ** 2, axis=1),
                               rtol=1e-12)
