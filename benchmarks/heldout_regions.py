"""Where in the context box a finished hole-reaching run's held-out means fall short, and how much
of their fit weights the colliding samples of the memory still hold there.

    python benchmarks/heldout_regions.py RUN_FOLDER [RUN_FOLDER ...] [--trial 0]

For a run folder of ``npss-run`` with ``task=hole`` (its ``config.yaml`` and the newest usable
checkpoint of ``--trial``), the learner is rebuilt as in ``benchmarks/proposal_spread.py`` (its
checkpointed state, then one ``tell`` of the checkpointed memory: the policy of the tell after the
checkpoint's iteration, one tell later than that iteration's logged evaluation) and its policy
means are rolled out at the run's held-out contexts (the contexts and start states of the run's
evaluation). The contexts are split into the "corner" (deep holes near the arm's base: the depth
in the upper third of the box and the position in the lower third) and the rest. Printed per
folder:

- the held-out distance (mean and median), its mean in the corner and elsewhere, and the held-out
  means that collide, by region and at deep holes;
- for the learner's fit weights P of those queries (for memory, the local duals' weights; for the
  hybrid, the reweighted global weights) against the locality q: the share of each weighting that
  falls on colliding samples of the memory (return <= -collision_penalty, which on `hole` holds
  exactly for the episodes that collided), the median ESS of P and KL(P || q), by region;
- how much P selects among the free (non-colliding) samples alone: with both weightings
  renormalised over them, the median KL(P || q) and the median mean return under q and under P.
  What a query's bound spends on dropping the colliding samples is not left for this selection.

docs/ablations.md, section 51, reads these numbers. The eager learner and C-REPS have no
locality, so only the first line is printed for them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from proposal_spread import load  # benchmarks/proposal_spread.py, beside this script
from scipy.special import rel_entr

from npss.experiment.trial import held_out_contexts
from npss.numerics import blas_threads
from npss.weighting.locality import adaptive_locality


def corner(unit: np.ndarray) -> np.ndarray:
    """Contexts in box units (n, 3: w, x_c, d) whose hole is deep and near the arm's base."""
    return (unit[:, 2] > 2 / 3) & (unit[:, 1] < 1 / 3)


def fit_weights(learner, contexts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(q, P) (Q, n): the locality and the fit weights of a told locally weighted learner's
    queries (the memory's contexts in the locality's coordinates, as its ask has them)."""
    queries, min_ess = learner._queries(contexts, "heldout_regions")
    with blas_threads(1):
        learner._prepare_queries(queries, min_ess)
        locality = adaptive_locality(queries, learner.memory.contexts, learner.config, min_ess)
        weights, _ = learner._fit_weights(locality)
    return locality.q, weights


def print_weights(name: str, q: np.ndarray, weights: np.ndarray, failed: np.ndarray,
                  returns: np.ndarray) -> None:
    """One region's lines: the colliding samples' share of q and P, and how much P selects among
    the free (non-colliding) samples, each weighting renormalised over them."""
    ess = 1.0 / np.sum(weights**2, axis=1)
    kl = rel_entr(weights, q).sum(axis=1)
    print(f"  {name}: colliding samples hold {np.mean(q @ failed):.3f} of q and "
          f"{np.mean(weights @ failed):.4f} of P; ESS of P {np.median(ess):.0f}; "
          f"KL(P || q) {np.median(kl):.3f}")
    free_q = q[:, ~failed] / q[:, ~failed].sum(axis=1, keepdims=True)
    free_p = weights[:, ~failed] / weights[:, ~failed].sum(axis=1, keepdims=True)
    free_kl = rel_entr(free_p, free_q).sum(axis=1)
    print(f"    free samples alone: KL(P || q) {np.median(free_kl):.3f}, "
          f"mean return under q {np.median(free_q @ returns[~failed]):.4f}, "
          f"under P {np.median(free_p @ returns[~failed]):.4f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--trial", type=int, default=0)
    args = parser.parse_args()
    for folder in args.folders:
        config, task, learner, memory = load(folder, args.trial)
        if config.task != "hole":
            raise SystemExit(f"{folder}: task {config.task!r}; this diagnostic reads task=hole")
        contexts = held_out_contexts(config, task)
        start_states = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(2,)))
        details = task.rollout(learner.predict_mean(contexts), contexts, start_states).details
        unit = (contexts - task.context_low) / (task.context_high - task.context_low)
        inside = corner(unit)
        distance, collided = details["distance"], details["collided"].astype(bool)
        print(f"{folder} (trial {args.trial}): held-out distance mean {distance.mean():.4f} m, "
              f"median {np.median(distance):.4f} m; corner ({inside.sum()} contexts) "
              f"{distance[inside].mean():.4f} m, elsewhere {distance[~inside].mean():.4f} m; "
              f"colliding means {collided[inside].sum()} in the corner, "
              f"{collided[~inside].sum()} elsewhere, {collided[unit[:, 2] > 2 / 3].sum()} of all "
              f"at deep holes (depth in the box's upper third)")
        if not hasattr(learner, "_fit_weights"):
            continue
        q, weights = fit_weights(learner, contexts)
        failed = memory.returns <= -task.config.collision_penalty
        for name, rows in (("corner", inside), ("elsewhere", ~inside)):
            print_weights(name, q[rows], weights[rows], failed, memory.returns)


if __name__ == "__main__":
    main()
