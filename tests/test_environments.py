"""The tasks as Gymnasium environments (npss/environments.py).

References: gymnasium's own ``check_env`` and ``SyncVectorEnv`` (same-step autoreset), and
``task.evaluate`` / ``task.rollout`` consuming a ``numpy.random.default_rng(seed)`` in the order
that the module docstring of npss/environments.py documents.
"""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from npss.environments import (
    ENVIRONMENTS,
    EpisodicTaskEnv,
    EpisodicTaskVectorEnv,
    register_environments,
)
from npss.tasks import make_task
from npss.tasks.quadratic import Quadratic

ALL_IDS = list(ENVIRONMENTS)
IDS = ["npss/HoleReaching-v0", "npss/ContextualCartPole-v0"]  # the tasks that exist for sure

#: check_env's advice for unbounded or unnormalised Box actions: the parameter box is unbounded
#: by design (theta is searched with a Gaussian).
EXPECTED_WARNINGS = ("infinity", "symmetric and normalized")


@pytest.fixture(autouse=True)
def registered():
    register_environments()


def thetas_for(task, n, seed=0):
    rng = np.random.default_rng(seed)
    return task.init_mean + task.init_std * rng.standard_normal((n, task.param_dim))


def run_check_env(env, **kwargs) -> list[str]:
    """check_env's warnings other than the expected ones (it raises on failures)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, **kwargs)
    return [str(w.message) for w in caught
            if not any(text in str(w.message) for text in EXPECTED_WARNINGS)]


# -- check_env and registration ---------------------------------------------------------------
@pytest.mark.parametrize("env_id", ALL_IDS)
def test_check_env(env_id):
    env = gymnasium.make(env_id)
    assert run_check_env(env.unwrapped) == []
    # the wrapped env from make passes too (check_env only adds its note about the wrappers)
    unexpected = run_check_env(env)
    assert all("different from the unwrapped" in text for text in unexpected), unexpected


def test_check_env_with_random_returns():
    """A task with return noise: check_env's seeded determinism checks still hold."""
    # no spec without make, so nothing for the render check to build (there is no rendering)
    env = EpisodicTaskEnv("quadratic", noise_std=0.5)
    assert run_check_env(env, skip_render_check=True) == []


def test_registered_ids_with_vector_entry_points():
    register_environments()  # again: idempotent, no re-registration warnings
    for env_id, task in ENVIRONMENTS.items():
        spec = gymnasium.spec(env_id)
        assert spec.kwargs == {"task": task}
        assert spec.entry_point == "npss.environments:EpisodicTaskEnv"
        assert spec.vector_entry_point == "npss.environments:EpisodicTaskVectorEnv"
        assert spec.max_episode_steps is None


def test_module_prefixed_id_and_options():
    env = gymnasium.make("npss.environments:npss/ContextualCartPole-v0", init="zero",
                         max_steps=50)
    assert env.unwrapped.task.config.init == "zero" and env.unwrapped.task.config.max_steps == 50
    with pytest.raises(ValueError, match=r"unknown option task\.no_such_key"):
        gymnasium.make("npss/HoleReaching-v0", no_such_key=1)
    with pytest.raises(ValueError, match="render_mode must be None"):
        EpisodicTaskEnv("hole", render_mode="human")


# -- spaces -------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ALL_IDS)
def test_spaces_match_the_boxes(env_id):
    env = gymnasium.make(env_id)
    task = env.unwrapped.task
    assert task.name == ENVIRONMENTS[env_id]
    obs, act = env.observation_space, env.action_space
    assert obs.dtype == act.dtype == np.float64
    assert obs.shape == (task.context_dim,) and act.shape == (task.param_dim,)
    np.testing.assert_array_equal(obs.low, task.context_low)
    np.testing.assert_array_equal(obs.high, task.context_high)
    np.testing.assert_array_equal(act.low, task.param_low)
    np.testing.assert_array_equal(act.high, task.param_high)
    vec = gymnasium.make_vec(env_id, num_envs=3)
    assert isinstance(vec, EpisodicTaskVectorEnv)
    assert vec.single_observation_space == obs and vec.single_action_space == act
    assert vec.observation_space.shape == (3, task.context_dim)
    assert vec.action_space.shape == (3, task.param_dim)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP


def test_default_parameter_box_is_unbounded():
    for name in ("hole", "cartpole", "quadratic"):
        task = make_task(name)
        assert task.param_low.shape == task.param_high.shape == (task.param_dim,)
        assert np.all(task.param_low == -np.inf) and np.all(task.param_high == np.inf)


class BoxedQuadratic(Quadratic):
    """A quadratic task with a bounded parameter box."""

    @property
    def param_low(self):
        return np.full(self.param_dim, -2.0)

    @property
    def param_high(self):
        return np.full(self.param_dim, 3.0)


