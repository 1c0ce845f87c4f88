"""Reliability: exact resume after SIGKILL/SIGINT, finished and changed runs, faulty tasks,
disk errors."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_runner import results, slow_config, start, wait_for_rows

import plugins  # noqa: F401 - registers the test-only tasks
from conftest import tiny_config
from npss.experiment.config import RunConfig
from npss.experiment.runlog import read_mcap
from npss.experiment.runner import RunError, resume, run
from npss.experiment.trial import TaskFailure


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted run of the slow task (the numbers every resumed run must match)."""
    out = tmp_path_factory.mktemp("reference") / "run"
    return run(RunConfig.from_dict(slow_config()), out)


def assert_same_run(resumed: Path, reference: Path) -> None:
    np.testing.assert_equal(results(resumed).to_numpy(), results(reference).to_numpy())
    messages, _, complete = read_mcap(resumed / "log.mcap")
    expected, _, _ = read_mcap(reference / "log.mcap")
    assert complete
    keys = [(m["trial"], m["iteration"]) for m in messages["/iterations"]]
    assert sorted(keys) == sorted((m["trial"], m["iteration"]) for m in expected["/iterations"])
    assert len(set(keys)) == len(keys)
    got = {(m["trial"], m["iteration"]): m["returns"] for m in messages["/episodes"]}
    want = {(m["trial"], m["iteration"]): m["returns"] for m in expected["/episodes"]}
    assert got == want
    assert len(messages["/trials"]) == len(expected["/trials"])


@pytest.mark.slow
@pytest.mark.parametrize("kill_after_rows", [1, 9, 26, 40])
def test_sigkill_then_resume_is_identical(
    tmp_path: Path, reference: Path, kill_after_rows: int
) -> None:
    out = tmp_path / "run"
    process = start("run", out, slow_config())
    wait_for_rows(out, kill_after_rows)
    process.send_signal(signal.SIGKILL)
    process.wait()
    resumed = start("resume", out, slow_config())
    assert resumed.wait(timeout=120) == 0
    assert_same_run(out, reference)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sigkill_while_writing_then_resume_is_identical(
    tmp_path: Path, reference: Path, seed: int
) -> None:
    """Every log write and checkpoint is slowed down, so a kill at a random time lands inside
    one (CSV row written but not the MCAP message, checkpoint half-written, ...)."""
    out = tmp_path / "run"
    rng = np.random.default_rng(seed)
    process = start("run", out, slow_config(),
                    env={**os.environ, "NPSS_TEST_WRITE_DELAY": "0.01"})
    wait_for_rows(out, int(rng.integers(2, 30)))
    time.sleep(float(rng.uniform(0.0, 0.05)))
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert start("resume", out, slow_config()).wait(timeout=120) == 0
    assert_same_run(out, reference)


@pytest.mark.slow
def test_sigkill_of_parallel_run_then_resume_is_identical(tmp_path: Path, reference: Path) -> None:
    out = tmp_path / "run"
    process = start("run", out, slow_config(jobs=2))
    wait_for_rows(out, 20)
    os.killpg(process.pid, signal.SIGKILL)  # the parent and its workers, like a power cut
    process.wait()
    assert start("resume", out, slow_config(jobs=2)).wait(timeout=120) == 0
    assert_same_run(out, reference)


def test_resuming_a_finished_run_does_nothing(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = run(tiny_config(), tmp_path / "run")
    before = (out / "iterations.csv").read_bytes()
    resume(out)
    assert "already finished" in capsys.readouterr().err
    assert (out / "iterations.csv").read_bytes() == before


def test_resuming_with_a_changed_config_is_refused(tmp_path: Path) -> None:
    out = run(tiny_config(), tmp_path / "run")
    with pytest.raises(RunError, match="seed: 0 -> 3"):
        resume(out, tiny_config(seed=3))
    resume(out, tiny_config(jobs=2, progress=True))  # keys that do not change results


@pytest.mark.parametrize("fault", ["nan", "inf", "raise"])
def test_faulty_task_stops_naming_the_episode_and_keeps_the_logs(tmp_path: Path, fault: str) -> None:
    config = tiny_config(task="faulty_quadratic", task_options={"fault": fault,
                                                                "fault_after": 0.9})
    with pytest.raises(TaskFailure) as info:
        run(config, tmp_path / "run")
    message = str(info.value)
    assert "trial 0, iteration" in message
    if fault != "raise":
        assert "episode" in message and "context" in message and "theta" in message
    assert (tmp_path / "run" / "iterations.csv").exists()
    assert (tmp_path / "run" / "log.mcap").exists()


def test_faulty_episodes_can_be_dropped_and_counted(tmp_path: Path) -> None:
    config = tiny_config(task="faulty_quadratic", on_bad_return="drop",
                         task_options={"fault": "nan", "fault_after": 0.5})
    df = results(run(config, tmp_path / "run"))
    assert df.dropped_episodes.sum() > 0
    assert np.isfinite(df.mean_return).all()
    assert (df.rollouts.diff().dropna() <= config.schedule.per_iteration).all()


@pytest.mark.slow
def test_sigint_stops_cleanly_and_prints_the_resume_command(tmp_path: Path, reference: Path) -> None:
    out = tmp_path / "run"
    process = start("run", out, slow_config(), stderr=subprocess.PIPE)
    wait_for_rows(out, 12)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 130
    assert f"resume={out}" in stderr.decode()
    assert "Traceback" not in stderr.decode()
    assert start("resume", out, slow_config()).wait(timeout=120) == 0
    assert_same_run(out, reference)


@pytest.mark.slow
def test_full_disk_while_writing_keeps_the_checkpoint_usable(tmp_path: Path, reference: Path) -> None:
    out = tmp_path / "run"
    limit = 15_000  # bytes: iterations.csv outgrows it after about 20 iterations

    def small_disk() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    process = subprocess.run(
        [sys.executable, str(Path(__file__).with_name("plugins.py")), "run", str(out),
         json.dumps(slow_config())], preexec_fn=small_disk, capture_output=True, text=True,
        timeout=120)
    assert process.returncode != 0
    assert "resume=" in process.stderr
    resumed = start("resume", out, slow_config())
    assert resumed.wait(timeout=120) == 0
    assert_same_run(out, reference)
