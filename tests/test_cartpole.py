"""Tests of the contextual cart-pole (tasks/cartpole.py, docs/tasks.md#sec-3).

Independent references: the golden file (shared/golden/cartpole.json) and gymnasium's own
``CartPole-v1`` run step by step, with the context set on ``env.unwrapped`` as docs/tasks.md#sec-3.2
says.
"""

from __future__ import annotations

import json
import math
import time

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import golden_path
from npss.tasks import make_task
from npss.tasks.cartpole import CartPole, CartPoleConfig, episode_physics, euler_step, push_right

GOLDEN = golden_path("cartpole.json")
BALANCING = np.array([0.5, 1.0, 10.0, 2.0])


def gym_env(context, x_threshold=2.4):
    """gymnasium's CartPole-v1 with the context set as docs/tasks.md#sec-3.2 prescribes."""
    env = gym.make("CartPole-v1")
    u = env.unwrapped
    u.masscart, u.length = float(context[0]), float(context[1])
    u.total_mass = u.masspole + u.masscart
    u.polemass_length = u.masspole * u.length
    u.x_threshold = x_threshold
    return env


def gym_episode(env, theta, initial_state=None, seed=None):
    """(return, terminated) of one gymnasium episode of the policy 1[theta . obs > 0]."""
    obs, _ = env.reset(seed=seed)
    if initial_state is not None:
        env.unwrapped.state = np.array(initial_state, dtype=np.float64)
        obs = np.array(env.unwrapped.state, dtype=np.float32)
    total, terminated, truncated = 0.0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, _ = env.step(int(np.dot(theta, obs) > 0))
        total += reward
    return total, terminated


def golden_cases():
    data = json.loads(GOLDEN.read_text())
    for setting in data["settings"]:
        for key, expected in setting["returns"].items():
            yield pytest.param(setting, data["thetas"][key], expected,
                               id=f"{setting['label']}-{key}")


@pytest.mark.parametrize(("setting", "theta", "expected"), list(golden_cases()))
def test_golden_returns(setting, theta, expected):
    task = make_task("cartpole", x_threshold=setting["x_threshold"])
    episodes = task.rollout([theta], [[setting["masscart"], setting["length"]]],
                            initial_states=[setting["initial_state"]])
    assert episodes.returns.tolist() == [expected]
    assert episodes.details["steps"].tolist() == [expected]


def test_golden_seed0_state_is_the_rng_draw():
    """The golden start state is gymnasium's reset(seed=0), i.e. default_rng(0)'s first draw."""
    data = json.loads(GOLDEN.read_text())
    task = make_task("cartpole")
    state = task.initial_states(1, np.random.default_rng(0))
    np.testing.assert_array_equal(state[0], data["initial_state_seed0"])


