"""Fuzzing every learner with degenerate sample memories: proposals stay finite and positive
definite, nothing raises, and the guards show up in the diagnostics."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import npss
from npss.samples import Samples

TASK = npss.make_task("quadratic", param_dim=3, context_dim=2)


@st.composite
def degenerate_memories(draw: st.DrawFn) -> Samples:
    """Small memories with duplicated or clustered contexts, flat, huge, tiny or outlying
    returns, and stored covariances from tiny to large (always positive definite)."""
    n = draw(st.integers(min_value=2, max_value=40))
    seed = draw(st.integers(min_value=0, max_value=2**31 - 1))
    rng = np.random.default_rng(seed)
    layout = draw(st.sampled_from(["uniform", "one_point", "duplicated", "corner", "line"]))
    if layout == "uniform":
        contexts = TASK.sample_contexts(n, rng)
    elif layout == "one_point":
        contexts = np.tile(TASK.sample_contexts(1, rng), (n, 1))
    elif layout == "duplicated":
        contexts = np.repeat(TASK.sample_contexts((n + 1) // 2, rng), 2, axis=0)[:n]
    elif layout == "corner":
        contexts = np.clip(TASK.context_high - 1e-3 * rng.random((n, 2)), -1, 1)
    else:
        contexts = np.column_stack([np.linspace(-1, 1, n), np.zeros(n)])
    thetas = rng.normal(size=(n, 3)) * draw(st.sampled_from([1e-8, 1.0, 1e4]))
    returns_kind = draw(st.sampled_from(["normal", "equal", "scaled", "outlier", "two_values"]))
    returns = -np.sum(thetas**2, axis=1)
    if returns_kind == "equal":
        returns = np.full(n, -3.0)
    elif returns_kind == "scaled":
        returns = returns * 1e9
    elif returns_kind == "outlier":
        returns = rng.normal(size=n)
        returns[rng.integers(n)] = 1e12
    elif returns_kind == "two_values":
        returns = np.where(rng.random(n) < 0.5, 0.0, 1.0)
    scale = draw(st.sampled_from([1e-10, 1e-3, 1.0, 1e3]))
    covariances = np.tile(scale * np.eye(3), (n, 1, 1))
    return Samples(contexts, thetas, covariances, returns)


def assert_valid(proposals: npss.Proposals, q: int) -> None:
    assert proposals.thetas.shape == (q, 3) and np.all(np.isfinite(proposals.thetas))
    assert np.all(np.isfinite(proposals.means))
    covariances = proposals.covariances
    assert covariances.shape == (q, 3, 3) and np.all(np.isfinite(covariances))
    np.testing.assert_allclose(covariances, np.swapaxes(covariances, 1, 2), rtol=0, atol=1e-12 *
                               np.abs(covariances).max())
    np.linalg.cholesky(covariances)  # positive definite, or this raises
    assert all(np.isfinite(v) for v in proposals.diagnostics.values())


@pytest.mark.parametrize("name", sorted(npss.LEARNERS))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(memory=degenerate_memories(), query_seed=st.integers(0, 2**31 - 1))
def test_degenerate_memories_give_finite_positive_definite_proposals(
    name: str, memory: Samples, query_seed: int
) -> None:
    learner = npss.make_learner(name, TASK)
    told = learner.tell(memory)
    assert all(np.isfinite(v) for v in told.values()), told
    rng = np.random.default_rng(query_seed)
    contexts = np.vstack([TASK.sample_contexts(5, rng), TASK.context_low, TASK.context_high])
    proposals = learner.ask(contexts, rng)
    assert_valid(proposals, len(contexts))
    keys = set(learner.all_diagnostic_keys)
    assert set(told) <= keys and set(proposals.diagnostics) <= keys
    again = learner.tell(memory)  # a second update (warm starts) from the same memory
    assert all(np.isfinite(v) for v in again.values())
    assert_valid(learner.ask(contexts, rng), len(contexts))


@pytest.mark.parametrize("name", sorted(npss.LEARNERS))
def test_all_equal_returns_are_flagged(name: str) -> None:
    rng = np.random.default_rng(0)
    contexts = TASK.sample_contexts(30, rng)
    memory = Samples(contexts, rng.normal(size=(30, 3)), np.tile(np.eye(3), (30, 1, 1)),
                     np.full(30, 7.0))
    learner = npss.make_learner(name, TASK)
    told = learner.tell(memory)
    proposals = learner.ask(contexts, rng)
    flags = {**told, **proposals.diagnostics}
    assert flags.get("degenerate_returns") == 1.0, sorted(flags)


@settings(max_examples=25, deadline=None)
@given(old=st.integers(1, 12), new=st.integers(1, 12), keep=st.integers(1, 30))
def test_append_last_is_append_then_last(old: int, new: int, keep: int) -> None:
    """The trial's FIFO update copies only the rows it keeps, with the same result."""
    rng = np.random.default_rng(old * 100 + new)

    def batch(n: int) -> Samples:
        factors = rng.normal(size=(n, 3, 3))
        return Samples(rng.normal(size=(n, 2)), rng.normal(size=(n, 3)),
                       factors @ factors.transpose(0, 2, 1), rng.normal(size=n))

    memory, fresh = batch(old), batch(new)
    expected, fifo = memory.append(fresh).last(keep), memory.append_last(fresh, keep)
    for key in ("contexts", "thetas", "covariances", "returns"):
        np.testing.assert_array_equal(getattr(fifo, key), getattr(expected, key))
        assert not getattr(fifo, key).flags.writeable
    with pytest.raises(ValueError, match="n > 0"):
        memory.append_last(fresh, 0)
