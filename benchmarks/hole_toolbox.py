"""Wall-time benchmark of the HR-T hole-reaching rollout (docs/tasks.md, section 2.11). Not a test.

Run from the repository root::

    python benchmarks/hole_toolbox.py [--repeats 30] [--episodes 600]

Prints the median and min wall time of one ``evaluate`` call on 600 episodes (one iteration of
the paper's hole schedule), thetas drawn from the task's initial distribution and contexts from
``sample_contexts``, and the time of each part of the rollout (DMP reference, tracking loop,
kinematics, collision test) for the same batch.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
from timing import timed  # benchmarks/timing.py, beside this script

from npss.tasks.hole_toolbox import (
    HoleReachingToolbox,
    polyline_collisions,
    toolbox_kinematics,
    track,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--episodes", type=int, default=600)
    args = parser.parse_args()

    task = HoleReachingToolbox()
    cfg = task.config
    rng = np.random.default_rng(0)
    n = args.episodes
    thetas = task.init_mean + task.init_std * rng.standard_normal((n, task.param_dim))
    contexts = task.sample_contexts(n, rng)
    task.evaluate(thetas, contexts)  # warm-up

    reference = task.references(thetas)
    start = np.broadcast_to(np.asarray(cfg.start_q)[:, None], (len(cfg.link_lengths), n))
    states, _ = track(*reference, start, cfg)
    scored = np.ascontiguousarray(states[: cfg.steps].transpose(1, 0, 2))
    lengths = np.asarray(cfg.link_lengths, dtype=np.float64)
    vectors, joints = toolbox_kinematics(scored, lengths)
    width, centre, depth = contexts.T
    rows: list[tuple[str, Callable[[], object]]] = [
        ("hole_toolbox evaluate", lambda: task.evaluate(thetas, contexts)),
        ("  DMP reference", lambda: task.references(thetas)),
        ("  tracking loop", lambda: track(*reference, start, cfg)),
        ("  kinematics", lambda: toolbox_kinematics(scored, lengths)),
        ("  collision test", lambda: polyline_collisions(
            joints[:, :-1], vectors, centre - width / 2, centre + width / 2, depth,
            cfg.ground_offset, cfg.ground_extent)),
    ]
    print(f"{'rollout':28s} {'episodes':>8s} {'repeats':>7s} {'median [s]':>11s} {'min [s]':>9s}")
    for label, run in rows:
        median, best = timed(run, args.repeats)
        print(f"{label:28s} {n:8d} {args.repeats:7d} {median:11.4f} {best:9.4f}")


if __name__ == "__main__":
    main()
