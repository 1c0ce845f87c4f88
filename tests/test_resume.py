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
from dataclasses import replace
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


def test_a_full_disk_stops_with_one_error_and_resume_is_identical(
    tmp_path: Path, reference: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The disk fills while the second checkpoint is written, and then the logs cannot be
    finished either: the run stops with the write error (not the one from closing the logs),
    leaves no half-written checkpoint, and, once there is room, resumes to the same numbers."""
    import errno

    import npss.experiment.checkpoint as checkpoint
    from npss.experiment.runlog import RunLog

    real_savez, calls = np.savez, []

    def savez_until_full(file, *args, **kwargs):
        calls.append(1)
        if len(calls) < 3:
            return real_savez(file, *args, **kwargs)
        file.write(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    def close_on_a_full_disk(self):
        real_close(self)
        raise OSError(errno.ENOSPC, "No space left on device")

    real_close = RunLog.close
    monkeypatch.setattr(checkpoint.np, "savez", savez_until_full)
    monkeypatch.setattr(RunLog, "close", close_on_a_full_disk)
    out = tmp_path / "run"
    config = RunConfig.from_dict({**slow_config(), "checkpoint_every": 5})
    with pytest.raises(RunError, match=r"No space left on device; the last checkpoint is intact,"
                                       r" continue with resume="):
        run(config, out)
    assert not list((out / "checkpoints").glob("*.tmp"))
    monkeypatch.undo()
    resume(out)
    assert_same_run(out, reference)


@pytest.mark.slow
@pytest.mark.parametrize("every", [1, 7])
def test_sigkill_then_resume_is_identical_at_any_checkpoint_interval(
    tmp_path: Path, reference: Path, every: int
) -> None:
    """The default writes a checkpoint every 10 iterations (the test above); every iteration
    and an interval that does not divide the schedule resume to the same numbers too."""
    out = tmp_path / "run"
    config = slow_config(checkpoint_every=every)
    process = start("run", out, config)
    wait_for_rows(out, 17)
    process.send_signal(signal.SIGKILL)
    process.wait()
    resumed = start("resume", out, config)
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


@pytest.mark.slow
def test_workers_exit_when_their_parent_is_killed(tmp_path: Path) -> None:
    """SIGKILL of the parent alone: its workers notice, and exit without waiting to flush what
    they had queued for it (nobody will read it), so no process of the run lingers. The steps
    are large (D = 60: ~0.9 MB of covariances each), so the queue's pipe is full when it dies."""
    out = tmp_path / "run"
    config = slow_config(jobs=2, task_options={"param_dim": 60, "delay": 0.05})
    process = start("run", out, config)
    wait_for_rows(out, 6)
    process.send_signal(signal.SIGKILL)
    process.wait()
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        try:
            os.killpg(process.pid, 0)  # any process left in the run's group?
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        os.killpg(process.pid, signal.SIGKILL)
        raise AssertionError("worker processes outlived their killed parent by 30 s")


def test_resuming_a_finished_run_does_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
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
def test_faulty_task_stops_naming_the_episode_and_keeps_the_logs(
    tmp_path: Path, fault: str
) -> None:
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


def test_dropping_every_episode_stops_with_one_line_naming_the_iteration(tmp_path: Path) -> None:
    config = tiny_config(task="faulty_quadratic", on_bad_return="drop",
                         task_options={"fault": "nan", "fault_after": -1e9})
    with pytest.raises(TaskFailure, match=r"trial 0, iteration 1: the memory holds 0 sample"):
        run(config, tmp_path / "run")
    assert results(tmp_path / "run").dropped_episodes.tolist() == [config.schedule.initial]


def test_every_mcap_message_fits_its_channel_schema(tmp_path: Path) -> None:
    """Dropped episodes (null returns) and a run without held-out contexts (null held-out
    returns) included: a reader that validates against the embedded schemas accepts the log."""
    import jsonschema
    from mcap.reader import make_reader

    config = tiny_config(task="faulty_quadratic", on_bad_return="drop",
                         task_options={"fault": "nan", "fault_after": 0.5})
    config = replace(config, schedule=replace(config.schedule, eval_contexts=0))
    out = run(config, tmp_path / "run")
    topics = set()
    with open(out / "log.mcap", "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages():
            record = json.loads(message.data)
            jsonschema.validate(record, json.loads(schema.data))
            topics.add(channel.topic)
            if channel.topic == "/trials":
                assert record["final_eval_return"] is None
    assert topics == {"/iterations", "/episodes", "/trials"}


@pytest.mark.slow
@pytest.mark.parametrize(("signum", "code", "jobs"), [
    (signal.SIGINT, 130, 1), (signal.SIGTERM, 143, 1), (signal.SIGTERM, 143, 2)])
def test_sigint_or_sigterm_stops_cleanly_and_prints_the_resume_command(
    tmp_path: Path, reference: Path, signum: int, code: int, jobs: int
) -> None:
    """Ctrl-C, or the SIGTERM of a batch system's time limit (sent to the parent and, as Slurm
    does, to its workers too), saves the iteration in progress and names the resume command."""
    out = tmp_path / "run"
    process = start("run", out, {**slow_config(), "jobs": jobs}, stderr=subprocess.PIPE)
    wait_for_rows(out, 12)
    if jobs == 1:
        process.send_signal(signum)
    else:
        os.killpg(process.pid, signum)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == code, stderr.decode()
    assert f"resume={out}" in stderr.decode()
    assert "Traceback" not in stderr.decode()
    assert start("resume", out, {**slow_config(), "jobs": jobs}).wait(timeout=120) == 0
    assert_same_run(out, reference)


@pytest.mark.slow
def test_full_disk_while_writing_keeps_the_checkpoint_usable(
    tmp_path: Path, reference: Path
) -> None:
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


# -- data-only checkpoints: crafted, damaged and foreign files -----------------------------------
def npss_resume(out: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "npss.cli.run", f"resume={out}", "progress=false"],
                          capture_output=True, text=True, timeout=120, cwd=out.parent)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def assert_one_line_refusal(process: subprocess.CompletedProcess, *words: str) -> None:
    assert process.returncode == 2, process.stderr
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1, process.stderr
    assert "Traceback" not in process.stderr
    assert lines[0].startswith("npss-run: error: ")
    for word in words:
        assert word in lines[0]


@pytest.fixture(scope="module")
def tiny_reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run(tiny_config(), tmp_path_factory.mktemp("tiny") / "run")


def copy_run(source: Path, tmp_path: Path) -> Path:
    import shutil

    return Path(shutil.copytree(source, tmp_path / "run"))


class _RunsCode:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple:
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("name", ["trial_001.npz", "trial_001.pkl"])
def test_crafted_pickle_at_the_checkpoint_path_runs_no_code(
    tmp_path: Path, tiny_reference: Path, name: str
) -> None:
    import pickle

    out = copy_run(tiny_reference, tmp_path)
    marker = tmp_path / "code-was-run"
    crafted = pickle.dumps(_RunsCode(marker))
    (out / "checkpoints" / name).write_bytes(crafted)
    if name.endswith(".npz"):
        (out / "checkpoints" / "trial_001.prev.npz").write_bytes(crafted)
    before = snapshot(out)
    process = npss_resume(out)
    assert_one_line_refusal(process, "trial_001")
    assert not marker.exists()
    assert snapshot(out) == before


def test_truncated_newest_checkpoint_resumes_from_the_previous_identically(
    tmp_path: Path, tiny_reference: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = copy_run(tiny_reference, tmp_path)
    newest = out / "checkpoints" / "trial_001.npz"
    newest.write_bytes(newest.read_bytes()[: newest.stat().st_size // 2])
    resume(out, progress=False)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trial_001.npz" in err[0] and "previous checkpoint" in err[0]
    assert_tiny_same_run(out, tiny_reference)
    # the recomputed iteration is checkpointed again, with a usable previous generation
    assert "already finished" in npss_resume(out).stderr


def assert_tiny_same_run(resumed: Path, reference: Path) -> None:
    np.testing.assert_equal(results(resumed).to_numpy(), results(reference).to_numpy())
    messages, _, complete = read_mcap(resumed / "log.mcap")
    expected, _, _ = read_mcap(reference / "log.mcap")
    assert complete
    assert len(messages["/iterations"]) == len(expected["/iterations"])
    assert len(messages["/trials"]) == len(expected["/trials"])


def unfinished_run(tmp_path: Path) -> tuple[Path, Path, str]:
    """A finished tiny one-trial run (the reference) and the same run stopped after iteration 2
    with the reference's config.yaml, and that config's digest for rewriting its checkpoints."""
    from npss.experiment.checkpoint import config_digest

    reference = run(tiny_config(trials=1), tmp_path / "reference")
    out = tmp_path / "partial"
    short = tiny_config(trials=1)
    run(RunConfig.from_dict({**short.as_dict(), "schedule": {**short.as_dict()["schedule"],
                                                            "iterations": 2}}), out)
    (out / "config.yaml").write_bytes((reference / "config.yaml").read_bytes())
    return reference, out, config_digest((out / "config.yaml").read_text(encoding="utf-8"))


def test_truncated_newest_checkpoint_of_an_unfinished_run(tmp_path: Path) -> None:
    """A run killed mid-way whose newest checkpoint is torn finishes like an uninterrupted run."""
    from npss.experiment.checkpoint import read_checkpoint, save_checkpoint

    reference, out, digest = unfinished_run(tmp_path)
    # the checkpoints of the shorter run recorded its config: rewrite them as this run's own
    for name in ("trial_000.prev.npz", "trial_000.npz"):
        state = read_checkpoint(out / "checkpoints" / name, 0, tiny_config(trials=1))
        save_checkpoint(out, 0, state, digest)
    newest = out / "checkpoints" / "trial_000.npz"
    newest.write_bytes(newest.read_bytes()[:100])
    resume(out, progress=False)
    assert_tiny_same_run(out, reference)


def test_a_format_2_checkpoint_without_proposal_means_resumes_identically(
    tmp_path: Path,
) -> None:
    """Checkpoints of format 3 hold the memory's proposal means (``Samples.means``); one of
    format 2, without them, is still read, and an unfinished run continues from it as an
    uninterrupted run does (the default learners do not read the means)."""
    import npss.experiment.checkpoint as ck

    reference, out, digest = unfinished_run(tmp_path)
    short = tiny_config(trials=1)
    path = out / "checkpoints" / "trial_000.npz"
    state = ck.read_checkpoint(path, 0, short)
    assert state["memory"]["means"].shape == state["memory"]["thetas"].shape
    legacy = {**state, "memory": {k: v for k, v in state["memory"].items() if k != "means"}}
    original = ck.FORMAT_VERSION
    try:
        ck.FORMAT_VERSION = 2
        for _ in range(2):  # both generations in the old format
            ck.save_checkpoint(out, 0, legacy, digest)
    finally:
        ck.FORMAT_VERSION = original
    read = ck.read_checkpoint(path, 0, short)
    assert "means" not in read["memory"]
    resume(out, progress=False)
    assert_tiny_same_run(out, reference)


def test_symmetric_covariances_are_stored_packed_and_read_back_bit_for_bit(
    tmp_path: Path,
) -> None:
    """Format 4 stores exactly symmetric covariances as their upper triangles (half the bytes)
    and restores them bit for bit; covariances that are not exactly symmetric stay whole."""
    import zipfile

    import npss.experiment.checkpoint as ck

    config = tiny_config(trials=1)
    out = run(config, tmp_path / "run")
    path = out / "checkpoints" / "trial_000.npz"
    with zipfile.ZipFile(path) as archive:
        assert "covariances_packed.npy" in archive.namelist()
        assert "covariances.npy" not in archive.namelist()
    state = ck.read_checkpoint(path, 0, config)
    covariances = state["memory"]["covariances"]
    assert covariances.flags.c_contiguous
    np.testing.assert_array_equal(covariances, np.swapaxes(covariances, 1, 2))
    whole = path.stat().st_size
    tilted = covariances.copy()
    tilted[0, 0, 1] = np.nextafter(tilted[0, 0, 1], np.inf)  # one entry off by one ulp
    ck.save_checkpoint(out, 0, {**state, "memory": {**state["memory"], "covariances": tilted}})
    with zipfile.ZipFile(path) as archive:
        assert "covariances.npy" in archive.namelist()
    assert path.stat().st_size > whole
    np.testing.assert_array_equal(ck.read_checkpoint(path, 0, config)["memory"]["covariances"],
                                  tilted)
    ck.save_checkpoint(out, 0, state)
    np.testing.assert_array_equal(ck.read_checkpoint(path, 0, config)["memory"]["covariances"],
                                  covariances)


@pytest.mark.parametrize("damage", ["both", "shape", "old_format"])
def test_a_packed_covariance_member_that_cannot_be_is_refused(
    tmp_path: Path, damage: str
) -> None:
    """Exactly one covariance member, the packed one with the shape (n, D (D + 1) / 2), and only
    from format 4 on; each with a valid checksum, so validation alone refuses it."""
    import npss.experiment.checkpoint as ck

    config = tiny_config(trials=1)
    out = run(config, tmp_path / "run")
    path = out / "checkpoints" / "trial_000.npz"
    with np.load(path, allow_pickle=False) as archive:
        arrays = {k: archive[k] for k in archive.files if k != "meta"}
        meta = json.loads(archive["meta"].tobytes())
    covariances = ck.read_checkpoint(path, 0, config)["memory"]["covariances"]
    if damage == "both":
        arrays["covariances"] = covariances
    elif damage == "shape":
        arrays[ck.PACKED] = arrays[ck.PACKED][:, :-1]
    else:
        meta["format"] = 3
    meta["checksum"] = ck._checksum(meta, arrays)
    with open(path, "wb") as f:
        np.savez(f, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
    with pytest.raises(ck.CheckpointError, match="covariances"):
        ck.read_checkpoint(path, 0, config)


def test_both_checkpoints_damaged_exit_2_and_the_folder_is_unchanged(
    tmp_path: Path, tiny_reference: Path
) -> None:
    out = copy_run(tiny_reference, tmp_path)
    newest, previous = (out / "checkpoints" / n for n in ("trial_001.npz", "trial_001.prev.npz"))
    newest.write_bytes(newest.read_bytes()[:-10])
    data = bytearray(previous.read_bytes())
    data[len(data) // 2] ^= 0xFF
    previous.write_bytes(bytes(data))
    before = snapshot(out)
    process = npss_resume(out)
    assert_one_line_refusal(process, "trial_001.npz", "trial 1")
    assert snapshot(out) == before


def test_a_hand_edited_config_yaml_is_refused(tmp_path: Path, tiny_reference: Path) -> None:
    out = copy_run(tiny_reference, tmp_path)
    config = out / "config.yaml"
    config.write_text(config.read_text().replace("seed: 0", "seed: 7"))
    before = snapshot(out)
    assert_one_line_refusal(npss_resume(out), "config.yaml", "edited by hand")
    config.write_text("task: [unclosed\n")
    assert_one_line_refusal(npss_resume(out), "config.yaml", "cannot be read")
    config.write_text("task: quadratic\nlearner: memory\nfrom_a_newer_npss: 1\n")
    assert_one_line_refusal(npss_resume(out), "unknown keys", "another npss version")
    assert {k: v for k, v in snapshot(out).items() if k != "config.yaml"} == {
        k: v for k, v in before.items() if k != "config.yaml"}


def test_old_pickle_checkpoints_are_refused_with_the_way_out(
    tmp_path: Path, tiny_reference: Path
) -> None:
    out = copy_run(tiny_reference, tmp_path)
    for p in (out / "checkpoints").iterdir():
        p.unlink()
    (out / "checkpoints" / "trial_000.pkl").write_bytes(b"\x80\x05N.")
    assert_one_line_refusal(npss_resume(out), "trial_000.pkl", "afresh")


def test_a_checkpoint_of_another_format_is_refused(tmp_path: Path, tiny_reference: Path) -> None:
    import npss.experiment.checkpoint as checkpoint

    out = copy_run(tiny_reference, tmp_path)
    state = checkpoint.read_checkpoint(out / "checkpoints" / "trial_000.npz", 0, tiny_config())
    original = checkpoint.FORMAT_VERSION
    try:
        checkpoint.FORMAT_VERSION = 99
        checkpoint.save_checkpoint(out, 0, state)
        checkpoint.save_checkpoint(out, 0, state)
    finally:
        checkpoint.FORMAT_VERSION = original
    assert_one_line_refusal(npss_resume(out), "format 99")


@pytest.mark.parametrize("damage", [
    "shape", "dtype", "nan", "iteration", "trial", "rng", "learner", "too_many", "stats"])
def test_a_checkpoint_with_a_valid_checksum_but_impossible_content_is_refused(
    tmp_path: Path, tiny_reference: Path, damage: str
) -> None:
    """Validation does not trust the checksum: every field is checked against the config."""
    from npss.experiment.checkpoint import CheckpointError, read_checkpoint, save_checkpoint

    config = tiny_config(learner="hybrid")
    out = run(config, tmp_path / "run")
    path = out / "checkpoints" / "trial_000.npz"
    state = read_checkpoint(path, 0, config)
    memory = dict(state["memory"])
    if damage == "shape":
        memory["thetas"] = memory["thetas"][:, :-1]
    elif damage == "dtype":
        memory["returns"] = memory["returns"].astype(np.float32)
    elif damage == "nan":
        memory["covariances"] = np.where(True, np.nan, memory["covariances"])
    elif damage == "too_many":
        memory = {k: np.concatenate([v, v]) for k, v in memory.items()}
    state = {**state, "memory": memory}
    if damage == "iteration":
        state["iteration"] = 99
    elif damage == "trial":
        state["trial"] = 1
    elif damage == "rng":
        state["rngs"] = {**state["rngs"], "exploration": {
            **state["rngs"]["exploration"], "bit_generator": "MT19937"}}
    elif damage == "learner":
        state["learner"] = {**state["learner"], "global_eta": np.inf}
    elif damage == "stats":
        state["stats"] = {**state["stats"], "rollouts": 10**9}
    if damage == "dtype":  # save_checkpoint writes float64: write the archive by hand
        import json

        import npss.experiment.checkpoint as ck

        with np.load(path, allow_pickle=False) as archive:
            arrays = {k: archive[k] for k in archive.files if k != "meta"}
            meta = json.loads(archive["meta"].tobytes())
        arrays["returns"] = arrays["returns"].astype(np.float32)
        meta["checksum"] = ck._checksum(meta, arrays)
        text = json.dumps(meta).encode()
        with open(path, "wb") as f:
            np.savez(f, meta=np.frombuffer(text, np.uint8), **arrays)
    else:
        save_checkpoint(out, 0, state)
    with pytest.raises(CheckpointError):
        read_checkpoint(path, 0, config)
