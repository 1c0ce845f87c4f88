"""Tests of the hole-reaching task HR-T (tasks/hole_toolbox.py, docs/tasks.md, section 2.11).

The toolbox task has no executable oracle (Matlab and a compiled mex), so the references are
hand computations: closed forms for motionless arms, a single link placed across the wall, the
clipped target, the tracking error of the PD controller (a matrix power), and a literal
step-by-step episode written below from the toolbox's code (its DMP mex loop, its tracking law,
its forward kinematics from +y, and its complex-number segment-polyline intersection).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from npss.tasks.hole_toolbox import (
    HoleReachingToolbox,
    HoleReachingToolboxConfig,
    floor_targets,
    polyline_collisions,
    track,
)

GOAL_INDICES = [5, 11, 17, 23, 29]
N, DT = 100, 0.03


@pytest.fixture(scope="module")
def task() -> HoleReachingToolbox:
    return HoleReachingToolbox()


def make(**changes) -> HoleReachingToolbox:
    return HoleReachingToolbox(HoleReachingToolboxConfig(**changes))


def motionless(goals) -> np.ndarray:
    """Thetas (1, 6 J) whose goals equal the start and whose weights are 0: the arm never moves."""
    theta = np.zeros((len(goals), 6))
    theta[:, 5] = goals
    return theta.reshape(1, -1)


def one_link(length: float, angle: float) -> HoleReachingToolbox:
    """A one-link arm of the given length resting at ``angle`` (from +y, clockwise)."""
    return make(link_lengths=[length], start_q=[angle], init_goals=[angle])


# -- hand-computed episodes -----------------------------------------------------------------------
@pytest.mark.parametrize("hole_width", ["full", "radius"])
def test_motionless_arm_in_closed_form(hole_width, rng):
    """Straight up (q = 0 = goal, W = 0): u = 0, no collision, the tip at (0, 5) scored against
    the left end of the hole floor: R = -1e5 ((x_c - r)^2 + (5 + d)^2)."""
    task = make(hole_width=hole_width)
    contexts = task.sample_contexts(40, rng)
    width, centre, depth = contexts.T
    radius = width / 2 if hole_width == "full" else width
    thetas = np.zeros((40, 30))
    episodes = task.rollout(thetas, contexts)
    np.testing.assert_allclose(episodes.returns, -1e5 * ((centre - radius) ** 2 + (5 + depth) ** 2),
                               rtol=1e-12)
    assert not episodes.details["collided"].any() and not episodes.details["success"].any()
    np.testing.assert_array_equal(episodes.details["steps"], 100)
    np.testing.assert_allclose(episodes.details["final_x"], 0.0, atol=1e-12)
    np.testing.assert_allclose(episodes.details["final_y"], 5.0, rtol=1e-15)
    np.testing.assert_allclose(episodes.details["distance"],
                               np.hypot(centre - radius, 5 + depth), rtol=1e-12)
    traj = task.simulate(thetas, contexts)
    np.testing.assert_array_equal(traj.q, 0.0)
    np.testing.assert_array_equal(traj.actions, 0.0)
    # any resting pose: its own kinematics, x = sum sin(phi), y = sum cos(phi)
    pose = np.array([0.4, 0.3, -0.2, 0.5, 0.1])
    rest = make(start_q=pose.tolist(), hole_width=hole_width)
    phi = np.cumsum(pose)
    tip = np.array([np.sin(phi).sum(), np.cos(phi).sum()])
    episode = rest.rollout(motionless(pose), contexts[:1])
    target_x = np.clip(tip[0], centre[0] - radius[0], centre[0] + radius[0])
    assert episode.returns[0] == pytest.approx(
        -1e5 * ((tip[0] - target_x) ** 2 + (tip[1] + depth[0]) ** 2), rel=1e-12)


def test_single_link_crossing_the_wall():
    """One link from the base, 0.5 % below horizontal, meets the ground line y = -0.01 at
    x = 2.0, inside the opening [1.8, 2.2) of the hole (x_c = 2, w = 0.4, d = 0.5). At length 2.1
    it ends inside the hole (no collision); at length 3 it leaves through the right wall at
    y = -0.011 and collides at all 100 steps; lowered to cross the ground line at x = 1.0 it
    lies on the left ground."""
    context = np.array([[0.4, 2.0, 0.5]])
    beta = np.arctan(0.01 / 2.0)
    for length, angle, collides in [(2.1, np.pi / 2 + beta, False), (3.0, np.pi / 2 + beta, True),
                                    (2.1, np.pi / 2 + np.arctan(0.01), True)]:
        task = one_link(length, angle)
        tip = length * np.array([np.sin(angle), np.cos(angle)])
        target = np.array([np.clip(tip[0], 1.8, 2.2), -0.5])
        expected = -1e5 * 100 * collides - 1e5 * np.sum((tip - target) ** 2)
        episode = task.rollout(motionless([angle]), context)
        assert bool(episode.details["collided"][0]) is collides
        assert episode.returns[0] == pytest.approx(expected, rel=1e-10)
        assert task.simulate(motionless([angle]), context).step_collisions.sum() == 100 * collides


def test_polyline_collisions_by_hand():
    """Hand-placed links against the hole x in [1.8, 2.2], depth 0.5 (ground line y = -0.01,
    floor y = -0.51). Links are half-open (the end point is not part of the link), and so is each
    polyline segment, P + t D with t in [0, 1)."""
    cases = [  # (start, end, collides)
        ((2.0, -0.3), (1.7, -0.3), True),     # leaves through the left wall
        ((2.0, -0.3), (2.3, -0.3), True),     # leaves through the right wall
        ((2.0, -0.3), (1.9, -0.3), False),    # stays inside the hole
        ((2.0, -0.3), (2.0, -0.6), True),     # pierces the floor
        ((2.0, -0.3), (2.0, -0.51), False),   # ends on the floor: s = 1 is not part of the link
        ((2.0, -0.51), (2.0, -0.3), True),    # starts on the floor: s = 0 is
        ((2.0, -0.3), (1.8, -0.3), False),    # ends on the left wall
        ((1.8, -0.3), (2.0, -0.3), True),     # starts on the left wall
        ((1.0, 0.5), (1.0, -0.5), True),      # through the left ground
        ((3.0, 0.5), (3.0, -0.5), True),      # through the right ground
        ((2.0, 0.5), (2.0, -0.3), False),     # into the hole through its opening
        ((2.0, -0.005), (2.5, -0.005), False),  # between the ground line and y = 0
        ((0.0, -0.01), (1.0, -0.01), False),  # on the ground line, parallel to it
        ((-12.0, 0.5), (-12.0, -0.5), False),  # beyond the left end of the ground
        ((1.5, -0.3), (2.5, -0.3), True),     # under the ground, across both walls
        ((1.8, 0.5), (1.8, -0.3), False),     # along the left wall (parallel to it), from above
        ((1.7, 0.1), (1.9, -0.3), True),      # across the left ground and the left wall
        ((1.7, 0.3), (1.9, -0.1), False),     # into the opening at x = 1.855, inside the hole
    ]
    starts = np.array([c[0] for c in cases]).T
    vectors = np.array([c[1] for c in cases]).T - starts
    hit = polyline_collisions(starts, vectors, 1.8, 2.2, 0.5, 0.01, 10.0)
    np.testing.assert_array_equal(hit, [c[2] for c in cases])
    # the same links as a (2, 18, 1) batch with per-row holes broadcast
    hit2 = polyline_collisions(starts[:, :, None], vectors[:, :, None], np.full((18, 1), 1.8),
                               np.full((18, 1), 2.2), np.full((18, 1), 0.5), 0.01, 10.0)
    np.testing.assert_array_equal(hit2[:, 0], hit)


def test_clipped_target_on_the_floor_segment():
    """A link of length 2 resting horizontally (tip (2, 0), no collision) is scored against the
    nearest point of the floor segment: the tip's own x inside the hole, else the nearer edge."""
    task = one_link(2.0, np.pi / 2)
    contexts = np.array([[0.4, 2.0, 0.5], [0.2, 1.0, 1.5], [0.4, 2.5, 1.0], [0.1, 2.0, 0.7],
                         [0.1, 1.96, 0.7]])
    targets = np.array([[2.0, -0.5], [1.1, -1.5], [2.3, -1.0], [2.0, -0.7], [2.0, -0.7]])
    episodes = task.rollout(motionless([np.pi / 2]).repeat(5, axis=0), contexts)
    distance = np.hypot(2.0 - targets[:, 0], targets[:, 1])
    np.testing.assert_allclose(episodes.details["distance"], distance, rtol=1e-12)
    np.testing.assert_allclose(episodes.returns, -1e5 * distance**2, rtol=1e-12)
    assert not episodes.details["collided"].any()
    tips = np.array([[0.0, 1.9, 2.0, 2.5], [5.0, -0.2, 0.0, -3.0]])
    np.testing.assert_allclose(floor_targets(tips, 2.0, 0.2, 1.0),
                               [[1.8, 1.9, 2.0, 2.2], [-1.0, -1.0, -1.0, -1.0]])
    # "radius": the context width is the half-width
    radius = make(link_lengths=[2.0], start_q=[np.pi / 2], init_goals=[np.pi / 2],
                  hole_width="radius")
    far = radius.rollout(motionless([np.pi / 2]), np.array([[0.2, 1.0, 1.5]]))
    assert far.details["distance"][0] == pytest.approx(np.hypot(0.8, 1.5), rel=1e-12)


