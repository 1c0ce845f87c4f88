"""The npss tasks as episodic black-box Gymnasium environments.

In the style of fancy-gym's movement-primitive environments, one ``step`` is one whole episode:
``reset`` draws a context and shows it as the observation, ``step(theta)`` runs the episode with
the policy parameters ``theta`` and returns its return as the reward, ``terminated=True``,
``truncated=False`` and the task's per-episode details (``detail_names``) in ``info``.

| item              | value                                                                 |
|-------------------|-----------------------------------------------------------------------|
| observation       | the context c: ``Box(task.context_low, task.context_high)``, float64  |
| action            | theta: ``Box(task.param_low, task.param_high)``, float64 (default:    |
|                   | unbounded, as fancy-gym's movement-primitive parameters)              |
| reward            | the episode's return, as ``task.evaluate`` computes it                |
| info of ``step``  | ``{name: value}`` for ``task.detail_names``, as Python scalars        |
| ``reset`` options | ``{"context": c}``, shape (d_c,): run this context instead of drawing |
|                   | one; the vector environment takes ``{"contexts": C}``, shape (n, d_c) |

Ids, registered by :func:`register_environments` when this module is imported:

| id                              | task             |
|---------------------------------|------------------|
| ``npss/HoleReaching-v0``        | ``hole``         |
| ``npss/HoleReachingToolbox-v0`` | ``hole_toolbox`` |
| ``npss/ContextualCartPole-v0``  | ``cartpole``     |

gymnasium < 1.0 imports the module itself through the ``gymnasium.envs`` entry point, so
``gymnasium.make(id)`` needs no import there. gymnasium >= 1.0 no longer loads entry points: import
the module first (``import npss.environments``, or ``gymnasium.register_envs(npss.environments)``
to keep linters quiet), or name it in the id, ``gymnasium.make("npss.environments:" + id)``.

``gymnasium.make(id, **options)`` passes ``options`` to ``npss.make_task`` as config overrides.
``gymnasium.make_vec(id, num_envs=n, **options)`` builds :class:`EpisodicTaskVectorEnv`, which
runs the n episodes of a step in one ``task.rollout`` call (gymnasium >= 1.0; older versions
fall back to gymnasium's own vectorisation of the single environment). Any npss task works
without an id: ``EpisodicTaskEnv("quadratic", noise_std=0.1)``.

Random numbers. Everything random comes from the environment's generator ``np_random``, which
``reset(seed=s)`` sets to ``numpy.random.default_rng(s)`` (gymnasium's ``seeding.np_random`` builds
the same generator); ``reset()`` without a seed keeps drawing from it. In this order:

* single environment: ``reset`` draws the context, ``task.sample_contexts(1, np_random)[0]``,
  unless ``options["context"]`` gives it (then nothing is drawn); ``step`` runs
  ``task.rollout(theta[None], c[None], np_random)``, which draws the episode's own randomness
  (cart-pole start states, quadratic return noise; nothing for hole reaching). ``step`` returns
  the same context as its observation and draws nothing more. So
  ``reset(seed=s); step(theta)`` returns ``task.evaluate(theta[None], c[None], rng)[0]`` with
  ``rng = np.random.default_rng(s)`` and ``c = task.sample_contexts(1, rng)[0]`` drawn first.
* vector environment (n episodes): ``reset`` draws ``task.sample_contexts(n, np_random)`` (or takes
  ``options["contexts"]``); ``step(thetas)`` runs ``task.rollout(thetas, contexts, np_random)``
  and then, autoresetting in the same step, draws the next n contexts. So batch k of a run seeded
  with s equals ``task.evaluate(thetas_k, C_k, rng)`` with ``rng = np.random.default_rng(s)`` and
  ``C_k = task.sample_contexts(n, rng)`` drawn just before it. With n = 1 this is exactly the
  sequence of the single environment (``reset(seed=s)``, ``step``, ``reset()``, ``step``, ...).

Autoreset (vector environment): ``AutoresetMode.SAME_STEP`` by default. Every episode ends at
every step, so ``step`` returns the contexts of the next batch as observations and, as gymnasium's
``SyncVectorEnv`` does in that mode, the finished episodes in ``info["final_obs"]`` (an object
array of contexts) and ``info["final_info"]`` (the details as (n,) arrays), each with its
``"_key"`` mask. ``autoreset_mode="Disabled"`` returns the finished contexts and the details at the
top level of ``info`` instead and needs a ``reset`` before the next ``step``. NEXT_STEP is not
offered: it would spend every other step on resets. ``gymnasium.make_vec(id,
vectorization_mode="sync")`` still gives gymnasium's own ``SyncVectorEnv`` over single
environments.

A ``step`` without a ``reset`` since the last episode raises ``gymnasium.error.ResetNeeded``;
an action of the wrong shape, with NaN or inf, or outside a bounded parameter box raises a
ValueError naming the environment.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

# Submodules, not ``gymnasium.*`` attributes: gymnasium < 1.0 imports this module through its
# "gymnasium.envs" entry point while ``import gymnasium`` is still running.
from gymnasium import spaces
from gymnasium.core import Env
from gymnasium.envs.registration import register, registry
from gymnasium.error import ResetNeeded
from gymnasium.vector.utils import batch_space

from npss.tasks import Task, make_task
from npss.tasks.base import Array

try:
    from gymnasium.vector import AutoresetMode, VectorEnv
except ImportError:  # gymnasium < 1.0: the single environment only
    AutoresetMode = VectorEnv = None  # type: ignore[assignment,misc]

#: Gymnasium id -> npss task name.
ENVIRONMENTS: dict[str, str] = {
    "npss/HoleReaching-v0": "hole",
    "npss/HoleReachingToolbox-v0": "hole_toolbox",
    "npss/ContextualCartPole-v0": "cartpole",
}

ENTRY_POINT = "npss.environments:EpisodicTaskEnv"
VECTOR_ENTRY_POINT = "npss.environments:EpisodicTaskVectorEnv"


def register_environments() -> None:
    """Register the ids of ``ENVIRONMENTS`` with gymnasium (ids already registered are kept),
    each with ``entry_point`` (``gymnasium.make``) and ``vector_entry_point``
    (``gymnasium.make_vec``). Idempotent; a task that is not installed fails only at ``make``."""
    vector_entry_point = VECTOR_ENTRY_POINT if VectorEnv is not None else None
    for env_id, task in ENVIRONMENTS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=ENTRY_POINT, vector_entry_point=vector_entry_point,
                     kwargs={"task": task})


def context_space(task: Task) -> spaces.Box:
    """The observation space: the task's context box, float64."""
    return spaces.Box(task.context_low, task.context_high, dtype=np.float64)


