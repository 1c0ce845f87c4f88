"""Contract tests that every registered task passes (docs/tasks.md#sec-1, tasks/base.py).

Parametrised over the built-in tasks of ``npss.tasks.TASKS`` (add a new built-in to BUILTIN).
References: numpy (shapes, dtypes, box bounds), the same task evaluated episode by episode,
OmegaConf (the configs must be plain enough to become Hydra structured configs), and ``ast``
(every config field carries a docstring).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap

import numpy as np
import omegaconf
import pytest

from npss.tasks import TASKS, make_task, task_class

N = 4  # episodes per batch: small, the hole-reaching task costs milliseconds per episode


BUILTIN = ("cartpole", "hole", "quadratic")  # test-only plugins (tests/plugins.py) excluded


def test_builtin_tasks_are_registered():
    assert set(BUILTIN) <= set(TASKS)


@pytest.fixture(params=BUILTIN)
def name(request):
    return request.param


@pytest.fixture
def task(name):
    return make_task(name)


def valid_batch(task, n, seed=0):
    """n thetas from the task's initial search distribution and n contexts from its box."""
    rng = np.random.default_rng(seed)
    thetas = task.init_mean + task.init_std * rng.standard_normal((n, task.param_dim))
    return thetas, task.sample_contexts(n, rng)


def test_box_and_initial_distribution(task):
    low, high = task.context_low, task.context_high
    assert low.shape == high.shape == (task.context_dim,) and np.all(low < high)
    assert task.init_mean.shape == task.init_std.shape == (task.param_dim,)
    assert task.init_mean.dtype == task.init_std.dtype == np.float64
    assert np.all(np.isfinite(task.init_mean)) and np.all(task.init_std > 0)


def test_sample_contexts_inside_box_and_reproducible(task):
    contexts = task.sample_contexts(500, np.random.default_rng(1))
    assert contexts.shape == (500, task.context_dim) and contexts.dtype == np.float64
    assert np.all(contexts >= task.context_low) and np.all(contexts <= task.context_high)
    # uniform: every coordinate reaches into both outer fifths of its range
    width = task.context_high - task.context_low
    assert np.all(contexts.min(axis=0) < task.context_low + 0.2 * width)
    assert np.all(contexts.max(axis=0) > task.context_high - 0.2 * width)
    np.testing.assert_array_equal(contexts, task.sample_contexts(500, np.random.default_rng(1)))
    assert not np.array_equal(contexts, task.sample_contexts(500, np.random.default_rng(2)))
    with pytest.raises(ValueError, match="n >= 0"):
        task.sample_contexts(-1, np.random.default_rng(0))


@pytest.mark.parametrize("n", [0, 1, N])
def test_evaluate_and_rollout_shapes(task, n):
    thetas, contexts = valid_batch(task, n)
    returns = task.evaluate(thetas, contexts, np.random.default_rng(3))
    assert isinstance(returns, np.ndarray) and returns.dtype == np.float64
    assert returns.shape == (n,) and np.all(np.isfinite(returns))
    episodes = task.rollout(thetas, contexts, np.random.default_rng(3))
    np.testing.assert_array_equal(episodes.returns, returns)
    assert sorted(episodes.details) == sorted(task.detail_names)
    for key, value in episodes.details.items():
        assert isinstance(value, np.ndarray) and value.shape == (n,), key


def test_inputs_are_not_mutated_and_lists_accepted(task):
    thetas, contexts = valid_batch(task, N)
    before = thetas.copy(), contexts.copy()
    returns = task.evaluate(thetas, contexts, np.random.default_rng(3))
    np.testing.assert_array_equal(thetas, before[0])
    np.testing.assert_array_equal(contexts, before[1])
    from_lists = task.evaluate(thetas.tolist(), contexts.tolist(), np.random.default_rng(3))
    np.testing.assert_array_equal(from_lists, returns)


def test_batched_equals_one_by_one(task):
    """A batch equals its episodes run one at a time with the same generator consumed in order
    (a task's randomness is drawn episode by episode, like gymnasium's reset)."""
    thetas, contexts = valid_batch(task, N, seed=4)
    batched = task.evaluate(thetas, contexts, np.random.default_rng(9))
    rng = np.random.default_rng(9)
    single = [task.evaluate(thetas[i:i + 1], contexts[i:i + 1], rng)[0] for i in range(N)]
    np.testing.assert_array_equal(batched, single)


