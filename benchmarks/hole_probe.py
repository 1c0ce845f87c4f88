"""Probe a locally weighted learner's search distribution on the hole task after N iterations.

    python benchmarks/hole_probe.py [--learner memory] [--iterations 100] [--seed 0]
                                    [--option key=value ...]

Runs the learner at the paper's hole scale (3000 initial samples, 600 per iteration, memory
3000) through the public API, then prints, for fresh query contexts (docs/ablations.md, section
7, reads these numbers):

- where the exploration collides: the collision rate of the proposals, of the policy mean, of
  the proposals with the covariance scaled down in the goal block, the weight block or in all
  parameters, and along the principal directions of Sigma* through the mean (t in units of the
  direction's std); where the colliding proposals end, and the policy mean's margin above the
  hole floor and its distance by hole width and depth;
- what the covariance fit sees: the whitened eigenvalues tau of the weighted sample covariance S
  against the entropy reference Sigma_old (the spectrum CECER interpolates), log det S - log det
  Sigma_old, and the ratio u^T S u / u^T Sigma_old u along the widest directions u of Sigma_old;
- how the fit weights spread over the memory's generations, and their returns.

The loop draws every iteration's contexts and exploration from one generator; its numbers are
the probe's own, not those of an ``npss-run`` trial with the same seed.
"""

from __future__ import annotations

import argparse
from unittest import mock

import numpy as np

import npss
from npss.fitting import local_fit
from npss.samples import Samples

GENERATION = 600


def run(learner_name: str, iterations: int, seed: int, options: dict) -> tuple:
    """The learner after ``iterations`` iterations, told the final memory, and the generator."""
    task = npss.make_task("hole")
    learner = npss.make_learner(learner_name, task, **options)
    rng = np.random.default_rng(seed)
    memory = None
    for iteration in range(iterations + 1):
        if memory is not None:
            learner.tell(memory)
        contexts = task.sample_contexts(3000 if iteration == 0 else GENERATION, rng)
        proposals = learner.ask(contexts, rng)
        returns = task.evaluate(proposals.thetas, contexts)
        new = Samples(contexts, proposals.thetas, proposals.covariances, returns)
        memory = new if memory is None else memory.append(new).last(3000)
    learner.tell(memory)
    return task, learner, memory, rng


def collision_rate(task, thetas, contexts, rng) -> float:
    return float(task.rollout(thetas, contexts, rng).details["collided"].mean())


def where_it_collides(task, learner, rng, count: int = 600) -> None:
    contexts = task.sample_contexts(count, rng)
    proposals = learner.ask(contexts, rng)
    means, covariances = proposals.means, proposals.covariances
    print(f"collided: proposals {collision_rate(task, proposals.thetas, contexts, rng):.3f}, "
          f"policy mean {collision_rate(task, means, contexts, rng):.3f}")
    goal = np.arange(task.param_dim) % 6 == 5
    for name, block in (("all", np.ones(task.param_dim, bool)), ("goals", goal),
                        ("weights", ~goal)):
        rates = []
        for factor in (0.3, 0.1):
            scale = np.where(block, factor, 1.0)
            factor_chol = np.linalg.cholesky(covariances * np.outer(scale, scale)[None])
            noise = np.einsum("qij,qj->qi", factor_chol, rng.standard_normal(means.shape))
            rates.append(collision_rate(task, means + noise, contexts, rng))
        print(f"  std of the {name:7s} block x0.3 / x0.1: collided {rates[0]:.3f} / {rates[1]:.3f}")
    values, vectors = np.linalg.eigh(covariances)
    steps = (-2.0, -1.0, 0.0, 1.0, 2.0)
    print("  along the principal directions of Sigma* (t =", ", ".join(map(str, steps)), "std):")
    for k in (1, 2, 3, 10):
        std = np.sqrt(values[:, -k])
        rates = [collision_rate(task, means + t * std[:, None] * vectors[:, :, -k], contexts, rng)
                 for t in steps]
        print(f"    PC{k:<2d} (median std {np.median(std):.3f}): "
              + " ".join(f"{r:.2f}" for r in rates))


