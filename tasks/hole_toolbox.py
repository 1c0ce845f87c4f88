"""Planar 5-link contextual hole reaching, variant HR-T: the original task of the paper's ref. [15].

The hole-reaching task of Abdolmaleki's Matlab stochastic-search toolbox (``PlanarHoleReaching``
with ``TaskSpaceWallHoleRewardFunction``), the code base of the paper's ref. [15]; the definition,
side by side with the fancy-gym variant HR-F of :mod:`npss.tasks.hole_reaching`, is in
docs/tasks.md, section 2.11. The paper does not say which variant it used. Deterministic given
(theta, c); all episodes of a chunk are simulated at once:

1. DMP reference (tasks/dmp.py, toolbox time grid): linear in theta for a fixed start, so the
   reference velocities of all episodes are one product with a precomputed response matrix; the
   positions are their running sum, the accelerations their differences.
2. PD + feed-forward tracking of the reference by a double integrator, one vectorised step per
   time step (the action limit makes the loop nonlinear).
3. Kinematics (tasks/hole_collision.py), the exact segment-polyline collision test of every link
   against the ground at every step, the via-point distance at the last step.

Conventions (toolbox): joint angles are relative and measured from +y, clockwise positive
(end-effector x = sum_i l_i sin phi_i, y = sum_i l_i cos phi_i, phi_i = q_1 + ... + q_i); the arm
starts straight up at q = 0 at rest. In HR-F's convention (from +x, counter-clockwise) the same
arm has q_1' = pi/2 - q_1 and q_j' = -q_j, which is how the kinematics of HR-F are reused.

| context c (order fixed) | range (paper) | meaning                                               |
|-------------------------|---------------|-------------------------------------------------------|
| w                       | [0.1, 0.4]    | hole width; half-width r = w / 2 (``hole_width``)      |
| x_c                     | [0.5, 2.5]    | x of the hole centre (toolbox: wallPos 2 + offset o)   |
| d                       | [0.5, 1.5]    | hole depth; floor at y = -ground_offset - d           |

| theta (30, joint-major) | meaning                                                       |
|-------------------------|---------------------------------------------------------------|
| theta[6j : 6j+5]        | DMP forcing weights of joint j, W = weights_scale * theta      |
| theta[6j + 5]           | absolute goal angle of joint j (toolbox convention)           |

The layout is HR-F's, so that both variants share one; the toolbox stores the 25 weights first
and then the 5 goals, a permutation that none of the learners is sensitive to.

Time steps k = 1..N (N = ``steps``, dt = ``dt``), state s_1 = start. Per step the tracking
controller commands u_k = p_gain (Y_k - q_k) + d_gain (Yd_k - qd_k) + ff_gain Ydd_k, the double
integrator (mass 1) moves q <- q + dt qd + u dt^2 / 2, qd <- qd + dt u, and the reward is

    r_k = -action_cost * sum_j u_kj^2 - collision_penalty * collided(s_k)
          - [k == via_point_step] * distance_factor * ||p_5(s_k) - g(s_k)||^2,
    g(s) = (clip(x_5(s), x_c - r, x_c + r), -d)

(the nearest point of the hole-floor segment at y = -d, ``ground_offset`` above the physical
floor). Return = sum_k r_k; there is no termination. Scales: each colliding step costs 1e5 (an
episode in collision throughout -1e7), the distance cost is 1e5 d^2 (4e5 at the initial 2 m), and
a joint moved by D rad costs ~2.8e5 D^2 in actions with the DMP's own step response (W = 0) but
only ~350 D^2 along the smoothest path the weights can shape, so a collision-free reach into the
hole is worth about -1e3 .. -1e4; HR-F's returns are O(1e-3 .. 1e2). The learners standardise
returns and are invariant to R -> a R + b.

Points of the definition that could not be verified in the toolbox are named config values, with
the default reading: ``action_clip`` / ``max_action`` (actions clipped at +-200),
``reward_state`` (the reward of step k sees the state the step's action is applied to, so the
via point is the state before the 100th action), ``hole_width`` (the paper's width is the full
width).

Initial search distribution (the paper is silent) [default]: N(mu0, diag(sigma0^2)), weights
0 +- ``init_weight_std`` (the toolbox's default weights are 0), goals ``init_goals`` +-
``init_goal_std``. The goals are HR-F's arch [2.0, -0.7, -0.7, -1.1, -1.2] in the toolbox
convention: the arm rises, bends over and holds its tip at (1.43, 0.97), above the middle of the
hole-centre range, collision-free. A constant forcing W shifts the reference by about
W / (alpha_z^2 / 4) = W / 156 rad, so the weight std of 20 is comparable to HR-F's
500 * 0.05 = 25. With W = 0 the DMP jumps towards its goals (first action 156 rad/s^2 per rad of
goal change; half of the episodes reach the limit of 200), so the action cost (~11e5) outweighs
the distance cost (~4.5e5) at first, and the learners first smooth the movement. Weights that
cancel the jump (per joint the least-action-cost weights for the move to its goal; action cost
~1.3e3 for the mean) were tried as the initial mean: the learners then reduced the held-out
distance less in 150 iterations (2 trials each: hybrid 2.2-2.3x, memory 2.3-2.5x, against
3.4-3.5x and 5.8-7.0x from W = 0). Measured on 600 uniform contexts, seed 0 (seed 1 agrees
within 1.3 in the mean and 1.5 % in the collision rate); R, act (median action cost) and dist
(median distance cost) in units of 1e5:

| goals mu0       | goal std | w std  | mean R | collided | R p10 / p50 / p90     | act  | dist |
|-----------------|----------|--------|--------|----------|-----------------------|------|------|
| 0 (straight up) | 0.2      | 20     | -37.8  | 0 %      | -44.7 / -37.6 / -31.1 | 0.7  | 36.9 |
| arch            | 0.1      | 20     | -15.3  | 0.3 %    | -18.2 / -15.2 / -12.7 | 10.9 | 4.2  |
| arch (default)  | 0.2      | 20     | -18.3  | 4.7 %    | -20.9 / -16.0 / -12.7 | 11.1 | 4.5  |
| arch            | 0.3      | 20     | -24.2  | 10.8 %   | -29.1 / -17.3 / -12.7 | 11.3 | 4.8  |
| arch            | 0.2      | 5      | -18.0  | 3.0 %    | -19.8 / -15.9 / -12.8 | 10.9 | 4.4  |
| arch            | 0.2      | 50     | -20.1  | 12.5 %   | -26.1 / -17.2 / -12.3 | 11.5 | 4.4  |

The default keeps collisions rare but present (the learner sees the collision cliff), with the
tip 2.1 m from its target on average; no episode succeeds yet.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from npss.tasks.base import Array, Episodes, Task
from npss.tasks.dmp import basis_widths, forcing_features, phases, response_matrices
from npss.tasks.hole_collision import forward_kinematics
from npss.tasks.hole_reaching import (
    JointDMPReaching,
    _number,
    validate_arm_and_context,
)

ACTION_CLIPS = ("both", "dynamics", "none")
REWARD_STATES = ("current", "next")
HOLE_WIDTHS = ("full", "radius")


def _choice(key: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"task.{key} must be one of {list(allowed)}, got {value!r}")


@dataclass(frozen=True)
class HoleReachingToolboxConfig:
    """HR-T constants (docs/tasks.md, section 2.11): toolbox values unless marked as a default."""

    context_low: list[float] = field(default_factory=lambda: [0.1, 0.5, 0.5])
    """Lower corner of the context box (w, x_c, d) [PAPER]."""
    context_high: list[float] = field(default_factory=lambda: [0.4, 2.5, 1.5])
    """Upper corner of the context box (w, x_c, d) [PAPER]."""
    hole_width: str = "full"
    """Meaning of the context w (unverified): "full" (default), the hole's full width, half-width
    r = w / 2, because the paper says "width"; "radius": the toolbox's HoleRadiusContext, r = w."""
    start_q: list[float] = field(default_factory=lambda: [0.0] * 5)
    """Start joint angles (rad, from +y, clockwise), arm straight up (toolbox StartPos = 0)."""
    link_lengths: list[float] = field(default_factory=lambda: [1.0] * 5)
    """Link lengths (m); their number is the number of joints J."""
    dt: float = 0.03
    """Time step (s) of the DMP, the tracking controller and the dynamics."""
    steps: int = 100
    """Time steps N of an episode (toolbox numTimeSteps); the episode never terminates early."""
    alpha_z: float = 25.0
    """DMP spring constant (toolbox alphaX); damping beta_z = alpha_z / 4 (critical)."""
    tau: float = 1.0
    """DMP speed factor (toolbox Tau): Ydd = tau^2 (alpha_z (beta_z (g - Y) - Yd / tau) + f)."""
    alpha_phase: float = 2.0
    """Phase x(t) = exp(-alpha_phase t / (steps dt)) (toolbox alphaZ = 2 / (N dt Tau), applied to
    t Tau)."""
    num_basis: int = 5
    """Normalised RBF basis functions per joint (>= 2), centred at the phases of the times
    linspace(dt, steps dt, num_basis)."""
    bandwidth_factor: float = 3.0
    """Basis widths h_k = bandwidth_factor / (c_{k+1} - c_k)^2, the last one repeated."""
    weights_scale: float = 1.0
    """W = weights_scale * theta_w; the toolbox uses the weights unscaled."""
    p_gain: float = 100.0
    """Proportional gain of the tracking controller (toolbox PGains)."""
    d_gain: float = 20.0
    """Derivative gain of the tracking controller (toolbox DGains)."""
    ff_gain: float = 1.0
    """Feed-forward gain on the reference acceleration (toolbox PDControllerFFGain)."""
    action_clip: str = "both"
    """Where the action limit +-max_action applies (unverified): "both" (default), the stored
    action is clipped, so the dynamics and the action cost see the clipped value (the task sets
    the action range and the toolbox restricts the action data to it); "dynamics": only the
    dynamics clip, the cost sees the commanded action; "none": no limit."""
    max_action: float = 200.0
    """Action limit (toolbox setRange('actions', -200, 200)); see action_clip."""
    ground_offset: float = 0.01
    """The ground line is at y = -ground_offset, the hole floor at y = -ground_offset - d."""
    ground_extent: float = 10.0
    """The ground polyline reaches this far (m) to the left and right of the hole edges."""
    collision_penalty: float = 1e5
    """Cost of every time step whose state is in collision (toolbox collisionPunishment)."""
    distance_factor: float = 1e5
    """Factor of the squared tip distance at the via point (toolbox viaPoint.factors)."""
    action_cost: float = 10.0
    """Factor of the per-step cost sum_j u_j^2 (toolbox uFactor)."""
    via_point_step: int = 100
    """Time step k (1..steps) whose state is scored by the distance cost (toolbox
    viaPoint.times)."""
    reward_state: str = "current"
    """Which state the reward of step k sees (unverified): "current" (default), s_k, the state
    the step's action is applied to, as the toolbox's reward inputs are the step's states: the
    collision test covers s_1..s_N and the via point is the state before the N-th action;
    "next": s_{k+1}, so s_2..s_{N+1} and the state after the N-th action."""
    success_distance: float = 0.005
    """An episode succeeds if the via-point distance is below this and nothing collided."""
    init_goals: list[float] = field(
        default_factory=lambda: [np.pi / 2 - 2.0, 0.7, 0.7, 1.1, 1.2])
    """Initial mean of the goals; default (not from the paper): HR-F's arch in the toolbox
    convention (module docstring)."""
    init_goal_std: float = 0.2
    """Initial std of the goals (rad); default (not from the paper), module docstring."""
    init_weight_std: float = 20.0
    """Initial std of the weights theta_w (mean 0); default (not from the paper), module
    docstring."""
    chunk_episodes: int = 600
    """Episodes simulated at once; default (implementation only, results do not depend on it):
    one iteration's 600 episodes at once (~6 MB per working array); 600 episodes take ~20 ms,
    ~25 ms in chunks of 128."""

    def __post_init__(self) -> None:
        validate_arm_and_context(self)
        _choice("hole_width", self.hole_width, HOLE_WIDTHS)
        _choice("action_clip", self.action_clip, ACTION_CLIPS)
        _choice("reward_state", self.reward_state, REWARD_STATES)
        for key in ("p_gain", "d_gain", "ff_gain", "ground_offset", "collision_penalty",
                    "distance_factor", "action_cost"):
            _number(key, getattr(self, key), 0.0, strict=False)
        _number("weights_scale", self.weights_scale, -np.inf, strict=True)
        for key in ("dt", "alpha_z", "tau", "alpha_phase", "bandwidth_factor", "max_action",
                    "ground_extent", "success_distance", "init_goal_std", "init_weight_std"):
            _number(key, getattr(self, key), 0.0, strict=True)
        for key, minimum in (("steps", 2), ("num_basis", 2), ("via_point_step", 1),
                             ("chunk_episodes", 1)):
            value = getattr(self, key)
            integer = isinstance(value, int | np.integer) and not isinstance(value, bool)
            if not integer or value < minimum:
                raise ValueError(f"task.{key} must be an integer >= {minimum}, got {value!r}")
        if self.via_point_step > self.steps:
            raise ValueError(f"task.via_point_step must be in [1, task.steps = {self.steps}], "
                             f"got {self.via_point_step}")


