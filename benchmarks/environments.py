"""Wall-time benchmark of the Gymnasium environments against ``task.evaluate``. Not a test.

Run from the repository root::

    python benchmarks/environments.py [--episodes 600] [--repeats 20] [--single]

For every registered environment whose task is installed: ``episodes`` thetas from the task's
initial distribution and contexts from ``sample_contexts``, run (a) through the vector
environment, ``gymnasium.make_vec(id, num_envs=episodes)``, as one ``reset(seed=0, options=
{"contexts": C})`` and one ``step(thetas)``, and (b) as ``task.evaluate(thetas, C,
numpy.random.default_rng(0))``. Both give the same returns (checked, printed as the largest
difference). The two are timed alternately; the table holds the median and min wall time over
the repeats and the ratio of the medians (vector / evaluate). ``--single`` adds one pass of the
single environment (``reset`` + ``step`` per episode) for reference.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import gymnasium
import numpy as np

import npss
from npss.environments import ENVIRONMENTS, register_environments


def inputs(task: npss.Task, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n thetas from the task's initial distribution and n contexts from its box."""
    rng = np.random.default_rng(seed)
    thetas = task.init_mean + task.init_std * rng.standard_normal((n, task.param_dim))
    return thetas, task.sample_contexts(n, rng)


def timed_pair(first: Callable[[], object], second: Callable[[], object],
               repeats: int) -> tuple[list[float], list[float]]:
    """Wall times of ``first`` and ``second``, run alternately ``repeats`` times each."""
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeats):
        for run, out in ((first, times[0]), (second, times[1])):
            start = time.perf_counter()
            run()
            out.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--single", action="store_true",
                        help="also time one pass of the single environment")
    args = parser.parse_args()
    register_environments()
    n = args.episodes

    print(f"{'environment':30s} {'form':14s} {'median [s]':>11s} {'min [s]':>9s} {'ratio':>6s}")
    for env_id, name in ENVIRONMENTS.items():
        try:
            task = npss.make_task(name)
        except (ImportError, AttributeError, ValueError):
            print(f"{env_id:30s} {'(task not installed)':14s}")
            continue
        vec = gymnasium.make_vec(env_id, num_envs=n)
        thetas, contexts = inputs(task, n)

        def through_env(vec=vec, thetas=thetas, contexts=contexts):
            vec.reset(seed=0, options={"contexts": contexts})
            return vec.step(thetas)[1]

        def evaluate(task=task, thetas=thetas, contexts=contexts):
            return task.evaluate(thetas, contexts, np.random.default_rng(0))

        gap = float(np.max(np.abs(through_env() - evaluate()), initial=0.0))
        env_times, eval_times = timed_pair(through_env, evaluate, args.repeats)
        ratio = np.median(env_times) / np.median(eval_times)
        print(f"{env_id:30s} {'vector env':14s} {np.median(env_times):11.4f} "
              f"{np.min(env_times):9.4f} {ratio:6.2f}")
        print(f"{'':30s} {'task.evaluate':14s} {np.median(eval_times):11.4f} "
              f"{np.min(eval_times):9.4f}")
        if args.single:
            env = gymnasium.make(env_id)
            start = time.perf_counter()
            for i in range(n):
                env.reset(seed=0 if i == 0 else None, options={"context": contexts[i]})
                env.step(thetas[i])
            print(f"{'':30s} {'single env':14s} {time.perf_counter() - start:11.4f}")
        print(f"{'':30s} max |vector env - evaluate| return over {n} episodes: {gap:.1e}")


if __name__ == "__main__":
    main()
