"""Squared-exponential kernels and Nystrom features (spec algorithms.md Sec. 5.4, 8.2, 8.3).

- ``sq_distances``: pairwise squared distances by the GEMM expansion (no (n, m, d) broadcast).
- ``rbf``: the ARD squared-exponential kernel s^2 exp(-1/2 sum_l (a_l - b_l)^2 / l_l^2).
- Nystrom: K ~ Phi Phi^T with Phi = K_nm U diag(e)^-1/2 from K_mm + jitter I = U diag(e) U^T,
  eigenvalues below ``eigen_cut * max e`` dropped; ``NystromMap.features`` is the same map for new
  inputs, phi(c) = diag(e)^-1/2 U^T k_m(c).

Landmarks are deterministic because ``tell`` has no rng: ``strided_landmarks`` takes evenly spaced
memory indices (the memory's contexts are i.i.d., so this is a random-like subset at zero cost, the
spec's default "random subset" without an rng); ``pivoted_cholesky`` picks them greedily by the
largest residual variance down to a residual-trace tolerance (the spec's choice for narrow
kernels, and used for the provable error bound of the eager predictive variance).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from npss.samples import Array

#: log of the relative kernel value below which entries are set to 0 (exp(-69) ~ 1e-30).
UNDERFLOW = -69.0


def sq_distances(a: Array, b: Array) -> Array:
    """||a_i - b_j||^2 for a (n, d) and b (m, d) -> (n, m), by the GEMM expansion, clipped >= 0."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"sq_distances needs (n, d) and (m, d) arrays, got {a.shape}, {b.shape}")
    d2 = np.einsum("ij,ij->i", a, a)[:, None] + np.einsum("ij,ij->i", b, b)[None, :]
    d2 -= 2.0 * (a @ b.T)
    return np.maximum(d2, 0.0, out=d2)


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
class PivotedCholesky:
    """K ~ factor factor^T with ``factor`` (n, r); ``pivots`` (r,) the chosen rows in order and
    ``residual`` (n,) the diagonal of K - factor factor^T (>= 0)."""

    pivots: Array
    factor: Array
    residual: Array


def pivoted_cholesky(
    x: Array, lengthscales: float | Array, variance: float, max_rank: int, tolerance: float
) -> PivotedCholesky:
    """Greedy pivoted Cholesky of rbf(x, x) until trace(residual) <= tolerance or max_rank.

    Deterministic: the first pivot is the lowest index of maximal residual (np.argmax).
    Cost O(n r^2); one kernel column per pivot.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    rank_cap = min(int(max_rank), n)
    if rank_cap < 1:
        raise ValueError(f"pivoted_cholesky needs max_rank >= 1, got {max_rank}")
    ell = _scale(lengthscales, x.shape[1])
    xs = x / ell
    rows = np.zeros((rank_cap, n))  # factor^T, row j = j-th column of the factor
    residual = np.full(n, float(variance))
    pivots = []
    for j in range(rank_cap):
        if residual.sum() <= tolerance:
            break
        i = int(np.argmax(residual))
        if residual[i] <= 0:
            break
        column = variance * np.exp(-0.5 * np.sum((xs - xs[i]) ** 2, axis=1))
        column -= rows[:j, i] @ rows[:j]
        column /= np.sqrt(residual[i])
        rows[j] = column
        residual = np.maximum(residual - column**2, 0.0)
        residual[i] = 0.0
        pivots.append(i)
    r = len(pivots)
    return PivotedCholesky(np.asarray(pivots, dtype=np.int64), rows[:r].T.copy(), residual)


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


def nystrom(
    landmarks: Array,
    lengthscales: float | Array,
    variance: float = 1.0,
    jitter: float = 1e-8,
    eigen_cut: float = 1e-10,
) -> NystromMap:
    """The whitened Nystrom map of spec Sec. 5.4 on the given landmarks (m, d).

    Decomposes K_mm + jitter * variance * I and keeps eigenvalues e_k >= eigen_cut * max e.
    """
    landmarks = np.asarray(landmarks, dtype=np.float64)
    ell = _scale(lengthscales, landmarks.shape[1])
    k_mm = rbf(landmarks, landmarks, ell, variance)
    k_mm[np.diag_indices_from(k_mm)] += jitter * variance
    e, u = np.linalg.eigh(k_mm)
    keep = e >= eigen_cut * e[-1]
    transform = (u[:, keep] / np.sqrt(e[keep])).T
    return NystromMap(landmarks, ell.copy(), float(variance), transform)
