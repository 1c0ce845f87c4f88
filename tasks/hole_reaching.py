"""Planar 5-link contextual hole reaching, variant HR-F (paper Sec. IV; docs/tasks.md#sec-2.1 to
2.10).

fancy-gym 0.3.0 ``fancy_DMP/HoleReacher-v0`` with a fixed start (arm straight up) and the hole set
from the paper's context. Deterministic given (theta, c); the rollout is open-loop, so all
episodes are simulated at once:

1. DMP velocities (tasks/dmp.py): the DMP is linear in theta for a fixed start, so the desired
   velocities of all episodes are one product with a precomputed (steps x 6) response matrix.
2. Clip to +-max_vel, integrate q_{t+1} = q_t + dt u_t (cumulative sum), kinematics.
3. Collisions after every step (tasks/hole_collision.py, exact to the 100-point wall test,
   behind the float32 screen of tasks/hole_screen.py, which gives the same collisions bit for
   bit), the first collision ends the episode, and the reward sums are truncated there.

| context c (order fixed) | range (paper) | meaning                                    |
|-------------------------|---------------|--------------------------------------------|
| w                       | [0.1, 0.4]    | hole width (full width, edges x_c -+ w/2)  |
| x_c                     | [0.5, 2.5]    | x of the hole centre                       |
| d                       | [0.5, 1.5]    | hole depth; target g* = (x_c, -d)          |

| theta (30, joint-major) | meaning                                                   |
|-------------------------|-----------------------------------------------------------|
| theta[6j : 6j+5]        | DMP weights of joint j, W = weights_scale * theta         |
| theta[6j + 5]           | absolute goal angle of joint j, g = goal_scale * theta    |

Reward per step t: -acc_cost * sum_j acc_{t,j}^2; at the last executed step also
-||p_5 - g*||^2 - collision_penalty * collided. Return = sum over the executed steps.

Initial search distribution (the paper is silent; docs/tasks.md#sec-2.8) [default]: N(mu0,
diag(sigma0^2)), weights 0 +- ``init_weight_std``, goals ``init_goals`` +- ``init_goal_std``. The
goals [2.0, -0.7, -0.7, -1.1, -1.2] form an arch: the arm rises, bends over and holds its tip at
(1.43, 0.97), above the middle of the hole-centre range, all joints but the base above y = 0.9.
theta = 0 (the arm lies on the ground, 0.9 mm above it) collides at the slightest noise. The weights
matter less than the goals at first (W = 500 theta_w, but the forcing is scaled by the phase).
Measured on 600 uniform contexts, seed 0 (seed 1 agrees within 1 in the mean and 1 % in the
collision rate):

| goals mu0          | goal std | weight std | mean R | collided | std R | R p10 / p50 / p90       |
|--------------------|----------|------------|--------|----------|-------|-------------------------|
| 0 (theta = 0)      | 0.05     | 0.05       | -88.2  | 74 %     | 43.5  | -118.7 / -111.1 / -12.4 |
| [pi/2, 0, 0, 0, 0] | 0.2      | 0.05       | -37.3  | 0 %      | 6.0   | -44.5 / -37.2 / -29.7   |
| arch               | 0.1      | 0.05       | -4.6   | 0.2 %    | 4.3   | -6.8 / -4.3 / -2.3      |
| arch (default)     | 0.2      | 0.05       | -8.2   | 3.3 %    | 17.6  | -9.5 / -4.6 / -2.1      |
| arch               | 0.3      | 0.05       | -15.4  | 9.8 %    | 28.9  | -30.9 / -5.3 / -2.1     |
| arch               | 0.2      | 0.1        | -10.9  | 6.0 %    | 23.2  | -11.0 / -4.7 / -2.2     |

The default keeps collisions rare but present (the learner sees the -100 cliff), and the free
returns spread from about -10 to -2 with the tip-to-target distance (mean 2.1 m), so the
weighting has a signal. No episode succeeds yet (a good solution is about -0.003).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from npss.tasks.base import Array, Episodes, Task
from npss.tasks.dmp import basis_centres, basis_widths, forcing_features, phases, response_matrices
from npss.tasks.hole_screen import first_collisions, tip_positions


def _vector(key: str, value: Any, size: int) -> Array:
    """``value`` as (size,) finite floats, else a ValueError naming task.<key>."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        array = np.full(0, np.nan)
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f"task.{key} must be a list of {size} finite numbers, got {value!r}")
    return array