def test_bounded_parameter_box_is_the_action_space():
    env = EpisodicTaskEnv(BoxedQuadratic())
    np.testing.assert_array_equal(env.action_space.low, np.full(10, -2.0))
    np.testing.assert_array_equal(env.action_space.high, np.full(10, 3.0))
    env.reset(seed=0)
    theta = np.zeros(10)
    theta[4] = 3.5
    with pytest.raises(ValueError, match=r"outside the parameter box at index 4$"):
        env.step(theta)
    env.step(np.full(10, 3.0))  # the bounds themselves are inside
    with pytest.raises(ValueError, match="need a task name"):
        EpisodicTaskEnv(BoxedQuadratic(), noise_std=1.0)


# -- returns equal task.evaluate ---------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_returns_equal_evaluate(env_id):
    """reset(seed=s) draws the context from default_rng(s), step's rollout continues it."""
    env = gymnasium.make(env_id)
    task = make_task(ENVIRONMENTS[env_id])
    thetas = thetas_for(task, 4)
    for seed, theta in enumerate(thetas):
        obs, info = env.reset(seed=seed)
        assert info == {}
        rng = np.random.default_rng(seed)
        context = task.sample_contexts(1, rng)
        episodes = task.rollout(theta[None], context, rng)
        np.testing.assert_array_equal(obs, context[0])
        next_obs, reward, terminated, truncated, info = env.step(theta)
        assert reward == episodes.returns[0] and type(reward) is float
        assert terminated is True and truncated is False
        np.testing.assert_array_equal(next_obs, context[0])  # the same context
        assert list(info) == list(task.detail_names)
        for name, value in info.items():
            assert value == episodes.details[name][0]
            assert type(value) in (int, float, bool), (name, type(value))


@pytest.mark.parametrize("env_id", IDS)
def test_unseeded_episodes_continue_the_generator(env_id):
    """Episodes after one seeded reset equal evaluate, context by context, on one generator."""
    env = gymnasium.make(env_id)
    task = env.unwrapped.task
    thetas = thetas_for(task, 5, seed=1)
    rewards, contexts = [], []
    for i, theta in enumerate(thetas):
        obs, _ = env.reset(seed=7) if i == 0 else env.reset()
        contexts.append(obs)
        rewards.append(env.step(theta)[1])
    rng = np.random.default_rng(7)
    for i, theta in enumerate(thetas):
        context = task.sample_contexts(1, rng)
        np.testing.assert_array_equal(contexts[i], context[0])
        assert rewards[i] == task.evaluate(theta[None], context, rng)[0]


@pytest.mark.parametrize("env_id", IDS)
def test_given_contexts_equal_batched_evaluate(env_id):
    """With options["context"] nothing is drawn for the context: a run of episodes equals one
    evaluate call on the same generator (tasks draw episode by episode)."""
    env = gymnasium.make(env_id)
    task = env.unwrapped.task
    thetas = thetas_for(task, 6, seed=2)
    contexts = task.sample_contexts(6, np.random.default_rng(3))
    rewards = []
    for i in range(6):
        obs, _ = env.reset(seed=11 if i == 0 else None, options={"context": contexts[i]})
        np.testing.assert_array_equal(obs, contexts[i])
        rewards.append(env.step(thetas[i])[1])
    expected = task.evaluate(thetas, contexts, np.random.default_rng(11))
    np.testing.assert_array_equal(rewards, expected)


def test_random_returns_equal_evaluate():
    env = EpisodicTaskEnv("quadratic", noise_std=0.3)
    theta = np.zeros(10)
    obs, _ = env.reset(seed=5)
    reward = env.step(theta)[1]
    rng = np.random.default_rng(5)
    context = env.task.sample_contexts(1, rng)
    np.testing.assert_array_equal(obs, context[0])
    assert reward == env.task.evaluate(theta[None], context, rng)[0]


# -- seeding ------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_episodes(env_id):
    first, second = gymnasium.make(env_id), gymnasium.make(env_id)
    theta = first.unwrapped.task.init_mean
    results = []
    for env in (first, second, first):
        obs, _ = env.reset(seed=3)
        results.append((obs, *env.step(theta)))
    for obs, next_obs, *rest in results[1:]:
        np.testing.assert_array_equal(obs, results[0][0])
        np.testing.assert_array_equal(next_obs, results[0][1])
        assert rest == list(results[0][2:])  # reward, terminated, truncated, info
    obs_other, _ = first.reset(seed=4)
    assert not np.array_equal(obs_other, results[0][0])


def test_seed_sets_the_documented_generator():
    env = EpisodicTaskEnv("cartpole")
    env.reset(seed=21, options={"context": env.task.context_low})
    state = np.random.default_rng(21).bit_generator.state
    assert env.np_random.bit_generator.state == state


