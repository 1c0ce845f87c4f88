"""The float32 screen of the hole-reaching collisions (``npss.tasks.hole_screen``): bit for bit
the collisions, returns and details of the exact tests on the whole trajectories, also at near
misses and nearly collinear arms, and float32 joints well within the screen's margin."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import npss
from npss.tasks.hole_collision import forward_kinematics, self_collisions, wall_collisions
from npss.tasks.hole_screen import (
    MARGIN_PER_METRE,
    first_collisions,
    float32_joints,
    position_margin,
    tip_positions,
)

TASK = npss.make_task("hole")
CFG = TASK.config
LENGTHS = np.asarray(CFG.link_lengths, dtype=np.float64)


def exact_collisions(q: np.ndarray, left, right, depth, lengths=LENGTHS) -> np.ndarray:
    """The unscreened tests on the whole array (the task's computation before the screen)."""
    vectors, joints = forward_kinematics(q, lengths)
    wall = wall_collisions(joints[:, :-1], vectors, left, right, depth, CFG.points_per_link)
    return wall.any(axis=0) | self_collisions(q, joints)


def first_of(collisions: np.ndarray) -> np.ndarray:
    """The first colliding step of each row of (n, T) collisions, T if none."""
    return np.where(collisions.any(axis=1), np.argmax(collisions, axis=1), collisions.shape[1])


def joint_angles(thetas: np.ndarray) -> np.ndarray:
    """q (J, n, T) of the task's episodes, as ``HoleReaching._simulate`` integrates them."""
    u = TASK.joint_velocities(thetas)
    start = np.broadcast_to(np.asarray(CFG.start_q)[:, None, None], (u.shape[0], u.shape[1], 1))
    return np.cumsum(np.concatenate([start, CFG.dt * u], axis=2), axis=2)[:, :, 1:]


def holes(contexts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    width, centre, depth = (c[:, None] for c in contexts.T)
    return centre - width / 2, centre + width / 2, depth


@pytest.mark.parametrize("scale", [0.3, 1.0, 3.0, 8.0])
def test_screened_collisions_equal_the_exact_tests(scale: float) -> None:
    rng = np.random.default_rng(int(scale * 10))
    thetas = TASK.init_mean + scale * TASK.init_std * rng.standard_normal((200, TASK.param_dim))
    contexts = TASK.sample_contexts(200, rng)
    q = joint_angles(thetas)
    edges = holes(contexts)
    expected = exact_collisions(q, *edges)
    assert not expected.all() and (expected.any() or scale < 1)  # both outcomes occur
    got = first_collisions(q, LENGTHS, *edges, CFG.points_per_link)
    np.testing.assert_array_equal(got, first_of(expected))


@pytest.mark.parametrize("lengths", [[1.0] * 5, [2.0, 0.5, 1.5, 0.7, 1.3], [3.0] * 8])
def test_float32_joints_stay_within_a_tenth_of_the_margin(lengths: list[float]) -> None:
    rng = np.random.default_rng(1)
    q = rng.uniform(-np.pi, np.pi, (len(lengths), 4000))
    _, joints = forward_kinematics(q, np.asarray(lengths))
    assert position_margin(lengths) >= MARGIN_PER_METRE * sum(lengths)
    assert np.abs(float32_joints(q, np.asarray(lengths)) - joints).max() < (
        position_margin(lengths) / 10)


def test_nearly_collinear_arms_and_grazing_links_go_to_the_exact_tests() -> None:
    """A straight arm (every orientation 0), bends of 1e-12 rad (where fancy-gym's 1e-12
    threshold can report a crossing), and arms whose tip grazes the ground or the floor."""
    straight = np.zeros((5, 1))
    straight[0] = np.pi / 2
    bends = straight + np.array([0, 1, -1, 1, -1])[:, None] * np.logspace(-14, -9, 12)
    tip = np.zeros((5, 200))
    tip[0] = np.linspace(-0.2, 0.2, 200) - np.pi / 2 + 0.0  # the arm pointing down at the base
    rng = np.random.default_rng(2)
    grazing = np.concatenate([rng.uniform(-np.pi, np.pi, (5, 2000)), tip], axis=1)
    for q in (straight, bends, grazing):
        m = q.shape[1]
        left, right, depth = (np.full((m, 1), v) for v in (0.9, 1.1, 1.0))
        expected = exact_collisions(q[:, :, None], left, right, depth)
        got = first_collisions(q[:, :, None], LENGTHS, left, right, depth,
                               CFG.points_per_link)
        np.testing.assert_array_equal(got, first_of(expected))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), spread=st.floats(0.01, np.pi),
       width=st.floats(0.05, 0.6), centre=st.floats(0.3, 3.0), depth=st.floats(0.2, 2.0))
def test_random_configurations_collide_as_in_the_exact_tests(
    seed: int, spread: float, width: float, centre: float, depth: float
) -> None:
    rng = np.random.default_rng(seed)
    q = np.asarray(CFG.start_q)[:, None] + rng.uniform(-spread, spread, (5, 300))
    edges = tuple(np.full((300, 1), v) for v in (centre - width / 2, centre + width / 2, depth))
    expected = exact_collisions(q[:, :, None], *edges)
    got = first_collisions(q[:, :, None], LENGTHS, *edges, CFG.points_per_link)
    np.testing.assert_array_equal(got, first_of(expected))


