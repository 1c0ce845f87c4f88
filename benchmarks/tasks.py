"""Wall-time benchmark of the task rollouts (docs/tasks.md#sec-2.10, 3.5). Not a test.

Run from the repository root::

    python benchmarks/tasks.py [--repeats 20] [--naive-repeats 3]

Prints median and min wall time over the repeats for: hole reaching, 600 episodes (npss); a
straightforward batched NumPy hole reacher that samples all 100 points of every link at every step
(``naive_hole_returns`` below, the same 600 episodes, fewer repeats because it takes seconds);
cart-pole, 60 episodes (npss); gymnasium's own CartPole-v1 env stepped in a Python loop for the same
60 episodes (context attributes set as in docs/algorithms.md#sec-3.2); and the quadratic task, 600
episodes. Thetas are drawn from each task's initial distribution and contexts from
``sample_contexts``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
from timing import timed  # benchmarks/timing.py, beside this script

import npss


def naive_hole_returns(thetas: np.ndarray, contexts: np.ndarray, chunk: int = 50) -> np.ndarray:
    """HR-F returns (n,) the straightforward way: time-stepped DMP, 100 sampled points per link."""
    return np.concatenate([_naive_chunk(thetas[i : i + chunk], contexts[i : i + chunk])
                           for i in range(0, len(thetas), chunk)])


def _naive_chunk(thetas: np.ndarray, contexts: np.ndarray) -> np.ndarray:
    n, steps, dt, tau = len(thetas), 200, 0.01, 2.0
    params = thetas.reshape(n, 5, 6)
    weights, goals = 500.0 * params[..., :5], params[..., 5]
    centres = np.exp(-2.5 * np.linspace(0.0, 1.0, 5))
    widths = np.append(3.0 / np.diff(centres) ** 2, 3.0 / (centres[4] - centres[3]) ** 2)
    y, z = np.tile([np.pi / 2, 0, 0, 0, 0], (n, 1)), np.zeros((n, 5))
    u = np.empty((n, steps, 5))
    for t in range(steps):
        x = np.exp(-2.5 * t * dt / tau)
        psi = np.exp(-widths * (x - centres) ** 2 / 2)
        z = z + dt / tau * (25 * (6.25 * (goals - y) - z) + x * weights @ (psi / psi.sum()))
        y = y + dt / tau * z
        u[:, t] = np.clip(z / tau, -2 * np.pi, 2 * np.pi)
    q = np.pi / 2 * np.eye(5)[0] + np.cumsum(dt * u, axis=1)
    acc = np.diff(u, axis=1, prepend=0.0) / dt
    angles = np.cumsum(q, axis=2)
    vectors = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    joints = np.concatenate([np.zeros((n, steps, 1, 2)), np.cumsum(vectors, axis=2)], axis=2)
    s = np.linspace(0.0, 1.0, 100)[:, None]
    points = joints[:, :, :-1, None, :] + s * vectors[:, :, :, None, :]
    px, py = points[..., 0], points[..., 1]
    width, centre, depth = (c[:, None, None, None] for c in contexts.T)
    left, right = centre - width / 2, centre + width / 2
    wall = ((px < left) & (py < 0) | (px > right) & (py < 0)
            | (px > left) & (px < right) & (py < -depth)).any(axis=(2, 3))
    collided = wall | np.any(np.abs(q) > np.pi, axis=2) | _naive_self_intersections(joints)
    ended = collided.any(axis=1)
    last = np.where(ended, np.argmax(collided, axis=1), steps - 1)
    tip = joints[np.arange(n), last, -1]
    distance2 = np.sum((tip - np.stack([contexts[:, 1], -contexts[:, 2]], axis=1)) ** 2, axis=1)
    acc_cost = 5e-8 * np.sum(acc**2, axis=2) * (np.arange(steps) <= last[:, None])
    return -acc_cost.sum(axis=1) - distance2 - 100.0 * ended


def _naive_self_intersections(joints: np.ndarray) -> np.ndarray:
    def ccw(a, b, c):
        return ((c[..., 1] - a[..., 1]) * (b[..., 0] - a[..., 0])
                - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])) > 1e-12

    hit = np.zeros(joints.shape[:2], dtype=bool)
    for i in range(5):
        for k in range(i + 2, 5):
            a, b, c, d = (joints[:, :, j] for j in (i, i + 1, k, k + 1))
            hit |= (ccw(a, c, d) != ccw(b, c, d)) & (ccw(a, b, c) != ccw(a, b, d))
    return hit


def gym_cartpole_returns(thetas: np.ndarray, contexts: np.ndarray, seed: int) -> np.ndarray:
    """CartPole-v1 returns with (masscart, length) set per episode (docs/algorithms.md#sec-3.2),
    Python loop."""
    import gymnasium as gym

    env = gym.make("CartPole-v1")
    base = env.unwrapped
    returns = np.zeros(len(thetas))
    for i, (theta, (masscart, length)) in enumerate(zip(thetas, contexts, strict=True)):
        base.masscart, base.length = masscart, length
        base.total_mass = base.masspole + base.masscart
        base.polemass_length = base.masspole * base.length
        observation, _ = env.reset(seed=seed + i)
        done = False
        while not done:
            observation, reward, terminated, truncated, _ = env.step(int(theta @ observation > 0))
            returns[i] += reward
            done = terminated or truncated
    env.close()
    return returns


def batch(name: str, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
    """n thetas from the task's initial distribution and n contexts, or None if unavailable."""
    try:
        task = npss.make_task(name)
    except (ImportError, AttributeError, ValueError):
        return None
    rng = np.random.default_rng(seed)
    thetas = task.init_mean + task.init_std * rng.standard_normal((n, task.param_dim))
    return thetas, task.sample_contexts(n, rng)



def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--naive-repeats", type=int, default=3)
    args = parser.parse_args()

    hole, cart, quad = batch("hole", 600), batch("cartpole", 60), batch("quadratic", 600)
    rows: list[tuple[str, int, Callable[[], object] | None, int]] = []
    hole_task = npss.make_task("hole")
    rows.append(("hole (npss)", 600, lambda: hole_task.evaluate(*hole), args.repeats))
    rows.append(("hole, naive 100-point numpy", 600, lambda: naive_hole_returns(*hole),
                 args.naive_repeats))
    if cart is None:
        rows.append(("cartpole (npss)", 60, None, 0))
    else:
        cart_task = npss.make_task("cartpole")
        rows.append(("cartpole (npss)", 60,
                     lambda: cart_task.evaluate(*cart, np.random.default_rng(0)), args.repeats))
    gym_batch = cart if cart is not None else (np.random.default_rng(0).normal(size=(60, 4)),
                                               np.tile([1.0, 0.5], (60, 1)))
    rows.append(("cartpole, gymnasium env loop", 60, lambda: gym_cartpole_returns(*gym_batch, 0),
                 max(1, args.repeats // 4)))
    quad_task = npss.make_task("quadratic")
    rows.append(("quadratic (npss)", 600, lambda: quad_task.evaluate(*quad), args.repeats))

    print(f"{'rollout':32s} {'episodes':>8s} {'repeats':>7s} {'median [s]':>11s} {'min [s]':>9s}")
    for label, episodes, run, repeats in rows:
        if run is None:
            print(f"{label:32s} {episodes:8d} {'':>7s} {'not available':>21s}")
            continue
        median, best = timed(run, repeats)
        print(f"{label:32s} {episodes:8d} {repeats:7d} {median:11.4f} {best:9.4f}")
    gap = np.abs(naive_hole_returns(*hole) - hole_task.evaluate(*hole)).max()
    print(f"max |npss - naive| hole return over the 600 episodes: {gap:.2e}")


if __name__ == "__main__":
    main()