def where_the_episodes_end(task, learner, rng, count: int = 2000) -> None:
    """The mean's margin above the floor, its distance by hole width and depth, and where the
    colliding proposals end (context columns: width, centre x, depth)."""
    contexts = task.sample_contexts(count, rng)
    proposals = learner.ask(contexts, rng)
    width, centre, depth = contexts.T
    for name, thetas in (("policy mean", proposals.means), ("proposals", proposals.thetas)):
        details = task.rollout(thetas, contexts, rng).details
        collided, x, y = details["collided"], details["final_x"], details["final_y"]
        inside = np.abs(x - centre) < width / 2
        floor = collided & inside & (y < -depth + 0.05)
        print(f"{name}: collided {collided.mean():.3f}, of which with the tip within 5 cm of the "
              f"floor {floor.mean():.3f}, inside the hole above it "
              f"{(collided & inside & ~floor).mean():.3f}, outside the hole "
              f"{(collided & ~inside).mean():.3f}")
        if name == "policy mean":
            free = ~collided
            print(f"  tip above the floor: median {np.median(y[free] + depth[free]):.3f} m, "
                  f"lateral error median {np.median(np.abs(x[free] - centre[free])):.3f} m")
            for label, column in (("width", width), ("depth", depth)):
                fifths = np.digitize(column, np.quantile(column, [0.2, 0.4, 0.6, 0.8]))
                medians = [np.median(details["distance"][fifths == f]) for f in range(5)]
                print(f"  median distance by {label} fifth (smallest first):",
                      np.round(medians, 3))


def what_the_fit_sees(task, learner, memory, rng, count: int = 200) -> None:
    seen = {}
    original_cecer, original_fit = local_fit.cecer, local_fit._fit_local

    def record_cecer(sample_cov, old_cov, *args):
        seen.update(S=sample_cov, old=old_cov)
        return original_cecer(sample_cov, old_cov, *args)

    def record_fit(arrays, weights, q, queries, config):
        seen.update(p=weights / weights.sum(axis=1, keepdims=True))
        return original_fit(arrays, weights, q, queries, config)

    with mock.patch.object(local_fit, "cecer", record_cecer), \
            mock.patch.object(local_fit, "_fit_local", record_fit):
        learner.ask(task.sample_contexts(count, rng), rng)
    sample_cov, old_cov, p = seen["S"], seen["old"], seen["p"]
    inverse = np.linalg.inv(np.linalg.cholesky(old_cov))
    tau = np.linalg.eigvalsh(inverse @ sample_cov @ np.swapaxes(inverse, 1, 2))
    ess = 1.0 / np.einsum("ij,ij->i", p, p)
    print(f"fit weights: ESS_p median {np.median(ess):.0f} (D = {task.param_dim})")
    print("  tau (median over queries), smallest 5 and largest 5:",
          np.round(np.median(tau, axis=0)[:5], 2), np.round(np.median(tau, axis=0)[-5:], 2))
    log_dets = np.linalg.slogdet(sample_cov)[1] - np.linalg.slogdet(old_cov)[1]
    print(f"  log det S - log det Sigma_old: median {np.median(log_dets):.2f}")
    values, vectors = np.linalg.eigh(old_cov)
    ratios = [np.median(np.einsum("qi,qij,qj->q", vectors[:, :, -k], sample_cov,
                                  vectors[:, :, -k]) / values[:, -k]) for k in (1, 2, 3, 10)]
    print("  S / Sigma_old along the widest directions 1, 2, 3, 10 of Sigma_old:",
          np.round(ratios, 3))
    generations = len(memory) // GENERATION
    mass = [float(np.median(p[:, g * GENERATION:(g + 1) * GENERATION].sum(axis=1)))
            for g in range(generations)]
    returns = [float(memory.returns[g * GENERATION:(g + 1) * GENERATION].mean())
               for g in range(generations)]
    print("  weight mass per generation (oldest first):", np.round(mass, 3))
    print("  mean return per generation (oldest first):", np.round(returns, 2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learner", default="memory", choices=("memory", "hybrid"))
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--option", action="append", default=[],
                        help="a learner option key=value (numbers are parsed), repeatable")
    args = parser.parse_args()
    options = {}
    for item in args.option:
        key, _, value = item.partition("=")
        try:
            options[key] = float(value)
        except ValueError:
            options[key] = value
    task, learner, memory, rng = run(args.learner, args.iterations, args.seed, options)
    print(f"{args.learner} on hole after {args.iterations} iterations, seed {args.seed}, "
          f"options {options or 'default'}")
    where_it_collides(task, learner, rng)
    where_the_episodes_end(task, learner, rng)
    what_the_fit_sees(task, learner, memory, rng)


if __name__ == "__main__":
    main()