def _number(key: str, value: Any, low: float, strict: bool) -> None:
    """A ValueError naming task.<key> unless value is a finite number > low (>= if not strict)."""
    ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    ok = ok and np.isfinite(value) and (value > low if strict else value >= low)
    if not ok:
        raise ValueError(f"task.{key} must be a finite number {'>' if strict else '>='} {low}, "
                         f"got {value!r}")


def validate_arm_and_context(config: Any) -> None:
    """The checks both hole-reaching configs share: positive link lengths, start posture and
    initial goals of one entry per link, and a context box [w, x_c, d] with width and depth > 0
    (one ValueError naming the ``task.`` key)."""
    try:
        n = len(config.link_lengths)
    except TypeError:
        n = 0
    if n < 1 or np.any(_vector("link_lengths", config.link_lengths, n) <= 0):
        raise ValueError(f"task.link_lengths must be positive numbers, got {config.link_lengths}")
    for key, size in (("context_low", 3), ("context_high", 3), ("start_q", n),
                      ("init_goals", n)):
        _vector(key, getattr(config, key), size)
    low, high = np.asarray(config.context_low), np.asarray(config.context_high)
    if not (np.all(low < high) and low[0] > 0 and low[2] > 0):
        raise ValueError(
            "task.context_low must be < task.context_high with width and depth > 0, "
            f"got {config.context_low} .. {config.context_high}"
        )


@dataclass(frozen=True)
class HoleReachingConfig:
    """HR-F constants (docs/tasks.md#sec-4); fancy-gym values unless marked as a default."""

    context_low: list[float] = field(default_factory=lambda: [0.1, 0.5, 0.5])
    """Lower corner of the context box (w, x_c, d) [PAPER]."""
    context_high: list[float] = field(default_factory=lambda: [0.4, 2.5, 1.5])
    """Upper corner of the context box (w, x_c, d) [PAPER]."""
    start_q: list[float] = field(default_factory=lambda: [np.pi / 2, 0.0, 0.0, 0.0, 0.0])
    """Start joint angles (rad), arm straight up; default (random_start=False,
    docs/tasks.md#sec-2.2)."""
    link_lengths: list[float] = field(default_factory=lambda: [1.0] * 5)
    """Link lengths (m); their number is the number of joints J."""
    collision_penalty: float = 100.0
    """Cost added once at the (terminating) collision step."""
    acc_cost: float = 5e-8
    """Factor of the per-step cost sum_j acc_j^2."""
    weights_scale: float = 500.0
    """W = weights_scale * theta_w."""
    goal_scale: float = 1.0
    """g = goal_scale * theta_g (absolute joint angle)."""
    alpha_phase: float = 2.5
    """Phase decay alpha_x of x(t) = exp(-alpha_x t / tau)."""
    alpha_z: float = 25.0
    """DMP spring constant; beta_z = alpha_z / 4 (mp_pytorch default, critical damping)."""
    tau: float = 2.0
    """DMP duration (s), = steps * dt in fancy-gym."""
    dt: float = 0.01
    """Control time step (s)."""
    steps: int = 200
    """Episode length in steps (the last step adds the distance cost)."""
    num_basis: int = 5
    """Normalised RBF basis functions per joint (>= 2)."""
    bandwidth_factor: float = 3.0
    """Basis widths h_k = bandwidth_factor / (c_{k+1} - c_k)^2."""
    max_vel: float = 2 * np.pi
    """Joint velocity limit (rad/s); the action space bound."""
    points_per_link: int = 100
    """Points per link of the wall-collision test (the analytic test is exact to it)."""
    success_distance: float = 0.005
    """An episode succeeds if the final tip distance is below this and nothing collided."""
    init_goals: list[float] = field(default_factory=lambda: [2.0, -0.7, -0.7, -1.1, -1.2])
    """Initial mean of the goals; default (not from the paper), see the module docstring."""
    init_goal_std: float = 0.2
    """Initial std of the goals (rad); default (not from the paper), module docstring."""
    init_weight_std: float = 0.05
    """Initial std of the weights theta_w (W = 500 theta_w); default (not from the paper)."""
    chunk_episodes: int = 128
    """Episodes simulated at once; default (implementation only, results do not depend on it):
    128 keeps each working array (~200 kB) in cache, 600 episodes take ~33 ms vs ~50 ms at 1024."""

    def __post_init__(self) -> None:
        validate_arm_and_context(self)
        for key in ("collision_penalty", "acc_cost"):
            _number(key, getattr(self, key), 0.0, strict=False)
        for key in ("weights_scale", "goal_scale"):
            _number(key, getattr(self, key), -np.inf, strict=True)
        for key in ("alpha_phase", "alpha_z", "tau", "dt", "bandwidth_factor", "max_vel",
                    "success_distance", "init_goal_std", "init_weight_std"):
            _number(key, getattr(self, key), 0.0, strict=True)
        for key, minimum in (("steps", 1), ("num_basis", 2), ("points_per_link", 2),
                             ("chunk_episodes", 1)):
            value = getattr(self, key)
            integer = isinstance(value, int | np.integer) and not isinstance(value, bool)
            if not integer or value < minimum:
                raise ValueError(f"task.{key} must be an integer >= {minimum}, got {value!r}")