def test_pd_tracking_of_known_trajectories():
    """The tracking law u = 100 (Y - q) + 20 (Yd - qd) + Ydd on q <- q + dt qd + u dt^2 / 2,
    qd <- qd + dt u, checked on references with known outcomes."""
    config = HoleReachingToolboxConfig()
    # 1. a uniformly accelerated reference is followed exactly by its feed-forward
    times = DT * np.arange(N)
    a = np.array([3.0, -50.0])
    states, actions = track(0.5 * a * times[:, None] ** 2, a * times[:, None],
                            np.broadcast_to(a, (N, 2)), np.zeros(2), config)
    np.testing.assert_allclose(states, 0.5 * a * (DT * np.arange(N + 1))[:, None] ** 2,
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(actions, np.broadcast_to(a, (N, 2)), rtol=1e-9)
    # 2. a constant reference c from rest at 0: the error e = (q - c, qd) evolves by a fixed
    # matrix, e_{k+1} = M e_k, and u_k = -(100, 20) . e_k
    c = 0.8
    m = np.array([[1 - 0.5 * DT**2 * 100, DT - 0.5 * DT**2 * 20], [-DT * 100, 1 - DT * 20]])
    errors = np.array([np.linalg.matrix_power(m, k) @ [-c, 0.0] for k in range(N + 1)])
    states, actions = track(np.full((N, 1), c), np.zeros((N, 1)), np.zeros((N, 1)),
                            np.zeros(1), config)
    np.testing.assert_allclose(states[:, 0], c + errors[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(actions[:, 0], -errors[:-1] @ [100.0, 20.0], rtol=0, atol=1e-9)
    assert abs(states[-1, 0] - c) < 1e-6  # converged: the closed loop is stable at dt = 0.03
    # 3. the action limit: a feed-forward of 300 is applied as 200
    steps = np.zeros((N, 1))
    push = np.full((N, 1), 300.0)
    for clip, applied, costed in [("both", 200.0, 200.0), ("dynamics", 200.0, 300.0),
                                  ("none", 300.0, 300.0)]:
        cfg = dataclasses.replace(config, action_clip=clip)
        states, actions = track(steps, steps, push, np.zeros(1), cfg)
        assert states[1, 0] == pytest.approx(0.5 * applied * DT**2, rel=1e-15)
        assert actions[0, 0] == costed


def toolbox_dmp(theta, start, tau=1.0):
    """The toolbox DMP, written from DMPPhaseGenerator, DMPBasisGenerator,
    DynamicMovementPrimitives.getReferenceTrajectory and the mex loop: (Y, Yd, Ydd), (N, J)."""
    joints = len(start)
    params = theta.reshape(joints, 6)
    weights, goals = params[:, :5], params[:, 5]
    alpha_phase = 2 / (N * DT * tau)
    phase = np.exp(-alpha_phase * np.arange(1, N + 1) * DT * tau)
    centres = np.exp(-alpha_phase * np.linspace(DT, DT * N, 5) * tau)
    gaps = np.append(centres[1:] - centres[:-1], centres[-1] - centres[-2])
    bandwidth = 3 / gaps**2
    basis = np.exp((phase[:, None] - centres) ** 2 * -bandwidth / 2)
    basis = basis * phase[:, None] / basis.sum(axis=1, keepdims=True)
    forcing = basis @ weights.T  # (N, J)
    y, yd = np.zeros((N, joints)), np.zeros((N, joints))
    y[0] = start
    for i in range(1, N):
        for j in range(joints):
            f = forcing[i - 1, j] if i < N else 0.0
            ydd = (25 * (25 / 4 * (goals[j] - y[i - 1, j]) + (0 - yd[i - 1, j]) / tau) + f) * tau**2
            yd[i, j] = yd[i - 1, j] + DT * ydd
            y[i, j] = y[i - 1, j] + DT * yd[i, j]
    ydd = np.vstack([np.diff(yd, axis=0) / DT, np.zeros(joints)])
    return y, yd, ydd


@pytest.mark.parametrize("tau", [1.0, 1.3])
def test_dmp_against_the_step_by_step_toolbox_loop(tau):
    task = make(tau=tau, start_q=[0.1, -0.2, 0.0, 0.3, 0.0])
    rng = np.random.default_rng(3)
    spread = np.array([1.0, 1.0, 1.0, 5.0, 5.0, 5.0])[:, None]  # the last three clip at +-200
    thetas = task.init_mean + spread * task.init_std * rng.normal(size=(6, 30))
    refs = task.references(thetas)  # each (N, J, n)
    for i, theta in enumerate(thetas):
        expected = toolbox_dmp(theta, np.array(task.config.start_q), tau)
        for got, want in zip(refs, expected, strict=True):
            np.testing.assert_allclose(got[:, :, i], want, rtol=1e-10, atol=1e-8)
    # with W = 0 the reference converges to the goal (critically damped, omega = 12.5 / s)
    still = task.references(motionless([1.0, -0.5, 0.2, 0.0, 0.7]))[0][:, :, 0]
    np.testing.assert_allclose(still[-1], [1.0, -0.5, 0.2, 0.0, 0.7], atol=1e-8)


def segment_meets_polyline(seg, pline):
    """The toolbox's PolylineIntersectSegment (complex numbers), literally: any intersection."""
    p1, d1 = seg[0], seg[1] - seg[0]
    p2, d2 = pline[:-1], np.diff(pline)
    ns1, ns2 = 1j * d1, 1j * d2
    ds = p2 - p1

    def zdot(z1, z2):
        return np.real(z1 * np.conj(z2))

    with np.errstate(divide="ignore", invalid="ignore"):
        s = zdot(ds, ns2) / zdot(d1, ns2)
        t = -zdot(ds, ns1) / zdot(d2, ns1)
    return bool(np.any((s >= 0) & (s < 1) & (t >= 0) & (t < 1)))


def reference_episode(theta, context):
    """One HR-T episode step by step: toolbox DMP, tracking, LinearSystem, reward per step on the
    state the action is applied to, via point at step 100, actions clipped at +-200."""
    y, yd, ydd = toolbox_dmp(theta, np.zeros(5))
    width, centre, depth = context
    left, right = centre - width / 2, centre + width / 2
    point2, point5 = complex(left, -0.01), complex(right, -0.01)
    ground = np.array([point2 - 10, point2, point2 - depth * 1j, point5 - depth * 1j, point5,
                       point5 + 10])
    q, qd = np.zeros(5), np.zeros(5)
    total, collided_steps, tip = 0.0, 0, None
    for k in range(N):
        phi = np.cumsum(q)
        arm = np.concatenate([[0], np.cumsum(np.sin(phi) + 1j * np.cos(phi))])
        collided = any(segment_meets_polyline(arm[i : i + 2], ground) for i in range(5))
        u = 100 * (y[k] - q) + 20 * (yd[k] - qd) + 1 * ydd[k]
        u = np.minimum(np.maximum(u, -200), 200)
        reward = -10 * np.sum(u**2) - 1e5 * collided
        if k + 1 == 100:
            tip = arm[-1]
            target = complex(np.clip(tip.real, left, right), -depth)
            reward += -1e5 * abs(tip - target) ** 2
        total += reward
        collided_steps += collided
        q, qd = q + DT * qd + u / 2 * DT**2, qd + DT * u
    return total, collided_steps, tip


def test_task_equals_the_step_by_step_reference(task):
    rng = np.random.default_rng(5)
    n = 24
    contexts = task.sample_contexts(n, rng)
    thetas = np.concatenate([
        task.init_mean + task.init_std * rng.normal(size=(12, 30)),      # mostly free
        task.init_mean + 3 * task.init_std * rng.normal(size=(12, 30)),  # often colliding
    ])
    traj = task.simulate(thetas, contexts)
    episodes = task.rollout(thetas, contexts)
    expected = [reference_episode(thetas[i], contexts[i]) for i in range(n)]
    returns, counts, tips = (np.array(v) for v in zip(*expected, strict=True))
    np.testing.assert_array_equal(traj.step_collisions.sum(axis=1), counts)
    np.testing.assert_array_equal(episodes.details["collided"], counts > 0)
    np.testing.assert_allclose(episodes.returns, returns, rtol=1e-9)
    np.testing.assert_allclose(episodes.details["final_x"], tips.real, atol=1e-9)
    np.testing.assert_allclose(episodes.details["final_y"], tips.imag, atol=1e-9)
    assert 0 < np.count_nonzero(counts) < n and len(set(counts)) > 3


def test_collision_penalty_counted_per_step():
    """A single unit link swings from straight up towards 0.9 pi (down, to the right); the hole
    (x_c = 2.5, w = 0.1) is beyond its reach, so a state collides exactly when the link's tip is
    below the ground line, cos(phi) < -0.01, and each such step costs 1e5."""
    task = make(link_lengths=[1.0], start_q=[0.0], init_goals=[0.0])
    theta, context = motionless([0.9 * np.pi]), np.array([[0.1, 2.5, 1.0]])
    traj = task.simulate(theta, context)
    angles = traj.q[0, 0, :N]  # the states s_1..s_100 the rewards see
    below = np.cos(angles) < -0.01
    np.testing.assert_array_equal(traj.step_collisions[0], below)
    count = int(below.sum())
    assert 40 < count < 100  # the first steps are above the ground, the rest below
    tip = np.array([np.sin(angles[-1]), np.cos(angles[-1])])
    distance2 = (tip[0] - 2.45) ** 2 + (tip[1] + 1.0) ** 2
    action = 10 * np.sum(traj.actions**2)
    episode = task.rollout(theta, context)
    assert episode.returns[0] == pytest.approx(-1e5 * count - 1e5 * distance2 - action, rel=1e-12)
    assert traj.collision_cost[0] == 1e5 * count
    # no termination: the same motion scored after the action (reward_state "next") sees
    # s_2..s_101, one state later
    later = make(link_lengths=[1.0], start_q=[0.0], init_goals=[0.0], reward_state="next")
    shifted = later.simulate(theta, context)
    np.testing.assert_array_equal(shifted.step_collisions[0], np.cos(traj.q[0, 0, 1:]) < -0.01)
    assert shifted.tip[0] == pytest.approx([np.sin(traj.q[0, 0, N]), np.cos(traj.q[0, 0, N])])


# -- interface ----------------------------------------------------------------------------------
def test_details_seeds_and_chunks(task, rng):
    contexts = task.sample_contexts(37, rng)
    thetas = task.init_mean + 2 * task.init_std * rng.normal(size=(37, 30))
    batched = task.rollout(thetas, contexts)
    assert task.detail_names == ("steps", "collided", "final_x", "final_y", "distance", "success")
    assert sorted(batched.details) == sorted(task.detail_names)
    for key, value in batched.details.items():
        assert value.shape == (37,), key
    assert batched.details["collided"].dtype == bool and batched.details["success"].dtype == bool
    np.testing.assert_array_equal(batched.details["steps"], 100)
    # deterministic: the rng is unused, every call gives the same numbers
    again = task.rollout(thetas, contexts, np.random.default_rng(123))
    np.testing.assert_array_equal(again.returns, batched.returns)
    chunked = make(chunk_episodes=5).rollout(thetas, contexts, rng)
    single = [task.rollout(thetas[i : i + 1], contexts[i : i + 1]) for i in range(37)]
    np.testing.assert_array_equal(chunked.returns, batched.returns)
    np.testing.assert_array_equal([e.returns[0] for e in single], batched.returns)
    for key in task.detail_names:
        np.testing.assert_array_equal(chunked.details[key], batched.details[key])
    assert batched.details["collided"].any() and not batched.details["collided"].all()
    empty = task.rollout(np.zeros((0, 30)), np.zeros((0, 3)))
    assert empty.returns.shape == (0,)


def test_initial_distribution_layout_and_statistics(task):
    mean, std = task.init_mean, task.init_std
    goals = np.array([np.pi / 2 - 2.0, 0.7, 0.7, 1.1, 1.2])
    np.testing.assert_allclose(mean[GOAL_INDICES], goals)
    np.testing.assert_array_equal(np.delete(mean, GOAL_INDICES), 0.0)
    np.testing.assert_array_equal(std[GOAL_INDICES], 0.2)
    np.testing.assert_array_equal(np.delete(std, GOAL_INDICES), 20.0)
    # the mean arm: collision-free, its tip held at (1.43, 0.97) above the holes
    phi = np.cumsum(goals)
    traj = task.simulate(mean[None], np.array([[0.3, 2.0, 1.0]]))
    np.testing.assert_allclose(traj.tip[0], [np.sin(phi).sum(), np.cos(phi).sum()], atol=1e-8)
    np.testing.assert_allclose(traj.tip[0], [1.4254, 0.9664], atol=1e-4)
    assert not traj.step_collisions.any()
    rng = np.random.default_rng(0)
    contexts = task.sample_contexts(600, rng)
    episodes = task.rollout(mean + std * rng.normal(size=(600, 30)), contexts)
    # few collisions, the tip about 2 m from the target, no success yet
    assert 0.005 < episodes.details["collided"].mean() < 0.1
    assert 1.5 < episodes.details["distance"].mean() < 2.5
    assert not episodes.details["success"].any()
    spread = np.percentile(episodes.returns, 90) - np.percentile(episodes.returns, 10)
    assert spread > 1e5


def test_bad_inputs_and_options_raise_value_errors(task):
    good_thetas, good_contexts = np.zeros((2, 30)), np.array([[0.3, 2.0, 1.0]] * 2)
    with pytest.raises(ValueError, match=r"thetas must have shape \(n, 30\)"):
        task.evaluate(np.zeros((2, 29)), good_contexts)
    with pytest.raises(ValueError, match="outside the box"):
        task.evaluate(good_thetas, np.array([[0.3, 2.0, 1.0], [0.5, 2.0, 1.0]]))
    with pytest.raises(ValueError, match="unexpected arguments"):
        task.rollout(good_thetas, good_contexts, None, render=True)
    bad = {"steps": 1, "dt": -0.03, "num_basis": 1, "tau": np.nan, "max_action": np.inf,
           "link_lengths": [1.0, 0.0, 1.0, 1.0, 1.0], "start_q": [0.0] * 4,
           "context_low": [0.4, 0.5, 0.5], "context_high": [0.1, 2.5, 1.5], "action_cost": -1.0,
           "collision_penalty": np.inf, "distance_factor": np.nan, "p_gain": -1.0,
           "init_goals": [0.0] * 3, "init_weight_std": 0.0, "chunk_episodes": True,
           "via_point_step": 101, "action_clip": "sometimes", "reward_state": "previous",
           "hole_width": "diameter", "ground_extent": 0.0, "weights_scale": np.inf}
    for key, value in bad.items():
        with pytest.raises(ValueError, match=f"task.{key}"):
            HoleReachingToolboxConfig(**{key: value})


def test_config_defaults_are_the_toolbox_values():
    config = HoleReachingToolboxConfig()
    assert (config.dt, config.steps, config.alpha_z, config.tau) == (0.03, 100, 25.0, 1.0)
    assert (config.p_gain, config.d_gain, config.ff_gain) == (100.0, 20.0, 1.0)
    assert (config.collision_penalty, config.distance_factor, config.action_cost) == (1e5, 1e5, 10)
    assert (config.max_action, config.action_clip, config.via_point_step) == (200.0, "both", 100)
    assert (config.reward_state, config.hole_width, config.weights_scale) == ("current", "full",
                                                                              1.0)
    assert (config.ground_offset, config.ground_extent) == (0.01, 10.0)
    assert config.context_low == [0.1, 0.5, 0.5] and config.context_high == [0.4, 2.5, 1.5]
    assert config.start_q == [0.0] * 5 and config.link_lengths == [1.0] * 5