# -- the parts of the episode, each usable on its own ---------------------------------------------
def reference_maps(config: HoleReachingToolboxConfig) -> tuple[Array, Array]:
    """Linear maps of [W, g] (N-1, B+1) and of (start, 0) (N-1, 2) to the scaled DMP velocities
    z_k = Yd_k / tau, k = 2..N: the DMP of tasks/dmp.py with ds = dt tau on the toolbox grid."""
    cfg = config
    duration = cfg.steps * cfg.dt
    centres = phases(np.linspace(cfg.dt, duration, cfg.num_basis), duration, cfg.alpha_phase)
    widths = basis_widths(centres, cfg.bandwidth_factor)
    times = cfg.dt * np.arange(1, cfg.steps)
    features = forcing_features(phases(times, duration, cfg.alpha_phase), centres, widths)
    return response_matrices(features, cfg.alpha_z, cfg.dt * cfg.tau)


def _reference_from_velocities(
    z: Array, start: Array, config: HoleReachingToolboxConfig
) -> tuple[Array, Array, Array]:
    """(Y, Yd, Ydd) (N, ...) from the scaled velocities z_2..z_N (N-1, ...) and Y_1 (...)."""
    ds = config.dt * config.tau
    positions = np.empty((z.shape[0] + 1,) + z.shape[1:])
    positions[0] = start
    positions[1:] = ds * z
    np.cumsum(positions, axis=0, out=positions)  # Y_k = Y_{k-1} + ds z_k, summed in this order
    velocities = np.empty_like(positions)
    velocities[0] = 0.0
    np.multiply(config.tau, z, out=velocities[1:])
    accelerations = np.empty_like(positions)
    np.subtract(velocities[1:], velocities[:-1], out=accelerations[:-1])
    accelerations[:-1] /= config.dt
    accelerations[-1] = 0.0
    return positions, velocities, accelerations