@dataclass(frozen=True)
class Trajectories:
    """Simulated episodes: per-step rewards (n, T) (0 after the end), ``steps`` (n,) executed,
    ``collided`` (n,) bool, final end-effector (n, 2) and its ``distance`` (n,) to g*."""

    step_rewards: Array
    steps: NDArray[np.int64]
    collided: NDArray[np.bool_]
    final_position: Array
    distance: Array


class JointDMPReaching:
    """What both hole-reaching variants share (a mixin placed before ``Task``): the episode
    details, the context box of the config and the initial search distribution over the
    joint-major theta = [w_1,1..N, g_1, ..., w_J,1..N, g_J], weights 0 +- ``init_weight_std`` and
    goals ``init_goals`` +- ``init_goal_std`` (docs/tasks.md#sec-2.8)."""

    config: Any
    detail_names: ClassVar[tuple[str, ...]] = (
        "steps", "collided", "final_x", "final_y", "distance", "success"
    )
    #: Episodes are pure functions of (thetas, contexts, rng): no state between rollouts.
    thread_safe_rollouts: ClassVar[bool] = True

    @property
    def context_low(self) -> Array:
        return np.asarray(self.config.context_low, dtype=np.float64)

    @property
    def context_high(self) -> Array:
        return np.asarray(self.config.context_high, dtype=np.float64)

    @property
    def init_mean(self) -> Array:
        cfg = self.config
        mean = np.zeros((len(cfg.link_lengths), cfg.num_basis + 1))
        mean[:, -1] = cfg.init_goals
        return mean.ravel()

    @property
    def init_std(self) -> Array:
        cfg = self.config
        std = np.full((len(cfg.link_lengths), cfg.num_basis + 1), float(cfg.init_weight_std))
        std[:, -1] = cfg.init_goal_std
        return std.ravel()