def random_cases(rng, n):
    """n (theta, context, start) triples: half N(0, I), half near-balancing (long episodes)."""
    thetas = rng.standard_normal((n, 4))
    thetas[n // 2:] = BALANCING + rng.normal(scale=[1.0, 1.0, 6.0, 2.0], size=(n - n // 2, 4))
    contexts = rng.uniform([0.8, 0.4], [1.2, 0.6], size=(n, 2))
    starts = rng.uniform(-0.05, 0.05, size=(n, 4))
    return thetas, contexts, starts


@pytest.mark.parametrize(("x_threshold", "init"), [(2.4, "uniform"), (2.5, "uniform"),
                                                    (2.4, "zero")])
def test_random_episodes_match_gymnasium(x_threshold, init):
    rng = np.random.default_rng(int(x_threshold * 10) + len(init))
    thetas, contexts, starts = random_cases(rng, 200)
    if init == "zero":
        starts[:] = 0.0
    task = make_task("cartpole", x_threshold=x_threshold, init=init)
    # "zero" needs no rng and no initial_states; "uniform" gets the start states injected
    episodes = task.rollout(thetas, contexts, None, initial_states=None if init == "zero"
                            else starts)
    expected = [gym_episode(gym_env(c, x_threshold), t, s) for t, c, s in
                zip(thetas, contexts, starts, strict=True)]
    returns, terminated = np.array(expected).T
    np.testing.assert_array_equal(episodes.returns, returns)
    failed = episodes.details["pole_fell"] | episodes.details["cart_off_track"]
    np.testing.assert_array_equal(failed, terminated.astype(bool))
    # the test is only meaningful if it covers short, long-but-failing and full episodes
    assert np.any(returns < 50) and np.any((returns > 150) & (returns < 500))
    assert np.any(returns == 500)


def test_seeded_starts_reproduce_gymnasium_resets():
    """Nominal context, no injection: one generator drawn batch-wise == gymnasium's reset(seed)
    followed by reset() per episode."""
    rng = np.random.default_rng(7)
    thetas = rng.standard_normal((40, 4))
    thetas[::2] = BALANCING
    task = make_task("cartpole")
    returns = task.evaluate(thetas, np.tile([1.0, 0.5], (40, 1)), np.random.default_rng(123))
    env = gym.make("CartPole-v1")
    expected = [gym_episode(env, theta, seed=123 if i == 0 else None)[0]
                for i, theta in enumerate(thetas)]
    np.testing.assert_array_equal(returns, expected)


def test_state_trajectories_are_bit_identical_to_gymnasium():
    """Every float64 state of 80 episodes equals gymnasium's bit for bit (the returns alone are
    insensitive: last-bit differences rarely change an integer return within 500 steps)."""
    cfg = CartPoleConfig()
    thetas, contexts, starts = random_cases(np.random.default_rng(3), 80)
    starts[::4] *= 10.0  # larger states too
    physics = episode_physics(contexts, cfg)
    states, ours = starts.T.copy(), []
    for _ in range(cfg.max_steps):
        states = euler_step(states, push_right(thetas.T, states), *physics, cfg)
        ours.append(states)
    ours = np.array(ours)  # (T, 4, n)
    for i in range(80):
        env = gym_env(contexts[i]).unwrapped  # no observation-bound checker: states are large
        env.reset(seed=0)
        env.state, obs = starts[i].copy(), np.float32(starts[i])
        for step in range(cfg.max_steps):
            obs, _, terminated, _, _ = env.step(int(np.dot(thetas[i], obs) > 0))
            np.testing.assert_array_equal(ours[step, :, i], env.state)
            if terminated:
                break


def test_vectorised_trig_equals_gymnasium_scalar_trig():
    """gymnasium 1.x calls np.cos/np.sin on float64 scalars (0.29 used math.cos); the batched
    task calls them on arrays. SIMD array kernels could differ in the last bit, which would make
    chaotic episodes diverge, so pin that they agree on this machine."""
    angles = np.random.default_rng(0).uniform(-0.5, 0.5, 20_001)
    for batched, scalar, plain in ((np.cos, np.cos, math.cos), (np.sin, np.sin, math.sin)):
        values = batched(angles)
        np.testing.assert_array_equal(values, [scalar(a) for a in angles])
        np.testing.assert_array_equal(values, [plain(a) for a in angles])
        np.testing.assert_array_equal(batched(angles[:7]), values[:7])


def test_policy_acts_on_the_float32_observation():
    # theta . s > 0 in float64, but both entries round to the same float32: 0, push left
    states = np.array([[0.1 + 1e-12], [0.1], [0.0], [0.0]])
    assert not push_right(np.array([[1.0], [-1.0], [0.0], [0.0]]), states)[0]
    assert push_right(np.array([[1.0], [-0.999], [0.0], [0.0]]), states)[0]


@pytest.mark.parametrize(("index", "limit", "key"), [(0, 2.4, "cart_off_track"),
                                                     (2, 12 * 2 * math.pi / 360, "pole_fell")])
def test_limits_are_strict_and_the_failing_step_counts(index, limit, key):
    task = make_task("cartpole")
    starts = np.zeros((3, 4))
    starts[:, index] = [limit, np.nextafter(limit, np.inf), -np.nextafter(limit, np.inf)]
    # always push left, away from x = +2.4; theta_dot = 0 so theta is unchanged in step 1
    episodes = task.rollout(np.zeros((3, 4)), np.tile([1.0, 0.5], (3, 1)), initial_states=starts)
    assert episodes.returns[0] > 1 and episodes.returns[1:].tolist() == [1.0, 1.0]
    assert episodes.details[key][1:].all()
    expected = [gym_episode(gym_env([1.0, 0.5]), np.zeros(4), s)[0] for s in starts]
    np.testing.assert_array_equal(episodes.returns, expected)


def test_context_changes_the_dynamics():
    """Derived masses follow each episode's context (gymnasium's stale total_mass pitfall):
    changing only the cart mass or only the length changes the return of golden theta A."""
    task = make_task("cartpole")
    contexts = np.array([[1.0, 0.5], [0.8, 0.5], [1.2, 0.5], [1.0, 0.4], [1.0, 0.6]])
    starts = np.tile(json.loads(GOLDEN.read_text())["initial_state_seed0"], (5, 1))
    returns = task.evaluate(np.tile([0.0, 0.0, 1.0, 1.0], (5, 1)), contexts, initial_states=starts)
    assert returns[0] == 334 and np.all(returns[1:] != 334)


def test_same_seed_same_returns_and_rng_rules():
    task = make_task("cartpole")
    thetas, contexts, _ = random_cases(np.random.default_rng(0), 30)
    first = task.evaluate(thetas, contexts, np.random.default_rng(5))
    np.testing.assert_array_equal(first, task.evaluate(thetas, contexts,
                                                       np.random.default_rng(5)))
    with pytest.raises(ValueError, match="needs a numpy.random.Generator"):
        task.evaluate(thetas, contexts)
    with pytest.raises(ValueError, match="needs a numpy.random.Generator"):
        task.evaluate(thetas, contexts, 5)
    zero = make_task("cartpole", init="zero")
    np.testing.assert_array_equal(zero.evaluate(thetas, contexts),
                                  task.evaluate(thetas, contexts, initial_states=np.zeros((30, 4))))


@pytest.mark.parametrize(("starts", "match"), [(np.zeros((2, 4)), r"shape \(3, 4\)"),
                                               (np.zeros((3, 3)), r"shape \(3, 4\)"),
                                               (np.full((3, 4), np.nan), "NaN or inf")])
def test_bad_initial_states_raise(starts, match):
    with pytest.raises(ValueError, match=match):
        make_task("cartpole").evaluate(np.ones((3, 4)), np.tile([1.0, 0.5], (3, 1)),
                                        initial_states=starts)


def test_unknown_rollout_argument_raises():
    with pytest.raises(ValueError, match="unexpected arguments.*seed"):
        make_task("cartpole").rollout(np.ones((1, 4)), [[1.0, 0.5]], seed=3)


@pytest.mark.parametrize(("key", "value"), [
    ("context_low", [0.8]), ("context_low", [-0.1, 0.4]), ("context_high", [1.2, 0.3]),
    ("context_high", [1.2, float("nan")]), ("gravity", 0.0), ("masspole", -0.1),
    ("force_mag", float("inf")), ("tau", "0.02"), ("x_threshold", -2.4), ("theta_threshold", 0),
    ("max_steps", 0), ("max_steps", 2.5), ("max_steps", True), ("init", "gauss"),
    ("init_range", -0.05), ("init_mean", [0.0, 0.0, 0.0]), ("init_std", [1.0, 1.0, 0.0, 1.0]),
    ("init_std", "abcd"),
])
def test_invalid_config_values_name_the_key(key, value):
    with pytest.raises(ValueError, match=f"task.{key}"):
        make_task("cartpole", **{key: value})


def test_config_normalises_sequences_and_stays_hashable():
    cfg = CartPoleConfig(context_low=[0.9, 0.45], init_std=np.ones(4))
    assert cfg.context_low == (0.9, 0.45) and cfg.init_std == (1.0,) * 4
    assert hash(cfg) == hash(CartPoleConfig(context_low=(0.9, 0.45)))
    assert CartPoleConfig().theta_threshold == make_task("cartpole").config.theta_threshold
    assert CartPoleConfig().theta_threshold == gym.make("CartPole-v1").unwrapped.\
        theta_threshold_radians


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), power=st.integers(-20, 20))
def test_returns_invariant_to_power_of_two_scaling_and_mirroring(seed, power):
    """1[theta . o > 0] ignores exact (power-of-two) scaling of theta, and the dynamics are odd:
    s -> -s with the same theta mirrors the episode (no exact-zero scores with continuous draws).
    """
    thetas, contexts, starts = random_cases(np.random.default_rng(seed), 8)
    task = CartPole()
    returns = task.evaluate(thetas, contexts, initial_states=starts)
    np.testing.assert_array_equal(
        task.evaluate(np.ldexp(thetas, power), contexts, initial_states=starts), returns)
    np.testing.assert_array_equal(task.evaluate(thetas, contexts, initial_states=-starts), returns)