def track(
    positions: Array, velocities: Array, accelerations: Array, start: Array,
    config: HoleReachingToolboxConfig,
) -> tuple[Array, Array]:
    """PD + feed-forward tracking of a reference by the double integrator, from ``start`` at rest.

    positions, velocities, accelerations: the reference (N, ...) (time first); start (...).
    Returns the joint positions of the states s_1..s_{N+1} (N+1, ...) and the actions (N, ...) as
    the action cost sees them (clipped unless ``action_clip`` is "dynamics" or "none").
    """
    cfg = config
    q = np.array(start, dtype=np.float64)
    qd = np.zeros_like(q)
    states = np.empty((positions.shape[0] + 1,) + q.shape)
    states[0] = q
    actions = np.empty(positions.shape)
    applied = np.empty_like(q)
    half_dt2 = 0.5 * cfg.dt**2
    for k in range(positions.shape[0]):
        u = actions[k]
        np.multiply(cfg.p_gain, positions[k] - q, out=u)
        u += cfg.d_gain * (velocities[k] - qd)
        u += cfg.ff_gain * accelerations[k]
        if cfg.action_clip == "none":
            applied[...] = u
        else:
            np.clip(u, -cfg.max_action, cfg.max_action, out=applied)
            if cfg.action_clip == "both":
                u[...] = applied
        q = q + cfg.dt * qd + half_dt2 * applied
        qd = qd + cfg.dt * applied
        states[k + 1] = q
    return states, actions


