"""Learner benchmark at the paper's scale (docs/algorithms.md#sec-8; paper Sec. IV-V timing).

A synthetic memory of n = 3000 samples with 3-D contexts and D = 30 (the contextual quadratic task,
``npss.make_task("quadratic", param_dim=30, context_dim=3)``), stored covariances from five
"generations" of shrinking, correlated search distributions, and Q = 600 query contexts per
iteration. Every registered learner runs a few iterations of the runner's loop (tell, ask,
evaluate, FIFO) and the script prints per-phase medians. It then times a straightforward per-query
implementation of the memory-based learner (scipy ``minimize`` of each local dual, a numpy fit and
CECER per query) on a subset of queries and prints the per-query speed-up of the batched version.

    python benchmarks/learners.py            # n = 3000, Q = 600, D = 30, 10 iterations
    python benchmarks/learners.py --quick    # n = 600, Q = 120, 2 iterations
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.optimize import minimize
from scipy.spatial.distance import cdist
from scipy.special import logsumexp

import npss
from npss.learners import LEARNERS
from npss.samples import Samples

PHASES = ("tell", "ask", "t_weighting", "t_fitting", "tell+ask")


def synthetic_memory(task, n: int, rng: np.random.Generator, generations: int = 5) -> Samples:
    """n samples from `generations` policies whose spread shrinks and whose means approach the
    optimum; each sample stores the (correlated) covariance it was drawn with."""
    d = task.param_dim
    contexts = task.sample_contexts(n, rng)
    generation = np.arange(n) * generations // n
    scale = 0.6 * 0.8 ** generation
    factors = rng.normal(size=(generations, d, d)) / np.sqrt(d)
    shapes = factors @ np.swapaxes(factors, 1, 2) + 0.5 * np.eye(d)
    covariances = scale[:, None, None] ** 2 * shapes[generation]
    bias = 0.5 * 0.7 ** generation[:, None] * np.cos(contexts @ rng.normal(size=(3, d)))
    noise = np.einsum("nij,nj->ni", np.linalg.cholesky(covariances), rng.normal(size=(n, d)))
    thetas = task.optimum(contexts) + bias + noise
    return Samples(contexts, thetas, covariances, task.evaluate(thetas, contexts))


def time_learner(name: str, task, memory: Samples, queries: int, iterations: int, seed: int):
    """Per-iteration times {phase: [seconds]} of `iterations` tell/ask rounds of learner `name`."""
    learner = npss.make_learner(name, task)
    rng = np.random.default_rng(seed)
    times: dict[str, list[float]] = {phase: [] for phase in PHASES}
    for _ in range(iterations):
        start = time.perf_counter()
        told = learner.tell(memory)
        middle = time.perf_counter()
        contexts = task.sample_contexts(queries, rng)
        proposals = learner.ask(contexts, rng)
        end = time.perf_counter()
        asked = proposals.diagnostics
        for phase, value in (("tell", middle - start), ("ask", end - middle),
                             ("tell+ask", end - start)):
            times[phase].append(value)
        for key in ("t_weighting", "t_fitting"):
            times[key].append(told.get(key, 0.0) + asked.get(key, 0.0))
        new = Samples(contexts, proposals.thetas, proposals.covariances,
                      task.evaluate(proposals.thetas, contexts))
        memory = memory.append(new).last(len(memory))
    return times


def local_dual(x, q, returns, phi, eps):
    """Value and gradient of one local dual g(eta, nu) (docs/algorithms.md#sec-3.6) for scipy."""
    eta, nu = x[0], x[1:]
    delta = returns - phi @ nu
    log_partition = logsumexp(delta / eta, b=q)
    p = q * np.exp(delta / eta - log_partition)
    phi_hat = q @ phi
    value = eta * eps + nu @ phi_hat + eta * log_partition
    grad = np.r_[eps + log_partition - p @ delta / eta, phi_hat - p @ phi]
    return value, grad


def cecer_lambda(tau: np.ndarray, gamma: float, steps: int) -> float:
    """Scalar CECER: lambda = 1 if H(S) >= H_old - gamma, else bisection on the entropy change."""
    if 0.5 * np.sum(np.log(np.maximum(tau, 1e-300))) + gamma >= 0:
        return 1.0
    low, high = 0.0, 1.0 - 1e-12
    for _ in range(steps):
        mid = 0.5 * (low + high)
        if 0.5 * np.sum(np.log1p(mid * (tau - 1.0))) + gamma >= 0:
            low = mid
        else:
            high = mid
    return low


def per_query_memory(task, memory: Samples, queries: np.ndarray, cfg):
    """The memory-based learner as a plain loop over queries: means (m, D), Sigma* (m, D, D)."""
    low, high = task.context_low, task.context_high
    contexts = (memory.contexts - low) / (high - low)
    phi = contexts - contexts.mean(axis=0)
    returns = (memory.returns - memory.returns.mean()) / memory.returns.std()
    n, d = memory.thetas.shape
    gamma, means, covariances = cfg.gamma_per_dim * d, [], []
    for query in (queries - low) / (high - low):
        distances, h = cdist(query[None], contexts, "sqeuclidean")[0], cfg.bandwidth
        for _ in range(cfg.bandwidth_max_widenings + 1):
            log_w = -0.5 * distances / h**2
            q = np.exp(log_w - logsumexp(log_w))
            if 1.0 / np.sum(q**2) >= cfg.min_ess_q_per_dim * d or h >= cfg.bandwidth_max:
                break
            h = min(h * cfg.bandwidth_growth, cfg.bandwidth_max)
        eps = min(cfg.epsilon, 0.5 * np.log(1.0 / np.sum(q**2)))
        x = minimize(local_dual, np.r_[1.0, np.zeros(phi.shape[1])], jac=True,
                     args=(q, returns, phi, eps), method="L-BFGS-B",
                     bounds=[(cfg.eta_min, cfg.eta_max)] + [(None, None)] * phi.shape[1],
                     options={"gtol": cfg.newton_tol, "ftol": 1e-15}).x  # the batched tolerance
        z = (returns - phi @ x[1:]) / x[0]
        p = q * np.exp(z - logsumexp(z, b=q))
        offsets = contexts - query
        inputs = np.concatenate([np.ones((n, 1)), offsets], axis=1)
        rho = cfg.ridge_scale * np.sum(p * np.sum(offsets**2, axis=1)) / offsets.shape[1]
        gram = inputs.T @ (p[:, None] * inputs) + rho * np.diag(np.r_[0.0, np.ones(query.size)])
        beta = np.linalg.solve(gram, inputs.T @ (p[:, None] * memory.thetas))
        residuals = memory.thetas - inputs @ beta
        sample_cov = (p[:, None] * residuals).T @ residuals
        old = np.tensordot(q, memory.covariances, axes=1)
        chol = np.linalg.cholesky(old)
        whitened = np.linalg.solve(chol, np.linalg.solve(chol, sample_cov).T)
        tau = np.maximum(np.linalg.eigvalsh(0.5 * (whitened + whitened.T)), 0.0)
        lam = cecer_lambda(tau, gamma, cfg.cecer_bisection_steps)
        means.append(beta[0])
        covariances.append(lam * sample_cov + (1.0 - lam) * old)
    return np.array(means), np.array(covariances)


def compare_per_query(task, memory: Samples, queries: int, subset: int, seed: int) -> None:
    # the loop's model: a local regression on the linear context (the learner's hole default
    # adds the squares)
    learner = npss.make_learner("memory", task, local_features="linear")
    learner.tell(memory)
    contexts = task.sample_contexts(queries, np.random.default_rng(seed))
    batched = []
    for _ in range(3):
        start = time.perf_counter()
        proposals = learner.ask(contexts, np.random.default_rng(seed))
        batched.append(time.perf_counter() - start)
    start = time.perf_counter()
    loop_means, loop_covs = per_query_memory(task, memory, contexts[:subset], learner.config)
    loop = (time.perf_counter() - start) / subset
    per_query = float(np.median(batched)) / queries
    error = np.abs(loop_means - proposals.means[:subset]).max()
    cov_error = np.abs(loop_covs - proposals.covariances[:subset]).max()
    print(f"\nper-query memory learner ({subset} queries, scipy minimize + numpy fit + CECER):")
    print(f"  loop    {1e3 * loop:8.2f} ms/query")
    print(f"  batched {1e3 * per_query:8.3f} ms/query ({queries} queries in "
          f"{np.median(batched):.3f} s)")
    print(f"  speed-up {loop / per_query:6.1f}x (target >= 20x)")
    print(f"  max |difference| loop vs batched: means {error:.1e}, covariances {cov_error:.1e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="n = 600, Q = 120, 2 iterations")
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument("--learners", nargs="*", default=sorted(LEARNERS))
    parser.add_argument("--subset", type=int, default=20, help="queries of the per-query loop")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    n, queries, iterations = (600, 120, 2) if args.quick else (3000, 600, 10)
    iterations = args.iterations or iterations
    task = npss.make_task("quadratic", param_dim=30, context_dim=3)
    memory = synthetic_memory(task, n, np.random.default_rng(args.seed))
    print(f"n = {n}, Q = {queries}, D = {task.param_dim}, d_c = {task.context_dim}, "
          f"{iterations} iterations; medians in seconds; load average {os.getloadavg()[0]:.2f}")
    print(f"{'learner':<8}" + "".join(f"{phase:>13}" for phase in PHASES))
    medians = {}
    for name in args.learners:
        try:
            npss.learners.learner_class(name)
        except (ImportError, AttributeError) as error:
            print(f"{name:<8} not available ({type(error).__name__}: {error})")
            continue
        times = time_learner(name, task, memory, queries, iterations, args.seed)
        medians[name] = {phase: float(np.median(v)) for phase, v in times.items()}
        print(f"{name:<8}" + "".join(f"{medians[name][p]:>13.3f}" for p in PHASES))
    if not args.quick:
        for name, phase, target in (("memory", "ask", 0.5), ("hybrid", "tell+ask", 0.3)):
            if name in medians:
                value = medians[name][phase]
                verdict = "ok" if value <= target else "MISSED"
                print(f"target {name} {phase} <= {target} s: {value:.3f} s {verdict}")
    compare_per_query(task, memory, queries, min(args.subset, queries), args.seed)
    print(f"load average at the end {os.getloadavg()[0]:.2f} (2 cores; other processes slow "
          "every number above)")


if __name__ == "__main__":
    main()
