"""A finished hybrid run's final policy mean refitted with greedier global weights: how close to
the target, and how safely, the held-out means get when only the weighting's KL bound changes.

    python benchmarks/refit_mean.py RUN_FOLDER [--trial 0] [--epsilons 0.3,0.5,1,2,4]

The learner is rebuilt from the run's config and the newest usable checkpoint of ``--trial``
(``proposal_spread.load``). For the run's own bound and then for each of ``--epsilons`` (a
constant bound in place of the run's schedule), the global weights of the final memory are
recomputed, the policy means at the run's held-out contexts are fitted (``predict_mean``) and
rolled out once. Printed per bound: the mean and median held-out distance (m), the collision rate
and the success rate of those means, and their mean return (docs/ablations.md, section 19, reads
these numbers).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
from proposal_spread import load

from npss.experiment.trial import held_out_contexts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--trial", type=int, default=0)
    parser.add_argument("--epsilons", default="0.3,0.5,1,2,4")
    args = parser.parse_args()
    config, task, learner, memory = load(args.folder, args.trial)
    if not hasattr(learner, "weighting") or not hasattr(learner, "predict_mean"):
        raise SystemExit(f"{args.folder}: learner {config.learner!r} has no global weighting "
                         "and local fit (the hybrid learner has both)")
    contexts = held_out_contexts(config, task)
    state = learner.state_dict()
    own = learner.weighting.config
    for epsilon in [None, *(float(e) for e in args.epsilons.split(","))]:
        learner.load_state_dict(state)
        learner.weighting.config = (own if epsilon is None else
                                    dataclasses.replace(own, epsilon=epsilon, epsilon_final=0.0))
        learner.tell(memory)
        episodes = task.rollout(learner.predict_mean(contexts), contexts,
                                np.random.default_rng(0))
        d = episodes.details
        label = "run's own" if epsilon is None else f"{epsilon:g}"
        print(f"bound {label:>9} ({learner.weighting.epsilon:.3g}): distance mean "
              f"{d['distance'].mean():.4f} m, median {np.median(d['distance']):.4f} m; collided "
              f"{d['collided'].mean():.3f}; success {d['success'].mean():.3f}; return "
              f"{episodes.returns.mean():.4g}")


if __name__ == "__main__":
    main()