def toolbox_kinematics(q: Array, link_lengths: Array) -> tuple[Array, Array]:
    """Link vectors (2, J, ...) and joint positions p_0..p_J (2, J+1, ...) of toolbox angles q
    (J, ...): x = sum l sin phi, y = sum l cos phi, via HR-F's kinematics of the converted
    angles q_1' = pi/2 - q_1, q_j' = -q_j."""
    converted = -np.asarray(q, dtype=np.float64)
    converted[0] += np.pi / 2
    return forward_kinematics(converted, link_lengths)


def polyline_collisions(
    starts: Array, vectors: Array, left: Array, right: Array, depth: Array,
    ground_offset: float, ground_extent: float,
) -> NDArray[np.bool_]:
    """Whether each link a + s v, s in [0, 1), meets the ground polyline (the toolbox's
    ``armColides`` / ``PolylineIntersectSegment``), exactly.

    The polyline runs (L - extent, h), (L, h), (L, h - d), (R, h - d), (R, h), (R + extent, h)
    with h = -ground_offset; each of its five segments is half-open, P + t D with t in [0, 1),
    so every vertex but the last belongs to exactly one segment. A link parallel to a segment
    never meets it (the toolbox's parameters are then inf or NaN). For the axis-parallel segments
    the two parameters reduce to the crossing of a line: a horizontal segment at height y0 is
    met at s = (y0 - a_y) / v_y, x = a_x + s v_x, a vertical one at x0 at s = (x0 - a_x) / v_x,
    y = a_y + s v_y.

    Parameters
    ----------
    starts, vectors : (2, ...) link start points and link vectors, coordinate first.
    left, right, depth : hole edges L < R and depth d > 0, broadcastable to ``starts[0]``.

    Returns
    -------
    (...) bool.
    """
    shape = np.broadcast_shapes(starts.shape[1:], vectors.shape[1:])
    top = -ground_offset
    # Every polyline point has y <= h, so a link that stays above h cannot meet it.
    ay = np.broadcast_to(starts[1], shape)
    vy = np.broadcast_to(vectors[1], shape)
    index = np.nonzero(np.minimum(ay, ay + vy) <= top)
    ax = np.broadcast_to(starts[0], shape)[index]
    vx = np.broadcast_to(vectors[0], shape)[index]
    ay, vy = ay[index], vy[index]
    left = np.broadcast_to(left, shape)[index]
    right = np.broadcast_to(right, shape)[index]
    floor = top - np.broadcast_to(depth, shape)[index]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (top - ay) / vy  # the ground line: left piece [L - e, L), right piece [R, R + e)
        x = ax + s * vx
        ground = ((x >= left - ground_extent) & (x < left)) | ((x >= right)
                                                             & (x < right + ground_extent))
        hit = (s >= 0) & (s < 1) & ground
        s = (floor - ay) / vy  # the floor, from (L, h - d) to (R, h - d): x in [L, R)
        x = ax + s * vx
        hit |= (s >= 0) & (s < 1) & (x >= left) & (x < right)
        s = (left - ax) / vx  # the left wall, from (L, h) down to (L, h - d): y in (h - d, h]
        y = ay + s * vy
        hit |= (s >= 0) & (s < 1) & (y > floor) & (y <= top)
        s = (right - ax) / vx  # the right wall, from (R, h - d) up to (R, h): y in [h - d, h)
        y = ay + s * vy
        hit |= (s >= 0) & (s < 1) & (y >= floor) & (y < top)
    out = np.zeros(shape, dtype=bool)
    out[index] = hit
    return out


