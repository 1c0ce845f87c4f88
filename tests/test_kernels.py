"""npss.kernels against scikit-learn's RBF; Nystrom features."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from sklearn.gaussian_process.kernels import RBF

from npss.kernels import nystrom, pivoted_landmarks, rbf, strided_landmarks


@pytest.mark.parametrize("lengthscales", [0.7, np.array([0.3, 1.0, 4.0])])
def test_rbf_matches_sklearn(rng, lengthscales):
    a, b = rng.normal(size=(30, 3)), rng.normal(size=(20, 3))
    np.testing.assert_allclose(rbf(a, b, lengthscales, 2.5), 2.5 * RBF(lengthscales)(a, b),
                               rtol=1e-12, atol=1e-15)


@settings(max_examples=30, deadline=None)
@given(arrays(np.float64, (15, 2), elements=st.floats(-5, 5)), st.floats(0.1, 5), st.floats(0.1, 3))
def test_rbf_symmetric_psd_with_variance_diagonal(x, ell, variance):
    k = rbf(x, x, ell, variance)
    np.testing.assert_allclose(k, k.T, atol=1e-12)
    np.testing.assert_allclose(np.diag(k), variance, rtol=1e-12)
    assert np.linalg.eigvalsh(k).min() >= -1e-10 * variance * 15


def test_rbf_rejects_bad_parameters(rng):
    a = rng.normal(size=(4, 2))
    with pytest.raises(ValueError, match="lengthscales"):
        rbf(a, a, -1.0)
    with pytest.raises(ValueError, match="variance"):
        rbf(a, a, 1.0, 0.0)
    with pytest.raises(ValueError, match="arrays"):
        rbf(a, rng.normal(size=(4, 3)), 1.0)


def test_nystrom_with_all_points_reproduces_k(rng):
    x = rng.normal(size=(80, 3))
    nmap = nystrom(x, 1.3, 2.0)
    phi = nmap.features(x)
    np.testing.assert_allclose(phi @ phi.T, rbf(x, x, 1.3, 2.0), atol=1e-6)


def test_nystrom_residual_is_psd_on_new_points(rng):
    """K - Phi Phi^T is a PSD kernel on any point set: the variance bound of npss.fitting.gp needs
    it."""
    x = rng.normal(size=(200, 2))
    nmap = nystrom(x[strided_landmarks(200, 30)], np.array([0.8, 1.5]), 1.7)
    points = np.vstack([x, rng.normal(size=(50, 2)) * 2])
    phi = nmap.features(points)
    residual = rbf(points, points, np.array([0.8, 1.5]), 1.7) - phi @ phi.T
    assert np.linalg.eigvalsh(residual).min() >= -1e-9
    assert nmap.rank <= 30


def test_nystrom_drops_duplicated_landmark_directions():
    x = np.repeat(np.array([[0.0, 0.0], [1.0, 2.0]]), 10, axis=0)
    nmap = nystrom(x, 1.0)  # the 1e-8 jitter keeps the 18 null directions: harmless
    phi = nmap.features(x)
    assert np.all(np.isfinite(phi))
    np.testing.assert_allclose(phi @ phi.T, rbf(x, x, 1.0), atol=1e-6)
    assert nystrom(x, 1.0, jitter=0.0).rank == 2  # without jitter the eigenvalue cut drops them


def test_strided_landmarks():
    idx = strided_landmarks(1000, 7)
    assert len(idx) == 7 and idx[0] == 0 and idx[-1] == 999 and np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(strided_landmarks(5, 10), np.arange(5))
    with pytest.raises(ValueError):
        strided_landmarks(0, 3)


def test_rbf_has_no_subnormal_entries(rng):
    x = rng.uniform(-2, 2, size=(300, 3))
    k = rbf(x, x, 0.05, 1.0)
    tiny = np.finfo(np.float64).tiny
    assert not np.any((k > 0) & (k < tiny))
    assert np.all(k[k > 0] >= 1e-31) and np.any(k == 0)
    np.testing.assert_allclose(k, RBF(0.05)(x), atol=1e-30, rtol=1e-9)


def greedy_pivots(k, tol):
    """An independent pivoted Cholesky: add the largest residual diagonal while it exceeds tol."""
    residual, columns, picked = np.diag(k).copy(), [], []
    while len(picked) < len(k) and residual.max() > tol:
        i = int(np.argmax(residual))
        column = (k[:, i] - sum(c * c[i] for c in columns)) / np.sqrt(residual[i])
        columns.append(column)
        picked.append(i)
        residual = residual - column**2
    return np.sort(picked), residual


@pytest.mark.parametrize("ell, tol", [(2.0, 1e-6), (0.7, 1e-4), (3.0, 1e-9)])
def test_pivoted_landmarks_match_a_greedy_pivoted_cholesky(rng, ell, tol):
    x = rng.normal(size=(150, 3))
    k = rbf(x, x, ell)
    picked, residual = greedy_pivots(k, tol)
    np.testing.assert_array_equal(pivoted_landmarks(k, tol), picked)
    assert residual.max() <= tol


@settings(max_examples=20, deadline=None)
@given(st.floats(0.3, 4.0), st.sampled_from([1e-4, 1e-6, 1e-8]), st.floats(0.2, 3.0),
       st.integers(0, 2**31 - 1))
def test_pivoted_nystrom_bounds_the_residual_at_every_landmark(ell, tol, variance, seed):
    """With pivot_tol, every landmark keeps a residual variance <= pivot_tol * variance (plus the
    jitter and the eigenvalue cut), K - Phi Phi^T stays PSD on new points, and the rank never
    exceeds that of the map on all landmarks."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(120, 2))
    nmap = nystrom(x, ell, variance, pivot_tol=tol)
    phi = nmap.features(x)
    residual = variance - np.sum(phi**2, axis=1)
    assert residual.max() <= (tol + 1e-7) * variance
    assert nmap.rank <= nystrom(x, ell, variance).rank
    points = np.vstack([x, rng.normal(size=(40, 2)) * 2])
    gap = rbf(points, points, ell, variance) - nmap.features(points) @ nmap.features(points).T
    assert np.linalg.eigvalsh(gap).min() >= -1e-8 * variance


def test_pivot_tol_at_or_below_the_jitter_keeps_every_landmark(rng):
    x = rng.normal(size=(60, 3))
    np.testing.assert_allclose(nystrom(x, 1.0, pivot_tol=1e-9).transform,
                               nystrom(x, 1.0).transform)
    with pytest.raises(ValueError, match="tol"):
        pivoted_landmarks(rbf(x, x, 1.0), 0.0)