def test_same_seed_same_returns(task):
    thetas, contexts = valid_batch(task, N, seed=5)
    np.testing.assert_array_equal(task.evaluate(thetas, contexts, np.random.default_rng(1)),
                                  task.evaluate(thetas, contexts, np.random.default_rng(1)))


def bad_inputs(task):
    """(thetas, contexts, message regex) triples that must raise a ValueError."""
    thetas, contexts = valid_batch(task, 3)
    d, dc = task.param_dim, task.context_dim
    nan_thetas, inf_contexts, outside = thetas.copy(), contexts.copy(), contexts.copy()
    nan_thetas[1, 0] = np.nan
    inf_contexts[2, -1] = np.inf
    outside[1, 0] = task.context_high[0] + 0.5 * (task.context_high[0] - task.context_low[0])
    return [
        (thetas[0], contexts, rf"thetas must have shape \(n, {d}\)"),
        (thetas[:, :-1], contexts, rf"thetas must have shape \(n, {d}\)"),
        (np.zeros((3, d + 1)), contexts, rf"thetas must have shape \(n, {d}\)"),
        (thetas, contexts[:, :-1], rf"contexts must have shape \(n, {dc}\)"),
        (thetas, contexts[None], rf"contexts must have shape \(n, {dc}\)"),
        (thetas, contexts[:2], "3 thetas but 2 contexts"),
        (nan_thetas, contexts, r"thetas contain NaN or inf \(rows \[1\]\)"),
        (thetas, inf_contexts, r"contexts contain NaN or inf \(rows \[2\]\)"),
        (thetas, outside, r"row 1\) is outside the box"),
    ]


def test_bad_inputs_raise_clear_errors(task):
    for thetas, contexts, match in bad_inputs(task):
        with pytest.raises(ValueError, match=match):
            task.evaluate(thetas, contexts, np.random.default_rng(0))


def test_unknown_task_and_unknown_option(name):
    with pytest.raises(ValueError, match=r"unknown task 'no-such-task'; choose one of"):
        make_task("no-such-task")
    with pytest.raises(ValueError, match=r"unknown option task\.no_such_key; allowed"):
        make_task(name, no_such_key=1)


def config_fields(name):
    return dataclasses.fields(task_class(name).Config)


def count_fields(name):
    """Config fields whose default is a positive integer count (bools excluded)."""
    return [f.name for f in config_fields(name)
            if type(f.default) is int and f.default > 0]


def choice_fields(name):
    """Config fields whose default is a string, i.e. a choice among named options."""
    return [f.name for f in config_fields(name) if isinstance(f.default, str)]


def test_invalid_option_values_name_the_key(name):
    invalid = [(key, -1) for key in count_fields(name)]
    invalid += [(key, "no-such-choice") for key in choice_fields(name)]
    invalid += [(key, value) for key, value in {"init_std": 0.0}.items()
                if key in {f.name for f in config_fields(name)}]
    for key, value in invalid:
        with pytest.raises(ValueError, match=f"task.{key}"):
            make_task(name, **{key: value})


def test_config_is_frozen_documented_and_hydra_compatible(name):
    cls = task_class(name).Config
    config = cls()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.__setattr__(config_fields(name)[0].name, None)
    structured = omegaconf.OmegaConf.structured(cls)
    rebuilt = omegaconf.OmegaConf.to_object(structured)
    assert normalised(dataclasses.asdict(rebuilt)) == normalised(dataclasses.asdict(config))
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    undocumented = [
        stmt.target.id for stmt, after in zip(body, [*body[1:], None], strict=True)
        if isinstance(stmt, ast.AnnAssign)
        and not (isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                 and isinstance(after.value.value, str))
    ]
    assert undocumented == [], f"{name}: config fields without a docstring: {undocumented}"


def normalised(values):
    """Tuples as lists (OmegaConf returns lists for tuple fields)."""
    return {key: list(v) if isinstance(v, tuple | list) else v for key, v in values.items()}