def floor_targets(tips: Array, centre: Array, radius: Array, depth: Array) -> Array:
    """The via point of tips (2, ...): (clip(x, x_c - r, x_c + r), -d), the nearest point of the
    segment y = -d, |x - x_c| <= r (toolbox ``getRewardFunctionInput``); (2, ...)."""
    return np.stack([np.clip(tips[0], centre - radius, centre + radius),
                     np.broadcast_to(-depth, tips[1].shape)])


def _sequential_sum(values: Array) -> Array:
    """Sum over all axes but the last, added in index order (a running sum, never pairwise), so
    that an episode's sum does not depend on the batch it is computed in."""
    rows = int(np.prod(values.shape[:-1]))
    return np.cumsum(values.reshape(rows, values.shape[-1]), axis=0)[-1]


@dataclass(frozen=True)
class ToolboxTrajectories:
    """Simulated episodes: joint positions of s_1..s_{N+1} (n, J, N+1), actions as costed
    (n, J, N), ``step_collisions`` (n, N) of the states the rewards see, the tip (n, 2) and its
    target (n, 2) at the via point, its ``distance`` (n,), and the three cost terms (n,) >= 0."""

    q: Array
    actions: Array
    step_collisions: NDArray[np.bool_]
    tip: Array
    target: Array
    distance: Array
    collision_cost: Array
    distance_cost: Array
    action_cost: Array

    @property
    def returns(self) -> Array:
        return -(self.collision_cost + self.distance_cost + self.action_cost)


