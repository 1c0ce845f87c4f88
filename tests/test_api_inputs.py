"""The Python API refuses values of the wrong type at the boundary, naming the key, and takes
what it documents (a task object, a Generator, one folder or several)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import npss
from npss.preprocessing import HUGE_RETURN, standardise_returns
from npss.validation import check_types


@pytest.mark.parametrize(("options", "words"), [
    ({"epsilon": "0.5"}, ("learner.epsilon", "a number")),
    ({"epsilon": True}, ("learner.epsilon", "a number")),
    ({"bandwidth": "0.2"}, ("learner.bandwidth", "a number")),
    ({"query_chunk": 2.5}, ("learner.query_chunk", "an integer")),
    ({"query_chunk": True}, ("learner.query_chunk", "an integer")),
    ({"adapt_bandwidth": 1}, ("learner.adapt_bandwidth", "true or false")),
    ({"local_features": 2}, ("learner.local_features", "a string")),
])
def test_learner_options_of_the_wrong_type_are_refused(options: dict, words: tuple) -> None:
    task = npss.make_task("cartpole")
    with pytest.raises(ValueError) as info:
        npss.make_learner("memory", task, **options)
    assert all(word in str(info.value) for word in words), str(info.value)


def test_task_options_of_the_wrong_type_are_refused() -> None:
    with pytest.raises(ValueError, match="task.context_low must be a list, each item a number"):
        npss.make_task("hole", context_low=[0.1, "a", 0.5])
    with pytest.raises(ValueError, match="task.steps must be an integer"):
        npss.make_task("hole", steps=200.0)


def test_values_of_the_right_type_pass() -> None:
    task = npss.make_task("hole", context_low=np.array([0.1, 0.5, 0.5]), steps=np.int64(200),
                          init_goal_std=np.float32(0.2))
    npss.make_learner("memory", task, epsilon=1, bandwidth=np.float64(0.2),
                      adapt_bandwidth=np.bool_(True), query_chunk=np.int32(100))


def test_unresolvable_annotations_are_not_checked() -> None:
    from dataclasses import dataclass

    @dataclass
    class Plugin:
        value: UnknownType = None  # type: ignore[name-defined]  # noqa: F821

    check_types(Plugin, {"value": "anything"}, "task")


def test_make_learner_needs_a_task_object() -> None:
    with pytest.raises(TypeError, match=r"npss.make_task\('cartpole'\)"):
        npss.make_learner("memory", "cartpole")


def test_sample_contexts_needs_a_generator() -> None:
    with pytest.raises(TypeError, match="numpy.random.Generator"):
        npss.make_task("cartpole").sample_contexts(3, None)


def test_write_report_takes_one_folder_as_a_string(tmp_path: Path) -> None:
    from npss.report import ReportError, write_report

    with pytest.raises(ReportError) as info:
        write_report(str(tmp_path / "nothing"))
    assert "nothing" in str(info.value)


def test_huge_returns_standardise_like_scaled_ones() -> None:
    rng = np.random.default_rng(0)
    returns = rng.normal(size=50)
    huge, _ = standardise_returns(returns * 1e300)
    scaled, _ = standardise_returns(returns)
    assert np.all(np.isfinite(huge))
    np.testing.assert_allclose(huge, scaled, rtol=1e-12, atol=1e-12)
    small = returns * (HUGE_RETURN / 10)  # below the threshold: the plain formula, bit for bit
    centred = small - small.mean()
    np.testing.assert_array_equal(standardise_returns(small)[0],
                                  centred / np.sqrt(np.mean(centred**2)))


@pytest.mark.parametrize(("change", "words"), [
    (lambda s: -s, ("covariances[0]", "positive semi-definite")),
    (lambda s: s + np.triu(np.full(s.shape[1:], 0.1), 1), ("covariances[0]", "not symmetric")),
])
def test_samples_refuse_covariances_that_are_not_covariances(change, words) -> None:
    """At the boundary, naming the sample; a semi-definite covariance (a direction of zero
    variance) is a covariance, and episodes a learner drew skip the check."""
    rng = np.random.default_rng(0)
    contexts, thetas, returns = rng.random((4, 2)), rng.random((4, 3)), rng.random(4)
    covariances = np.tile(np.eye(3), (4, 1, 1))
    with pytest.raises(ValueError) as info:
        npss.Samples(contexts, thetas, change(covariances), returns)
    assert all(w in str(info.value) for w in words)
    npss.Samples(contexts, thetas, np.tile(np.diag([1.0, 1.0, 0.0]), (4, 1, 1)), returns)
    npss.Samples.of_proposals(contexts, thetas, change(covariances), returns)


@pytest.mark.parametrize("learner", ["eager", "memory", "hybrid", "creps"])
def test_a_learner_refuses_contexts_outside_the_task_s_box(learner: str) -> None:
    task = npss.make_task("cartpole")
    with pytest.raises(ValueError, match=r"ask: cartpole: context .* is outside the box"):
        npss.make_learner(learner, task).ask(np.full((2, 2), 100.0), np.random.default_rng(0))
