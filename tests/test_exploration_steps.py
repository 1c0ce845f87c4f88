"""The local fit's options beyond the published one (docs/algorithms.md#sec-6.3): CECER's
sample covariance from the exploration steps theta_i - mu_i (``covariance_source`` = "steps"),
or blended into the residuals' (``steps_share``), and the mean corrected by the weighted mean
residual of a narrower window (``mean_correction_width``), each against the sums written out per
query; and the proposal means they read (``Samples.means``): kept by the FIFO memory, in the
checkpoints, validated."""

from __future__ import annotations

import numpy as np
import pytest

import npss
from npss.fitting.local_fit import (
    MIN_CORRECTION_WIDTH,
    LocalFitConfig,
    fit_local,
    fit_local_means,
    prepare_memory,
)
from npss.preprocessing import box_normalise
from npss.samples import Samples

TASK = npss.make_task("quadratic", param_dim=4, context_dim=2)


def samples(n: int = 300, seed: int = 0, old_scale: float = 1.0) -> Samples:
    """A memory whose thetas bend with the context, drawn around known means."""
    rng = np.random.default_rng(seed)
    contexts = TASK.sample_contexts(n, rng)
    unit = box_normalise(contexts, TASK.context_low, TASK.context_high)
    bend = np.array([[1.0, -2.0, 0.5, 3.0], [-1.5, 1.0, 2.0, -0.5]])
    means = 0.3 + unit @ bend + np.sin(3 * unit) @ bend[::-1]
    thetas = means + 0.2 * rng.normal(size=means.shape)
    covariances = np.broadcast_to(old_scale * np.eye(4), (n, 4, 4)).copy()
    return Samples(contexts, thetas, covariances, rng.normal(size=n), means=means)


def weights_and_locality(memory, queries: np.ndarray, seed: int = 1):
    """A Gaussian locality q (m, n) around the queries and fit weights P = q times a positive
    tilt, both row-normalised."""
    rng = np.random.default_rng(seed)
    q = np.exp(-0.5 * ((memory.contexts[None] - queries[:, None]) ** 2).sum(axis=2) / 0.3**2)
    q /= q.sum(axis=1, keepdims=True)
    p = q * rng.uniform(0.2, 2.0, q.shape[1])
    return p / p.sum(axis=1, keepdims=True), q


def reference_fit(s: Samples, memory, p: np.ndarray, query: np.ndarray, ridge_scale: float):
    """beta (k, D) and the mean at one query of the weighted ridge regression on [1, c^ - c-bar],
    written out (the slope ridge of docs/algorithms.md#sec-9 item 6)."""
    offsets = memory.contexts - memory.centre
    x_star = query - memory.centre
    x = np.concatenate([np.ones((len(s), 1)), offsets], axis=1)
    rho = ridge_scale * np.sum(p * np.sum((offsets - x_star) ** 2, axis=1)) / offsets.shape[1]
    gram = x.T @ (p[:, None] * x) + rho * np.diag([0.0, 1.0, 1.0])
    beta = np.linalg.solve(gram, x.T @ (p[:, None] * s.thetas))
    return beta, np.r_[1.0, x_star] @ beta, x


