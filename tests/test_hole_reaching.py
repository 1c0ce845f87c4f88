"""Tests of the hole-reaching task HR-F (tasks/hole_reaching.py, docs/tasks.md#sec-2.1 to 2.9, 4).

References: the golden file (fancy-gym 0.3.0 oracle), the hand checks of docs/tasks.md#sec-2.9, and
a literal step-by-step rollout written below (a loop over steps following docs/tasks.md#sec-2.4 to
2.7, with the 100-point wall sampling and fancy-gym's ccw loop).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import npss
from conftest import golden_path
from npss.tasks.hole_reaching import HoleReaching, HoleReachingConfig

GOLDEN = json.loads(golden_path("hole_reaching.json").read_text())["rows"]
GOAL_INDICES = [5, 11, 17, 23, 29]


@pytest.fixture(scope="module")
def task() -> HoleReaching:
    return npss.make_task("hole")


@pytest.mark.parametrize("row", GOLDEN, ids=lambda r: f"{r['theta_name']}-{r['context']}")
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_golden_rows(task, row, dtype):
    thetas = np.asarray([row["theta"]], dtype=dtype).astype(np.float64)
    contexts = np.asarray([row["context"]])
    episodes = task.rollout(thetas, contexts)
    traj = task.simulate(thetas, contexts)
    assert episodes.returns[0] == pytest.approx(row["return"], abs=1e-5)
    assert episodes.details["steps"][0] == row["steps"] == traj.steps[0]
    assert bool(episodes.details["collided"][0]) is row["collided"]
    final = [episodes.details["final_x"][0], episodes.details["final_y"][0]]
    np.testing.assert_allclose(final, row["final_end_effector"], atol=1e-5, rtol=0)
    np.testing.assert_allclose(traj.step_rewards[0, :3], row["step_rewards_first3"], atol=1e-8)
    assert traj.step_rewards[0, row["steps"] - 1] == pytest.approx(row["last_step_reward"],
                                                                   abs=1e-5)
    assert np.all(traj.step_rewards[0, row["steps"]:] == 0)
    distance = np.hypot(final[0] - row["context"][1], final[1] + row["context"][2])
    assert episodes.details["distance"][0] == pytest.approx(distance, abs=1e-5)
    success = bool(distance < 0.005) and not row["collided"]
    assert bool(episodes.details["success"][0]) is success
    assert success is (row["theta_name"] == "cem_solution" and row["context"][1] == 2.0)


def test_hand_checks_of_spec_2_9(task, rng):
    contexts = task.sample_contexts(50, rng)
    stay = np.zeros((50, 30))
    stay[:, 5] = np.pi / 2
    width, centre, depth = contexts.T
    np.testing.assert_allclose(task.evaluate(stay, contexts), -(centre**2 + (5 + depth) ** 2),
                               rtol=1e-12)
    a0 = 25 * 6.25 * (0 - np.pi / 2)
    acc0 = (0.005 * a0 / 2) / 0.01
    first = task.simulate(np.zeros((1, 30)), contexts[:1]).step_rewards[0, 0]
    assert first == pytest.approx(-5e-8 * acc0**2, rel=1e-12)
    assert first == pytest.approx(-1.882e-4, abs=1e-7)


def reference_episode(theta, context):
    """One episode, step by step, written from docs/tasks.md#sec-2.4 to 2.7 (fancy-gym's loop)."""
    params = theta.reshape(5, 6)
    weights, goals = 500.0 * params[:, :5], params[:, 5]
    centres = np.exp(-2.5 * np.linspace(0, 2.0, 5) / 2.0)
    widths = 3.0 / np.diff(centres) ** 2
    widths = np.append(widths, widths[-1])
    width, x_c, depth = context
    left, right = x_c - width / 2, x_c + width / 2
    y, z = np.array([np.pi / 2, 0, 0, 0, 0]), np.zeros(5)
    q, velocity = y.copy(), np.zeros(5)
    total = 0.0
    for t in range(200):
        x = np.exp(-2.5 * (t * 0.01) / 2.0)
        psi = np.exp(-widths * (x - centres) ** 2 / 2)
        forcing = x * weights @ (psi / psi.sum())
        z = z + 0.005 * (25 * (6.25 * (goals - y) - z) + forcing)
        y = y + 0.005 * z
        action = np.clip(z / 2.0, -2 * np.pi, 2 * np.pi)
        acc = (action - velocity) / 0.01
        velocity = action
        q = q + 0.01 * velocity
        angles = np.cumsum(q)
        joints = [np.zeros(2)]
        for i in range(5):
            joints.append(joints[-1] + np.array([np.cos(angles[i]), np.sin(angles[i])]))
        collided = bool(np.any(q > np.pi) or np.any(q < -np.pi))
        collided = collided or self_collision_reference(joints)
        s = np.linspace(0, 1, 100)
        for i in range(5):
            px = joints[i][0] + s * np.cos(angles[i])
            py = joints[i][1] + s * np.sin(angles[i])
            collided = collided or bool(np.any(
                (px < left) & (py < 0) | (px > right) & (py < 0)
                | (px > left) & (px < right) & (py < -depth)))
        reward = -5e-8 * np.sum(acc**2)
        if t == 199 or collided:
            reward += -np.sum((joints[-1] - [x_c, -depth]) ** 2) - 100 * collided
        total += reward
        if collided:
            return total, t + 1, True, joints[-1]
    return total, 200, False, joints[-1]


