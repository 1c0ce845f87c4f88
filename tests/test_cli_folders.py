"""npss-run refuses, before Hydra writes anything, what it cannot run: an output folder that is a
file or unwritable, a folder that already holds a run, a sweep re-run with resume=auto into job
folders of another config; resume checks its few options; a run started from Python can be
resumed with its settings restated."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

import npss.runner
from npss.experiment.config import RunConfig, Schedule

SMOKE = ["task=quadratic", "learner=creps", "schedule=smoke", "trials=1", "progress=false"]


def npss_run(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "npss.cli.run", *args], cwd=cwd, capture_output=True, text=True,
        env={**os.environ, "NPSS_RESULTS": str(cwd / "results"), **(env or {})}, timeout=300,
    )


def one_line(result: subprocess.CompletedProcess, *words: str) -> None:
    """Exit 2, one line on stderr naming every word, no traceback."""
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert all(word in lines[0] for word in words), lines[0]


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def test_a_refused_run_leaves_the_existing_folder_untouched(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    assert npss_run(f"hydra.run.dir={run_dir}", *SMOKE, cwd=tmp_path).returncode == 0
    before = snapshot(run_dir)
    again = npss_run(f"hydra.run.dir={run_dir}", *SMOKE[:-1], "seed=3", cwd=tmp_path)
    one_line(again, "already holds a run", f"resume={run_dir}")
    assert snapshot(run_dir) == before  # .hydra/ included


def test_a_refused_sweep_leaves_its_folders_untouched(tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    args = ["-m", f"hydra.sweep.dir={sweep}", "seed=0,1", *SMOKE]
    assert npss_run(*args, cwd=tmp_path).returncode == 0
    before = snapshot(sweep)
    one_line(npss_run(*args, cwd=tmp_path), "already holds a run", "resume=auto")
    changed = [a.replace("trials=1", "trials=2") for a in args]
    one_line(npss_run(*changed, "resume=auto", cwd=tmp_path), "resume=auto", "trials: 1 -> 2")
    assert snapshot(sweep) == before  # multirun.yaml and every job's .hydra/ included


@pytest.mark.parametrize(("folder", "words"), [
    ("{file}/run", ("is a file, not a folder",)),
    ("/proc/npss-run", ("cannot create folders in /proc",)),
])
def test_an_unusable_output_folder_is_one_line(tmp_path: Path, folder: str,
                                               words: tuple[str, ...]) -> None:
    file = tmp_path / "a.csv"
    file.write_text("x\n")
    one_line(npss_run(f"hydra.run.dir={folder.format(file=file)}", *SMOKE, cwd=tmp_path),
             "hydra.run.dir", *words)


def test_a_folder_without_room_for_files_is_one_line(tmp_path: Path) -> None:
    """A disk with no room (here a file size limit below the probe's 64 KB) is refused before
    Hydra writes .hydra/ (a full disk then ended in Hydra's traceback)."""
    import resource
    import signal

    def no_room() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (16_384, 16_384))

    run_dir = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "-m", "npss.cli.run", f"hydra.run.dir={run_dir}", *SMOKE],
        cwd=tmp_path, capture_output=True, text=True, timeout=300, preexec_fn=no_room)
    one_line(result, "hydra.run.dir", f"cannot write files in {tmp_path}", "File too large")
    assert not run_dir.exists() and not list(tmp_path.iterdir())


def test_an_empty_results_variable_is_refused(tmp_path: Path) -> None:
    one_line(npss_run(*SMOKE, cwd=tmp_path, env={"NPSS_RESULTS": ""}), "NPSS_RESULTS")


@pytest.mark.parametrize(("args", "words"), [
    (["progress=2"], ("progress", "true or false")),
    (["log_episodes=yes"], ("log_episodes", "true or false")),
    (["~trials"], ("~trials", "not supported")),
    (["+foo=1"], ("unknown key foo", "trials")),
    (["hydra.run.dirr=x"], ("hydra.run.dirr",)),
    (["--cfg", "job", "learner.epsilon=-1"], ("learner.epsilon",)),
    (["--cfg", "job", "-m", "seed=0,1"], ("--cfg", "-m")),
    (["resume=auto", "resume=auto"], ("resume", "once")),
    (["resume=auto"], ("resume=auto", "resume=<run folder>")),  # no sweep, no hydra.run.dir
])
def test_more_bad_inputs_are_one_line(tmp_path: Path, args: list[str],
                                      words: tuple[str, ...]) -> None:
    smoke = [a for a in SMOKE if a.split("=")[0] not in {a.split("=")[0] for a in args}]
    one_line(npss_run(*args, *smoke, cwd=tmp_path), *words)
    assert not (tmp_path / "results").exists()


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cwd = tmp_path_factory.mktemp("finished")
    assert npss_run(f"hydra.run.dir={cwd / 'run'}", *SMOKE, cwd=cwd).returncode == 0
    return cwd / "run"


@pytest.mark.parametrize(("option", "words"), [
    ("jobs", ("jobs=<value>",)),
    ("jobs=abc", ("jobs", "integer")),
    ("jobs=0", ("jobs", "integer")),
    ("progress=maybe", ("progress", "true or false")),
    ("+jobs=2", ("jobs=<value>",)),
    ("~progress", ("progress=<value>",)),
    ("objective=final_return", ("objective", "only jobs, progress")),
    ("hydra.run.dir=elsewhere", ("hydra.run.dir", "its own folder")),
    ("--cfg", ("--cfg", "config.yaml")),
])
def test_resume_options_are_checked(finished: Path, option: str, words: tuple[str, ...]) -> None:
    before = snapshot(finished)
    one_line(npss_run(f"resume={finished}", option, cwd=finished.parent), *words)
    assert snapshot(finished) == before


def test_resume_names_the_folder_when_given_its_config_file(finished: Path) -> None:
    one_line(npss_run(f"resume={finished / 'config.yaml'}", cwd=finished.parent),
             f"resume={finished}")


def test_a_folder_with_logs_but_no_config_is_not_offered_for_resuming(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "iterations.csv").write_text("trial,iteration\n")
    one_line(npss_run(f"hydra.run.dir={run_dir}", *SMOKE, cwd=tmp_path), "already holds a run",
             "no config.yaml", "new folder")


def test_resuming_a_run_started_from_python_with_its_settings_restated(tmp_path: Path) -> None:
    config = RunConfig(task="quadratic", learner="creps", trials=1, progress=False,
                       learner_options={"epsilon": 0.5},
                       schedule=Schedule(initial=30, per_iteration=10, keep=30, iterations=2,
                                         eval_contexts=5, eval_every=1))
    run_dir = npss.runner.run(config, tmp_path / "api")
    rows = pd.read_csv(run_dir / "iterations.csv")
    same = npss_run(f"resume={run_dir}", "learner.epsilon=0.5", "learner=creps", "trials=1",
                    "schedule.iterations=2", cwd=tmp_path)
    assert same.returncode == 0, same.stderr
    assert "already finished" in same.stderr
    pd.testing.assert_frame_equal(pd.read_csv(run_dir / "iterations.csv"), rows)
    changed = npss_run(f"resume={run_dir}", "learner.epsilon=0.7", cwd=tmp_path)
    one_line(changed, "learner_options.epsilon", "0.5 -> 0.7")
    unknown = npss_run(f"resume={run_dir}", "learner.nope=1", cwd=tmp_path)
    one_line(unknown, "learner.nope", "not a key")