def test_initial_distribution_matches_the_documented_statistics():
    """Module docstring: N(0, I) gives mean 60.5, P(500) = 3.2 %, P(>= 100) = 15.5 %."""
    task = make_task("cartpole")
    rng = np.random.default_rng(11)
    thetas = task.init_mean + task.init_std * rng.standard_normal((20_000, 4))
    returns = task.evaluate(thetas, task.sample_contexts(20_000, rng), rng)
    assert abs(returns.mean() - 60.5) < 3.0            # std of the mean ~0.74
    assert abs(np.mean(returns == 500) - 0.032) < 0.005
    assert abs(np.mean(returns >= 100) - 0.155) < 0.012
    assert np.median(returns) in (10.0, 11.0, 12.0)


def test_sixty_full_episodes_are_fast():
    """Batched over episodes: 60 x 500 steps take ~0.01 s (gymnasium's loop ~0.13 s). The bound
    is loose against machine noise but catches a per-episode Python loop."""
    task = make_task("cartpole")
    thetas = np.tile(BALANCING, (60, 1))
    contexts = task.sample_contexts(60, np.random.default_rng(0))
    best = math.inf
    for seed in range(3):
        start = time.perf_counter()
        returns = task.evaluate(thetas, contexts, np.random.default_rng(seed))
        best = min(best, time.perf_counter() - start)
    assert np.all(returns == 500)
    assert best < 0.06
