"""Small numerical building blocks shared by the weighting and fitting steps: the one jittered
Cholesky factorisation, packed symmetric matrices, the flushing of negligible weights, and the
BLAS thread limit of the per-query steps.

Every function is pure (it never modifies its inputs unless it says "in place"), works on float64
arrays, and is batched over a leading axis where that makes sense.
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor
from contextlib import AbstractContextManager
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from threadpoolctl import ThreadpoolController

Array = NDArray[np.float64]

@functools.lru_cache(maxsize=1)
def _controller() -> ThreadpoolController:
    """The one ThreadpoolController of ``blas_threads`` and ``available_threads``, built at the
    first call (the BLAS libraries, numpy's and scipy's, are loaded when npss is imported)."""
    return ThreadpoolController()


def blas_threads(count: int | None) -> AbstractContextManager:
    """``threadpool_limits(count, user_api="blas")`` (None or 0: no limit) through one kept
    ThreadpoolController: ``threadpool_limits`` scans the loaded libraries every time (0.25 ms;
    measured 0.008 ms with the kept controller), and the per-query steps set a limit ~15 times
    per iteration."""
    return _controller().limit(limits=int(count) if count else None, user_api="blas")


def available_threads() -> int:
    """The threads this process may keep busy (>= 1), for ``learner.query_threads`` = 0: the
    smallest thread count of the loaded BLAS libraries (threadpoolctl), capped by the CPUs the
    process may run on. OpenBLAS starts with one thread per core, or with OMP_NUM_THREADS /
    OPENBLAS_NUM_THREADS where they are set; Hydra's joblib launcher (loky sets them to cores //
    jobs in each worker) and ``jobs`` > 1 (``threadpool_limits`` in each worker) give the workers
    of a parallel study their share of the cores. Measured on the 2-core machine: 2 in a lone
    process, 1 in each of two loky workers. Call it outside ``blas_threads``, whose limit it
    would read."""
    counts = [int(lib.num_threads) for lib in _controller().select(user_api="blas").lib_controllers]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min([*counts, int(cores or 1)]))


@functools.lru_cache(maxsize=8)
def kept_pool(name: str, workers: int) -> ThreadPoolExecutor:
    """A thread pool kept for the life of the process, one per (name, workers): the query chunks
    of ``npss.fitting.local_fit.map_chunks`` and the held-out means of
    ``npss.experiment.trial.run_trial`` each have their own, so that work on one pool never waits
    for a thread of its own pool. A forked child makes new ones (the parent's threads do not
    exist there)."""
    return ThreadPoolExecutor(workers, thread_name_prefix=name)


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=kept_pool.cache_clear)


@dataclass(frozen=True)
class JitteredCholesky:
    """Lower Cholesky factors (m, d, d) of the matrices actually factorised (m, d, d), the relative
    jitter level used per matrix (m,): 0 where none was needed, NaN where every level failed (that
    factor is then all zeros and ``matrices`` holds the input unchanged)."""

    factors: Array
    matrices: Array
    levels: Array

    @property
    def failed(self) -> NDArray[np.bool_]:
        return np.isnan(self.levels)


def _cholesky_rows(matrices: Array) -> tuple[Array, NDArray[np.bool_]]:
    """Cholesky factors of a stack and which ones succeeded (the failed ones are zeros)."""
    try:
        factors = np.linalg.cholesky(matrices)
        ok = np.all(np.isfinite(np.diagonal(factors, axis1=1, axis2=2)), axis=1)
        return np.where(ok[:, None, None], factors, 0.0), ok
    except np.linalg.LinAlgError:
        pass
    factors = np.zeros_like(matrices)
    ok = np.ones(len(matrices), dtype=bool)
    for i, matrix in enumerate(matrices):  # only reached when some matrix is not PD
        try:
            factors[i] = np.linalg.cholesky(matrix)
        except np.linalg.LinAlgError:
            ok[i] = False
    return factors, ok


#: The relative jitters (times tr(matrix) / d) tried in turn on a matrix that is not numerically
#: positive definite (docs/algorithms.md#sec-9 item 7): the proposal covariances, the eager
#: learner's exploration shape and C-REPS's covariance.
JITTER_LEVELS = (1e-10, 1e-8, 1e-6, 1e-4)


def jittered_cholesky(
    matrices: Array, levels: tuple[float, ...], scale: Array | float | None = None
) -> JitteredCholesky:
    """Cholesky factors of symmetric matrices (m, d, d), adding jitter only where needed.

    Each matrix is factorised as it is; one that is not numerically positive definite is retried
    as ``matrix + level * scale * I`` for each of ``levels`` in turn (relative jitters, increasing),
    and the first that factorises is kept. ``scale`` (scalar or (m,)) sets the unit of the
    jitter; by default tr(matrix) / d, floored at the smallest positive float, so that the
    jitter is relative to the matrix's own size. The inputs are not modified.
    """
    matrices = np.asarray(matrices, dtype=np.float64)
    if matrices.ndim != 3 or matrices.shape[1] != matrices.shape[2]:
        raise ValueError(f"jittered_cholesky needs a (m, d, d) stack, got {matrices.shape}")
    m, d, _ = matrices.shape
    if scale is None:
        scale = np.trace(matrices, axis1=1, axis2=2) / d
    scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (m,))
    scale = np.where(np.isfinite(scale) & (scale > 0), scale, np.finfo(np.float64).tiny)
    factors, ok = _cholesky_rows(matrices)
    used = matrices
    chosen = np.where(ok, 0.0, np.nan)
    for level in levels:
        rows = np.flatnonzero(~ok)
        if rows.size == 0:
            break
        if used is matrices:
            used = matrices.copy()
        trial = matrices[rows] + (float(level) * scale[rows])[:, None, None] * np.eye(d)
        chol, fine = _cholesky_rows(trial)
        done = rows[fine]
        factors[done], used[done], chosen[done] = chol[fine], trial[fine], float(level)
        ok[done] = True
    return JitteredCholesky(factors, used, chosen)


@functools.lru_cache(maxsize=64)
def packed_indices(dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upper-triangle (rows, cols) of a dim x dim matrix and the (dim, dim) map from a full index
    pair to its position in the packed vector of length dim (dim + 1) / 2. Cached and read-only:
    the local duals ask for the same small map at every evaluation (~300 times per ask late in
    the hole task, where building it took ~70 us each, ~5 % of the ask; measured)."""
    rows, cols = np.triu_indices(dim)
    position = np.empty((dim, dim), dtype=np.intp)
    position[rows, cols] = np.arange(rows.size)
    position[cols, rows] = np.arange(rows.size)
    for array in (rows, cols, position):
        array.flags.writeable = False
    return rows, cols, position


