"""One trial of contextual policy search: the only loop over iterations (docs/algorithms.md#sec-2).

    memory <- n0 episodes from the initial search distribution            (iteration 0)
    for iteration = 1 .. iterations:
        learner.tell(memory)                   # once per iteration
        C* <- task.sample_contexts(Q)
        Theta*, Sigma* <- learner.ask(C*)      # batched over all Q query contexts
        R* <- task.evaluate(Theta*, C*)
        memory <- last n of (memory ++ (C*, Theta*, Sigma*, R*))
        (every eval_every iterations) evaluate the policy mean on the held-out contexts

Where the process may use more than one thread (``npss.numerics.available_threads``: a lone run
on a machine with idle cores, not a worker of a parallel study), the held-out policy means
(``learner.predict_mean``) are computed on a second thread while the iteration's episodes run,
and so are their own episodes if the task allows two rollouts at once
(``Task.thread_safe_rollouts``); both threads then use one BLAS thread each, and the numbers are
those of one after the other (docs/algorithms.md#sec-8.2).

Random streams of trial t: ``SeedSequence(seed, spawn_key=(0, t))`` spawns the context, the
exploration and the environment generators; the held-out contexts come from
``SeedSequence(seed, spawn_key=(1,))`` and are the same for every trial.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from concurrent.futures import Future, wait
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Any

import numpy as np

from npss.experiment.config import RunConfig
from npss.learners.base import TIME_KEYS
from npss.numerics import available_threads, blas_threads, kept_pool
from npss.registry import make_learner, make_task
from npss.samples import FIELDS, Samples
from npss.tasks.base import Episodes, Task

STREAMS = ("contexts", "exploration", "environment")
BASE_COLUMNS = [
    "trial", "seed", "iteration", "rollouts", "memory_size", "mean_return", "std_return",
    "min_return", "max_return", "eval_return", "dropped_episodes", "t_weighting", "t_fitting",
    "t_sampling", "t_rollout", "t_tell", "t_ask", "t_eval", "t_iteration",
]


class TaskFailure(RuntimeError):
    """A task returned a non-finite value or raised; the message names the episode."""


@dataclass
class Step:
    """What one finished iteration hands to the runner (picklable, for worker processes)."""

    trial: int
    row: dict[str, float]
    episodes: dict[str, Any] | None
    state: dict[str, Any]
    summary: dict[str, float] | None = None


def columns(config: RunConfig) -> list[str]:
    """The CSV columns of a run: base columns, task details, learner diagnostics."""
    task = make_task(config.task, **config.task_options)
    learner = make_learner(config.learner, task, **config.learner_options)
    details = [f"{d}_mean" for d in task.detail_names]
    details += [f"eval_{d}_mean" for d in task.detail_names]
    diagnostics = [k for k in learner.all_diagnostic_keys if k not in TIME_KEYS]
    clash = set(diagnostics) & set(BASE_COLUMNS + details)
    if clash:
        raise ValueError(f"learner diagnostics {sorted(clash)} clash with log columns")
    return BASE_COLUMNS + details + diagnostics


def held_out_contexts(config: RunConfig, task: Task) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(1,)))
    return task.sample_contexts(config.schedule.eval_contexts, rng)


def _streams(config: RunConfig, trial: int) -> dict[str, np.random.Generator]:
    seeds = np.random.SeedSequence(config.seed, spawn_key=(0, trial)).spawn(len(STREAMS))
    return {name: np.random.default_rng(s) for name, s in zip(STREAMS, seeds, strict=True)}


def _rollout(
    task: Task, thetas: np.ndarray, contexts: np.ndarray, rng: Any, where: str, drop: bool
) -> tuple[Episodes, np.ndarray]:
    """Run the episodes; returns them and a mask of the valid ones (all valid unless drop)."""
    try:
        episodes = task.rollout(thetas, contexts, rng)
    except Exception as error:  # noqa: BLE001 - any task failure is reported with its episode
        if not drop:
            message = f"{where}: the task raised {type(error).__name__}: {error}"
            raise TaskFailure(message) from error
        return _rollout_one_by_one(task, thetas, contexts, rng)
    valid = np.isfinite(episodes.returns)
    if not drop and not valid.all():
        i = int(np.flatnonzero(~valid)[0])
        raise TaskFailure(
            f"{where}, episode {i}: the task returned {episodes.returns[i]} for context "
            f"{contexts[i].tolist()} and theta {thetas[i].tolist()}"
        )
    return episodes, valid


def _rollout_one_by_one(
    task: Task, thetas: np.ndarray, contexts: np.ndarray, rng: Any
) -> tuple[Episodes, np.ndarray]:
    returns = np.full(len(thetas), np.nan)
    details = {d: np.zeros(len(thetas)) for d in task.detail_names}
    for i in range(len(thetas)):
        try:
            one = task.rollout(thetas[i : i + 1], contexts[i : i + 1], rng)
        except Exception:  # noqa: BLE001, S112 - counted as a dropped episode
            continue
        returns[i] = one.returns[0]
        for d in task.detail_names:
            details[d][i] = one.details[d][0]
    return Episodes(returns, details), np.isfinite(returns)


def _check_memory(memory: Samples, where: str) -> None:
    """A TaskFailure (one line) if ``on_bad_return=drop`` has left the memory too small for a
    learner's ``tell`` (at least 2 samples)."""
    if len(memory) < 2:
        raise TaskFailure(
            f"{where}: the memory holds {len(memory)} sample(s), since on_bad_return=drop "
            "dropped every episode whose return was not finite, and a learner needs at least 2; "
            "check the task (on_bad_return=stop names the first bad episode)"
        )


