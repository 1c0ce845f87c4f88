"""Squared-exponential kernels and Nystrom features, shared by the eager learner's context baseline
(weighting step) and its GP policy (fitting step); docs/algorithms.md, sections 5.4 and 8.3.

- ``rbf``: the ARD squared-exponential kernel s^2 exp(-1/2 sum_l (a_l - b_l)^2 / l_l^2).
- Nystrom: K ~ Phi Phi^T with Phi = K_nm U diag(e)^-1/2 from K_mm + jitter I = U diag(e) U^T,
  eigenvalues below ``eigen_cut * max e`` dropped; ``NystromMap.features`` is the same map for new
  inputs, phi(c) = diag(e)^-1/2 U^T k_m(c). With ``pivot_tol`` > 0 the map keeps only the
  landmarks a greedy pivoted Cholesky of K_mm picks before every landmark's residual variance is
  <= ``pivot_tol`` times the kernel variance (``pivoted_landmarks``), and decomposes their block.

Landmarks are deterministic because ``tell`` has no rng: ``strided_landmarks`` takes evenly spaced
memory indices (the memory's contexts are i.i.d., so this is a random-like subset at zero cost).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dpstrf

from npss.samples import Array

#: log of the relative kernel value below which entries are set to 0 (exp(-69) ~ 1e-30).
UNDERFLOW = -69.0


def _scale(lengthscales: float | Array, d: int) -> Array:
    ell = np.broadcast_to(np.asarray(lengthscales, dtype=np.float64), (d,))
    if not np.all(ell > 0):
        raise ValueError(f"lengthscales must be > 0, got {ell}")
    return ell


def rbf(a: Array, b: Array, lengthscales: float | Array, variance: float = 1.0) -> Array:
    """ARD squared-exponential kernel matrix (n, m); lengthscales scalar or (d,).

    One GEMM of augmented rows gives log k = log s^2 + a.b - |a|^2/2 - |b|^2/2 directly (the GEMM
    expansion of the distance, clipped at distance 0), then one exp in place. Entries below
    1e-30 s^2 are set to exactly 0: this changes an n x n kernel by at most n 1e-30 s^2 in norm,
    14 orders below double precision next to its diagonal, while left in, short lengthscales
    fill K (and its Cholesky factor) with subnormal numbers on which LAPACK runs 3-6x slower.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ell = _scale(lengthscales, a.shape[1])
    if not variance > 0:
        raise ValueError(f"variance must be > 0, got {variance}")
    if b.ndim != 2 or b.shape[1] != a.shape[1]:
        raise ValueError(f"rbf needs (n, d) and (m, d) arrays, got {a.shape}, {b.shape}")
    a, b = a / ell, b / ell
    log_var = float(np.log(variance))
    a_aug = np.column_stack([a, log_var - 0.5 * np.einsum("ij,ij->i", a, a), np.ones(len(a))])
    b_aug = np.column_stack([b, np.ones(len(b)), -0.5 * np.einsum("ij,ij->i", b, b)])
    k = a_aug @ b_aug.T
    np.minimum(k, log_var, out=k)
    k[k < log_var + UNDERFLOW] = -np.inf
    return np.exp(k, out=k)


def strided_landmarks(n: int, m: int) -> Array:
    """min(n, m) evenly spaced indices of 0..n-1 (int array): a deterministic subset."""
    if n < 1 or m < 1:
        raise ValueError(f"strided_landmarks needs n, m >= 1, got {n}, {m}")
    if m >= n:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, m)).astype(np.int64))


@dataclass(frozen=True)
class NystromMap:
    """phi(c) = transform @ k(landmarks, c): features (n, r) with Phi Phi^T ~ K."""

    landmarks: Array
    """(m, d) landmark inputs."""
    lengthscales: Array
    variance: float
    transform: Array
    """(r, m) = diag(e)^-1/2 U^T over the kept eigenpairs."""

    @property
    def rank(self) -> int:
        return int(self.transform.shape[0])

    def features(self, x: Array) -> Array:
        """Features (n, r) of inputs x (n, d)."""
        return rbf(x, self.landmarks, self.lengthscales, self.variance) @ self.transform.T


def pivoted_landmarks(k_mm: Array, tol: float) -> Array:
    """Sorted indices of the landmarks that a greedy pivoted Cholesky of the PSD matrix k_mm
    (m, m) (LAPACK dpstrf) picks before the largest residual diagonal falls to ``tol`` or below.

    The Nystrom approximation on the picked landmarks p then leaves every landmark i a residual
    variance k_ii - k_ip K_pp^-1 k_pi <= tol (docs/algorithms.md#sec-5.4).
    """
    if not tol > 0:
        raise ValueError(f"pivoted_landmarks needs tol > 0, got {tol}")
    _, piv, rank, info = dpstrf(k_mm, tol=tol, lower=1)  # the wrapper factors a copy
    if info < 0:
        raise ValueError(f"dpstrf rejected argument {-info}")
    return np.sort(piv[:max(int(rank), 1)] - 1)


def nystrom(
    landmarks: Array,
    lengthscales: float | Array,
    variance: float = 1.0,
    jitter: float = 1e-8,
    eigen_cut: float = 1e-10,
    pivot_tol: float = 0.0,
) -> NystromMap:
    """The whitened Nystrom map of docs/algorithms.md#sec-5.4 on the given landmarks (m, d).

    Decomposes K_mm + jitter * variance * I and keeps eigenvalues e_k >= eigen_cut * max e. With
    ``pivot_tol`` > 0 only the landmarks of ``pivoted_landmarks(K_mm + jitter I, pivot_tol *
    variance)`` are kept and their block is decomposed: the same approximation to within a
    residual variance of pivot_tol * variance at every landmark, at O(m^2 r) instead of O(m^3).
    """
    landmarks = np.asarray(landmarks, dtype=np.float64)
    ell = _scale(lengthscales, landmarks.shape[1])
    k_mm = rbf(landmarks, landmarks, ell, variance)
    k_mm[np.diag_indices_from(k_mm)] += jitter * variance
    if pivot_tol > 0:
        keep = pivoted_landmarks(k_mm, pivot_tol * variance)
        landmarks, k_mm = landmarks[keep], k_mm[np.ix_(keep, keep)]
    e, u = np.linalg.eigh(k_mm)
    keep = e >= eigen_cut * e[-1]
    transform = (u[:, keep] / np.sqrt(e[keep])).T
    return NystromMap(landmarks, ell.copy(), float(variance), transform)