# -- the vector form ----------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_vector_equals_evaluate(env_id):
    """Batch k equals evaluate(thetas_k, C_k, rng), C_k drawn from rng just before it."""
    n = 7
    vec = gymnasium.make_vec(env_id, num_envs=n)
    task = vec.task
    rng = np.random.default_rng(13)
    obs, info = vec.reset(seed=13)
    assert info == {}
    for k in range(3):
        thetas = thetas_for(task, n, seed=k)
        contexts = task.sample_contexts(n, rng)
        episodes = task.rollout(thetas, contexts, rng)
        np.testing.assert_array_equal(obs, contexts)
        obs, rewards, terminated, truncated, info = vec.step(thetas)
        assert rewards.dtype == np.float64
        np.testing.assert_array_equal(rewards, episodes.returns)
        np.testing.assert_array_equal(terminated, np.ones(n, dtype=bool))
        np.testing.assert_array_equal(truncated, np.zeros(n, dtype=bool))
        np.testing.assert_array_equal(np.stack(info["final_obs"]), contexts)
        assert info["_final_obs"].all() and info["_final_info"].all()
        for name in task.detail_names:
            np.testing.assert_array_equal(info["final_info"][name], episodes.details[name])
            assert info["final_info"][f"_{name}"].all()
    np.testing.assert_array_equal(obs, task.sample_contexts(n, rng))  # autoreset: the next batch


@pytest.mark.parametrize("env_id", IDS)
def test_vector_of_one_equals_the_single_env(env_id):
    single, vec = gymnasium.make(env_id), gymnasium.make_vec(env_id, num_envs=1)
    thetas = thetas_for(single.unwrapped.task, 4, seed=5)
    vec_obs, _ = vec.reset(seed=17)
    for i, theta in enumerate(thetas):
        obs, _ = single.reset(seed=17) if i == 0 else single.reset()
        np.testing.assert_array_equal(vec_obs[0], obs)
        _, reward, _, _, info = single.step(theta)
        vec_obs, rewards, _, _, infos = vec.step(theta[None])
        assert rewards[0] == reward
        assert {name: infos["final_info"][name][0] for name in info} == info


@pytest.mark.parametrize("env_id", IDS)
def test_vector_equals_single_envs_on_given_contexts(env_id):
    n = 5
    single, vec = gymnasium.make(env_id), gymnasium.make_vec(env_id, num_envs=n)
    task = vec.task
    thetas = thetas_for(task, n, seed=8)
    contexts = task.sample_contexts(n, np.random.default_rng(9))
    obs, _ = vec.reset(seed=2, options={"contexts": contexts})
    np.testing.assert_array_equal(obs, contexts)
    rewards = vec.step(thetas)[1]
    for i in range(n):
        single.reset(seed=2 if i == 0 else None, options={"context": contexts[i]})
        assert single.step(thetas[i])[1] == rewards[i]


def same_structure(ours, theirs, path="info"):
    """The same keys, array shapes and dtypes, recursively."""
    assert type(ours) is type(theirs), path
    if isinstance(ours, dict):
        assert sorted(ours) == sorted(theirs), path
        for key in ours:
            same_structure(ours[key], theirs[key], f"{path}[{key!r}]")
    elif isinstance(ours, np.ndarray):
        assert (ours.shape, ours.dtype) == (theirs.shape, theirs.dtype), path
        if ours.dtype == object:
            for i, (a, b) in enumerate(zip(ours, theirs, strict=True)):
                same_structure(a, b, f"{path}[{i}]")


@pytest.mark.parametrize("env_id", IDS)
def test_vector_matches_gymnasiums_same_step_vectorisation(env_id):
    """Our batched env returns what gymnasium's SyncVectorEnv of single envs returns in the
    same-step autoreset mode (values checked where no randomness is involved: given contexts,
    and the deterministic tasks)."""
    n = 4
    options = {"init": "zero"} if ENVIRONMENTS[env_id] == "cartpole" else {}  # deterministic
    sync = SyncVectorEnv([lambda: gymnasium.make(env_id, **options)] * n,
                         autoreset_mode=AutoresetMode.SAME_STEP)
    vec = gymnasium.make_vec(env_id, num_envs=n, **options)
    thetas = thetas_for(vec.task, n, seed=3)
    sync_obs, sync_info = sync.reset(seed=0)
    obs, info = vec.reset(seed=0, options={"contexts": sync_obs})
    same_structure((obs, info), (sync_obs, sync_info))
    ours, theirs = vec.step(thetas), sync.step(thetas)
    same_structure(ours[:4], theirs[:4], "step")
    same_structure(ours[4], theirs[4])
    np.testing.assert_array_equal(ours[1], theirs[1])
    np.testing.assert_array_equal(np.stack(ours[4]["final_obs"]),
                                  np.stack(theirs[4]["final_obs"]))
    for name in vec.task.detail_names:
        np.testing.assert_array_equal(ours[4]["final_info"][name], theirs[4]["final_info"][name])


