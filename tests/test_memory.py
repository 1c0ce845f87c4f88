"""The memory-based learner (Alg. 2) against a straightforward per-query implementation (scipy
minimize of the local dual, numpy fit in the query-centred form, brentq CECER), plus the robustness
cases (docs/algorithms.md#sec-9). The fitting path is shared with the hybrid learner, so the
reference and robustness tests run for both learners."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from scipy.optimize import brentq, minimize
from scipy.spatial.distance import cdist
from scipy.special import logsumexp

import npss
from npss.samples import Samples

LOCAL_LEARNERS = ("memory", "hybrid")


def make(name: str, task, **overrides):
    """The learner; the hybrid without the held-out (l_V, lambda_V) selection, to stay fast."""
    return npss.make_learner(name, task, **({"cv_every": 0} if name == "hybrid" else {}),
                             **overrides)


def memory_samples(task, n: int, seed: int, spread: float = 0.5) -> Samples:
    rng = np.random.default_rng(seed)
    contexts = task.sample_contexts(n, rng)
    d = task.param_dim
    thetas = task.optimum(contexts) + spread * rng.normal(size=(n, d))
    factors = rng.normal(size=(n, d, d)) * 0.2
    covariances = factors @ np.swapaxes(factors, 1, 2) + 0.1 * np.eye(d)
    return Samples(contexts, thetas, covariances, task.evaluate(thetas, contexts),
                   means=task.optimum(contexts))


def log_det(matrix: np.ndarray) -> float:
    sign, value = np.linalg.slogdet(matrix)
    return value if sign > 0 else -np.inf


def reference_policy(samples: Samples, task, query: np.ndarray, weights_of, gamma: float,
                     target: str = "entropy", local_features: str = "linear",
                     scales: np.ndarray | None = None):
    """One query, written out directly (docs/algorithms.md#sec-6.3 steps 1-6). Every sample is in
    the newest generation here (one tell), so the reference covariance averages all of them;
    ``target`` "covariance" aims at log det of that average minus 2 gamma, "entropy" at the
    q-weighted mean of the samples' own log dets minus 2 gamma. The regression is query-centred
    for linear features (the same slope and mean as the learner's c-bar-centred rows) and on
    [1, c^ - c-bar, (c^ - c-bar)^2] for "squares" (and the pairwise products of c^ - c-bar for
    "quadratic"). With ``scales`` s the kernel is
    exp(-1/2 sum_k (c^_k - c^*_k)^2 / (h s_k)^2), i.e. isotropic in the coordinates c^ / s, in
    which the whole reference then works."""
    low, high = task.context_low, task.context_high
    scales = np.ones(len(low)) if scales is None else np.asarray(scales, dtype=float)
    contexts = (samples.contexts - low) / (high - low) / scales
    c_star = (query - low) / (high - low) / scales
    n, d = samples.thetas.shape
    h, distances = 0.15, cdist(c_star[None], contexts, "sqeuclidean")[0]
    for _ in range(6):
        log_q = -0.5 * distances / h**2
        q = np.exp(log_q - logsumexp(log_q))
        if 1.0 / np.sum(q**2) >= 4 * d or h >= 0.5:
            break
        h = min(1.2 * h, 0.5)
    p = weights_of(q, contexts)
    if local_features == "linear":
        features, x_star = contexts - c_star, np.zeros(contexts.shape[1])
    else:
        offsets, centre = contexts - contexts.mean(axis=0), c_star - contexts.mean(axis=0)
        features = np.concatenate([offsets, offsets**2], axis=1)
        x_star = np.concatenate([centre, centre**2])
        if local_features == "quadratic":
            dims = offsets.shape[1]
            pairs = [(i, j) for i in range(dims) for j in range(i + 1, dims)]
            features = np.concatenate([features] + [offsets[:, [i]] * offsets[:, [j]]
                                                    for i, j in pairs], axis=1)
            x_star = np.concatenate([x_star, [centre[i] * centre[j] for i, j in pairs]])
    x = np.concatenate([np.ones((n, 1)), features], axis=1)
    rho = 1e-4 * np.sum(p * np.sum((features - x_star) ** 2, axis=1)) / features.shape[1]
    gram = x.T @ (p[:, None] * x) + rho * np.diag(np.r_[0.0, np.ones(features.shape[1])])
    beta = np.linalg.solve(gram, x.T @ (p[:, None] * samples.thetas))
    residuals = samples.thetas - x @ beta
    sample_cov = (p[:, None] * residuals).T @ residuals
    old = np.einsum("i,ijk->jk", q, samples.covariances)
    if target == "covariance":
        target = log_det(old) - 2 * gamma
    else:
        target = q @ np.array([log_det(c) for c in samples.covariances]) - 2 * gamma
    lam = 1.0 if log_det(sample_cov) >= target else brentq(
        lambda a: log_det(a * sample_cov + (1 - a) * old) - target, 0.0, 1 - 1e-12, xtol=1e-14
    )
    return np.r_[1.0, x_star] @ beta, lam * sample_cov + (1 - lam) * old


def local_dual_weights(samples: Samples, epsilon: float):
    """p of the local dual by scipy minimize (docs/algorithms.md#sec-6.3 step 2)."""
    returns = (samples.returns - samples.returns.mean()) / samples.returns.std()

    def weights_of(q: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        phi = contexts - contexts.mean(axis=0)
        eps = min(epsilon, 0.5 * np.log(1.0 / np.sum(q**2)))

        def dual(x):
            eta, nu = x[0], x[1:]
            return eta * eps + nu @ (q @ phi) + eta * logsumexp((returns - phi @ nu) / eta, b=q)

        x = minimize(dual, np.r_[1.0, np.zeros(phi.shape[1])], method="L-BFGS-B",
                     bounds=[(1e-6, 1e6)] + [(None, None)] * phi.shape[1],
                     options=dict(ftol=1e-15, gtol=1e-11, maxiter=5000)).x
        z = (returns - phi @ x[1:]) / x[0]
        return q * np.exp(z - logsumexp(z, b=q))

    return weights_of


def hybrid_weights(learner):
    d = np.exp(learner.log_d)
    return lambda q, contexts: q * d / np.sum(q * d)


@pytest.mark.parametrize(
    ("target", "local_features", "scales"),
    [("entropy", "linear", None), ("entropy", "squares", None), ("covariance", "linear", None),
     ("covariance", "squares", None), ("entropy", "squares", (2.0, 0.5)),
     ("entropy", "quadratic", (2.0, 0.5))],
)
@pytest.mark.parametrize("name", LOCAL_LEARNERS)
def test_matches_the_per_query_reference(
    name: str, target: str, local_features: str, scales: tuple | None
) -> None:
    """Every query against the reference written out; ``scales``: an anisotropic kernel of
    h * (2, 0.5) box units (``bandwidth_scales``)."""
    task = npss.make_task("quadratic", param_dim=5, context_dim=2)
    samples = memory_samples(task, 400, seed=0)
    learner = make(name, task, entropy_target=target, local_features=local_features,
                   bandwidth_scales=scales)
    learner.tell(samples)
    queries = np.array([[0.0, 0.0], [0.9, -0.95], [-1.0, 1.0], [0.3, 0.7]])
    proposals = learner.ask(queries, np.random.default_rng(1))
    weights_of = (local_dual_weights(samples, learner.config.epsilon) if name == "memory"
                  else hybrid_weights(learner))
    for j, query in enumerate(queries):
        gamma = learner.config.gamma_per_dim * 5
        mean, cov = reference_policy(samples, task, query, weights_of, gamma, target,
                                     local_features, scales)
        np.testing.assert_allclose(proposals.means[j], mean, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(proposals.covariances[j], cov, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("name", LOCAL_LEARNERS)
def test_bandwidth_scales_of_one_are_the_isotropic_kernel(name: str) -> None:
    """Scales of 1 give the numbers of no scales, bit for bit; other scales change them."""
    task = npss.make_task("quadratic", param_dim=5, context_dim=2)
    samples = memory_samples(task, 400, seed=0)
    queries = np.array([[0.0, 0.0], [0.9, -0.95], [-1.0, 1.0], [0.3, 0.7]])
    answers = []
    for value in (None, (1.0, 1.0), (2.0, 0.5)):
        learner = make(name, task, bandwidth_scales=value)
        learner.tell(samples)
        answers.append(learner.ask(queries, np.random.default_rng(1)))
    np.testing.assert_array_equal(answers[0].means, answers[1].means)
    np.testing.assert_array_equal(answers[0].covariances, answers[1].covariances)
    assert not np.allclose(answers[2].means, answers[0].means)


@pytest.mark.parametrize(
    ("value", "words"),
    [((1.0,), "one value per context dimension (2 for this task)"),
     ((1.0, 0.0), "finite values > 0"), ((1.0, float("inf")), "must be finite")],
)
@pytest.mark.parametrize("name", LOCAL_LEARNERS)
def test_bandwidth_scales_are_validated(name: str, value: tuple, words: str) -> None:
    task = npss.make_task("quadratic", param_dim=3, context_dim=2)
    with pytest.raises(ValueError, match=rf"learner\.bandwidth_scales.*{re.escape(words)}"):
        make(name, task, bandwidth_scales=value)


@pytest.mark.parametrize("name", LOCAL_LEARNERS)
def test_contract_shapes_keys_determinism_and_chunking(name: str) -> None:
    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    samples = memory_samples(task, 300, seed=1)
    learner = make(name, task)
    prior_contexts = task.sample_contexts(3, np.random.default_rng(0))
    before = learner.ask(prior_contexts, np.random.default_rng(0))
    assert before.thetas.shape == (3, 4)
    told = learner.tell(samples)
    contexts = task.sample_contexts(25, np.random.default_rng(2))
    first = learner.ask(contexts, np.random.default_rng(3))
    second = learner.ask(contexts, np.random.default_rng(3))
    np.testing.assert_array_equal(first.thetas, second.thetas)
    assert first.thetas.shape == (25, 4) and first.covariances.shape == (25, 4, 4)
    keys = set(learner.all_diagnostic_keys)
    assert set(told) <= keys and set(first.diagnostics) <= keys
    assert not (set(told) & set(first.diagnostics)) - {"t_weighting", "t_fitting"}
    assert all(isinstance(v, float) for v in first.diagnostics.values())
    assert first.diagnostics["t_fitting"] > 0
    assert (first.diagnostics["t_weighting"] > 0) == (name == "memory")
    assert (told["t_weighting"] > 0) == (name == "hybrid")
    chunked = make(name, task, query_chunk=4)
    chunked.tell(samples)
    small = chunked.ask(contexts, np.random.default_rng(3))
    np.testing.assert_allclose(small.thetas, first.thetas, rtol=1e-9, atol=1e-9)
    assert set(small.diagnostics) == set(first.diagnostics)


@pytest.mark.parametrize("name", LOCAL_LEARNERS)
def test_query_threads_give_the_numbers_of_one_thread(name: str) -> None:
    """Chunks processed on several threads: the same proposals, means and diagnostics bit for bit
    as one chunk after the other, and phase times that still add up to no more than the ask."""
    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    samples = memory_samples(task, 300, seed=1)
    contexts = task.sample_contexts(70, np.random.default_rng(2))
    runs = {}
    for threads in (1, 3):
        learner = make(name, task, query_chunk=16, query_threads=threads)
        learner.tell(samples)
        start = time.perf_counter()
        proposals = learner.ask(contexts, np.random.default_rng(3))
        elapsed = time.perf_counter() - start
        runs[threads] = proposals, learner.predict_mean(contexts)
        phases = proposals.diagnostics["t_weighting"] + proposals.diagnostics["t_fitting"]
        assert 0 < phases <= elapsed
    (one, one_means), (three, three_means) = runs[1], runs[3]
    np.testing.assert_array_equal(three.thetas, one.thetas)
    np.testing.assert_array_equal(three.covariances, one.covariances)
    np.testing.assert_array_equal(three_means, one_means)
    np.testing.assert_array_equal(one_means, one.means)
    for key, value in one.diagnostics.items():
        if not key.startswith("t_"):
            assert three.diagnostics[key] == value, key


def test_the_hybrid_prepares_its_memory_beside_its_global_dual(monkeypatch) -> None:
    """With query threads, the hybrid's ``tell`` prepares the memory's arrays on the chunk pool's
    thread while the calling thread solves the global dual (with one, on the calling thread),
    and an error of the dual reaches the caller only after the preparation has finished."""
    import threading

    import npss.learners.local as local
    from npss.learners.hybrid import HybridLearner

    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    samples = memory_samples(task, 300, seed=1)
    where, prepare = {}, local.prepare_for_fit

    def recorded(*args, **kwargs):
        where["prepare"] = threading.current_thread().name
        time.sleep(0.05)  # still running when the dual below fails
        where["finished"] = True
        return prepare(*args, **kwargs)

    monkeypatch.setattr(local, "prepare_for_fit", recorded)
    for threads, on_pool in ((1, False), (2, True)):
        make("hybrid", task, query_threads=threads).tell(samples)
        assert where.pop("prepare").startswith("npss-chunk") is on_pool
    where.clear()

    def broken(self, samples, timer):
        raise RuntimeError("no dual today")

    monkeypatch.setattr(HybridLearner, "_weigh_globally", broken)
    with pytest.raises(RuntimeError, match="no dual today"):
        make("hybrid", task, query_threads=2).tell(samples)
    assert where.get("finished")


def weighted_ridge_mean(features: np.ndarray, thetas: np.ndarray, weights: np.ndarray,
                        query: np.ndarray, ridge_scale: float) -> np.ndarray:
    """One query's local mean written out: weighted least squares of theta on [1, x] with the
    ridge rho = ridge_scale E_p ||x - x*||^2 / k' on the non-constant columns, at x*."""
    p = weights / weights.sum()
    design = np.concatenate([np.ones((len(features), 1)), features], axis=1)
    rho = ridge_scale * np.sum(p * np.sum((features - query) ** 2, axis=1)) / features.shape[1]
    penalty = rho * np.diag([0.0] + [1.0] * features.shape[1])
    beta = np.linalg.solve(design.T @ (p[:, None] * design) + penalty,
                           design.T @ (p[:, None] * thetas))
    return np.concatenate([[1.0], query]) @ beta


@pytest.mark.parametrize("local_features", ["linear", "squares"])
def test_local_means_equal_a_weighted_ridge_regression(local_features: str) -> None:
    """The local means of both feature sets against the regression written out per query, and
    the squares recover a context dependence that bends (theta = a + b c + e c^2 per coordinate)
    where the linear fit cannot."""
    from npss.fitting.local_fit import LocalFitConfig, fit_local_means, prepare_memory
    from npss.preprocessing import box_normalise

    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    rng = np.random.default_rng(5)
    contexts = task.sample_contexts(400, rng)
    unit = box_normalise(contexts, task.context_low, task.context_high)
    bend = np.array([[1.0, -2.0, 0.5, 3.0], [-1.5, 1.0, 2.0, -0.5]])
    thetas = 0.3 + unit @ bend + (unit**2) @ bend[::-1]
    covariances = np.broadcast_to(np.eye(4), (400, 4, 4)).copy()
    samples = Samples(contexts, thetas, covariances, rng.normal(size=400))
    memory = prepare_memory(samples, task.context_low, task.context_high,
                            local_features=local_features)
    queries = rng.uniform(0.2, 0.8, (6, 2))
    weights = np.exp(-0.5 * ((unit[None] - queries[:, None]) ** 2).sum(axis=2) / 0.3**2)
    config = LocalFitConfig(local_features=local_features)
    means = fit_local_means(memory, weights, weights, queries, config)
    offsets = unit - unit.mean(axis=0)
    features = offsets if local_features == "linear" else np.concatenate([offsets, offsets**2], 1)
    for j, query in enumerate(queries):
        x_star = query - unit.mean(axis=0)
        if local_features == "squares":
            x_star = np.concatenate([x_star, x_star**2])
        expected = weighted_ridge_mean(features, thetas, weights[j], x_star, config.ridge_scale)
        np.testing.assert_allclose(means[j], expected, rtol=1e-9, atol=1e-9)
    truth = 0.3 + queries @ bend + (queries**2) @ bend[::-1]
    error = np.abs(means - truth).max()
    assert error < 1e-3 if local_features == "squares" else error > 1e-2


def test_quadratic_means_equal_a_ridge_regression_on_polynomial_features() -> None:
    """"quadratic" against scikit-learn's degree-2 polynomial features of the offsets (the same
    columns in another order, so the same ridge and means), and it recovers a context dependence
    with a product term, theta = a + b c + e c^2 + f c_1 c_2, that the squares alone cannot."""
    from sklearn.preprocessing import PolynomialFeatures

    from npss.fitting.local_fit import LocalFitConfig, fit_local_means, prepare_memory
    from npss.preprocessing import box_normalise

    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    rng = np.random.default_rng(6)
    contexts = task.sample_contexts(400, rng)
    unit = box_normalise(contexts, task.context_low, task.context_high)
    bend = np.array([[1.0, -2.0, 0.5, 3.0], [-1.5, 1.0, 2.0, -0.5]])
    cross = np.array([4.0, -3.0, 3.0, 2.0])

    def truth(c):
        return 0.3 + c @ bend + (c**2) @ bend[::-1] + (c[:, :1] * c[:, 1:]) * cross

    thetas = truth(unit)
    covariances = np.broadcast_to(np.eye(4), (400, 4, 4)).copy()
    samples = Samples(contexts, thetas, covariances, rng.normal(size=400))
    queries = rng.uniform(0.2, 0.8, (6, 2))
    weights = np.exp(-0.5 * ((unit[None] - queries[:, None]) ** 2).sum(axis=2) / 0.3**2)
    errors = {}
    for local_features in ("squares", "quadratic"):
        memory = prepare_memory(samples, task.context_low, task.context_high,
                                local_features=local_features)
        config = LocalFitConfig(local_features=local_features)
        means = fit_local_means(memory, weights, weights, queries, config)
        errors[local_features] = np.abs(means - truth(queries)).max()
    poly = PolynomialFeatures(degree=2, include_bias=False)
    features = poly.fit_transform(unit - unit.mean(axis=0))
    stars = poly.transform(queries - unit.mean(axis=0))
    for j in range(len(queries)):
        expected = weighted_ridge_mean(features, thetas, weights[j], stars[j], config.ridge_scale)
        np.testing.assert_allclose(means[j], expected, rtol=1e-9, atol=1e-9)
    assert errors["quadratic"] < 1e-3 < 1e-2 < errors["squares"]


@pytest.mark.parametrize("name", LOCAL_LEARNERS)
def test_squares_run_end_to_end_and_match_their_held_out_means(name: str) -> None:
    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    learner = make(name, task, local_features="squares")
    learner.tell(memory_samples(task, 300, seed=1))
    contexts = task.sample_contexts(25, np.random.default_rng(2))
    proposals = learner.ask(contexts, np.random.default_rng(3))
    assert_proper(proposals)
    np.testing.assert_array_equal(learner.predict_mean(contexts), proposals.means)


def test_local_features_are_validated() -> None:
    task = npss.make_task("quadratic")
    with pytest.raises(ValueError, match=r"learner.local_features must be one of \('linear', "
                                         r"'squares', 'quadratic'\), got 'cubic'"):
        npss.make_learner("hybrid", task, local_features="cubic")


@pytest.mark.parametrize(("name", "key"), [("memory", "fit_threads"), ("memory", "dual_threads"),
                                           ("hybrid", "fit_threads")])
def test_query_threads_need_one_blas_thread_per_chunk(name: str, key: str) -> None:
    task = npss.make_task("quadratic")
    with pytest.raises(ValueError, match=f"learner.{key} must then be 1"):
        npss.make_learner(name, task, query_threads=2, **{key: 2})


@pytest.mark.parametrize("name", LOCAL_LEARNERS)
def test_query_threads_zero_uses_the_threads_the_process_may_use(name: str, monkeypatch) -> None:
    """query_threads = 0 resolves, when the learner is made, to ``available_threads`` (what the
    process may keep busy), and to 1 where a chunk's own BLAS calls may use several threads."""
    import npss.learners.local as local

    task = npss.make_task("quadratic")
    monkeypatch.setattr(local, "available_threads", lambda: 3)
    assert npss.make_learner(name, task).config.query_threads == 3
    assert npss.make_learner(name, task, query_threads=0, fit_threads=2).config.query_threads == 1
    assert npss.make_learner(name, task, query_threads=2).config.query_threads == 2


def assert_proper(proposals) -> None:
    assert np.all(np.isfinite(proposals.thetas)) and np.all(np.isfinite(proposals.covariances))
    np.linalg.cholesky(proposals.covariances)
    np.testing.assert_allclose(proposals.covariances, np.swapaxes(proposals.covariances, 1, 2))


def robustness_cases(task):
    base = memory_samples(task, 200, seed=4)
    n = len(base)
    equal = Samples(base.contexts, base.thetas, base.covariances, np.full(n, -3.0))
    repeated = Samples(np.repeat(base.contexts[:50], 4, axis=0), base.thetas,
                       base.covariances, base.returns)
    identical = Samples(np.full((n, 2), 0.25), base.thetas, base.covariances, base.returns)
    scaled = Samples(base.contexts, base.thetas, base.covariances, 1e9 * base.returns)
    outlier_returns = base.returns.copy()
    outlier_returns[7] = 1e12
    outlier = Samples(base.contexts, base.thetas, base.covariances, outlier_returns)
    corner = Samples(0.5 * base.contexts - 0.5, base.thetas, base.covariances, base.returns)
    return dict(equal=equal, repeated=repeated, identical=identical, scaled=scaled,
                outlier=outlier, corner=corner), base


@pytest.mark.parametrize("name", LOCAL_LEARNERS)
def test_robustness(name: str) -> None:
    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    cases, base = robustness_cases(task)
    queries = np.array([[0.25, 0.25], [1.0, 1.0], [-1.0, 0.3], [0.0, 0.0]])
    results = {}
    for label, samples in {**cases, "base": base}.items():
        learner = make(name, task)
        told = learner.tell(samples)
        results[label] = (told, learner.ask(queries, np.random.default_rng(5)))
        assert_proper(results[label][1])
        # A dual may stop at the iteration limit a hair above the gradient tolerance (the 1e12
        # outlier at epsilon 0.5: |grad| 1.4e-7 against 1e-7); its KL must then still hold.
        diagnostics = results[label][1].diagnostics
        assert (diagnostics.get("dual_unconverged", 0.0) == 0.0
                or diagnostics["kl_error_max"] < 1e-6), label
    told, equal = results["equal"]
    flag = equal.diagnostics if name == "memory" else told
    assert flag["degenerate_returns"] == 1.0
    assert results["base"][0].get("degenerate_returns", 0.0) == 0.0
    # returns x 1e9 change nothing: the weights are invariant to the return scale
    np.testing.assert_allclose(results["scaled"][1].means, results["base"][1].means, rtol=1e-6)
    # a query in the empty corner (1, 1) of the shrunken memory: the bandwidth widens
    # one huge outlier: the global weights concentrate on it (the hybrid reports it in tell)
    if name == "hybrid":
        assert results["outlier"][0]["ess"] < results["base"][0]["ess"]
    corner = results["corner"][1].diagnostics
    assert corner["bandwidth_widened"] >= 1 and corner["bandwidth_max"] > 0.15


def test_memory_one_point_neighbourhood_is_flagged() -> None:
    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    samples = memory_samples(task, 200, seed=6)
    learner = npss.make_learner("memory", task, bandwidth=0.01, adapt_bandwidth=False)
    learner.tell(samples)
    proposals = learner.ask(np.array([[1.0, 1.0]]), np.random.default_rng(0))
    assert_proper(proposals)
    diagnostics = proposals.diagnostics
    assert diagnostics["ess_q_min"] < 1.5 and diagnostics["epsilon_min"] < 0.2
    assert diagnostics["ess_p_min"] < 1.5 and diagnostics["cecer_lambda_min"] < 1.0


@pytest.mark.parametrize(
    ("key", "value"),
    [("epsilon", -1.0), ("gamma_per_dim", -0.1), ("query_chunk", 0), ("query_threads", -1),
     ("bandwidth", 0.0), ("ridge_scale", -1.0)],
)
def test_config_validation_names_the_key(key: str, value: float) -> None:
    task = npss.make_task("quadratic")
    with pytest.raises(ValueError, match=f"learner.{key}"):
        npss.make_learner("memory", task, **{key: value})


@pytest.mark.parametrize("name", LOCAL_LEARNERS)
def test_learns_the_contextual_quadratic(name: str) -> None:
    """The cost of the proposal means, ||mu(c) - f(c)||^2, falls well below the prior's."""
    task = npss.make_task("quadratic", param_dim=4, context_dim=2, frequency=0.5)
    learner = make(name, task)
    rng = np.random.default_rng(7)
    contexts = task.sample_contexts(300, rng)
    proposals = learner.ask(contexts, rng)
    samples = Samples(contexts, proposals.thetas, proposals.covariances,
                      task.evaluate(proposals.thetas, contexts))
    prior_cost = -task.evaluate(proposals.means, contexts).mean()
    for _ in range(15):
        learner.tell(samples)
        contexts = task.sample_contexts(60, rng)
        proposals = learner.ask(contexts, rng)
        batch = Samples(contexts, proposals.thetas, proposals.covariances,
                        task.evaluate(proposals.thetas, contexts))
        samples = samples.append(batch).last(300)
    assert -task.evaluate(proposals.means, contexts).mean() < 0.3 * prior_cost


STEPS_AND_CORRECTION = {"covariance_source": "steps", "mean_correction_width": 0.7}


@pytest.mark.parametrize(("name", "options"), [
    *((name, {}) for name in (*LOCAL_LEARNERS, "creps")),
    *((name, STEPS_AND_CORRECTION) for name in LOCAL_LEARNERS),
    *((name, {"fit_threads": 0}) for name in LOCAL_LEARNERS)])
def test_predict_mean_gives_the_means_of_ask(name: str, options: dict) -> None:
    """The held-out evaluation's mean-only path (no Sigma_old, CECER or sampling) gives the
    means of ``ask`` bit for bit, before the first tell and after it, over several chunks, at the
    hole task's dimensions (D = 30, d_c = 3), so the logged evaluation is unchanged; also with
    the steps' covariance and the corrected mean, and with the fit on the BLAS's own threads
    (where the means come from the whole moment GEMM)."""
    task = npss.make_task("quadratic", param_dim=30, context_dim=3)
    learner = make(name, task, **({} if name == "creps" else {"query_chunk": 40}), **options)
    contexts = task.sample_contexts(100, np.random.default_rng(5))
    np.testing.assert_array_equal(learner.predict_mean(contexts),
                                  learner.ask(contexts, np.random.default_rng(0)).means)
    learner.tell(memory_samples(task, 900, seed=6))
    means = learner.predict_mean(contexts)
    np.testing.assert_array_equal(means, learner.ask(contexts, np.random.default_rng(0)).means)
    np.testing.assert_array_equal(means, learner.ask(contexts, np.random.default_rng(9)).means)


def test_memory_local_bound_falls_on_schedule_and_resumes() -> None:
    """``epsilon_final``: the local bound of weighting step k is epsilon (final / epsilon)^(k / K),
    the duals meet it (below the per-query cap), each step's proposals are those of a learner
    with that bound held constant, and a learner restored from ``state_dict`` continues the
    schedule where it stopped."""
    from npss.weighting.global_weighting import scheduled_epsilon

    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    options = dict(epsilon=0.8, epsilon_final=0.2, epsilon_decay_iterations=3)
    learner = npss.make_learner("memory", task, **options)
    queries = np.array([[0.0, 0.0], [0.5, -0.5], [-0.8, 0.6]])
    for step in range(5):
        samples = memory_samples(task, 300, seed=10 + step)
        told = learner.tell(samples)
        expected = scheduled_epsilon(0.8, 0.2, 3, step)
        assert told["epsilon"] == pytest.approx(expected, rel=1e-15)
        assert expected == pytest.approx(0.8 * 0.25 ** min(step / 3, 1.0))
        proposals = learner.ask(queries, np.random.default_rng(step))
        assert proposals.diagnostics["kl_error_max"] < 1e-6
        assert proposals.diagnostics["kl_max"] <= expected + 1e-6
        constant = npss.make_learner("memory", task, epsilon=expected)
        constant.tell(samples)
        again = constant.ask(queries, np.random.default_rng(step))
        np.testing.assert_array_equal(proposals.means, again.means)
        np.testing.assert_array_equal(proposals.covariances, again.covariances)
        if step == 1:
            restored = npss.make_learner("memory", task, **options)
            restored.load_state_dict(learner.state_dict())
    restored_steps = []
    for step in range(2, 5):
        restored_steps.append(restored.tell(memory_samples(task, 300, seed=10 + step))["epsilon"])
    assert restored_steps == [scheduled_epsilon(0.8, 0.2, 3, k) for k in range(2, 5)]


@pytest.mark.parametrize(("key", "value", "words"), [
    ("epsilon_final", -0.1, ">= 0 and finite"), ("epsilon_final", float("inf"), "finite"),
    ("epsilon_decay_iterations", 0, ">= 1"),
])
def test_memory_bound_schedule_is_validated(key: str, value: float, words: str) -> None:
    with pytest.raises(ValueError, match=f"learner.{key} must be .*{words}"):
        npss.make_learner("memory", npss.make_task("quadratic"), **{key: value})


def test_scheduled_gamma_moves_linearly_then_stays() -> None:
    from npss.fitting.local_fit import scheduled_gamma

    assert [scheduled_gamma(0.04, 0.02, 4, k) for k in (0, 1, 2, 4, 9)] == pytest.approx(
        [0.04, 0.035, 0.03, 0.02, 0.02], rel=1e-15)
    assert [scheduled_gamma(0.04, 0.0, 4, k) for k in (0, 3, 50)] == [0.04] * 3  # 0: constant
    assert scheduled_gamma(0.01, 0.03, 2, 1) == pytest.approx(0.02)  # a rise works the same


@pytest.mark.parametrize("name", ["memory", "hybrid"])
def test_the_contraction_follows_its_schedule_and_resumes(name: str) -> None:
    """``gamma_per_dim_final``: the asks after the k-th tell are those of a learner whose constant
    ``gamma_per_dim`` is the schedule's value at k (bit for bit), and a learner restored from
    ``state_dict`` continues the schedule where it stopped."""
    from npss.fitting.local_fit import scheduled_gamma

    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    options = dict(gamma_per_dim=0.3, gamma_per_dim_final=0.1, gamma_decay_iterations=2)
    learner = npss.make_learner(name, task, **options)
    queries = np.array([[0.0, 0.0], [0.5, -0.5], [-0.8, 0.6]])
    for step in range(4):
        samples = memory_samples(task, 300, seed=10 + step)
        before = learner.state_dict()  # the global dual's warm starts, the generation marker
        learner.tell(samples)
        gamma = scheduled_gamma(0.3, 0.1, 2, step)
        assert learner._fit_config().gamma_per_dim == gamma
        proposals = learner.ask(queries, np.random.default_rng(step))
        constant = npss.make_learner(name, task, gamma_per_dim=gamma)
        constant.load_state_dict(before)
        constant.tell(samples)
        again = constant.ask(queries, np.random.default_rng(step))
        np.testing.assert_array_equal(proposals.means, again.means)
        np.testing.assert_array_equal(proposals.covariances, again.covariances)
        if step == 1:
            restored = npss.make_learner(name, task, **options)
            restored.load_state_dict(learner.state_dict())
    for step in range(2, 4):
        restored.tell(memory_samples(task, 300, seed=10 + step))
        assert restored._fit_config().gamma_per_dim == scheduled_gamma(0.3, 0.1, 2, step)
    assert learner.config.gamma_per_dim == 0.3  # the config itself stays the user's


@pytest.mark.parametrize(("key", "value", "words"), [
    ("gamma_per_dim_final", -0.1, r"lie in \[0, "), ("gamma_decay_iterations", 0, ">= 1"),
])
@pytest.mark.parametrize("name", ["memory", "hybrid"])
def test_the_contraction_schedule_is_validated(name: str, key: str, value: float,
                                               words: str) -> None:
    with pytest.raises(ValueError, match=f"learner.{key} must .*{words}"):
        npss.make_learner(name, npss.make_task("quadratic"), **{key: value})


def test_query_chunks_run_again_in_a_forked_child() -> None:
    """The kept chunk pool is remade in a forked process (the parent's threads do not exist
    there): a threaded ask in the child finishes instead of waiting for them."""
    import multiprocessing

    task = npss.make_task("quadratic", param_dim=4, context_dim=2)
    samples = memory_samples(task, 300, seed=1)
    contexts = task.sample_contexts(40, np.random.default_rng(2))
    learner = make("memory", task, query_chunk=16, query_threads=2)
    learner.tell(samples)
    expected = learner.ask(contexts, np.random.default_rng(3)).thetas  # the parent's pool exists
    context = multiprocessing.get_context("fork")
    queue = context.Queue()

    def child() -> None:
        queue.put(learner.ask(contexts, np.random.default_rng(3)).thetas)

    process = context.Process(target=child)
    process.start()
    try:
        got = queue.get(timeout=60)
    finally:
        process.join(timeout=5)
        if process.is_alive():
            process.kill()
    np.testing.assert_array_equal(got, expected)