def _json_list(values: np.ndarray) -> list[Any]:
    """A JSON-safe list: non-finite floats (dropped episodes) become None."""
    values = np.asarray(values)
    if values.dtype.kind != "f" or np.isfinite(values).all():
        return values.tolist()
    return np.where(np.isfinite(values), values, None).tolist()


def _detail_means(episodes: Episodes, valid: np.ndarray, prefix: str) -> dict[str, float]:
    if not valid.any():
        return {}
    return {f"{prefix}{d}_mean": float(np.mean(v[valid])) for d, v in episodes.details.items()}


def run_trial(
    config: RunConfig, trial: int, state: dict[str, Any] | None = None
) -> Iterator[Step]:
    """Yield one Step per finished iteration of ``trial``, starting after ``state`` if given."""
    task = make_task(config.task, **config.task_options)
    learner = make_learner(config.learner, task, **config.learner_options)
    streams = _streams(config, trial)
    eval_contexts = held_out_contexts(config, task)
    schedule, drop = config.schedule, config.on_bad_return == "drop"
    memory, stats, first = _restored(state, learner, streams)
    # the held-out means beside the episodes, where a second thread may run
    pool = kept_pool("npss-eval", 1) if available_threads() > 1 else None
    for iteration in range(first, schedule.iterations + 1):
        start = time.perf_counter()
        where = f"trial {trial}, iteration {iteration}"
        row: dict[str, float] = dict.fromkeys(TIME_KEYS, 0.0)
        if memory is not None:
            _check_memory(memory, where)
            told = learner.tell(memory)
            row.update(told)
        t_tell = time.perf_counter() - start
        n_new = schedule.initial if iteration == 0 else schedule.per_iteration
        contexts = task.sample_contexts(n_new, streams["contexts"])
        t0 = time.perf_counter()
        proposals = learner.ask(contexts, streams["exploration"])
        t_ask = time.perf_counter() - t0
        for key, value in proposals.diagnostics.items():
            row[key] = row.get(key, 0.0) + value if key in TIME_KEYS else value
        t_sampling = t_ask - sum(proposals.diagnostics.get(k, 0.0) for k in TIME_KEYS)
        due = schedule.eval_contexts > 0 and iteration % schedule.eval_every == 0
        beside = pool is not None and due
        whole = beside and task.thread_safe_rollouts  # the means and their episodes beside
        with blas_threads(1) if beside else nullcontext():
            means = None
            if whole:
                means = pool.submit(_evaluate_mean, task, learner, eval_contexts, config.seed,
                                    where, drop)
            elif beside:
                means = pool.submit(_timed, learner.predict_mean, eval_contexts)
            try:
                t0 = time.perf_counter()
                episodes, valid = _rollout(
                    task, proposals.thetas, contexts, streams["environment"], where, drop
                )
                t_rollout = time.perf_counter() - t0
            finally:  # the means finish inside the one-thread limit, whatever happened here
                if means is not None:
                    wait([means])
        new = Samples.of_proposals(contexts[valid], proposals.thetas[valid],
                                   proposals.covariances[valid], episodes.returns[valid],
                                   proposals.means[valid])
        memory = new.last(schedule.keep) if memory is None else memory.append_last(
            new, schedule.keep)
        stats["rollouts"] += int(valid.sum())
        evaluated, t_eval = {}, 0.0
        if whole:
            evaluated, t_eval = means.result()
        elif due:
            evaluated, t_eval = _evaluate_mean(task, learner, eval_contexts, config.seed, where,
                                               drop, means)
        row.update(
            trial=trial, seed=config.seed, iteration=iteration, rollouts=stats["rollouts"],
            memory_size=len(memory), dropped_episodes=int((~valid).sum()),
            **_return_statistics(episodes.returns[valid]),
            eval_return=evaluated.pop("eval_return", math.nan), **evaluated,
            **_detail_means(episodes, valid, ""),
            t_sampling=t_sampling, t_rollout=t_rollout, t_tell=t_tell, t_ask=t_ask,
            t_eval=t_eval,
        )
        row["t_iteration"] = time.perf_counter() - start
        stats["wall_time"] += row["t_iteration"]
        stats["best_mean_return"] = max(stats["best_mean_return"], row["mean_return"])
        stats["final_mean_return"] = row["mean_return"]
        if due:
            stats["final_eval_return"] = row["eval_return"]
        record = (_episode_record(trial, iteration, episodes, contexts) if config.log_episodes
                  else None)
        summary = (_trial_summary(trial, config.seed, iteration, stats)
                   if iteration == schedule.iterations else None)
        yield Step(trial, row, record, _state(trial, iteration, stats, memory, learner, streams),
                   summary)


