"""Contextual cart-pole balancing (paper Sec. IV-B; docs/tasks.md#sec-3), batched in NumPy.

Gymnasium's ``CartPole-v1`` (``CartPoleEnv``, the same in 0.29.1 and 1.4.0) with the cart mass
and the pole half-length set per episode from the context. ``euler_step`` repeats every
floating-point operation of ``CartPoleEnv.step`` in gymnasium's order (``np.cos``/``np.sin``,
``np.square``, explicit Euler on the pre-step state), so states and returns equal gymnasium's
bit for bit (tests/test_cartpole.py). All episodes advance together as vectors: the only Python
loop is over time, and ended episodes are dropped from the vectors. 60 episodes of 500 steps take
about 0.009 s (gymnasium's env with the same policy in a Python loop: 0.2 s).

| item        | value                                                                        |
|-------------|------------------------------------------------------------------------------|
| context c   | (masscart m_c [kg], length l [m]); l is gymnasium's ``length``, the HALF     |
|             | pole length. Box [0.8, 1.2] x [0.4, 0.6], +-20 % of (1.0, 0.5) [default,3.2] |
| derived     | total_mass = masspole + m_c, polemass_length = masspole * l, per episode     |
| state s     | (x, x_dot, theta, theta_dot) float64; observation o = float32(s)             |
| parameters  | theta in R^4; a_t = 1[theta . o_t > 0]; force +force_mag if a_t = 1, else    |
|             | -force_mag (linear bang-bang feedback, no bias; docs/tasks.md#sec-3.4)       |
| start       | s_0 ~ U(-init_range, init_range)^4 from the rng (gymnasium's reset), or zero |
| episode end | abs(x) > x_threshold or abs(theta) > theta_threshold (strict, after the      |
|             | step), or max_steps steps                                                    |
| return      | number of executed steps in {1, ..., max_steps}, the failing step included   |

Initial search distribution N(init_mean, diag(init_std^2)) [default: the paper is silent]:
mean 0 and std 1 for every gain. The policy is invariant to positive scaling of theta, so only the
direction matters, and a zero mean with equal stds makes it uniform on the sphere: no sign or gain
of a good controller is built in. Measured (20 000 draws, uniform contexts, gymnasium starts;
seeds 0 and 1 agree to 1 in the mean, checked in tests/test_cartpole.py):

| prior                        | mean R | std R | median | P(R = 500) | P(R >= 100) |
|------------------------------|--------|-------|--------|------------|-------------|
| N(0, I) (chosen)             | 60.5   | 104.6 | 11     | 3.2 %      | 15.5 %      |
| init_std (1, 1, 10, 1)       | 83.8   | 150.2 | 11     | 8.7 %      | 20.0 %      |
| init_std (0.2, 0.5, 1, 1)    | 98.8   | 154.9 | 11     | 9.6 %      | 25.8 %      |
| N(0, I), init = "zero"       | 111.2  | 167.8 | 12     | 12.0 %     | 28.0 %      |

300 initial samples from N(0, I) hold about 10 episodes at 500 and 46 at >= 100: enough to select
from, with room from ~60 to 500. Plain episodic REPS (full-covariance refit; 300 initial samples,
60 per iteration, memory 300; 5 seeds) first reached a mean >= 450 on new samples after 11-14
iterations (epsilon = 0.5) or 8-10 (epsilon = 1.0). The rescaled stds learn faster (7-9 at 0.5)
because they favour the pole-angle gain, knowledge the paper does not give.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from npss.tasks.base import Array, Episodes, Task

INIT_MODES = ("uniform", "zero")


def _as_floats(key: str, value: Any, size: int) -> tuple[float, ...]:
    """``value`` as a tuple of ``size`` finite floats, else a ValueError naming task.<key>."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"task.{key} must be {size} numbers, got {value!r}") from None
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise ValueError(f"task.{key} must be {size} finite numbers, got {value!r}")
    return tuple(float(v) for v in array)


