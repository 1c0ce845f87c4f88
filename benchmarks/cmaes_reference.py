"""A per-context reference for the hole tasks: CMA-ES on single fixed contexts.

    pip install -e ".[bench]"      # pycma (cma>=4,<5); not a dependency of npss itself
    python benchmarks/cmaes_reference.py [--task hole] [--contexts 10] [--budget 30000]
                                         [--seed 0] [--window 3000]

What a user could do instead of a contextual learner: solve each context on its own with
pycma's CMA-ES (default population, 14 for the 30 parameters; full covariance, cumulative step-size
adaptation), started from the task's initial search distribution (the standardised parameters
(theta - init_mean) / init_std start at 0 with sigma0 = 1) and run for ``--budget`` episodes with
pycma's own stopping rules switched off. The contexts: the two hardest corners of the box (the
narrowest and deepest hole at either end of the hole-centre range) and ``--contexts`` - 2 drawn
uniformly from the box with ``--seed``.

Per context it prints the episodes to the first success (final distance < 5 mm, no collision),
the best return found, the collision rate of CMA-ES's own samples in consecutive windows of
``--window`` episodes, and the distance, collision and success of its final mean; then the
medians over the contexts. docs/ablations.md#sec-13 reads these numbers: they say how often the
exploration of a step-size adaptive search collides while its mean closes in on a target that
lies on the collision boundary.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import npss

try:
    import cma
except ImportError:  # a benchmark-only dependency
    raise SystemExit("cmaes_reference.py needs pycma: pip install -e '.[bench]'") from None


def reference_contexts(task, count: int, seed: int) -> np.ndarray:
    """The two hardest corners (narrowest, deepest hole at either end of the centre range),
    then count - 2 uniform contexts from ``seed``."""
    low, high = task.context_low, task.context_high
    corners = np.array([[low[0], low[1], high[2]], [low[0], high[1], high[2]]])
    drawn = task.sample_contexts(max(count - 2, 0), np.random.default_rng(seed))
    return np.concatenate([corners, drawn])[:count]


def solve(task, context: np.ndarray, budget: int, window: int, seed: int) -> dict:
    """CMA-ES on one context for ``budget`` episodes: first success, best return, collision
    rate per window of episodes, and the final mean's distance, collision and success."""
    mean0, std0 = task.init_mean, task.init_std
    options = {"seed": seed + 1, "verbose": -9, "maxfevals": budget, "tolfun": 0.0,
               "tolfunhist": 0.0, "tolx": 0.0, "tolstagnation": 10**9, "tolflatfitness": 10**9,
               "tolconditioncov": 1e20}
    es = cma.CMAEvolutionStrategy(np.zeros(task.param_dim), 1.0, options)
    rng = np.random.default_rng(seed)
    collided, first_success, best, episodes = [], None, -np.inf, 0
    while episodes < budget:
        ys = np.asarray(es.ask())
        thetas = mean0 + std0 * ys
        result = task.rollout(thetas, np.repeat(context[None], len(ys), axis=0), rng)
        success = result.details["success"].astype(bool)
        if first_success is None and success.any():
            first_success = episodes + int(np.argmax(success)) + 1
        collided.append(result.details["collided"].astype(bool))
        best = max(best, float(result.returns.max()))
        es.tell(list(ys), list(-result.returns))
        episodes += len(ys)
    flags = np.concatenate(collided)[:budget]
    rates = [float(flags[a:a + window].mean()) for a in range(0, flags.size, window)]
    final = task.rollout((mean0 + std0 * es.mean)[None], context[None], rng).details
    return {"first_success": first_success, "best": best, "rates": rates,
            "mean_distance": float(final["distance"][0]),
            "mean_collided": bool(final["collided"][0]), "mean_success": bool(final["success"][0])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="hole", choices=("hole", "hole_toolbox"))
    parser.add_argument("--contexts", type=int, default=10)
    parser.add_argument("--budget", type=int, default=30_000)
    parser.add_argument("--window", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.contexts < 1 or args.budget < 1 or args.window < 1:
        parser.error("--contexts, --budget and --window must be >= 1")
    task = npss.make_task(args.task)
    contexts = reference_contexts(task, args.contexts, args.seed)
    print(f"CMA-ES (pycma {cma.__version__}) on {args.task}, {args.budget} episodes per context; "
          f"collision rate of its samples per {args.window} episodes")
    results = []
    for k, context in enumerate(contexts):
        start = time.perf_counter()
        out = solve(task, context, args.budget, args.window, args.seed + k)
        results.append(out)
        rates = " ".join(f"{r:.2f}" for r in out["rates"])
        print(f"context (width {context[0]:.3f}, centre {context[1]:.3f}, depth {context[2]:.3f}):"
              f" first success {out['first_success']}, best return {out['best']:.3g}, final mean"
              f" distance {out['mean_distance']:.4f} m collided {out['mean_collided']} success "
              f"{out['mean_success']}; collided {rates} ({time.perf_counter() - start:.1f} s)")
    firsts = [r["first_success"] for r in results if r["first_success"] is not None]
    rates = np.array([r["rates"] for r in results])
    print(f"contexts with a success: {len(firsts)} of {len(results)}; median episodes to the "
          f"first success {np.median(firsts) if firsts else float('nan'):.0f}")
    print("median collision rate per window:", " ".join(f"{r:.2f}" for r in np.median(rates, 0)))
    print("final means: median distance "
          f"{np.median([r['mean_distance'] for r in results]):.4f} m, collided "
          f"{np.mean([r['mean_collided'] for r in results]):.2f}, success "
          f"{np.mean([r['mean_success'] for r in results]):.2f}")


if __name__ == "__main__":
    main()
