"""The runner: determinism, parallel trials, logs (CSV and MCAP), crash safety."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import plugins  # noqa: F401 - registers the test-only tasks
from conftest import tiny_config
from npss.experiment.config import RunConfig, Schedule
from npss.experiment.runlog import read_iterations, read_mcap
from npss.experiment.runner import RunError, run

PLUGINS = Path(__file__).with_name("plugins.py")


def results(path: Path) -> pd.DataFrame:
    """The CSV without timing columns, sorted by trial and iteration."""
    df = pd.read_csv(path / "iterations.csv")
    df = df[[c for c in df.columns if not c.startswith("t_")]]
    return df.sort_values(["trial", "iteration"]).reset_index(drop=True)


def test_run_writes_config_csv_mcap_and_checkpoints(tmp_path: Path) -> None:
    config = tiny_config()
    out = run(config, tmp_path / "run")
    df = pd.read_csv(out / "iterations.csv")
    assert len(df) == config.trials * (config.schedule.iterations + 1)
    for column in ("trial", "seed", "iteration", "rollouts", "mean_return", "std_return",
                   "eval_return", "t_weighting", "t_fitting", "t_sampling", "t_rollout"):
        assert column in df.columns
    first = df[df.trial == 0]
    s = config.schedule
    assert first.rollouts.tolist() == [s.initial + i * s.per_iteration
                                      for i in range(s.iterations + 1)]
    assert np.isfinite(df.eval_return).all()
    assert (out / "config.yaml").exists()
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "trial_000.npz", "trial_000.prev.npz", "trial_001.npz", "trial_001.prev.npz"]


def test_same_seed_same_numbers_and_other_seed_differs(tmp_path: Path) -> None:
    a = results(run(tiny_config(), tmp_path / "a"))
    b = results(run(tiny_config(), tmp_path / "b"))
    c = results(run(tiny_config(seed=1), tmp_path / "c"))
    pd.testing.assert_frame_equal(a, b)
    assert not np.allclose(a.mean_return, c.mean_return)


def test_trials_differ_from_each_other(tmp_path: Path) -> None:
    df = results(run(tiny_config(), tmp_path / "a"))
    t0, t1 = df[df.trial == 0].mean_return.to_numpy(), df[df.trial == 1].mean_return.to_numpy()
    assert not np.allclose(t0, t1)


@pytest.mark.parametrize("learner", ["eager", "memory", "hybrid", "creps"])
def test_parallel_trials_give_the_serial_numbers(tmp_path: Path, learner: str) -> None:
    """Workers run with fewer BLAS threads; learners fix their thread counts, so the numbers
    are the same (the cart-pole size makes the eager GP's factorisation multi-threaded)."""
    schedule = Schedule(initial=300, per_iteration=60, keep=300, iterations=20, eval_contexts=5)
    config = tiny_config(task="cartpole", learner=learner, trials=2, schedule=schedule)
    serial = results(run(config, tmp_path / "serial"))
    parallel = results(run(replace(config, jobs=2), tmp_path / "parallel"))
    pd.testing.assert_frame_equal(serial, parallel)


def test_mcap_round_trip_matches_the_csv(tmp_path: Path) -> None:
    out = run(tiny_config(), tmp_path / "run")
    messages, metadata, complete = read_mcap(out / "log.mcap")
    assert complete
    assert "learner: memory" in metadata["yaml"]
    rows = read_iterations(out / "iterations.csv")
    assert len(messages["/iterations"]) == len(rows)
    for message, row in zip(messages["/iterations"], rows, strict=True):
        for key, text in row.items():
            value = message[key]
            if value is None:
                assert text == "nan"
            else:
                assert float(text) == pytest.approx(value, rel=0, abs=0)
    episodes = messages["/episodes"]
    assert len(episodes) == len(rows)
    assert len(episodes[0]["returns"]) == tiny_config().schedule.initial
    np.testing.assert_allclose(np.mean(episodes[-1]["returns"]), float(rows[-1]["mean_return"]))
    assert [t["trial"] for t in messages["/trials"]] == [0, 1]


def test_refuses_to_overwrite_a_run(tmp_path: Path) -> None:
    out = run(tiny_config(), tmp_path / "run")
    with pytest.raises(RunError, match="resume="):
        run(tiny_config(), out)


def test_unwritable_output_folder_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(RunError, match="cannot write to the output folder"):
        run(tiny_config(), blocker / "run")


def slow_config(**changes: object) -> dict:
    config = tiny_config(task="slow_quadratic", trials=2,
                         schedule=Schedule(initial=30, per_iteration=10, keep=30,
                                           iterations=25, eval_contexts=5), **changes)
    return config.as_dict()


def start(mode: str, out: Path, config: dict, **kwargs: object) -> subprocess.Popen:
    """Run the test driver in its own process group (so that a test can kill all of it)."""
    return subprocess.Popen([sys.executable, str(PLUGINS), mode, str(out), json.dumps(config)],
                            start_new_session=True, **kwargs)


def wait_for_rows(out: Path, rows: int, timeout: float = 60.0) -> None:
    csv = out / "iterations.csv"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if csv.exists() and len(csv.read_text().splitlines()) > rows:
            return
        time.sleep(0.01)
    raise AssertionError(f"{csv} did not reach {rows} rows")


@pytest.mark.slow
def test_sigkill_leaves_readable_logs(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    process = start("run", out, slow_config())
    wait_for_rows(out, 10)
    process.send_signal(signal.SIGKILL)
    process.wait()
    rows = read_iterations(out / "iterations.csv")
    messages, _, complete = read_mcap(out / "log.mcap")
    assert not complete
    assert len(rows) >= 10
    assert len(messages["/iterations"]) >= len(rows) - 1
    by_key = {(int(float(r["trial"])), int(float(r["iteration"]))): r for r in rows}
    for message in messages["/iterations"]:
        row = by_key.get((message["trial"], message["iteration"]))
        if row is not None:
            assert float(row["mean_return"]) == message["mean_return"]


def test_a_partial_last_csv_line_is_dropped_by_the_documented_rule(tmp_path: Path) -> None:
    """What README and docs/logs.md tell readers of a killed run's CSV, checked: pandas keeps a
    partial last line (padded with NaN, the cut number read as a wrong value); the rule 'drop
    what follows the last newline' and read_iterations both give the complete rows only."""
    import io

    import pandas as pd

    from npss.runlog import read_iterations

    path = tmp_path / "iterations.csv"
    path.write_text("trial,iteration,mean_return\n0,0,-8.25\n0,1,-7.5\n0,2,-7.12", encoding="utf-8")
    naive = pd.read_csv(path, on_bad_lines="skip")
    assert len(naive) == 3 and naive.mean_return.iloc[-1] == -7.12  # the wrong value is kept
    cut = path.read_text(encoding="utf-8")
    cut = cut[: cut.rfind("\n") + 1]
    assert pd.read_csv(io.StringIO(cut)).iteration.tolist() == [0, 1]
    assert [row["iteration"] for row in read_iterations(path)] == ["0", "1"]
    path.write_text("trial,iteration,mean_return\n0,0,-8.25\n0,1,-7", encoding="utf-8")
    assert pd.read_csv(path, on_bad_lines="skip").shape == (2, 3)  # short row padded: no skip


def test_a_run_without_held_out_evaluation_logs_null_not_nan(tmp_path: Path) -> None:
    """final_eval_return is NaN without held-out contexts; JSON has no NaN, so the /trials
    record holds null (the run used to stop at the end of its first trial)."""
    schedule = Schedule(initial=20, per_iteration=10, keep=20, iterations=1, eval_contexts=0)
    out = run(RunConfig(task="quadratic", learner="creps", schedule=schedule, trials=1,
                        progress=False), tmp_path / "run")
    messages, _, complete = read_mcap(out / "log.mcap")
    assert complete and messages["/trials"][0]["final_eval_return"] is None