def test_rollouts_equal_the_unscreened_episodes_bit_for_bit() -> None:
    rng = np.random.default_rng(3)
    thetas = TASK.init_mean + 2.0 * TASK.init_std * rng.standard_normal((300, TASK.param_dim))
    contexts = TASK.sample_contexts(300, rng)
    episodes = TASK.rollout(thetas, contexts, rng)
    q = joint_angles(thetas)
    collisions = exact_collisions(q, *holes(contexts))
    collided = collisions.any(axis=1)
    last = np.where(collided, np.argmax(collisions, axis=1), q.shape[2] - 1)
    _, joints = forward_kinematics(q, LENGTHS)
    final = joints[:, -1, np.arange(300), last].T
    np.testing.assert_array_equal(episodes.details["collided"], collided)
    np.testing.assert_array_equal(episodes.details["steps"], last + 1)
    np.testing.assert_array_equal(np.stack([episodes.details["final_x"],
                                            episodes.details["final_y"]], axis=1), final)
    np.testing.assert_array_equal(tip_positions(q[:, np.arange(300), last], LENGTHS), final)
    target = np.stack([contexts[:, 1], -contexts[:, 2]], axis=1)
    np.testing.assert_array_equal(episodes.details["distance"],
                                  np.linalg.norm(final - target, axis=1))


def test_the_screen_also_holds_for_other_link_lengths() -> None:
    task = npss.make_task("hole", link_lengths=[2.0, 0.5, 1.5, 0.7, 1.3])
    cfg = task.config
    assert cfg.link_lengths != CFG.link_lengths
    lengths = np.asarray(cfg.link_lengths, dtype=np.float64)
    rng = np.random.default_rng(4)
    q = np.asarray(cfg.start_q)[:, None, None] + rng.uniform(-1.5, 1.5, (5, 400, 1))
    edges = tuple(np.full((400, 1), v) for v in (1.0, 1.4, 1.2))
    expected = first_of(exact_collisions(q, *edges, lengths=lengths))
    np.testing.assert_array_equal(first_collisions(q, lengths, *edges, cfg.points_per_link),
                                  expected)


def test_long_trajectories_with_many_near_misses_find_the_first_collision() -> None:
    """Episodes that graze the ground for many steps before (or without) colliding: the exact
    tests run in several blocks of ``EXACT_BLOCK`` steps and still find the first collision."""
    from npss.tasks.hole_screen import EXACT_BLOCK

    steps = 5 * EXACT_BLOCK
    q = np.zeros((5, 30, steps))
    q[0] = -1e-6 * np.arange(30)[:, None] / 30  # the arm flat on the ground, tilting down
    q[0, :, -3:] -= 1e-3  # then into the ground in the last steps
    edges = tuple(np.full((30, 1), v) for v in (2.0, 2.2, 1.0))
    expected = first_of(exact_collisions(q, *edges))
    np.testing.assert_array_equal(first_collisions(q, LENGTHS, *edges, CFG.points_per_link),
                                  expected)


def test_links_that_enter_the_hole_near_an_edge_are_cleared_only_when_free() -> None:
    """Two-link arms whose second link dives into the hole across y = 0 within 1e-12 to 1e-2 m
    of an edge: wherever the screen clears a link, the exact 100-point test finds it free, and
    far from the edges the screen does clear (it is not merely sending everything on)."""
    from npss.tasks.hole_screen import walls_certainly_free

    rng = np.random.default_rng(7)
    m, left, right, depth = 4000, 1.0, 1.3, 0.8
    offset = rng.choice([-1.0, 1.0], m) * np.logspace(-12, -2, m)
    cross = np.where(rng.random(m) < 0.5, left, right) + offset  # where the link meets y = 0
    slope = rng.uniform(0.2, 3.0, m) * rng.choice([-1.0, 1.0], m)
    above = np.stack([cross - 0.3 / slope, np.full(m, 0.3)])  # joint 1, 0.3 m above the ground
    below = np.stack([cross + 0.2 / slope, np.full(m, -0.2)])  # joint 2, 0.2 m below it
    joints = np.stack([np.zeros((2, m)), above, below], axis=1)[:, :, :, None]  # (2, 3, m, 1)
    edges = tuple(np.full((m, 1), v) for v in (left, right, depth))
    cleared = walls_certainly_free(joints.astype(np.float32), *edges, position_margin([1.0] * 5))
    vectors = joints[:, 1:] - joints[:, :-1]
    exact = wall_collisions(joints[:, :-1], vectors, *edges, CFG.points_per_link).any(axis=0)
    assert not (cleared & exact).any()
    inside = (cross > left + 1e-3) & (cross < right - 1e-3)
    inside &= (below[0] > left + 1e-3) & (below[0] < right - 1e-3)  # and so is joint 2
    assert inside.sum() > 50 and cleared[inside[:, None]].all()
