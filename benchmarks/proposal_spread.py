"""Where a finished hole-reaching run's last proposals put the arm's tip: their spread in the
task's own coordinates, against the policy mean's distance.

    python benchmarks/proposal_spread.py RUN_FOLDER [RUN_FOLDER ...] [--trial 0] [--contexts 20]
                                         [--draws 50] [--seed 3]

For a run folder of ``npss-run`` (its ``config.yaml`` and the newest usable checkpoint of
``--trial``), the learner is rebuilt from the run's config and its checkpointed state and told
the checkpointed memory. For ``--contexts``
samples of the memory's newest generation (every k-th row), theta ~ N(mu(c_i), Sigma_i) is drawn
``--draws`` times: mu the policy mean at c_i (``predict_mean``), Sigma_i the covariance that
sample was drawn with. Printed, as medians over the contexts: the std of the tip's final x and y
(mm), the collision rate of the draws, the policy mean's distance to the target (mm), the mean
log det Sigma_i and its largest and smallest principal std; then the same draws with the noise
kept in the five goal angles alone (the rest of Sigma_i and its correlations left out), which
shows how much of the goals' noise the covariance's correlations cancel at the tip
(docs/ablations.md, section 17, reads these numbers).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import npss
from npss.experiment.checkpoint import CheckpointError, load_checkpoint
from npss.experiment.runner import UnusableRunFolder, load_config
from npss.samples import Samples


def goal_columns(task) -> np.ndarray:
    """The goal angles of the hole tasks' DMP parameters: theta[(B + 1) j + B] for B basis
    functions per joint (docs/tasks.md#sec-2)."""
    basis = task.config.num_basis
    return np.arange(basis, task.param_dim, basis + 1)


def load(folder: Path, trial: int):
    """(config, task, learner told the checkpointed memory, memory) of one run folder's trial: the
    learner's checkpointed state (e.g. the step of a falling epsilon) is restored first."""
    try:
        config = load_config(folder)
        state, _ = load_checkpoint(folder, trial, config)
    except (UnusableRunFolder, CheckpointError) as error:
        raise SystemExit(str(error)) from None
    if state is None:
        raise SystemExit(f"{folder}: no checkpoint of trial {trial}")
    task = npss.make_task(config.task, **config.task_options)
    if not {"final_x", "final_y"} <= set(task.detail_names):
        raise SystemExit(f"{folder}: task {config.task!r} has no arm tip (hole reaching only)")
    learner = npss.make_learner(config.learner, task, **config.learner_options)
    learner.load_state_dict(state["learner"])
    memory = Samples(**state["memory"])
    learner.tell(memory)
    return config, task, learner, memory


def tip_spread(task, means: np.ndarray, contexts: np.ndarray, chol: np.ndarray,
               columns: np.ndarray, draws: int, rng: np.random.Generator
               ) -> tuple[float, float, float]:
    """Median over contexts of the std of the tip's final x and y, and the collision rate, of
    ``draws`` episodes per context whose ``columns`` of theta are mean + chol @ z."""
    count, dim = means.shape
    thetas = np.repeat(means[:, None, :], draws, axis=1)
    thetas[..., columns] += np.einsum("qij,qkj->qki", chol,
                                      rng.normal(size=(count, draws, columns.size)))
    details = task.rollout(thetas.reshape(-1, dim), np.repeat(contexts, draws, axis=0),
                           rng).details
    x, y = (details[k].reshape(count, draws).std(axis=1) for k in ("final_x", "final_y"))
    return float(np.median(x)), float(np.median(y)), float(details["collided"].mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--trial", type=int, default=0)
    parser.add_argument("--contexts", type=int, default=20)
    parser.add_argument("--draws", type=int, default=50)
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()
    for folder in args.folders:
        config, task, learner, memory = load(folder, args.trial)
        rng = np.random.default_rng(args.seed)
        newest = np.arange(len(memory) - config.schedule.per_iteration, len(memory))
        rows = newest[:: max(len(newest) // args.contexts, 1)][: args.contexts]
        contexts, covariances = memory.contexts[rows], memory.covariances[rows]
        means = learner.predict_mean(contexts)
        distance = task.rollout(means, contexts, rng).details["distance"]
        sx, sy, collided = tip_spread(task, means, contexts, np.linalg.cholesky(covariances),
                                      np.arange(means.shape[1]), args.draws, rng)
        goals = goal_columns(task)
        goal_block = covariances[:, goals][:, :, goals]
        gx, _, goal_collided = tip_spread(task, means, contexts, np.linalg.cholesky(goal_block),
                                          goals, args.draws, rng)
        principal = np.sqrt(np.linalg.eigvalsh(covariances))
        print(f"{folder}: tip std x {1e3 * sx:.1f} mm, y {1e3 * sy:.1f} mm, collided "
              f"{collided:.3f}; mean's distance {1e3 * np.median(distance):.1f} mm; log det "
              f"{np.linalg.slogdet(covariances)[1].mean():.1f}, principal std "
              f"{np.median(principal[:, -1]):.3g} .. {np.median(principal[:, 0]):.3g}; "
              f"goal noise alone: tip std x {1e3 * gx:.1f} mm, collided {goal_collided:.3f}")


if __name__ == "__main__":
    main()
