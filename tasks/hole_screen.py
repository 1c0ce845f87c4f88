"""A single-precision screen in front of the exact collision tests of hole reaching
(``npss.tasks.hole_collision``): the same collisions bit for bit, at a fraction of the cost.

numpy computes float64 sines and cosines with the scalar libm (15-40 ns per element on the
study's machine), float32 ones vectorised (about 1.5 ns), and the kinematics' sines and cosines
were the largest part of an episode's cost. So the episodes' joint positions are first computed
in float32 from the float64 joint angles, and every step that is *certainly* free of collisions
in single precision needs no more work:

- Positions. For J joints and an arm of length L (the sum of the link lengths), the float32
  joints differ from the float64 ones by less than L (J (pi + 1) 2^-24 + 3e-7), 7.7e-6 m for
  the task's 5 links of 1 m (``position_margin`` is 13 times that, 1e-4 m there): the angles
  phi_i = sum_{j<=i} q_j are the float64 ones rounded to float32 (|phi| <= J pi wherever no
  joint limit is violated), float32 cos and sin are within a few ulp (3e-7), and the joint sums
  add J roundings of at most L 2^-24. Steps that violate a joint limit collide anyway (the exact
  float64 test on q), whatever the screen says.
- Walls. Every wall condition needs y < 0, and the strip L < x < R, y > -d is convex and free
  of collisions. A link both of whose float32 end points lie above y = 0, or inside the strip,
  by that margin, has float64 end points on the same side, so every sampled point
  fl(a + fl(s_k v)) (within 1e-15 m of the float64 segment) is free too. So is a link from
  above the ground into the strip whose line certainly crosses y = 0 more than the margin inside
  the hole's edges (``enters_the_opening``): its part below the ground lies in the strip. The
  first link starts at the exact base (0, 0), where y = 0 meets no condition: its end point
  alone decides.
- Links. fancy-gym's crossing test compares four orientation values (cross products) with
  1e-12. A float32 orientation errs by less than ``orientation_margin`` (16 L (margin) + the
  float32 rounding of products of size 4 L^2, L the arm's length); a pair of links is certainly
  apart if one of its two comparisons of orientation classes is decided by values that far from
  the threshold on the same side.

The steps the screen cannot clear (collisions, near misses within a tenth of a millimetre,
nearly collinear links) are computed again in float64 with the exact tests, gathered, which
repeats the full computation's numbers bit for bit (the same elementwise operations on the same
values; ``tests/test_hole_screen.py`` checks this against the unscreened tests).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from npss.tasks.hole_collision import (
    CCW_THRESHOLD,
    cumulative_rows,
    forward_kinematics,
    joint_limit_violations,
    non_adjacent_pairs,
    orientation_values,
    self_collisions,
    wall_collisions,
)

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: The margin per metre of arm and per 5 joints (m): 1e-4 m for the task's arm of 5 links of 1 m,
#: 13 times the derived bound on |float32 joint - float64 joint| (module docstring);
#: tests/test_hole_screen.py measures the actual difference.
MARGIN_PER_METRE = 2e-5


def position_margin(link_lengths: Array) -> float:
    """The bound E (m) used for |float32 - float64| of every joint coordinate of an arm with these
    link lengths: ``MARGIN_PER_METRE`` x L x max(J, 5) / 5."""
    lengths = np.asarray(link_lengths, dtype=np.float64)
    return MARGIN_PER_METRE * float(lengths.sum()) * max(lengths.size, 5) / 5


def orientation_margin(arm_length: float, margin: float) -> float:
    """Bound on |float32 - float64| of one orientation value (c - a) x (b - a) of joints within
    ``arm_length`` L of the base whose coordinates err by at most ``margin`` E: each difference
    errs by at most 2 E and is at most 2 L long (16 L E + 8 E^2 over the two products), and the
    float32 roundings of the differences, the products (<= 4 L^2) and their difference stay
    below 48 L^2 2^-24."""
    return 16.0 * arm_length * margin + 8.0 * margin**2 + 48.0 * arm_length**2 * 2.0**-24


def float32_joints(q: Array, link_lengths: Array) -> NDArray[np.float32]:
    """Joint positions p_0..p_J (2, J+1, ...) in float32 of relative joint angles q (J, ...),
    the angles summed in float64 as :func:`forward_kinematics` sums them."""
    angles = cumulative_rows(q).astype(np.float32)
    lengths = np.reshape(np.asarray(link_lengths, np.float32), (-1,) + (1,) * (q.ndim - 1))
    joints = np.zeros((2, q.shape[0] + 1) + q.shape[1:], dtype=np.float32)
    np.multiply(lengths, np.cos(angles), out=joints[0, 1:])
    np.multiply(lengths, np.sin(angles), out=joints[1, 1:])
    for i in range(1, q.shape[0]):  # p_i = p_(i-1) + link vector i, row by row
        joints[:, i + 1] += joints[:, i]
    return joints


def walls_certainly_free(
    joints: NDArray[np.float32], left: Array, right: Array, depth: Array, margin: float
) -> BoolArray:
    """Whether no link of the float32 joints (2, J+1, n, T) can touch the ground or the hole
    (L, R, d of each episode, (n, 1)), for joint coordinates that err by at most ``margin``:
    (n, T) bool."""
    x, y = joints
    # in float32 (rounding L, R and d moves them by < 2e-7 m, far inside the margin)
    left, right, depth = (np.asarray(v, dtype=np.float32) for v in (left, right, depth))
    above = y > margin
    inside = (x > left + margin) & (x < right - margin) & (y > margin - depth)
    free = (above[:-1] | inside[:-1]) & (above[1:] | inside[1:])
    # a link from above the ground into the strip must enter it through the hole's opening; the
    # test runs on those links alone, gathered (a few per cent of them)
    for shift in (0, 1):  # P = the link's start (0) or its end (1) joint above the ground
        high, low = slice(shift, len(x) - 1 + shift), slice(1 - shift, len(x) - shift)
        link, episode, step = np.nonzero(above[high] & ~above[low] & inside[low])
        top, bottom = link + shift, link + 1 - shift  # the joints above and in the strip
        through = enters_the_opening(x[top, episode, step], y[top, episode, step],
                                     x[bottom, episode, step], y[bottom, episode, step],
                                     left[episode, 0], right[episode, 0], margin)
        free[link[~through], episode[~through], step[~through]] = False
    # the base p_0 = (0, 0) is exact: the first link's points have y >= 0 iff its end's y does
    free[0] = above[1]
    return np.all(free, axis=0)


def enters_the_opening(
    px: Array, py: Array, sx: Array, sy: Array, left: Array, right: Array, margin: float
) -> BoolArray:
    """Whether the line from P (above the ground) to S (in the strip) crosses y = 0 certainly
    more than ``margin`` E inside the hole's edges L and R, from float32 coordinates that err by
    at most E: then the part of the link below the ground lies in the convex strip. With
    rise = P_y - S_y > 0, the crossing's x exceeds L + E iff (S_x - L) rise - (P_x - S_x) S_y >
    E rise and stays below R - E iff (R - S_x) rise + (P_x - S_x) S_y > E rise; each value errs
    by less than 2 E (|a| + |b| + |c| + |e|) + 4 u (|a b| + |c e|) for its products a b and c e
    (u = 2^-24)."""
    error, u = np.float32(2.0 * margin), np.float32(4.0 * 2.0**-24)
    rise, run = py - sy, px - sx
    tilt = run * sy
    common = error * (np.abs(rise) + np.abs(run) + np.abs(sy)) + u * np.abs(tilt)
    common += np.float32(margin) * rise  # the crossing E inside the edge, not merely inside
    to_left, to_right = sx - left, right - sx
    lower, upper = to_left * rise, to_right * rise
    return ((lower - tilt > common + error * np.abs(to_left) + u * np.abs(lower))
            & (upper + tilt > common + error * np.abs(to_right) + u * np.abs(upper)))


def links_certainly_apart(joints: NDArray[np.float32], margin: float) -> BoolArray:
    """Whether fancy-gym's crossing test (``link_intersections``) certainly finds no pair of
    non-adjacent links crossing, from float32 joints (2, J+1, ...) whose orientation values err
    by less than ``margin``: (...) bool."""
    value = orientation_values(joints)

    def same(one: tuple[int, int, int], two: tuple[int, int, int]) -> BoolArray:
        """Whether ccw of the two triples (m, j, k) is certainly the same: both values that far
        above the threshold, or both that far below it."""
        first, second = value(*one), value(*two)
        high, low = CCW_THRESHOLD + margin, CCW_THRESHOLD - margin
        return ((first > high) & (second > high)) | ((first < low) & (second < low))

    apart = np.ones(joints.shape[2:], dtype=bool)
    for i, k in non_adjacent_pairs(joints.shape[1] - 1):
        apart &= same((i, k, k + 1), (i + 1, k, k + 1)) | same((i, i + 1, k), (i, i + 1, k + 1))
    return apart


#: The exact tests take, per episode, the next this many steps the screen could not clear, in
#: order, until one collides: an episode that collides stops there, and the steps behind its first
#: collision, which decide nothing, are never computed in float64.
EXACT_BLOCK = 8


def first_collisions(
    q: Array, link_lengths: Array, left: Array, right: Array, depth: Array, points_per_link: int
) -> NDArray[np.int64]:
    """The first colliding step (wall, joint limit or crossing links) of each episode, T if none,
    for relative joint angles q (J, n, T) and per-episode hole edges and depths (n, 1): (n,)
    int, that of the exact tests on the whole array (module docstring)."""
    lengths = np.asarray(link_lengths, dtype=np.float64)
    n, steps = q.shape[1:]
    limits = joint_limit_violations(q)  # exact, on q itself
    first = np.where(limits.any(axis=1), np.argmax(limits, axis=1), steps)
    joints = float32_joints(q, lengths)
    margin = position_margin(lengths)
    clear = (walls_certainly_free(joints, left, right, depth, margin)
             & links_certainly_apart(joints, orientation_margin(float(lengths.sum()), margin)))
    todo = ~clear & (np.arange(steps) < first[:, None])  # only steps before a known collision
    edges = [np.broadcast_to(v, (n, 1))[:, 0] for v in (left, right, depth)]
    while True:
        rows = np.flatnonzero(todo.any(axis=1))
        if rows.size == 0:
            return first
        block = todo[rows] & (np.cumsum(todo[rows], axis=1) <= EXACT_BLOCK)
        where, step = np.nonzero(block)
        episode = rows[where]
        todo[episode, step] = False
        hits = exact_collisions(q[:, episode, step], lengths, [e[episode] for e in edges],
                                points_per_link)
        # the earliest hit of each episode (its steps come in order): every later step is moot
        hit_episodes, index = np.unique(episode[hits], return_index=True)
        first[hit_episodes] = np.minimum(first[hit_episodes], step[hits][index])
        todo[hit_episodes] = False


def exact_collisions(
    q: Array, lengths: Array, edges: list[Array], points_per_link: int
) -> NDArray[np.bool_]:
    """The float64 tests of ``npss.tasks.hole_collision`` for configurations q (J, m) with their
    hole edges and depths [L, R, d] (each (m,)): (m,) bool."""
    vectors, joints = forward_kinematics(q, lengths)
    wall = wall_collisions(joints[:, :-1], vectors, *edges, points_per_link)
    return wall.any(axis=0) | self_collisions(q, joints)


def tip_positions(q: Array, link_lengths: Array) -> Array:
    """The float64 end-effector positions (n, 2) of configurations q (J, n), as the exact
    kinematics of the whole trajectory gives them."""
    return forward_kinematics(q, np.asarray(link_lengths, dtype=np.float64))[1][:, -1].T