def pack(matrices: Array) -> Array:
    """Upper triangles of symmetric matrices (m, d, d) -> (m, d (d + 1) / 2), row block by row
    block (the order of ``packed_indices``): 1.7 ms instead of 4.7 ms for np.take at m = 3000,
    d = 30 (measured), the same numbers."""
    m, d, _ = matrices.shape
    packed = np.empty((m, d * (d + 1) // 2), dtype=np.result_type(matrices, np.float64))
    start = 0
    for i in range(d):
        packed[:, start:start + d - i] = matrices[:, i, i:]
        start += d - i
    return packed


def packed_products(vectors: Array, out: Array | None = None) -> Array:
    """Packed outer products v v^T of the rows of ``vectors`` (m, d) -> (m, d (d + 1) / 2) in the
    order of ``packed_indices``, one row block at a time (3.6 ms instead of 11 ms for two np.take
    gathers and a product at m = 3000, d = 31; measured, the same numbers); written into ``out``
    (m, d (d + 1) / 2) if given (e.g. a column block of a wider array)."""
    m, d = vectors.shape
    packed = np.empty((m, d * (d + 1) // 2)) if out is None else out
    start = 0
    for i in range(d):
        np.multiply(vectors[:, i:i + 1], vectors[:, i:], out=packed[:, start:start + d - i])
        start += d - i
    return packed


def unpack(packed: Array, dim: int) -> Array:
    """Symmetric matrices (m, dim, dim) from their packed upper triangles (m, P)."""
    position = packed_indices(dim)[2]
    return np.take(packed, position.ravel(), axis=1).reshape(packed.shape[0], dim, dim)


#: Weights below this (relative to a row sum of 1) are set to 0: they change no moment, and
#: subnormal numbers slow every later matrix product down by 5-10x (measured: late in the hole
#: task, eta ~ 1e-4 put 275k subnormal weights into the hybrid's weights and its ask took 1.2 s,
#: not 0.2 s).
TINY_WEIGHT = 1e-300


#: Exponents are clamped at this before np.exp where the result is flushed anyway: exp(-700) ~
#: 1e-304 lies below TINY_WEIGHT, so the flushed weights are the same, and np.exp is 10-20x
#: slower on arguments whose result underflows (measured: 23 ms instead of 2.3 ms on a 600 x 3000
#: array of the local duals late in the hole task, where 16 % of the weights underflow).
EXP_FLOOR = -700.0


def flush_tiny(weights: Array, floor: float = TINY_WEIGHT) -> Array:
    """Set entries of the non-negative ``weights`` below ``floor`` (and so every subnormal) to 0,
    in place. A multiplication by the mask, ~3x faster than a masked assignment when many entries
    are flushed (measured on 600 x 3000)."""
    return np.multiply(weights, weights >= floor, out=weights)


#: Samples are left out of a weighted sum (the moment GEMM of the local fit) only if at least
#: this share of them is negligible: below it, the mask, the two gathers and the copy cost about
#: what the smaller GEMM saves. Measured in the learners' ask on hole memories (15 interleaved
#: asks per case, floor on vs off): -8 to -11 ms of ~115 ms fitting at 36 % negligible samples,
#: -3 to -6 ms at 25-30 %, and -6 to +7 ms (noise level, one loss of 2-5 ms) at 20 %.
SKIP_MIN_SHARE = 0.25


def negligible_columns(weights: Array, row_sums: Array, floor: float) -> np.ndarray | None:
    """The samples (n,) bool to keep in a weighted sum over the columns of weights (Q, n): those
    whose weight exceeds ``floor`` times the smallest row sum in some row; None (keep all) if
    ``floor`` is 0 or fewer than ``SKIP_MIN_SHARE`` of the samples would be left out. On the hole
    task the colliding episodes (return -100; 20-41 % of the memory) carry weights below 1e-38
    in every row of the locally weighted learners' fit weights, the others above 1e-10
    [measured]."""
    if not floor > 0:
        return None
    keep = weights.max(axis=0) > floor * row_sums.min()
    if keep.size - np.count_nonzero(keep) < SKIP_MIN_SHARE * keep.size:
        return None
    return keep
