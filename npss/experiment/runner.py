"""Run an experiment: trials (serially or in worker processes), logs, checkpoints, resume.

:func:`run` is a plain function (the CLI ``npss-run`` wraps it). The parent process is the only
writer of the run folder: for every finished iteration it appends the CSV row and the MCAP
messages, flushes both, and then writes the trial's checkpoint atomically. A crash therefore
leaves logs that are at most one iteration ahead of the checkpoints; :func:`resume` drops such
rows and re-computes them, which gives the same numbers because every random stream is restored.
"""

from __future__ import annotations

import dataclasses
import math
import multiprocessing
import os
import queue
import signal
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

from npss.experiment.checkpoint import (
    CheckpointError,
    checkpoint_path,
    config_digest,
    legacy_checkpoints,
    load_checkpoint,
    save_checkpoint,
)
from npss.experiment.config import NON_RESULT_KEYS, RunConfig
from npss.experiment.runlog import CSV_NAME, MCAP_NAME, RunLog, read_mcap, write_atomic
from npss.experiment.trial import Step, TaskFailure, columns, run_trial

CONFIG_NAME = "config.yaml"


class RunError(RuntimeError):
    """A run could not start or continue; the message says why (shown as one line)."""


class UnusableRunFolder(RunError):
    """The run folder cannot be continued as it is (a damaged or foreign checkpoint or
    config.yaml); nothing in it was changed. The CLI exits with code 2."""

    exit_code = 2


class RunInterrupted(RunError):
    """The run was stopped by Ctrl-C or SIGTERM after saving its last finished iteration;
    ``exit_code`` is the shell's 128 + the signal's number (130, 143)."""

    def __init__(self, message: str, signum: int = signal.SIGINT) -> None:
        super().__init__(message)
        self.exit_code = 128 + int(signum)


def run(config: RunConfig, out_dir: Path | str, *, progress: bool | None = None) -> Path:
    """Run ``config`` into the new run folder ``out_dir``; returns the folder."""
    out_dir = Path(out_dir)
    config = config.resolved()
    if holds_run(out_dir):
        raise RunError(f"{out_dir} already holds a run; continue it with resume={out_dir}")
    _prepare_folder(out_dir, yaml.safe_dump(config.as_dict(), sort_keys=False))
    states: dict[int, dict[str, Any] | None] = dict.fromkeys(config.trial_list)
    _execute(config, out_dir, states, replay=[], progress=progress)
    return out_dir


def holds_run(out_dir: Path | str) -> bool:
    """Whether ``out_dir`` holds a run's logs (a new run there would overwrite them)."""
    return (Path(out_dir) / CSV_NAME).exists() or (Path(out_dir) / MCAP_NAME).exists()


def resume(
    out_dir: Path | str, config: RunConfig | None = None, *, progress: bool | None = None
) -> Path:
    """Continue the run in ``out_dir`` from its last finished iteration.

    With ``config`` given, it must equal the stored one except for keys that do not change
    results (``jobs``, ``progress``). A finished run is left as it is.
    """
    out_dir = Path(out_dir)
    stored = load_config(out_dir)
    if config is not None:
        differences = config_differences(stored, config)
        if differences:
            raise RunError(f"cannot resume {out_dir} with a changed config: {differences}")
        stored = RunConfig.from_dict({**stored.as_dict(), "jobs": config.jobs,
                                      "progress": config.progress})
    states, fallbacks = _load_states(out_dir, stored)
    last = stored.schedule.iterations
    if all(s is not None and s["iteration"] == last for s in states.values()):
        print(f"npss: {out_dir} is already finished ({len(stored.trial_list)} trials x {last} "
              "iterations); nothing to do", file=sys.stderr)
        return out_dir
    done = {t: (-1 if s is None else s["iteration"]) for t, s in states.items()}
    replay = _records_until(out_dir, done, last)
    for trial in fallbacks:  # the unusable newest generation must not become the previous one
        bad = checkpoint_path(out_dir, trial)
        os.replace(bad, bad.with_name(bad.name + ".unusable"))
    _execute(stored, out_dir, states, replay=replay, progress=progress)
    return out_dir


def _load_states(
    out_dir: Path, config: RunConfig
) -> tuple[dict[int, dict[str, Any] | None], list[int]]:
    """Every trial's validated checkpoint state, and the trials whose newest checkpoint was
    unusable (they continue from the previous one; one line each says so)."""
    legacy = legacy_checkpoints(out_dir)
    if legacy:
        raise UnusableRunFolder(
            f"{legacy[0]} is a pickle checkpoint of an older npss; pickles are never loaded "
            f"(they can run code). Start the run afresh in a new folder, or delete {out_dir}")
    digest = config_digest((out_dir / CONFIG_NAME).read_text(encoding="utf-8"))
    states: dict[int, dict[str, Any] | None] = {}
    fallbacks: list[int] = []
    for trial in config.trial_list:
        try:
            states[trial], note = load_checkpoint(out_dir, trial, config, digest)
        except CheckpointError as error:
            raise UnusableRunFolder(str(error)) from None
        if note is not None:
            print(f"npss: {note}", file=sys.stderr)
            fallbacks.append(trial)
    return states, fallbacks