def self_collision_reference(joints):
    def ccw(a, b, c):
        return (c[1] - a[1]) * (b[0] - a[0]) - (b[1] - a[1]) * (c[0] - a[0]) > 1e-12

    for i in range(5):
        for k in range(i + 2, 5):
            a, b, c, d = joints[i], joints[i + 1], joints[k], joints[k + 1]
            if ccw(a, c, d) != ccw(b, c, d) and ccw(a, b, c) != ccw(a, b, d):
                return True
    return False


def test_task_equals_the_step_by_step_reference(task):
    rng = np.random.default_rng(5)
    n = 48
    contexts = task.sample_contexts(n, rng)
    thetas = np.concatenate([
        task.init_mean + task.init_std * rng.normal(size=(16, 30)),   # mostly free
        0.05 * rng.normal(size=(16, 30)),                             # mostly ground contact
        rng.normal(size=(16, 30)),                                    # folding, joint limits
    ])
    episodes = task.rollout(thetas, contexts)
    expected = [reference_episode(thetas[i], contexts[i]) for i in range(n)]
    returns, steps, collided, final = (np.array(v) for v in zip(*expected, strict=True))
    np.testing.assert_array_equal(episodes.details["steps"], steps)
    np.testing.assert_array_equal(episodes.details["collided"], collided)
    np.testing.assert_allclose(episodes.returns, returns, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.stack([episodes.details["final_x"], episodes.details["final_y"]],
                                        axis=1), final, atol=1e-9)
    assert 0.2 < collided.mean() < 0.9 and len(set(steps)) > 10


def test_batched_chunked_and_single_evaluations_agree(task, rng):
    contexts = task.sample_contexts(37, rng)
    thetas = task.init_mean + 2 * task.init_std * rng.normal(size=(37, 30))
    batched = task.rollout(thetas, contexts)
    chunked = npss.make_task("hole", chunk_episodes=5).rollout(thetas, contexts, rng)
    single = [task.rollout(thetas[i : i + 1], contexts[i : i + 1]) for i in range(37)]
    np.testing.assert_array_equal(chunked.returns, batched.returns)
    np.testing.assert_array_equal([e.returns[0] for e in single], batched.returns)
    for key in task.detail_names:
        np.testing.assert_array_equal(chunked.details[key], batched.details[key])
    assert batched.details["collided"].any() and not batched.details["collided"].all()


def test_initial_distribution_layout_and_statistics(task):
    mean, std = task.init_mean, task.init_std
    np.testing.assert_array_equal(mean[GOAL_INDICES], [2.0, -0.7, -0.7, -1.1, -1.2])
    np.testing.assert_array_equal(np.delete(mean, GOAL_INDICES), 0.0)
    np.testing.assert_array_equal(std[GOAL_INDICES], 0.2)
    np.testing.assert_array_equal(np.delete(std, GOAL_INDICES), 0.05)
    rng = np.random.default_rng(0)
    contexts = task.sample_contexts(600, rng)
    episodes = task.rollout(mean + std * rng.normal(size=(600, 30)), contexts)
    # informative: few collisions, a wide spread of returns, far from the collision level
    assert 0.005 < episodes.details["collided"].mean() < 0.1
    assert -15 < episodes.returns.mean() < -3 and episodes.returns.std() > 5
    assert np.percentile(episodes.returns, 90) - np.percentile(episodes.returns, 10) > 4


def test_bad_inputs_and_options_raise_value_errors(task):
    good_thetas, good_contexts = np.zeros((2, 30)), np.array([[0.3, 2.0, 1.0]] * 2)
    with pytest.raises(ValueError, match=r"thetas must have shape \(n, 30\)"):
        task.evaluate(np.zeros((2, 29)), good_contexts)
    with pytest.raises(ValueError, match="NaN"):
        task.evaluate(np.full((2, 30), np.nan), good_contexts)
    with pytest.raises(ValueError, match="outside the box"):
        task.evaluate(good_thetas, np.array([[0.3, 2.0, 1.0], [0.5, 2.0, 1.0]]))
    with pytest.raises(ValueError, match="unexpected arguments"):
        task.rollout(good_thetas, good_contexts, None, render=True)
    with pytest.raises(ValueError, match="foo"):
        npss.make_task("hole", foo=1)
    bad = {"steps": 0, "dt": -0.01, "num_basis": 1, "points_per_link": 1.5, "tau": np.nan,
           "link_lengths": [1.0, 0.0, 1.0, 1.0, 1.0], "start_q": [0.0] * 4,
           "context_low": [0.4, 0.5, 0.5], "context_high": [0.1, 2.5, 1.5], "acc_cost": -1.0,
           "init_goals": [0.0] * 3, "init_goal_std": 0.0, "chunk_episodes": True,
           "weights_scale": np.inf}
    for key, value in bad.items():
        with pytest.raises(ValueError, match=f"task.{key}"):
            npss.make_task("hole", **{key: value})


def test_rng_is_unused_and_the_config_is_plain(task, rng):
    thetas, contexts = np.zeros((3, 30)), np.array([[0.3, 2.0, 1.0]] * 3)
    np.testing.assert_array_equal(task.evaluate(thetas, contexts, rng), task.evaluate(thetas,
                                                                                      contexts))
    config = HoleReachingConfig()
    assert config.context_low == [0.1, 0.5, 0.5] and config.context_high == [0.4, 2.5, 1.5]
    assert (config.collision_penalty, config.acc_cost, config.weights_scale) == (100, 5e-8, 500)
    assert config.max_vel == 2 * np.pi and config.points_per_link == 100
    assert task.detail_names == ("steps", "collided", "final_x", "final_y", "distance", "success")