def test_steps_covariance_is_the_weighted_second_moment_of_the_steps() -> None:
    """S = sum_i p_i s_i s_i^T (p normalised) with s_i = theta_i - mu_i; with gamma = 0 and tiny
    stored covariances CECER keeps S itself (lambda = 1), so Sigma* is S."""
    s = samples(old_scale=1e-8)
    config = LocalFitConfig(covariance_source="steps", gamma_per_dim=0.0)
    memory = prepare_memory(s, TASK.context_low, TASK.context_high, steps_share=1.0)
    queries = np.random.default_rng(2).uniform(0.2, 0.8, (5, 2))
    p, q = weights_and_locality(memory, queries)
    policies = fit_local(memory, p, q, queries, config)
    steps = s.thetas - s.means
    for j in range(len(queries)):
        expected = np.einsum("i,ik,il->kl", p[j], steps, steps)
        np.testing.assert_allclose(policies.covariance[j], expected, rtol=1e-10, atol=1e-14)
        _, mean, _ = reference_fit(s, memory, p[j], queries[j], config.ridge_scale)
        np.testing.assert_allclose(policies.mean[j], mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(policies.lam, 1.0)


@pytest.mark.parametrize("share", [0.25, 0.5, 1.0])
def test_steps_share_blends_the_two_sample_covariances(share: float) -> None:
    """S = (1 - a) S_residuals + a S_steps; with gamma = 0 and tiny stored covariances CECER
    keeps S (lambda = 1), so Sigma* is S. The mean is the published one, and a = 0 is the
    published fit itself."""
    s = samples(old_scale=1e-8)
    queries = np.random.default_rng(4).uniform(0.2, 0.8, (5, 2))
    fit = {}
    for name, options in (("residuals", {}), ("steps", {"covariance_source": "steps"}),
                          ("blend", {"steps_share": share})):
        memory = prepare_memory(s, TASK.context_low, TASK.context_high,
                                steps_share=LocalFitConfig(**options).design_steps_share)
        p, q = weights_and_locality(memory, queries)
        config = LocalFitConfig(gamma_per_dim=0.0, **options)
        fit[name] = fit_local(memory, p, q, queries, config)
        if name == "blend":
            with pytest.raises(ValueError, match="the memory's design blends steps_share"):
                fit_local(memory, p, q, queries, LocalFitConfig())
    expected = (1 - share) * fit["residuals"].covariance + share * fit["steps"].covariance
    np.testing.assert_allclose(fit["blend"].covariance, expected, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(fit["blend"].mean, fit["residuals"].mean, rtol=1e-12, atol=1e-13)
    np.testing.assert_array_equal(fit["blend"].lam, 1.0)
    assert np.abs(fit["steps"].covariance - fit["residuals"].covariance).max() > 1e-3


@pytest.mark.parametrize("width", [0.5, 0.8])
def test_corrected_mean_adds_the_narrow_windows_mean_residual(width: float) -> None:
    """mu(c*) + sum_i p'_i (theta_i - beta^T x_i), p' = p q^(1 / w^2 - 1) normalised, in ask
    (fit_local) and in the held-out path (fit_local_means) alike; the correction is 0 where the
    model (without its ridge) fits the samples exactly."""
    s = samples()
    memory = prepare_memory(s, TASK.context_low, TASK.context_high)
    queries = np.random.default_rng(3).uniform(0.2, 0.8, (5, 2))
    p, q = weights_and_locality(memory, queries)
    config = LocalFitConfig(mean_correction_width=width)
    plain = fit_local_means(memory, p, q, queries, LocalFitConfig())
    corrected = fit_local_means(memory, p, q, queries, config)
    np.testing.assert_array_equal(fit_local(memory, p, q, queries, config).mean, corrected)
    for j in range(len(queries)):
        beta, mean, x = reference_fit(s, memory, p[j], queries[j], config.ridge_scale)
        narrow = p[j] * q[j] ** (1 / width**2 - 1)
        narrow /= narrow.sum()
        expected = mean + narrow @ (s.thetas - x @ beta)
        np.testing.assert_allclose(corrected[j], expected, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(plain[j], mean, rtol=1e-9, atol=1e-9)
    assert np.abs(corrected - plain).max() > 1e-3  # the sine bends away from the linear model
    exact = Samples(s.contexts, 0.5 + memory.contexts @ np.ones((2, 4)), s.covariances,
                    s.returns)
    exact_memory = prepare_memory(exact, TASK.context_low, TASK.context_high)
    unridged = LocalFitConfig(mean_correction_width=width, ridge_scale=0.0)
    np.testing.assert_allclose(fit_local_means(exact_memory, p, q, queries, unridged),
                               fit_local_means(exact_memory, p, q, queries,
                                               LocalFitConfig(ridge_scale=0.0)), atol=1e-9)


def test_an_empty_narrow_window_corrects_nothing() -> None:
    """Where the narrow window's weights all underflow (the smallest width, queries away from
    every sample), the mean stays the regression's: no correction, not the memory's mean."""
    s = samples()
    memory = prepare_memory(s, TASK.context_low, TASK.context_high)
    queries = np.random.default_rng(4).uniform(0.2, 0.8, (5, 2))
    p, q = weights_and_locality(memory, queries)
    width = MIN_CORRECTION_WIDTH
    assert not np.any((p * q ** (1 / width**2 - 1)).sum(axis=1) > 0)  # every window empty
    np.testing.assert_array_equal(
        fit_local_means(memory, p, q, queries, LocalFitConfig(mean_correction_width=width)),
        fit_local_means(memory, p, q, queries, LocalFitConfig()))


@pytest.mark.parametrize(("key", "value", "words"), [
    ("covariance_source", "noise", "covariance_source must be one of"),
    ("mean_correction_width", 1.0, "mean_correction_width must be 0"),
    ("mean_correction_width", 1e-300, r"mean_correction_width must be 0 .* \[0.001, 1\)"),
    ("mean_correction_width", -0.5, "mean_correction_width must be 0"),
    ("steps_share", 1.5, r"steps_share must lie in \[0, 1\]"),
    ("steps_share", -0.1, r"steps_share must lie in \[0, 1\]")])
def test_options_are_validated(key: str, value, words: str) -> None:
    for name in ("memory", "hybrid"):
        with pytest.raises(ValueError, match=words):
            npss.make_learner(name, TASK, **{key: value})


def test_steps_share_needs_the_residuals() -> None:
    with pytest.raises(ValueError, match="steps_share blends .*covariance_source=residuals"):
        npss.make_learner("memory", TASK, covariance_source="steps", steps_share=0.5)


@pytest.mark.parametrize("options", [{"covariance_source": "steps"}, {"steps_share": 0.5}])
def test_steps_need_the_proposal_means(options: dict) -> None:
    s = samples()
    bare = Samples(s.contexts, s.thetas, s.covariances, s.returns)
    learner = npss.make_learner("hybrid", TASK, cv_every=0, **options)
    with pytest.raises(ValueError, match="needs the proposal means"):
        learner.tell(bare)
    learner.tell(s)  # with them it learns


def test_the_memory_keeps_the_means_of_its_rows() -> None:
    """append_last / last carry the means row for row; a batch without them (unknown
    proposals) drops them from the result; a wrong shape or NaN is refused."""
    old, new = samples(6, seed=4), samples(4, seed=5)
    kept = old.append_last(new, 7)
    np.testing.assert_array_equal(kept.means, np.concatenate([old.means, new.means])[-7:])
    np.testing.assert_array_equal(kept.last(3).means, new.means[-3:])
    assert not kept.means.flags.writeable
    bare = Samples(new.contexts, new.thetas, new.covariances, new.returns)
    assert old.append_last(bare, 7).means is None and old.append(bare).means is None
    with pytest.raises(ValueError, match="means must have the shape of thetas"):
        Samples(new.contexts, new.thetas, new.covariances, new.returns, new.means[:, :2])
    with pytest.raises(ValueError, match="means contains NaN"):
        Samples(new.contexts, new.thetas, new.covariances, new.returns, new.means * np.nan)