def load_config(out_dir: Path) -> RunConfig:
    """The validated RunConfig of a run folder (UnusableRunFolder if it cannot be used)."""
    path = Path(out_dir) / CONFIG_NAME
    if not path.is_file():
        raise UnusableRunFolder(f"{out_dir} is not an npss run folder (no {CONFIG_NAME})")
    refusal = ("; it was edited by hand or written by another npss version. Restore it, or "
               "start the run afresh in a new folder")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise UnusableRunFolder(f"{path} cannot be read ({first}){refusal}") from None
    if not isinstance(data, dict) or not isinstance(data.get("schedule", {}), dict):
        raise UnusableRunFolder(f"{path} is not an npss run configuration{refusal}")
    known = {f.name for f in dataclasses.fields(RunConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise UnusableRunFolder(f"{path} has unknown keys {unknown}{refusal}")
    try:
        return RunConfig.from_dict(data)
    except (TypeError, ValueError) as error:
        raise UnusableRunFolder(f"{path}: {error}{refusal}") from None


def config_differences(old: RunConfig, new: RunConfig) -> str:
    """'key: old -> new' for every result-affecting key that differs ('' if none)."""
    a, b = _flatten(old.resolved().as_dict()), _flatten(new.resolved().as_dict())
    keys = sorted(k for k in set(a) | set(b)
                  if k.split(".")[0] not in NON_RESULT_KEYS and a.get(k) != b.get(k))
    return "; ".join(f"{k}: {a.get(k, '<unset>')!r} -> {b.get(k, '<unset>')!r}" for k in keys)


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = list(value) if isinstance(value, tuple) else value
    return out


def _prepare_folder(out_dir: Path, config_yaml: str) -> None:
    """Create ``out_dir`` and write the run's ``config.yaml`` into it (atomically), or a
    RunError (a folder that cannot be created or written, a full disk)."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        write_atomic(out_dir / CONFIG_NAME, config_yaml)
    except OSError as error:
        raise RunError(f"cannot write to the output folder {out_dir}: {error.strerror}") from error


def _records_until(
    out_dir: Path, done: dict[int, int], last: int
) -> list[tuple[str, dict[str, Any]]]:
    """The logged records of every trial up to its checkpointed iteration (the trial summary
    only if the checkpoint is the trial's last iteration), in log order."""
    if not (out_dir / MCAP_NAME).exists():
        return []
    messages, _, _ = read_mcap(out_dir / MCAP_NAME)
    kept = []
    for topic, records in messages.items():
        for record in records:
            trial = int(record["trial"])
            until = done.get(trial, -1)
            if (record["iteration"] <= until) if topic != "/trials" else (until == last):
                kept.append((topic, record))
    order = {"/iterations": 0, "/episodes": 1, "/trials": 2}
    kept.sort(key=lambda tr: (tr[1]["trial"], tr[1].get("iteration", math.inf), order[tr[0]]))
    return kept


def _execute(
    config: RunConfig,
    out_dir: Path,
    states: dict[int, dict[str, Any] | None],
    replay: list[tuple[str, dict[str, Any]]],
    progress: bool | None,
) -> None:
    from tqdm import tqdm

    config_yaml = (out_dir / CONFIG_NAME).read_text(encoding="utf-8")
    digest = config_digest(config_yaml)
    total = len(config.trial_list) * (config.schedule.iterations + 1)
    finished = sum(0 if s is None else s["iteration"] + 1 for s in states.values())
    show = config.progress if progress is None else progress
    try:
        log = RunLog(out_dir, columns(config), config_yaml, replay=replay)
    except OSError as error:
        raise RunError(f"cannot write the logs in {out_dir}: {error}") from error
    # On a terminal the bar redraws ten times a second; in a log file (a batch job) it writes a
    # line at most every 30 s, so that long runs show progress without flooding the log.
    terminal = sys.stderr.isatty()
    bar = tqdm(total=total, initial=finished, disable=not show, mininterval=0.1 if terminal
               else 30.0, desc=f"{config.task}/{config.learner}", unit="it",
               dynamic_ncols=terminal, ascii=not terminal)
    stop = _StopOnSignal()
    finished_cleanly = False
    try:
        for step in _steps(config, states):
            log.write("/iterations", step.row)
            if step.episodes is not None:
                log.write("/episodes", step.episodes)
            if step.summary is not None:
                log.write("/trials", step.summary)
            log.flush()
            if (step.summary is not None or stop.requested
                    or step.row["iteration"] % config.checkpoint_every == 0):
                save_checkpoint(out_dir, step.trial, step.state, digest)
            bar.update(1)
            bar.set_postfix(trial=step.trial, it=int(step.row["iteration"]),
                            mean=f"{step.row['mean_return']:.4g}",
                            eval=f"{step.row['eval_return']:.4g}", refresh=False)
            if stop.requested:
                raise RunInterrupted(
                    f"interrupted; every finished iteration is saved. Continue with: "
                    f"npss-run resume={out_dir}", stop.signum)
        finished_cleanly = True
    except OSError as error:
        raise RunError(_write_failed(out_dir, error)) from error
    finally:
        stop.restore()
        bar.close()
        _close_log(log, out_dir, failing=not finished_cleanly)


def _write_failed(out_dir: Path, error: OSError) -> str:
    return (f"writing to {out_dir} failed: {error}; the last checkpoint is intact, "
            f"continue with resume={out_dir}")


def _close_log(log: RunLog, out_dir: Path, failing: bool) -> None:
    """Finish the run's logs. If they cannot be finished (e.g. the disk is full), the error
    that is already stopping the run is the one the user sees; otherwise the failure becomes a
    RunError. The logs stay readable up to the last flushed iteration either way."""
    try:
        log.close()
    except OSError as error:
        if not failing:
            raise RunError(_write_failed(out_dir, error)) from error


class _StopOnSignal:
    """The first Ctrl-C (SIGINT) or SIGTERM (a batch system's time limit or preemption, e.g.
    Slurm's, which sends SIGKILL only after a grace period) asks the run to stop after the
    iteration in progress has been saved; a second one aborts at once (the last checkpoint
    stays valid either way)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = False
        self.signum: int = signal.SIGINT
        self._previous: dict[int, Any] = {}
        try:
            for signum in self.SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        except ValueError:  # not the main thread (e.g. inside a launcher's worker thread)
            self._previous = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested, self.signum = True, signum
        print("\nnpss: stopping after the current iteration (Ctrl-C again to abort at once)"
              if signum == signal.SIGINT else "\nnpss: SIGTERM: stopping after the current "
              "iteration (a second SIGTERM aborts at once)", file=sys.stderr)

    def restore(self) -> None:
        for signum, previous in self._previous.items():
            if previous is not None:  # None: a handler not installed from Python, kept as is
                signal.signal(signum, previous)


def _steps(config: RunConfig, states: dict[int, dict[str, Any] | None]) -> Iterator[Step]:
    """Steps of all unfinished trials: in this process (jobs=1) or from worker processes."""
    last = config.schedule.iterations
    todo = [t for t, s in states.items() if s is None or s["iteration"] < last]
    if config.jobs == 1 or len(todo) <= 1:
        for trial in todo:
            yield from run_trial(config, trial, states[trial])
        return
    yield from _parallel_steps(config, states, todo)


def _worker(
    config: RunConfig, trial: int, state: Any, out: Any, threads: int, parent: int
) -> None:
    """Run one trial in a worker process, sending its steps to the parent."""
    from threadpoolctl import threadpool_limits

    for signum in _StopOnSignal.SIGNALS:  # the parent decides when to stop
        signal.signal(signum, signal.SIG_IGN)
    try:
        with threadpool_limits(threads):
            for step in run_trial(config, trial, state):
                while True:
                    if os.getppid() != parent:  # the parent died: stop, do not linger,
                        out.cancel_join_thread()  # nor wait at exit to flush what nobody
                        return                    # will read (the pipe may be full)
                    try:
                        out.put(("step", step), timeout=1.0)
                        break
                    except queue.Full:
                        continue
        out.put(("done", trial))
    except KeyboardInterrupt:
        pass
    except TaskFailure as error:
        out.put(("failure", str(error)))
    except Exception as error:  # noqa: BLE001 - reported in the parent
        out.put(("error", f"trial {trial}: {type(error).__name__}: {error}"))


def _parallel_steps(
    config: RunConfig, states: dict[int, dict[str, Any] | None], todo: list[int]
) -> Iterator[Step]:
    context = multiprocessing.get_context("spawn")
    results = context.Queue(maxsize=4 * config.jobs)
    threads = max(1, (os.cpu_count() or 1) // config.jobs)
    pending, running = list(todo), {}
    try:
        while pending or running:
            while pending and len(running) < config.jobs:
                trial = pending.pop(0)
                process = context.Process(
                    target=_worker,
                    args=(config, trial, states[trial], results, threads, os.getpid()),
                    daemon=True)
                process.start()
                running[trial] = process
            try:
                kind, payload = results.get(timeout=1.0)
            except queue.Empty:
                dead = [t for t, p in running.items() if not p.is_alive() and p.exitcode]
                if dead:
                    raise RunError(f"worker of trial {dead[0]} died "
                                   f"(exit code {running[dead[0]].exitcode})") from None
                continue
            if kind == "step":
                yield payload
            elif kind == "done":
                running.pop(payload).join()
            elif kind == "failure":
                raise TaskFailure(payload)
            else:
                raise RunError(payload)
    finally:  # workers ignore SIGINT and SIGTERM; what they had not sent is recomputed
        for process in running.values():
            process.kill()
            process.join()


__all__ = ["CONFIG_NAME", "RunError", "RunInterrupted", "UnusableRunFolder", "config_differences",
           "holds_run", "load_config", "resume", "run"]
