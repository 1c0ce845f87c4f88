"""Tests of the hole-reaching kinematics and collisions (tasks/hole_collision.py,
docs/tasks.md#sec-2.2, 2.6).

References: a direct K-point sampling of every link (fancy-gym's ``check_wall_collision``
written out), fancy-gym's scalar ``ccw``/``intersect`` loop, and complex-number kinematics.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from npss.tasks.hole_collision import (
    forward_kinematics,
    link_intersections,
    predicate_range,
    self_collisions,
    wall_collisions,
)

K = 100


def sampled_wall(starts, vectors, left, right, depth, k=K):
    """The reference: sample s = linspace(0, 1, k), P = a + s v, strict conditions
    (docs/tasks.md#sec-2.6)."""
    s = np.linspace(0.0, 1.0, k)
    x = starts[0][..., None] + s * vectors[0][..., None]
    y = starts[1][..., None] + s * vectors[1][..., None]
    left, right, depth = (np.asarray(v)[..., None] for v in (left, right, depth))
    hit = (x < left) & (y < 0) | (x > right) & (y < 0) | (left < x) & (x < right) & (y < -depth)
    return hit.any(axis=-1)


def boundary_links(rng, n):
    """Random links, a large share of them built to touch the hole boundaries exactly."""
    s = np.linspace(0.0, 1.0, K)

    def mixed(low, high, nice):
        """Half uniform in [low, high], half exactly representable values."""
        return np.where(rng.random(n) < 0.5, rng.uniform(low, high, n), rng.choice(nice, n))

    centre, width = mixed(0.5, 2.5, [1.25, 2.0]), mixed(0.1, 0.4, [0.25, 0.375])
    left, right = centre - width / 2, centre + width / 2
    depth = mixed(0.5, 1.5, [0.5, 1.0])
    ax, ay = rng.uniform(-1, 4, n), rng.uniform(-2, 2, n)
    angle = rng.uniform(-np.pi, np.pi, n)
    vx, vy = np.cos(angle), np.sin(angle)
    # half of the links start inside the hole: only those reach the analytic interval test
    inside = rng.random(n) < 0.5
    ax = np.where(inside, rng.uniform(left, right), ax)
    ay = np.where(inside, rng.uniform(-depth, 0.0), ay)
    kind = rng.integers(0, 10, n)
    special_x = np.select([kind % 3 == 0, kind % 3 == 1], [left, right], ax)
    ax = np.where(kind < 3, special_x, ax)
    ay = np.where(kind == 3, 0.0, np.where(kind == 4, -depth, ay))
    vx = np.where(kind == 5, 0.0, vx)
    vy = np.where(kind == 6, 0.0, vy)
    # kinds 7-9: a grid point s_k lands (up to rounding) on x = L, x = R or y = -d
    k = rng.integers(1, K, n)
    target = np.select([kind == 7, kind == 8], [left, right], -depth)
    vx = np.where((kind == 7) | (kind == 8), (target - ax) / s[k], vx)
    vy = np.where(kind == 9, (target - ay) / s[k], vy)
    # nudge two thirds of the starts and vectors by one ulp, up or down
    nudge = rng.integers(-1, 2, (2, n))
    ax = np.where(nudge[0] == 0, ax, np.nextafter(ax, np.where(nudge[0] > 0, np.inf, -np.inf)))
    vy = np.where(nudge[1] == 0, vy, np.nextafter(vy, np.where(nudge[1] > 0, np.inf, -np.inf)))
    return np.stack([ax, ay]), np.stack([vx, vy]), left, right, depth


def test_analytic_wall_test_equals_sampling_on_boundary_links():
    rng = np.random.default_rng(0)
    starts, vectors, left, right, depth = boundary_links(rng, 200_000)
    expected = sampled_wall(starts, vectors, left, right, depth)
    np.testing.assert_array_equal(wall_collisions(starts, vectors, left, right, depth, K),
                                  expected)
    assert 0.2 < expected.mean() < 0.8


def test_links_in_the_strip_above_the_floor_are_free_whatever_their_margin():
    """Both end points in L < x < R, y > -d, some within rounding of an edge or the floor: the
    strip is convex, so no sampled point collides, on the shortcut (margin > STRIP_MARGIN) and on
    the range test (closer)."""
    rng = np.random.default_rng(3)
    n = 100_000
    left, right, depth = rng.uniform(0.5, 2.0, n), None, rng.uniform(0.5, 1.5, n)
    right = left + rng.uniform(0.1, 0.4, n)
    margin = 10.0 ** rng.uniform(-15, -3, (2, n))
    ends = []
    for k in range(2):
        x = rng.uniform(left, right)
        y = rng.uniform(-depth, 1.0)
        edge = rng.integers(0, 3, n)  # pull one coordinate to within the margin of an edge
        x = np.where(edge == 0, left + margin[k], np.where(edge == 1, right - margin[k], x))
        y = np.where(edge == 2, -depth + margin[k], y)
        ends.append(np.stack([x, y]))
    starts, vectors = ends[0], ends[1] - ends[0]
    expected = sampled_wall(starts, vectors, left, right, depth)
    np.testing.assert_array_equal(wall_collisions(starts, vectors, left, right, depth, K),
                                  expected)
    assert not expected.any()


def test_analytic_wall_test_keeps_the_batch_shape_and_other_point_counts():
    rng = np.random.default_rng(1)
    starts, vectors, left, right, depth = boundary_links(rng, 6 * 7 * 50)
    shape = (2, 6, 7, 50)
    starts, vectors = starts.reshape(shape), vectors.reshape(shape)
    left, right, depth = (v.reshape(shape[1:]) for v in (left, right, depth))
    for k in (2, 3, 17, 100):
        np.testing.assert_array_equal(wall_collisions(starts, vectors, left, right, depth, k),
                                      sampled_wall(starts, vectors, left, right, depth, k))


nice = st.sampled_from([0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 1.25, 2.0, 1e-300, -1e-300, 0.1])
coordinate = st.one_of(nice, st.floats(-4, 4, allow_subnormal=True))


@settings(max_examples=400, deadline=None)
@given(ax=coordinate, ay=coordinate, vx=coordinate, vy=coordinate,
       centre=st.sampled_from([1.25, 2.0, 0.5]), width=st.sampled_from([0.25, 0.5, 0.1]),
       depth=st.sampled_from([0.5, 1.0, 0.75]), k=st.integers(0, K - 1), snap=st.booleans())
def test_analytic_wall_test_equals_sampling_on_single_links(ax, ay, vx, vy, centre, width, depth,
                                                            k, snap):
    left, right = centre - width / 2, centre + width / 2
    if snap and k > 0:  # put grid point k on the left edge (exactly or within rounding)
        vx = (left - ax) / np.linspace(0, 1, K)[k]
    starts, vectors = np.array([[ax], [ay]]), np.array([[vx], [vy]])
    args = (np.array([left]), np.array([right]), np.array([depth]))
    np.testing.assert_array_equal(wall_collisions(starts, vectors, *args, K),
                                  sampled_wall(starts, vectors, *args))


def test_predicate_range_equals_counting_including_fallback_cases():
    s = np.linspace(0.0, 1.0, K)
    rng = np.random.default_rng(2)
    n = 20_000
    a = rng.choice([0.0, 0.3, -1.0], n)
    v = rng.choice([1.0, -1.0, 0.7, 0.0, 1e-310], n)
    # thresholds on or next to the grid values: the estimate is often off by one there
    exact = a + s[rng.integers(0, K, n)] * v
    threshold = np.where(rng.random(n) < 0.5, exact, np.nextafter(exact, rng.choice([-1, 1], n)))
    for greater in (False, True):
        lo, hi = predicate_range(a, v, threshold, greater, s)
        values = a[:, None] + s * v[:, None]
        holds = values > threshold[:, None] if greater else values < threshold[:, None]
        index = np.arange(K)
        np.testing.assert_array_equal((index >= lo[:, None]) & (index < hi[:, None]), holds)


def test_strict_boundaries_are_not_collisions():
    left, right, depth = np.array(1.0), np.array(1.5), np.array(0.5)

    def hits(start, vector):
        return bool(wall_collisions(np.array(start, float), np.array(vector, float), left, right,
                                    depth, K))

    assert not hits([0.0, 0.0], [1.0, 0.0])  # lying on the ground line y = 0
    assert not hits([1.0, 0.0], [0.0, -1.0])  # down the left wall x = L, below the floor
    assert not hits([1.5, 0.0], [0.0, -1.0])  # down the right wall x = R
    assert not hits([1.1, -0.5], [0.3, 0.0])  # on the hole floor y = -d
    assert not hits([1.125, 0.25], [0.0, -0.75])  # into the hole, tip exactly on the floor
    assert hits([np.nextafter(1.0, 0), 0.0], [0.0, -1.0])  # one ulp left of the wall
    assert hits([1.125, 0.25], [0.0, np.nextafter(-0.75, -1)])  # one ulp below the floor
    assert hits([0.0, 0.0], [1.0, -1e-3])  # into the ground before the hole
    assert hits([2.0, 1.0], [0.0, -1.0 - 1e-9])  # into the ground after the hole


def ccw_scalar(a, b, c):
    return (c[1] - a[1]) * (b[0] - a[0]) - (b[1] - a[1]) * (c[0] - a[0]) > 1e-12


def intersect_scalar(a, b, c, d):
    return ccw_scalar(a, c, d) != ccw_scalar(b, c, d) and ccw_scalar(a, b, c) != ccw_scalar(a, b, d)


def self_collision_scalar(joints):
    """fancy-gym's ``_check_self_collision`` loop over link pairs (without the joint limits)."""
    lines = list(zip(joints[:-1], joints[1:], strict=True))
    return any(intersect_scalar(*lines[i], *other) for i in range(len(lines))
               for other in lines[i + 2:])


def test_link_intersections_equal_the_scalar_loop():
    rng = np.random.default_rng(3)
    q = np.concatenate([rng.uniform(-np.pi, np.pi, (5, 3000)),
                        np.round(rng.uniform(-2, 2, (5, 1000)), 1) * np.pi / 2], axis=1)
    _, joints = forward_kinematics(q, np.ones(5))
    expected = [self_collision_scalar(joints[:, :, i].T) for i in range(q.shape[1])]
    got = link_intersections(joints)
    np.testing.assert_array_equal(got, expected)
    assert 0.05 < got.mean() < 0.95


def test_joint_limits_are_strict_and_on_the_raw_angles():
    q = np.zeros((5, 6))
    q[1, 1] = np.pi
    q[1, 2] = np.nextafter(np.pi, 4)
    q[3, 3] = -np.pi
    q[3, 4] = np.nextafter(-np.pi, -4)
    q[0, 5] = 2 * np.pi  # the same posture as 0, but beyond the limit
    _, joints = forward_kinematics(q * 0, np.ones(5))  # straight configurations, no crossing
    np.testing.assert_array_equal(self_collisions(q, joints), [0, 0, 1, 0, 1, 1])


def test_folded_arm_self_collides():
    q = np.array([[np.pi / 2], [-2.5], [-2.5], [-2.5], [0.0]])
    _, joints = forward_kinematics(q, np.ones(5))
    assert self_collisions(q, joints)[0]
    assert self_collision_scalar(joints[:, :, 0].T)


def test_forward_kinematics_known_poses_and_complex_reference():
    vectors, joints = forward_kinematics(np.zeros(5), np.ones(5))
    np.testing.assert_array_equal(joints[:, -1], [5.0, 0.0])
    _, joints = forward_kinematics(np.array([np.pi / 2, 0, 0, 0, 0]), np.ones(5))
    np.testing.assert_allclose(joints[:, -1], [0.0, 5.0], atol=1e-15)
    rng = np.random.default_rng(4)
    q, lengths = rng.uniform(-np.pi, np.pi, (5, 10)), rng.uniform(0.5, 1.5, 5)
    vectors, joints = forward_kinematics(q, lengths)
    positions = np.cumsum(lengths[:, None] * np.exp(1j * np.cumsum(q, axis=0)), axis=0)
    np.testing.assert_allclose(joints[0, 1:] + 1j * joints[1, 1:], positions, atol=1e-14)
    np.testing.assert_allclose(np.hypot(*vectors), np.broadcast_to(lengths[:, None], (5, 10)))
    np.testing.assert_array_equal(joints[:, 0], 0.0)


def test_known_poses_against_the_hole():
    """Two links flat along the ground, then straight down at x = 2 (a known pose)."""
    q = np.array([0.0, 0.0, -np.pi / 2, 0.0, 0.0])
    vectors, joints = forward_kinematics(q, np.ones(5))

    def links_hit(centre, width, depth):
        return wall_collisions(joints[:, :-1], vectors, centre - width / 2, centre + width / 2,
                               depth, K)

    # down the middle of a hole 1 deep: the third link ends on the floor, the fourth goes through
    np.testing.assert_array_equal(links_hit(2.0, 0.3, 1.0), [0, 0, 0, 1, 1])
    np.testing.assert_array_equal(links_hit(2.0, 0.3, 3.0), [0, 0, 0, 0, 0])
    # the hole is further right: the arm is folded into the ground in front of it
    np.testing.assert_array_equal(links_hit(2.6, 0.3, 1.0), [0, 0, 1, 1, 1])
    assert not self_collisions(q, joints)