def _restored(state: dict[str, Any] | None, learner: Any, streams: dict[str, Any]
              ) -> tuple[Samples | None, dict[str, Any], int]:
    """(memory, statistics, first iteration) of a trial: fresh, or restored from a checkpoint
    ``state`` (the learner's state and the generators' positions are restored in place)."""
    if state is None:
        stats = {"rollouts": 0, "best_mean_return": -math.inf, "wall_time": 0.0,
                 "final_mean_return": math.nan, "final_eval_return": math.nan}
        return None, stats, 0
    learner.load_state_dict(state["learner"])
    for name, generator in streams.items():
        generator.bit_generator.state = state["rngs"][name]
    return Samples(**state["memory"]), dict(state["stats"]), state["iteration"] + 1


def _return_statistics(returns: np.ndarray) -> dict[str, float]:
    """mean, std (ddof 0), min and max of the iteration's kept returns (NaN if none)."""
    if not returns.size:
        return dict.fromkeys(("mean_return", "std_return", "min_return", "max_return"), math.nan)
    return {"mean_return": float(np.mean(returns)), "std_return": float(np.std(returns)),
            "min_return": float(np.min(returns)), "max_return": float(np.max(returns))}


def _episode_record(trial: int, iteration: int, episodes: Episodes, contexts: np.ndarray
                    ) -> dict[str, Any]:
    """The /episodes message of an iteration (dropped episodes' values are null)."""
    return {"trial": trial, "iteration": iteration, "returns": _json_list(episodes.returns),
            "contexts": contexts.tolist(),
            "details": {d: _json_list(v) for d, v in episodes.details.items()}}


def _state(trial: int, iteration: int, stats: dict[str, Any], memory: Samples, learner: Any,
           streams: dict[str, Any]) -> dict[str, Any]:
    """Everything a checkpoint needs to continue the trial after ``iteration``."""
    return {
        "trial": trial, "iteration": iteration, "stats": dict(stats),
        "memory": {k: getattr(memory, k) for k in FIELDS if getattr(memory, k) is not None},
        "learner": learner.state_dict(),
        "rngs": {name: g.bit_generator.state for name, g in streams.items()},
    }


def _trial_summary(trial: int, seed: int, iteration: int, stats: dict[str, Any]
                   ) -> dict[str, Any]:
    """The /trials message of a finished trial."""
    return {"trial": trial, "seed": seed, "iterations": iteration, "rollouts": stats["rollouts"],
            **{k: stats[k] for k in ("final_mean_return", "best_mean_return",
                                     "final_eval_return", "wall_time")}}


def _timed(function: Any, *args: Any) -> tuple[Any, float]:
    """(function(*args), its wall time in s)."""
    start = time.perf_counter()
    return function(*args), time.perf_counter() - start


def _evaluate_mean(
    task: Task, learner: Any, contexts: np.ndarray, seed: int, where: str, drop: bool,
    means: Future | None = None,
) -> tuple[dict[str, float], float]:
    """Return of the policy mean on the held-out contexts (same start states every time) and
    the evaluation's time (s): the means' own time, wherever they ran, plus their episodes.
    ``predict_mean`` gives the means of ``ask``, without its covariances where it can;
    ``means`` is their finished computation on the second thread, if there was one."""
    thetas, elapsed = means.result() if means is not None else _timed(learner.predict_mean,
                                                                       contexts)
    start = time.perf_counter()
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2,)))
    episodes, valid = _rollout(task, thetas, contexts, rng, f"{where} (evaluation)", drop)
    elapsed += time.perf_counter() - start
    if not valid.any():
        return {}, elapsed
    return {"eval_return": float(np.mean(episodes.returns[valid])),
            **_detail_means(episodes, valid, "eval_")}, elapsed