def param_space(task: Task) -> spaces.Box:
    """The action space: the task's parameter box (``param_low``, ``param_high``), float64."""
    low = np.asarray(task.param_low, dtype=np.float64)
    high = np.asarray(task.param_high, dtype=np.float64)
    if low.shape != (task.param_dim,) or high.shape != (task.param_dim,):
        raise ValueError(
            f"{task.name}: param_low and param_high must have shape ({task.param_dim},), got "
            f"{low.shape} and {high.shape}"
        )
    return spaces.Box(low, high, dtype=np.float64)


def _build_task(task: str | Task, options: dict[str, Any]) -> Task:
    if isinstance(task, Task):
        if options:
            raise ValueError(
                f"task options {sorted(options)} need a task name, not a built {task.name!r} task"
            )
        return task
    if not isinstance(task, str):
        raise TypeError(f"task must be a task name or an npss Task, got {type(task).__name__}")
    return make_task(task, **options)


def _check_render_mode(render_mode: str | None) -> None:
    if render_mode is not None:
        raise ValueError(f"npss environments do not render; render_mode must be None, "
                         f"got {render_mode!r}")


def _check_actions(action: Any, space: spaces.Box, where: str) -> Array:
    """``action`` as a float64 array of the space's shape, finite and inside the box."""
    try:
        array = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(
            f"{where}: the action (theta) must be an array of numbers of shape {space.shape}, "
            f"got {type(action).__name__}"
        ) from None
    if array.shape != space.shape:
        raise ValueError(
            f"{where}: the action (theta) must have shape {space.shape}, got {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        bad = _indices(~np.isfinite(array))
        raise ValueError(f"{where}: the action (theta) contains NaN or inf at index {bad}")
    outside = (array < space.low) | (array > space.high)
    if np.any(outside):
        bad = _indices(outside)
        raise ValueError(f"{where}: the action (theta) is outside the parameter box at index "
                         f"{bad}")
    return array


def _indices(mask: np.ndarray) -> str:
    """The first five True entries of ``mask`` as "0, 3" (1-D) or "(0, 1), (2, 0)", and "..."
    if there are more."""
    found = np.argwhere(mask)
    shown = [str(int(i[0])) if mask.ndim == 1 else str(tuple(int(k) for k in i))
             for i in found[:5]]
    return ", ".join(shown) + (", ..." if len(found) > 5 else "")


def _given_contexts(
    task: Task, options: dict[str, Any] | None, key: str, shape: tuple[int, ...], where: str
) -> Array | None:
    """``options[key]`` checked against the task's box (shape ``shape``), or None if absent."""
    options = {} if options is None else dict(options)
    given = options.pop(key, None)
    if options:
        raise ValueError(f"{where}: unknown reset options {sorted(options)}; allowed: {key!r}")
    if given is None:
        return None
    try:
        contexts = np.asarray(given, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: options[{key!r}] must be numbers of shape {shape}") from None
    if contexts.shape != shape:
        raise ValueError(f"{where}: options[{key!r}] must have shape {shape}, got "
                         f"{contexts.shape}")
    if not np.all(np.isfinite(contexts)):
        raise ValueError(f"{where}: options[{key!r}] contains NaN or inf")
    return task.check_contexts(contexts.reshape(-1, task.context_dim)).reshape(shape)


class EpisodicTaskEnv(Env):
    """One npss task as an episodic black-box environment: one ``step`` is one episode.

    ``EpisodicTaskEnv(task="hole", render_mode=None, **options)`` builds
    ``npss.make_task(task, **options)`` (or takes a built Task, then without options). The
    random numbers are drawn as the module docstring describes.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, task: str | Task = "hole", render_mode: str | None = None,
                 **options: Any) -> None:
        _check_render_mode(render_mode)
        self.task = _build_task(task, options)
        self.render_mode = None
        self.observation_space = context_space(self.task)
        self.action_space = param_space(self.task)
        self._context: Array | None = None

    @property
    def _where(self) -> str:
        return self.spec.id if self.spec is not None else f"EpisodicTaskEnv({self.task.name})"

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Array, dict[str, Any]]:
        """Seed ``np_random`` if ``seed`` is given, then draw the context (unless
        ``options["context"]`` gives it): ``(context, {})``."""
        super().reset(seed=seed)
        shape = (self.task.context_dim,)
        context = _given_contexts(self.task, options, "context", shape, self._where)
        if context is None:
            context = self.task.sample_contexts(1, self.np_random)[0]
        self._context = context
        return context.copy(), {}

    def step(self, action: Any) -> tuple[Array, float, bool, bool, dict[str, Any]]:
        """Run one episode with theta = ``action`` in the current context: ``(context, return,
        True, False, details)``."""
        if self._context is None:
            raise ResetNeeded(f"{self._where}: every step is a whole episode; call reset() "
                              "before the next step")
        theta = _check_actions(action, self.action_space, self._where)
        context, self._context = self._context, None
        episodes = self.task.rollout(theta[None], context[None], self.np_random)
        info = {name: episodes.details[name][0].item() for name in self.task.detail_names}
        return context.copy(), float(episodes.returns[0]), True, False, info

    def render(self) -> None:
        """Nothing to render."""
        return None


class EpisodicTaskVectorEnv(VectorEnv if VectorEnv is not None else object):  # type: ignore[misc]
    """``num_envs`` episodes of one npss task per ``step``, run in one ``task.rollout`` call.

    ``EpisodicTaskVectorEnv(num_envs, task="hole", autoreset_mode="SameStep", render_mode=None,
    **options)`` (gymnasium >= 1.0); ``gymnasium.make_vec(id, num_envs=n, **options)`` builds it.
    Observations (n, d_c) and actions (n, D) are float64; rewards (n,) float64, terminations all
    True, truncations all False. Random numbers and autoreset: see the module docstring.
    """

    #: Also set per instance, with the chosen ``autoreset_mode``.
    metadata: ClassVar[dict[str, Any]] = {"render_modes": [], "autoreset_mode": "SameStep"}

    def __init__(
        self,
        num_envs: int,
        task: str | Task = "hole",
        autoreset_mode: AutoresetMode | str = "SameStep",
        render_mode: str | None = None,
        **options: Any,
    ) -> None:
        if VectorEnv is None:
            raise ImportError("the vector environment needs gymnasium >= 1.0")
        _check_render_mode(render_mode)
        ok = isinstance(num_envs, int | np.integer) and not isinstance(num_envs, bool)
        if not ok or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode not in (AutoresetMode.SAME_STEP, AutoresetMode.DISABLED):
            raise ValueError(
                f"autoreset_mode must be {AutoresetMode.SAME_STEP.value!r} or "
                f"{AutoresetMode.DISABLED.value!r}, got {autoreset_mode!r}"
            )
        self.task = _build_task(task, options)
        self.num_envs = int(num_envs)
        self.autoreset_mode = mode
        self.metadata = {"render_modes": [], "autoreset_mode": mode}
        self.render_mode = None
        self.single_observation_space = context_space(self.task)
        self.single_action_space = param_space(self.task)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._contexts: Array | None = None

    @property
    def _where(self) -> str:
        if self.spec is not None:
            return f"{self.spec.id} (vector)"
        return f"EpisodicTaskVectorEnv({self.task.name})"

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Array, dict[str, Any]]:
        """Seed ``np_random`` if ``seed`` is given, then draw ``num_envs`` contexts (unless
        ``options["contexts"]`` gives them): ``(contexts, {})``."""
        super().reset(seed=seed)
        shape = (self.num_envs, self.task.context_dim)
        contexts = _given_contexts(self.task, options, "contexts", shape, self._where)
        if contexts is None:
            contexts = self.task.sample_contexts(self.num_envs, self.np_random)
        self._contexts = contexts
        return contexts.copy(), {}

    def step(
        self, actions: Any
    ) -> tuple[Array, Array, np.ndarray, np.ndarray, dict[str, Any]]:
        """Run the ``num_envs`` episodes (thetas = ``actions``, (n, D)) in the current contexts:
        ``(observations, returns, terminations, truncations, infos)``."""
        if self._contexts is None:
            raise ResetNeeded(f"{self._where}: autoreset is disabled; call reset() before the "
                              "next step")
        thetas = _check_actions(actions, self.action_space, self._where)
        contexts, self._contexts = self._contexts, None
        episodes = self.task.rollout(thetas, contexts, self.np_random)
        n = self.num_envs
        rewards = np.array(episodes.returns, dtype=np.float64)
        terminations, truncations = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
        details: dict[str, Any] = {}
        for name in self.task.detail_names:
            details[name] = np.asarray(episodes.details[name])
            details[f"_{name}"] = np.ones(n, dtype=bool)
        if self.autoreset_mode == AutoresetMode.DISABLED:
            return contexts, rewards, terminations, truncations, details
        final_obs = np.empty(n, dtype=object)
        for i in range(n):
            final_obs[i] = contexts[i]
        infos = {
            "final_obs": final_obs,
            "_final_obs": np.ones(n, dtype=bool),
            "final_info": details,
            "_final_info": np.ones(n, dtype=bool),
        }
        self._contexts = self.task.sample_contexts(n, self.np_random)
        return self._contexts.copy(), rewards, terminations, truncations, infos

    def render(self) -> None:
        """Nothing to render."""
        return None


register_environments()

__all__ = [
    "ENVIRONMENTS",
    "EpisodicTaskEnv",
    "EpisodicTaskVectorEnv",
    "context_space",
    "param_space",
    "register_environments",
]
