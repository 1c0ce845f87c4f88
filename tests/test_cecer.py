"""npss.fitting.cecer against numpy.linalg.slogdet and a scalar brentq root
(docs/algorithms.md#sec-6.2)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from npss.fitting.cecer import cecer, gaussian_entropy


def spd(rng: np.random.Generator, d: int, rank: int | None = None, scale: float = 1.0):
    factor = rng.normal(size=(d, d if rank is None else rank))
    return scale * factor @ factor.T / d + (0.0 if rank is not None else 1e-3 * np.eye(d))


def log_det(matrix: np.ndarray) -> float:
    sign, value = np.linalg.slogdet(matrix)
    return value if sign > 0 else -np.inf


def brute_force_lambda(sample: np.ndarray, old: np.ndarray, gamma: float) -> float:
    """The CECER rule with slogdet and brentq on lambda in [0, 1)."""
    target = log_det(old) - 2.0 * gamma
    if log_det(sample) >= target:
        return 1.0
    return brentq(lambda lam: log_det(lam * sample + (1 - lam) * old) - target,
                  1e-300, 1.0 - 1e-12, xtol=1e-14)


def test_matches_brute_force_and_meets_the_target_entropy() -> None:
    rng = np.random.default_rng(0)
    d, count, gamma = 6, 8, 0.3
    samples = np.stack([spd(rng, d, scale=0.2) for _ in range(count)])
    olds = np.stack([spd(rng, d) for _ in range(count)])
    result = cecer(samples, olds, gamma)
    for j in range(count):
        expected = brute_force_lambda(samples[j], olds[j], gamma)
        assert result.lam[j] == pytest.approx(expected, abs=1e-9)
        mixed = result.lam[j] * samples[j] + (1 - result.lam[j]) * olds[j]
        np.testing.assert_allclose(result.covariance[j], mixed, rtol=1e-12)
        assert log_det(mixed) == pytest.approx(log_det(olds[j]) - 2 * gamma, abs=1e-8)
        assert result.entropy[j] == pytest.approx(gaussian_entropy(log_det(mixed), d), abs=1e-8)
        assert result.old_entropy[j] - result.entropy[j] == pytest.approx(gamma, abs=1e-8)


def test_lambda_is_one_when_the_sample_covariance_keeps_enough_entropy() -> None:
    rng = np.random.default_rng(1)
    old = spd(rng, 5)
    sample = np.exp(-0.1 / 5) * old  # loses 0.05 nats < gamma = 0.2
    result = cecer(sample[None], old[None], 0.2)
    assert result.lam[0] == 1.0
    np.testing.assert_allclose(result.covariance[0], sample, rtol=1e-12)


def test_singular_sample_covariance_gives_lambda_below_one_and_positive_definite() -> None:
    rng = np.random.default_rng(2)
    d = 8
    sample = spd(rng, d, rank=3, scale=5.0)  # rank 3 < D: H(S) = -inf
    old = spd(rng, d)
    result = cecer(sample[None], old[None], 0.5)
    assert 0.0 < result.lam[0] < 1.0
    assert result.lam[0] == pytest.approx(brute_force_lambda(sample, old, 0.5), abs=1e-9)
    assert np.all(np.linalg.eigvalsh(result.covariance[0]) > 0)
    np.linalg.cholesky(result.covariance[0])


def test_zero_sample_covariance_and_zero_gamma() -> None:
    old = np.eye(3)[None]
    result = cecer(np.zeros((1, 3, 3)), old, 0.1)
    assert result.lam[0] == pytest.approx(1 - np.exp(-2 * 0.1 / 3), abs=1e-9)
    unchanged = cecer(0.5 * np.eye(3)[None], old, 0.0)  # S shrinks: gamma 0 keeps Sigma_old
    assert unchanged.lam[0] == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 100_000), d=st.integers(1, 7), gamma=st.floats(0.01, 2.0),
       scale=st.floats(1e-3, 1e3))
def test_entropy_never_drops_more_than_gamma(seed: int, d: int, gamma: float, scale: float) -> None:
    rng = np.random.default_rng(seed)
    old = spd(rng, d)
    sample = spd(rng, d, scale=scale * rng.uniform(0.01, 1.0))
    result = cecer(sample[None], old[None], gamma)
    drop = result.old_entropy[0] - result.entropy[0]
    if result.lam[0] < 1.0:
        assert drop == pytest.approx(gamma, abs=1e-7)
    else:
        assert drop <= gamma + 1e-9
    assert 0.0 <= result.lam[0] <= 1.0
    assert result.lam[0] == pytest.approx(brute_force_lambda(sample, old, gamma), abs=1e-7)


def test_bad_input_raises() -> None:
    with pytest.raises(ValueError, match="gamma"):
        cecer(np.eye(2)[None], np.eye(2)[None], -0.1)
    with pytest.raises(ValueError, match="positive definite"):
        cecer(np.eye(2)[None], -np.eye(2)[None], 0.1)
    with pytest.raises(ValueError, match=r"\(Q, D, D\)"):
        cecer(np.eye(2), np.eye(2), 0.1)
