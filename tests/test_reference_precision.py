"""Sigma_old(c*) in single precision (``LocalFitConfig.reference_precision``): every entry within
the stated bound of the float64 product, the means untouched, the covariances of an ask close
to those of float64, and a clear error for an unknown precision."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import npss
from npss.experiment.config import RunConfig, Schedule
from npss.fitting.local_fit import FLOAT32_FLUSH, old_covariances, packed_covariances
from npss.samples import Samples

U32 = 2.0**-24


def error_bound(reference: np.ndarray, covariances: np.ndarray, u: float = U32) -> np.ndarray:
    """The bound of ``LocalFitConfig.reference_precision`` on |float32 - exact| (m, D, D):
    gamma_(n+2) sqrt(Sigma_aa Sigma_bb) plus what the flushes may drop (unit roundoff ``u``;
    2^-52 bounds two float64 sums against each other)."""
    n = covariances.shape[0]
    gamma = (n + 2) * u / (1.0 - (n + 2) * u)
    exact = np.einsum("mi,iab->mab", reference, covariances)
    diagonal = np.sqrt(np.einsum("maa->ma", exact))
    dropped = n * FLOAT32_FLUSH * np.abs(covariances).max() + n * np.finfo(np.float32).tiny
    return gamma * diagonal[:, :, None] * diagonal[:, None, :] + dropped


def random_covariances(rng: np.random.Generator, n: int, dim: int, spread: float) -> np.ndarray:
    """n random SPD matrices whose scales span ``spread`` orders of magnitude."""
    factors = rng.standard_normal((n, dim, dim)) * 10.0 ** rng.uniform(-spread, 0, (n, 1, 1))
    return factors @ np.swapaxes(factors, 1, 2) + 1e-9 * np.eye(dim)


@settings(max_examples=60, deadline=None)
@example(seed=5, n=308, dim=5, queries=4, spread=5.94140625, sharpness=5.94140625)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 400), dim=st.integers(1, 8),
       queries=st.integers(1, 5), spread=st.floats(0.0, 6.0), sharpness=st.floats(0.0, 80.0))
def test_the_float32_product_is_within_its_bound(
    seed: int, n: int, dim: int, queries: int, spread: float, sharpness: float
) -> None:
    rng = np.random.default_rng(seed)
    covariances = random_covariances(rng, n, dim, spread)
    logits = -sharpness * rng.random((queries, n))  # from uniform to nearly one-hot rows
    reference = np.exp(logits - logits.max(axis=1, keepdims=True))
    reference /= reference.sum(axis=1, keepdims=True)
    exact = np.einsum("mi,iab->mab", reference, covariances)
    single = old_covariances(reference, packed_covariances(covariances, "float32"), dim)
    assert single.dtype == np.float64
    assert np.all(np.abs(single - exact) <= error_bound(reference, covariances))
    double = old_covariances(reference, packed_covariances(covariances), dim)
    # both float64 sums err by gamma_(n+2) at u = 2^-53, so their difference by twice that
    assert np.all(np.abs(double - exact) <= error_bound(reference, covariances, 2.0**-52))


def test_float32_weights_and_entries_that_would_be_subnormal_become_zero() -> None:
    covariances = np.array([[[1.0, 1e-40], [1e-40, 2.0]], [[3.0, 0.0], [0.0, 4.0]]])
    packed = packed_covariances(covariances, "float32")
    assert packed.dtype == np.float32 and packed[0, 1] == 0.0
    reference = np.array([[1.0 - 1e-35, 1e-35]])
    np.testing.assert_array_equal(old_covariances(reference, packed, 2)[0],
                                  np.array([[1.0, 0.0], [0.0, 2.0]], dtype=np.float32))


def hole_memory() -> tuple[object, Samples]:
    """The hole task and a memory learner's memory after 4 iterations (300 / 60 / 300)."""
    from npss.experiment.trial import run_trial

    schedule = Schedule(initial=300, per_iteration=60, keep=300, iterations=4, eval_contexts=0)
    config = RunConfig(task="hole", learner="memory", trials=1, schedule=schedule,
                       log_episodes=False, progress=False)
    for step in run_trial(config, 0):
        state = step.state["memory"]
    return npss.make_task("hole"), Samples(**state)


@pytest.mark.parametrize("learner", ["memory", "hybrid"])
def test_an_ask_in_float32_has_the_same_means_and_close_covariances(learner: str) -> None:
    task, memory = hole_memory()
    contexts = task.sample_contexts(50, np.random.default_rng(1))
    proposals = {}
    for precision in ("float64", "float32"):
        one = npss.make_learner(learner, task, reference_precision=precision)
        one.tell(memory)
        proposals[precision] = one.ask(contexts, np.random.default_rng(2))
    double, single = proposals["float64"], proposals["float32"]
    np.testing.assert_array_equal(single.means, double.means)
    # the covariances in the metric of float64's: whitened, they are the identity to 1e-4
    chol = np.linalg.cholesky(double.covariances)
    inverse = np.linalg.inv(chol)
    whitened = inverse @ single.covariances @ np.swapaxes(inverse, 1, 2)
    assert np.abs(np.linalg.eigvalsh(whitened) - 1.0).max() < 1e-4


def test_an_unknown_precision_is_rejected_naming_the_key() -> None:
    task = npss.make_task("quadratic")
    with pytest.raises(ValueError, match=r"learner.reference_precision must be one of "
                                         r"\('float64', 'float32'\), got 'float16'"):
        npss.make_learner("memory", task, reference_precision="float16")