class HoleReachingToolbox(JointDMPReaching, Task):
    """Contextual 5-link hole reaching, HR-T (module docstring)."""

    name: ClassVar[str] = "hole_toolbox"
    Config: ClassVar[type] = HoleReachingToolboxConfig

    def __init__(self, config: HoleReachingToolboxConfig | None = None) -> None:
        super().__init__(config)
        self.velocity_map, start_map = reference_maps(self.config)
        self.start_velocities = start_map[:, 0]  # the response to Y_1 = 1 at rest

    def references(self, thetas: Array) -> tuple[Array, Array, Array]:
        """The DMP reference (Y, Yd, Ydd) of validated thetas (n, D), each (N, J, n), time first:
        Y_1 = start, Yd_1 = 0, then for k = 2..N (symplectic Euler, forcing at time (k - 1) dt)
        Ydd = tau^2 (alpha_z (beta_z (g - Y_{k-1}) - Yd_{k-1} / tau) + f_{k-1}),
        Yd_k = Yd_{k-1} + dt Ydd, Y_k = Y_{k-1} + dt Yd_k; the tracked acceleration is
        Ydd_k = (Yd_{k+1} - Yd_k) / dt with Ydd_N = 0 (toolbox ``getReferenceTrajectory``)."""
        cfg = self.config
        n, joints = thetas.shape[0], len(cfg.link_lengths)
        params = thetas.reshape(n, joints, cfg.num_basis + 1).transpose(2, 1, 0)  # (B+1, J, n)
        scale = np.append(np.full(cfg.num_basis, cfg.weights_scale), 1.0)
        inputs = (params * scale[:, None, None]).reshape(cfg.num_basis + 1, joints * n)
        start = np.asarray(cfg.start_q, dtype=np.float64)
        # Term by term, not a GEMM: the sums then do not depend on the batch (a batch equals
        # its episodes run one by one, bit for bit), and a threaded GEMM this small costs more
        # than it saves on a loaded machine.
        z = self.velocity_map[:, :1] * inputs[0]
        for b in range(1, cfg.num_basis + 1):
            z += self.velocity_map[:, b : b + 1] * inputs[b]
        z = z.reshape(cfg.steps - 1, joints, n)
        z += self.start_velocities[:, None, None] * start[:, None]
        return _reference_from_velocities(z, np.broadcast_to(start[:, None], (joints, n)), cfg)

    def simulate(self, thetas: Array, contexts: Array) -> ToolboxTrajectories:
        """Trajectories, collisions and costs of the episodes (thetas[i], contexts[i])."""
        return self._simulate_chunks(*self.check_inputs(thetas, contexts))

    def _simulate_chunks(self, thetas: Array, contexts: Array) -> ToolboxTrajectories:
        size = self.config.chunk_episodes
        parts = [
            self._simulate(thetas[i : i + size], contexts[i : i + size])
            for i in range(0, max(thetas.shape[0], 1), size)
        ]
        if len(parts) == 1:
            return parts[0]
        names = [f.name for f in fields(ToolboxTrajectories)]
        return ToolboxTrajectories(*(np.concatenate([getattr(p, f) for p in parts])
                                     for f in names))

    def _simulate(self, thetas: Array, contexts: Array) -> ToolboxTrajectories:
        cfg = self.config
        n = thetas.shape[0]
        # time first, then joints, episodes last: (N, J, n)
        reference = self.references(thetas)
        start = np.broadcast_to(np.asarray(cfg.start_q, dtype=np.float64)[:, None],
                                (len(cfg.link_lengths), n))
        states, actions = track(*reference, start, cfg)
        offset = 1 if cfg.reward_state == "next" else 0
        scored = np.ascontiguousarray(states[offset : offset + cfg.steps].transpose(1, 0, 2))
        vectors, joints = toolbox_kinematics(scored, np.asarray(cfg.link_lengths, np.float64))

        width, centre, depth = contexts.T
        radius = width / 2 if cfg.hole_width == "full" else width
        collisions = polyline_collisions(
            joints[:, :-1], vectors, centre - radius, centre + radius, depth,
            cfg.ground_offset, cfg.ground_extent,
        ).any(axis=0)  # (N, n)
        tip = joints[:, -1, cfg.via_point_step - 1]  # (2, n)
        target = floor_targets(tip, centre, radius, depth)
        distance = np.hypot(*(tip - target))
        return ToolboxTrajectories(
            q=states.transpose(2, 1, 0),
            actions=actions.transpose(2, 1, 0),
            step_collisions=collisions.T,
            tip=tip.T,
            target=target.T,
            distance=distance,
            collision_cost=cfg.collision_penalty * collisions.sum(axis=0),
            distance_cost=cfg.distance_factor * distance**2,
            action_cost=cfg.action_cost * _sequential_sum(actions * actions),
        )

    def _rollout(
        self, thetas: Array, contexts: Array, rng: np.random.Generator | None, **kwargs: Any
    ) -> Episodes:
        if kwargs:
            raise ValueError(f"hole_toolbox: unexpected arguments {sorted(kwargs)}")
        traj = self._simulate_chunks(thetas, contexts)
        collided = traj.step_collisions.any(axis=1)
        details = {
            "steps": np.full(thetas.shape[0], self.config.steps, dtype=np.int64),
            "collided": collided,
            "final_x": traj.tip[:, 0],
            "final_y": traj.tip[:, 1],
            "distance": traj.distance,
            "success": (traj.distance < self.config.success_distance) & ~collided,
        }
        return Episodes(traj.returns, details)


__all__ = [
    "HoleReachingToolbox",
    "HoleReachingToolboxConfig",
    "ToolboxTrajectories",
    "floor_targets",
    "polyline_collisions",
    "reference_maps",
    "toolbox_kinematics",
    "track",
]
