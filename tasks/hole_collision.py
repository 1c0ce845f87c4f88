"""Kinematics and collision tests of the hole-reaching task (docs/tasks.md#sec-2.2, 2.6), exact.

Wall collision (fancy-gym ``check_wall_collision``): a link from joint position a with link vector
v = l (cos phi, sin phi) is sampled at the points P_k = a + s_k v, s = linspace(0, 1, K), evaluated
in floating point exactly as fl(a + fl(s_k v)) (fancy-gym ``_get_line_points``; for an exact
difference vector v = p_i - p_{i-1} it is P = p_{i-1} + s (p_i - p_{i-1})). The link
collides if some P_k satisfies one of the strict conditions

    (x < L and y < 0),   (x > R and y < 0),   (L < x < R and y < -d).

:func:`wall_collisions` decides this without sampling, and is provably equivalent:

1. Monotonicity. For fixed (a, v), k -> fl(a + fl(s_k v)) is monotone in k, because s is
   non-decreasing and IEEE rounding is monotone. Hence each of the six predicates x < L, x > L,
   x < R, x > R, y < 0, y < -d holds on a contiguous index range: a prefix, a suffix, all or none.
2. Boundary. The switch index j of a predicate is estimated from the real crossing
   s* = (c - a) / v and then *verified* by evaluating the predicate at k = j - 1 and k = j with the
   same floating-point formula. By monotonicity the two values pin j exactly. Rows where the
   estimate is off (the crossing lies within rounding of a grid point) fall back to counting the
   predicate over all K points, which is again exact by monotonicity.
3. A condition holds for some grid point iff the index ranges of its predicates intersect.
4. Filters. Every condition needs y_k < 0 (d > 0), and y_k is monotone, so only links with
   y_0 < 0 or y_{K-1} < 0 are examined at all; the others are collision-free. The end points
   k = 0 and k = K - 1 are grid points, so a link whose end point satisfies a condition collides.
   The strip L < x < R, y > -d is convex and free of collisions, so a link whose end points both
   lie in it by a margin far above rounding (``STRIP_MARGIN``) does not collide; only the
   remaining links need steps 1-3.

Self-collision (``_check_self_collision``): a joint limit q_j > pi or q_j < -pi, or two
non-adjacent links intersecting under fancy-gym's ccw rule with its 1e-12 threshold.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Margin (m) by which both end points of a link must lie inside the hole's strip above the floor
#: for the link to be collision-free without the range test (step 4 of the module docstring): the
#: sampled points fl(a + fl(s_k v)) are within ~1e-15 m of the exact segment, which lies in the
#: convex strip with at least the end points' margin.
STRIP_MARGIN = 1e-9

#: fancy-gym's ``ccw`` threshold (utils.py); orientation values at or below it count as "not ccw".
CCW_THRESHOLD = 1e-12


def cumulative_rows(values: Array) -> Array:
    """Running sum over axis 0, computed like ``np.cumsum(values, axis=0)`` but row by row."""
    out = np.empty_like(values)
    out[0] = values[0]
    for row in range(1, values.shape[0]):
        out[row] = out[row - 1] + values[row]
    return out


def forward_kinematics(q: Array, link_lengths: Array) -> tuple[Array, Array]:
    """Planar kinematics (docs/tasks.md#sec-2.2) of relative joint angles q (J, ...).

    Returns link vectors l_i (cos phi_i, sin phi_i) (2, J, ...) with phi_i = sum_{j<=i} q_j and
    joint positions p_0 = 0, p_i = p_{i-1} + link vector i (2, J+1, ...), as fancy-gym does.
    """
    angles = cumulative_rows(q)
    lengths = np.reshape(link_lengths, (-1,) + (1,) * (q.ndim - 1))
    vectors = np.empty((2,) + q.shape)
    np.multiply(lengths, np.cos(angles), out=vectors[0])
    np.multiply(lengths, np.sin(angles), out=vectors[1])
    joints = np.zeros((2, q.shape[0] + 1) + q.shape[1:])
    for i in range(q.shape[0]):
        np.add(joints[:, i], vectors[:, i], out=joints[:, i + 1])
    return vectors, joints


def link_points(starts: Array, vectors: Array, s: Array) -> Array:
    """Sampled points (..., K) of one coordinate: fl(a + fl(s_k v)) for a, v (...), s (K,)."""
    return starts[..., None] + s * vectors[..., None]


def _predicate(values: Array, threshold: Array, greater: bool) -> BoolArray:
    return values > threshold if greater else values < threshold


def predicate_range(
    starts: Array, vectors: Array, threshold: Array, greater: bool, s: Array
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Index range [lo, hi) (each (M,)) of the grid points with fl(a + s_k v) > or < threshold.

    starts, vectors, threshold: (M,). ``greater`` selects ">" (else "<"). Exact (module docstring).
    """
    n = s.size
    prefix = vectors < 0 if greater else vectors > 0  # True at k = 0, then False after the switch
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        crossing = (threshold - starts) / vectors * (n - 1)
    switch = np.where(prefix, np.ceil(crossing), np.floor(crossing) + 1.0)
    switch = np.clip(np.nan_to_num(switch, nan=0.0), 0, n).astype(np.int64)
    first = _predicate(starts + s[0] * vectors, threshold, greater)
    # A constant link (v == 0) is a suffix range that starts at 0 (all true) or at n (none).
    switch = np.where(vectors == 0, np.where(first, 0, n), switch)

    before = starts + s[np.maximum(switch - 1, 0)] * vectors
    after = starts + s[np.minimum(switch, n - 1)] * vectors
    ok = ((switch == 0) | (_predicate(before, threshold, greater) == prefix)) & (
        (switch == n) | (_predicate(after, threshold, greater) != prefix)
    )
    bad = np.flatnonzero(~ok)
    if bad.size:
        points = link_points(starts[bad], vectors[bad], s)
        count = _predicate(points, threshold[bad, None], greater).sum(axis=1)
        switch[bad] = np.where(prefix[bad], count, n - count)
    lo = np.where(prefix, 0, switch)
    hi = np.where(prefix, switch, n)
    return lo, hi


def _overlap(*ranges: tuple[NDArray[np.int64], NDArray[np.int64]]) -> BoolArray:
    lo = np.maximum.reduce([r[0] for r in ranges])
    hi = np.minimum.reduce([r[1] for r in ranges])
    return lo < hi


def wall_collisions(
    starts: Array, vectors: Array, left: Array, right: Array, depth: Array, points_per_link: int
) -> BoolArray:
    """Whether each link hits the ground or the hole (the K-point test, computed analytically).

    Parameters
    ----------
    starts, vectors : (2, ...) link start points p_{i-1} and link vectors l (cos phi, sin phi),
        coordinate first (x = starts[0], y = starts[1]).
    left, right, depth : hole edges L, R and depth d (> 0), broadcastable to ``starts[0]``.
    points_per_link : K, the number of sampled points of the reference test.

    Returns
    -------
    (...) bool, True where some sampled point of the link violates a strict condition.
    """
    shape = starts.shape[1:]
    if shape == ():
        one = [np.reshape(v, 1) for v in (left, right, depth)]
        return wall_collisions(starts[:, None], vectors[:, None], *one, points_per_link)[0]
    s = np.linspace(0.0, 1.0, points_per_link)
    below = (starts[1] + s[0] * vectors[1] < 0) | (starts[1] + s[-1] * vectors[1] < 0)
    out = np.zeros(shape, dtype=bool)
    index = np.unravel_index(np.flatnonzero(below), shape)
    ax, ay = starts[0][index], starts[1][index]
    vx, vy = vectors[0][index], vectors[1][index]
    left = np.broadcast_to(left, shape)[index]
    right = np.broadcast_to(right, shape)[index]
    floor = -np.broadcast_to(depth, shape)[index]
    # The end points are grid points: most links are decided by them alone.
    hit = np.zeros(ax.shape, dtype=bool)
    in_strip = np.ones(ax.shape, dtype=bool)
    for k in (0, points_per_link - 1):
        x, y = ax + s[k] * vx, ay + s[k] * vy
        hit |= ((x < left) | (x > right)) & (y < 0) | (x > left) & (x < right) & (y < floor)
        in_strip &= ((x > left + STRIP_MARGIN) & (x < right - STRIP_MARGIN)
                     & (y > floor + STRIP_MARGIN))
    # Both end points inside the strip L < x < R, y > -d (convex, free of collisions) by a margin
    # far above rounding: so is every sampled point of the link, and it needs no range test.
    todo = np.flatnonzero(~hit & ~in_strip)
    ax, ay, vx, vy = ax[todo], ay[todo], vx[todo], vy[todo]
    left, right, floor = left[todo], right[todo], floor[todo]
    y_ground = predicate_range(ay, vy, np.zeros_like(ay), False, s)
    left_of_hole = predicate_range(ax, vx, left, False, s)
    right_of_hole = predicate_range(ax, vx, right, True, s)
    inside = (predicate_range(ax, vx, left, True, s), predicate_range(ax, vx, right, False, s))
    y_floor = predicate_range(ay, vy, floor, False, s)
    hit[todo] = (
        _overlap(left_of_hole, y_ground)
        | _overlap(right_of_hole, y_ground)
        | _overlap(*inside, y_floor)
    )
    out[index] = hit
    return out


def ccw(a: Array, b: Array, c: Array) -> BoolArray:
    """fancy-gym's orientation test on points (2, ...):
    (c_y - a_y)(b_x - a_x) - (b_y - a_y)(c_x - a_x) > 1e-12."""
    return (c[1] - a[1]) * (b[0] - a[0]) - (b[1] - a[1]) * (c[0] - a[0]) > CCW_THRESHOLD


def segments_intersect(a: Array, b: Array, c: Array, d: Array) -> BoolArray:
    """fancy-gym's ``intersect`` for segments ab and cd, points (2, ...): (...) bool."""
    return (ccw(a, c, d) != ccw(b, c, d)) & (ccw(a, b, c) != ccw(a, b, d))


def orientation_values(joints: Array) -> Callable[[int, int, int], Array]:
    """The orientation values (p_k - p_m) x (p_j - p_m) of fancy-gym's ``ccw`` (``ccw`` is the
    value > 1e-12) for joints p_0..p_J (2, J+1, ...), as a function of (m, j, k): every difference
    p_j - p_m and every value is computed once, although neighbouring pairs of links share them,
    with the floating-point operations of :func:`ccw`."""
    differences: dict[tuple[int, int], Array] = {}
    values: dict[tuple[int, int, int], Array] = {}

    def difference(j: int, m: int) -> Array:
        if (j, m) not in differences:
            differences[j, m] = joints[:, j] - joints[:, m]
        return differences[j, m]

    def value(m: int, j: int, k: int) -> Array:
        if (m, j, k) not in values:
            b, c = difference(j, m), difference(k, m)
            values[m, j, k] = c[1] * b[0] - b[1] * c[0]
        return values[m, j, k]

    return value


def non_adjacent_pairs(n_links: int) -> Iterator[tuple[int, int]]:
    """The pairs (i, k), k >= i + 2, of links that the crossing test compares."""
    for i in range(n_links - 2):
        for k in range(i + 2, n_links):
            yield i, k


def link_intersections(joints: Array) -> BoolArray:
    """Whether some pair of non-adjacent links intersects, for joints p_0..p_J (2, J+1, ...).

    Bit for bit ``segments_intersect`` over all pairs (i, k), k >= i + 2, with each orientation
    value computed once (``orientation_values``). Returns (...) bool.
    """
    value = orientation_values(joints)

    def orientation(m: int, j: int, k: int) -> BoolArray:
        return value(m, j, k) > CCW_THRESHOLD

    hit = np.zeros(joints.shape[2:], dtype=bool)
    for i, k in non_adjacent_pairs(joints.shape[1] - 1):
        hit |= (orientation(i, k, k + 1) != orientation(i + 1, k, k + 1)) & (
            orientation(i, i + 1, k) != orientation(i, i + 1, k + 1)
        )
    return hit


def joint_limit_violations(q: Array, joint_limit: float = np.pi) -> BoolArray:
    """Whether some relative joint angle of q (J, ...) lies beyond +-joint_limit: (...) bool."""
    return np.any((q > joint_limit) | (q < -joint_limit), axis=0)


def self_collisions(q: Array, joints: Array, joint_limit: float = np.pi) -> BoolArray:
    """Joint-limit violation or non-adjacent link intersection per configuration.

    q : (J, ...) relative joint angles; joints : (2, J+1, ...) joint positions p_0..p_J.
    Returns (...) bool.
    """
    return joint_limit_violations(q, joint_limit) | link_intersections(joints)