def test_vector_without_autoreset():
    n = 3
    vec = gymnasium.make_vec("npss/HoleReaching-v0", num_envs=n, autoreset_mode="Disabled")
    assert vec.metadata["autoreset_mode"] == AutoresetMode.DISABLED
    thetas = thetas_for(vec.task, n)
    obs, _ = vec.reset(seed=1)
    next_obs, rewards, _, _, info = vec.step(thetas)
    np.testing.assert_array_equal(next_obs, obs)  # the finished contexts
    np.testing.assert_array_equal(rewards, vec.task.evaluate(thetas, obs))
    assert sorted(info) == sorted([*vec.task.detail_names,
                                   *(f"_{name}" for name in vec.task.detail_names)])
    with pytest.raises(ResetNeeded, match="call reset"):
        vec.step(thetas)
    vec.reset()
    vec.step(thetas)


def test_vector_options_are_checked():
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        EpisodicTaskVectorEnv(0, "hole")
    with pytest.raises(ValueError, match="autoreset_mode must be 'SameStep' or 'Disabled'"):
        EpisodicTaskVectorEnv(2, "hole", autoreset_mode="NextStep")
    vec = EpisodicTaskVectorEnv(2, "cartpole")
    with pytest.raises(ValueError, match=r"options\['contexts'\] must have shape \(2, 2\)"):
        vec.reset(options={"contexts": [[1.0, 0.5]]})
    with pytest.raises(ValueError, match="outside the box"):
        vec.reset(options={"contexts": [[1.0, 0.5], [5.0, 0.5]]})


# -- bad actions and misuse ---------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_bad_actions_raise_clear_errors(env_id):
    env = gymnasium.make(env_id)
    d = env.unwrapped.task.param_dim
    env.reset(seed=0)
    theta = env.unwrapped.task.init_mean
    nan, inf = theta.copy(), theta.copy()
    nan[1], inf[-1] = np.nan, -np.inf
    cases = [
        (theta[:-1], rf"must have shape \({d},\), got \({d - 1},\)"),
        (theta[None], rf"must have shape \({d},\), got \(1, {d}\)"),
        (1.0, rf"must have shape \({d},\), got \(\)"),
        (["a"] * d, "must be an array of numbers"),
        (nan, r"contains NaN or inf at index 1$"),
        (inf, rf"contains NaN or inf at index {d - 1}$"),
    ]
    for action, match in cases:
        with pytest.raises(ValueError, match=f"{env_id}: the action .*{match}"):
            env.step(action)
    env.step(theta)  # a bad action does not use up the episode


@pytest.mark.parametrize("env_id", IDS)
def test_vector_bad_actions_raise_clear_errors(env_id):
    vec = gymnasium.make_vec(env_id, num_envs=3)
    d = vec.task.param_dim
    vec.reset(seed=0)
    thetas = thetas_for(vec.task, 3)
    nan = thetas.copy()
    nan[2, 0] = np.nan
    for actions, match in [(thetas[0], rf"must have shape \(3, {d}\), got \({d},\)"),
                           (thetas[:2], rf"must have shape \(3, {d}\), got \(2, {d}\)"),
                           (nan, r"contains NaN or inf at index \(2, 0\)$")]:
        with pytest.raises(ValueError, match=f"{env_id} \\(vector\\): the action .*{match}"):
            vec.step(actions)
    vec.step(thetas)


def test_one_step_per_reset():
    env = EpisodicTaskEnv("hole")
    theta = env.task.init_mean
    with pytest.raises(ResetNeeded, match="call reset"):
        env.step(theta)
    env.reset(seed=0)
    env.step(theta)
    with pytest.raises(ResetNeeded, match="every step is a whole episode"):
        env.step(theta)


def test_bad_reset_options():
    env = EpisodicTaskEnv("hole")
    with pytest.raises(ValueError, match=r"unknown reset options \['contexts'\]"):
        env.reset(options={"contexts": [[0.2, 1.0, 1.0]]})
    with pytest.raises(ValueError, match=r"options\['context'\] must have shape \(3,\)"):
        env.reset(options={"context": [0.2, 1.0]})
    with pytest.raises(ValueError, match=r"options\['context'\] contains NaN"):
        env.reset(options={"context": [0.2, np.nan, 1.0]})
    with pytest.raises(ValueError, match="outside the box"):
        env.reset(options={"context": [0.2, 9.0, 1.0]})
