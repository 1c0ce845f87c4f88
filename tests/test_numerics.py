"""npss.numerics: the one jittered Cholesky against numpy, packed matrices, flushing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from npss.numerics import (
    flush_tiny,
    jittered_cholesky,
    pack,
    packed_indices,
    packed_products,
    unpack,
)


def _spd(rng, m, d):
    a = rng.normal(size=(m, d, d))
    return a @ np.swapaxes(a, 1, 2) + d * np.eye(d)


def test_positive_definite_matrices_need_no_jitter(rng):
    matrices = _spd(rng, 7, 5)
    result = jittered_cholesky(matrices, (1e-10, 1e-6))
    np.testing.assert_array_equal(result.levels, 0.0)
    np.testing.assert_allclose(result.factors, np.linalg.cholesky(matrices), rtol=1e-12)
    assert result.matrices is matrices or np.array_equal(result.matrices, matrices)


def test_only_failing_rows_get_the_first_working_level(rng):
    matrices = _spd(rng, 4, 3)
    singular = np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])  # rank 1: needs jitter
    matrices[2] = singular
    before = matrices.copy()
    result = jittered_cholesky(matrices, (1e-10, 1e-8, 1e-6))
    np.testing.assert_array_equal(matrices, before)  # inputs untouched
    assert result.levels[[0, 1, 3]].tolist() == [0.0, 0.0, 0.0]
    assert result.levels[2] > 0
    scale = np.trace(singular) / 3
    np.testing.assert_allclose(result.matrices[2], singular + result.levels[2] * scale * np.eye(3))
    low = result.factors[2]
    np.testing.assert_allclose(low @ low.T, result.matrices[2], atol=1e-12)
    # the smallest level that works is the one chosen
    smaller = [lv for lv in (1e-10, 1e-8, 1e-6) if lv < result.levels[2]]
    for level in smaller:
        with pytest.raises(np.linalg.LinAlgError):
            np.linalg.cholesky(singular + level * scale * np.eye(3))


def test_unfixable_rows_are_reported_not_raised():
    result = jittered_cholesky(-np.eye(3)[None], (1e-10, 1e-4))
    assert result.failed.tolist() == [True]
    np.testing.assert_array_equal(result.factors[0], 0.0)


def test_explicit_scale_sets_the_jitter_unit():
    ones = np.ones((1, 4, 4))  # singular
    result = jittered_cholesky(ones, (1e-6,), scale=10.0)
    np.testing.assert_allclose(result.matrices[0], ones[0] + 1e-5 * np.eye(4))


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 6), st.integers(1, 5), st.integers(0, 2**31 - 1))
def test_factors_always_reproduce_the_matrices_used(m, d, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(m, d, max(1, d - 1)))  # low rank: often singular
    matrices = a @ np.swapaxes(a, 1, 2)
    result = jittered_cholesky(matrices, (1e-12, 1e-10, 1e-8, 1e-6, 1e-4))
    ok = ~result.failed
    rebuilt = result.factors @ np.swapaxes(result.factors, 1, 2)
    np.testing.assert_allclose(rebuilt[ok], result.matrices[ok], atol=1e-9 * (1 + np.abs(
        result.matrices[ok]).max(initial=0)))


def test_pack_unpack_round_trip(rng):
    matrices = _spd(rng, 3, 4)
    packed = pack(matrices)
    assert packed.shape == (3, 10)
    np.testing.assert_array_equal(unpack(packed, 4), matrices)
    rows, cols, position = packed_indices(4)
    assert position[rows, cols].tolist() == list(range(10))


def test_packed_indices_are_cached_and_read_only():
    first, second = packed_indices(5), packed_indices(5)
    assert all(a is b for a, b in zip(first, second, strict=True))
    for array in first:
        with pytest.raises(ValueError):
            array[0] = 0
    np.testing.assert_array_equal(first[2], first[2].T)  # the map is symmetric
    assert sorted(first[2][first[0], first[1]].tolist()) == list(range(15))


def test_row_block_packing_equals_the_gathered_upper_triangle(rng):
    vectors = rng.normal(size=(7, 31))
    rows, cols, _ = packed_indices(31)
    np.testing.assert_array_equal(packed_products(vectors), vectors[:, rows] * vectors[:, cols])
    matrices = rng.normal(size=(5, 6, 6))
    np.testing.assert_array_equal(pack(matrices), matrices[:, *packed_indices(6)[:2]])


def test_flush_tiny_zeroes_subnormals_in_place():
    w = np.array([1.0, 1e-310, 1e-299, 0.0])
    out = flush_tiny(w)
    assert out is w
    assert w.tolist() == [1.0, 0.0, 1e-299, 0.0]


def test_available_threads_reads_the_blas_limit_in_effect():
    """The threads a process may use: the BLAS's count, capped by its CPUs; 1 under a limit of
    one thread (as in a worker of a parallel study)."""
    import os

    from threadpoolctl import threadpool_limits

    from npss.numerics import available_threads

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert 1 <= available_threads() <= cores
    with threadpool_limits(1, user_api="blas"):
        assert available_threads() == 1