class HoleReaching(JointDMPReaching, Task):
    """Contextual 5-link hole reaching, HR-F (module docstring)."""

    name: ClassVar[str] = "hole"
    Config: ClassVar[type] = HoleReachingConfig

    def __init__(self, config: HoleReachingConfig | None = None) -> None:
        super().__init__(config)
        cfg = self.config
        times = cfg.dt * np.arange(cfg.steps)
        centres = basis_centres(cfg.num_basis, cfg.alpha_phase)
        widths = basis_widths(centres, cfg.bandwidth_factor)
        features = forcing_features(phases(times, cfg.tau, cfg.alpha_phase), centres, widths)
        #: z_1..z_T = [W, g] @ response.T + start_response; (T, N+1) and (J, T).
        self.response, start_map = response_matrices(features, cfg.alpha_z, cfg.dt / cfg.tau)
        start_q = np.asarray(cfg.start_q, dtype=np.float64)
        self.start_response = np.stack([start_q, np.zeros_like(start_q)], axis=1) @ start_map.T

    def joint_velocities(self, thetas: Array) -> Array:
        """Executed joint velocities u (J, n, T): DMP velocities clipped to +-max_vel
        (docs/tasks.md#sec-2.5)."""
        cfg = self.config
        params = thetas.reshape(thetas.shape[0], len(cfg.link_lengths), cfg.num_basis + 1)
        scale = np.append(np.full(cfg.num_basis, cfg.weights_scale), cfg.goal_scale)
        velocities = ((params * scale) @ self.response.T + self.start_response) / cfg.tau
        return np.clip(velocities, -cfg.max_vel, cfg.max_vel).transpose(1, 0, 2)

    def simulate(self, thetas: Array, contexts: Array) -> Trajectories:
        """Per-step rewards and outcomes of the episodes (thetas[i], contexts[i]), validated."""
        return self._simulate_chunks(*self.check_inputs(thetas, contexts))

    def _simulate_chunks(self, thetas: Array, contexts: Array) -> Trajectories:
        size = self.config.chunk_episodes
        parts = [
            self._simulate(thetas[i : i + size], contexts[i : i + size])
            for i in range(0, max(thetas.shape[0], 1), size)
        ]
        names = [f.name for f in fields(Trajectories)]
        return Trajectories(*(np.concatenate([getattr(p, f) for p in parts]) for f in names))

    def _simulate(self, thetas: Array, contexts: Array) -> Trajectories:
        cfg = self.config
        u = self.joint_velocities(thetas)
        n_joints, n, steps = u.shape
        # q_{t+1} = q_t + dt u_t, summed in this order as fancy-gym does
        start = np.broadcast_to(np.asarray(cfg.start_q)[:, None, None], (n_joints, n, 1))
        q = np.cumsum(np.concatenate([start, cfg.dt * u], axis=2), axis=2)[:, :, 1:]
        acc = np.diff(u, axis=2, prepend=0.0) / cfg.dt
        acc_costs = cfg.acc_cost * np.sum(acc**2, axis=0)
        width, centre, depth = (c[:, None] for c in contexts.T)
        first = first_collisions(q, cfg.link_lengths, centre - width / 2, centre + width / 2,
                                 depth, cfg.points_per_link)
        collided = first < steps
        last = np.minimum(first, steps - 1)

        rows = np.arange(n)
        final = tip_positions(q[:, rows, last], cfg.link_lengths)
        distance = np.linalg.norm(final - np.hstack([centre, -depth]), axis=1)
        step_rewards = np.where(np.arange(steps) <= last[:, None], -acc_costs, 0.0)
        step_rewards[rows, last] += -(distance**2) - cfg.collision_penalty * collided
        return Trajectories(step_rewards, last + 1, collided, final, distance)

    def _rollout(
        self, thetas: Array, contexts: Array, rng: np.random.Generator | None, **kwargs: Any
    ) -> Episodes:
        if kwargs:
            raise ValueError(f"hole: unexpected arguments {sorted(kwargs)}")
        traj = self._simulate_chunks(thetas, contexts)
        success = (traj.distance < self.config.success_distance) & ~traj.collided
        details = {
            "steps": traj.steps.astype(np.int64),
            "collided": traj.collided,
            "final_x": traj.final_position[:, 0],
            "final_y": traj.final_position[:, 1],
            "distance": traj.distance,
            "success": success,
        }
        return Episodes(traj.step_rewards.sum(axis=1), details)


__all__ = ["HoleReaching", "HoleReachingConfig", "Trajectories"]