def _check_positive(key: str, value: Any, allow_zero: bool = False) -> None:
    """ValueError naming task.<key> unless ``value`` is a finite number > 0 (>= 0 if allowed)."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"task.{key} must be a finite number {bound}, got {value!r}")


@dataclass(frozen=True)
class CartPoleConfig:
    """Cart-pole settings (docs/tasks.md#sec-3.1 to 3.4 and 4); plain values, so it doubles as the
    Hydra schema."""

    context_low: tuple[float, ...] = (0.8, 0.4)
    """Lower corner of the context box (masscart kg, half pole length m): -20 % [PAPER, 3.2]."""
    context_high: tuple[float, ...] = (1.2, 0.6)
    """Upper corner of the context box: +20 % of gymnasium's (1.0, 0.5) [PAPER, 3.2]."""
    gravity: float = 9.8
    """Gravitational acceleration (m/s^2), gymnasium's value."""
    masspole: float = 0.1
    """Pole mass (kg), gymnasium's value."""
    force_mag: float = 10.0
    """Magnitude of the push (N), gymnasium's value."""
    tau: float = 0.02
    """Time step (s) of the explicit Euler integration, gymnasium's value."""
    x_threshold: float = 2.4
    """Cart position limit (m): gymnasium's 2.4 [default, docs/tasks.md#sec-3.3]; 2.5 is
    paper-literal."""
    theta_threshold: float = 12 * 2 * math.pi / 360
    """Pole angle limit (rad): 12 degrees, computed exactly as gymnasium computes it."""
    max_steps: int = 500
    """Episode length limit: CartPole-v1's TimeLimit and the paper's 500."""
    init: str = "uniform"
    """Start state: "uniform" (gymnasium's reset, from the rng) [default, docs/tasks.md#sec-3.3] or
    "zero"
    (the paper's "initialized at the origin")."""
    init_range: float = 0.05
    """Half-width of the uniform start-state box, gymnasium's value."""
    init_mean: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
    """Mean of the initial search distribution [default, not from the paper]: unbiased, see the
    module docstring."""
    init_std: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    """Per-gain std of the initial search distribution [default, not from the paper]: uniform
    directions; measured in the module docstring."""

    def __post_init__(self) -> None:
        for key, size in (("context_low", 2), ("context_high", 2), ("init_mean", 4),
                          ("init_std", 4)):
            object.__setattr__(self, key, _as_floats(key, getattr(self, key), size))
        if not all(0 < lo < hi for lo, hi in zip(self.context_low, self.context_high, strict=True)):
            raise ValueError(
                "task.context_low and task.context_high must satisfy 0 < low < high per entry "
                f"(a mass and a length), got low={list(self.context_low)} "
                f"high={list(self.context_high)}"
            )
        if not all(s > 0 for s in self.init_std):
            raise ValueError(f"task.init_std must be > 0 per entry, got {list(self.init_std)}")
        for key in ("gravity", "masspole", "force_mag", "tau", "x_threshold", "theta_threshold"):
            _check_positive(key, getattr(self, key))
        _check_positive("init_range", self.init_range, allow_zero=True)
        if not isinstance(self.max_steps, int) or isinstance(self.max_steps, bool) or (
            self.max_steps < 1
        ):
            raise ValueError(f"task.max_steps must be an integer >= 1, got {self.max_steps!r}")
        if self.init not in INIT_MODES:
            raise ValueError(f"task.init must be one of {list(INIT_MODES)}, got {self.init!r}")


def push_right(thetas_t: Array, states: Array) -> Array:
    """Actions a = 1[theta . float32(s) > 0] as bools (n,); thetas_t (4, n), states (4, n).

    The dot product is summed in the fixed order ((t0 o0 + t1 o1) + t2 o2) + t3 o3, in float64.
    """
    products = thetas_t * states.astype(np.float32)
    return products[0] + products[1] + products[2] + products[3] > 0


def euler_step(
    states: Array,
    right: Array,
    total_mass: Array,
    polemass_length: Array,
    length: Array,
    cfg: CartPoleConfig,
) -> Array:
    """One CartPoleEnv.step in gymnasium's operation order: states (4, n) -> (4, n).

    ``right`` (n,) bools (the actions); ``total_mass``, ``polemass_length``, ``length`` (n,) are
    the per-episode physics from the contexts (see ``episode_physics``).
    """
    x, x_dot, theta, theta_dot = states
    # +force_mag or -force_mag exactly (2F - F = F is exact), cheaper than np.where
    force = right * (2.0 * cfg.force_mag) - cfg.force_mag
    costheta = np.cos(theta)
    sintheta = np.sin(theta)
    temp = (force + polemass_length * np.square(theta_dot) * sintheta) / total_mass
    thetaacc = (cfg.gravity * sintheta - costheta * temp) / (
        length * (4.0 / 3.0 - cfg.masspole * np.square(costheta) / total_mass)
    )
    xacc = temp - polemass_length * thetaacc * costheta / total_mass
    return states + cfg.tau * np.array((x_dot, xacc, theta_dot, thetaacc))


def episode_physics(contexts: Array, cfg: CartPoleConfig) -> tuple[Array, Array, Array]:
    """(total_mass, polemass_length, length), each (n,), from contexts (n, 2) = (masscart, length),
    formed exactly as gymnasium's ``__init__`` forms its scalars."""
    masscart, length = contexts[:, 0], contexts[:, 1]
    return cfg.masspole + masscart, cfg.masspole * length, length.copy()


def simulate(
    thetas: Array, contexts: Array, initial_states: Array, cfg: CartPoleConfig
) -> dict[str, np.ndarray]:
    """Batched episodes: thetas (n, 4), contexts (n, 2), initial_states (n, 4) float64.

    Returns ``steps`` (n,) int64 (executed steps, the failing one included), ``pole_fell`` and
    ``cart_off_track`` (n,) bools (which limit ended the episode; both False if it ran to
    ``max_steps``). Ended episodes are dropped from the working vectors.
    """
    n = thetas.shape[0]
    steps = np.full(n, cfg.max_steps, dtype=np.int64)
    pole_fell = np.zeros(n, dtype=bool)
    off_track = np.zeros(n, dtype=bool)
    live = np.arange(n)
    states, thetas_t = initial_states.T.copy(), thetas.T.copy()
    physics = episode_physics(contexts, cfg)
    for step in range(1, cfg.max_steps + 1):
        if live.size == 0:
            break
        states = euler_step(states, push_right(thetas_t, states), *physics, cfg)
        # |v| > limit is gymnasium's strict v < -limit or v > limit (negation is exact)
        fell = np.abs(states[2]) > cfg.theta_threshold
        off = np.abs(states[0]) > cfg.x_threshold
        done = fell | off
        if np.count_nonzero(done):
            ended = live[done]
            steps[ended], pole_fell[ended], off_track[ended] = step, fell[done], off[done]
            keep = ~done
            live, states, thetas_t = live[keep], states[:, keep], thetas_t[:, keep]
            physics = tuple(p[keep] for p in physics)
    return {"steps": steps, "pole_fell": pole_fell, "cart_off_track": off_track}


class CartPole(Task):
    """Contextual CartPole-v1 with a linear bang-bang policy (see the module docstring).

    ``rollout(thetas (n, 4), contexts (n, 2), rng=None, initial_states=None)``: ``initial_states``
    (n, 4) float64 overrides the start-state draw; otherwise ``init="uniform"`` draws them from
    ``rng`` (episode i gets the same state as gymnasium's ``reset`` would draw i-th from the same
    generator) and ``init="zero"`` starts at rest at the origin.
    """

    name: ClassVar[str] = "cartpole"
    Config: ClassVar[type] = CartPoleConfig
    detail_names: ClassVar[tuple[str, ...]] = ("steps", "pole_fell", "cart_off_track")
    #: The vectorised physics keeps no state between rollouts (no gymnasium env is held).
    thread_safe_rollouts: ClassVar[bool] = True

    config: CartPoleConfig

    @property
    def context_low(self) -> Array:
        return np.array(self.config.context_low)

    @property
    def context_high(self) -> Array:
        return np.array(self.config.context_high)

    @property
    def init_mean(self) -> Array:
        return np.array(self.config.init_mean)

    @property
    def init_std(self) -> Array:
        return np.array(self.config.init_std)

    def initial_states(
        self, n: int, rng: np.random.Generator | None, initial_states: Any = None
    ) -> Array:
        """Start states (n, 4) float64: the validated ``initial_states`` if given, else drawn as
        configured by ``init`` (from ``rng`` for "uniform")."""
        if initial_states is not None:
            starts = np.asarray(initial_states, dtype=np.float64)
            if starts.shape != (n, 4):
                raise ValueError(f"cartpole: initial_states must have shape ({n}, 4), got "
                                 f"{starts.shape}")
            if not np.all(np.isfinite(starts)):
                raise ValueError("cartpole: initial_states contain NaN or inf")
            return starts
        if self.config.init == "zero":
            return np.zeros((n, 4))
        if not isinstance(rng, np.random.Generator):
            raise ValueError(
                'cartpole: init="uniform" draws the start states from rng, so rollout needs a '
                f"numpy.random.Generator (or initial_states), got {type(rng).__name__}"
            )
        r = self.config.init_range
        return rng.uniform(low=-r, high=r, size=(n, 4))

    def _rollout(
        self,
        thetas: Array,
        contexts: Array,
        rng: np.random.Generator | None,
        initial_states: Any = None,
        **kwargs: Any,
    ) -> Episodes:
        if kwargs:
            raise ValueError(
                f"cartpole: unexpected arguments {sorted(kwargs)}; allowed: initial_states"
            )
        starts = self.initial_states(thetas.shape[0], rng, initial_states)
        details = simulate(thetas, contexts, starts, self.config)
        return Episodes(details["steps"].astype(np.float64), details)
