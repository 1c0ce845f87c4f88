"""Sweeps through Hydra launchers: joblib, Ray (a local instance on loopback) and submitit's
local executor give exactly the results of the basic launcher; re-running a sweep with
resume=auto skips finished jobs; a failing job is reported with its overrides."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

SWEEP = ["learner=memory,creps", "seed=0,1", "task=quadratic", "schedule=smoke", "trials=1"]


def npss_run(*args: str, results: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NPSS_RESULTS": str(results), "RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0"}
    return subprocess.run([sys.executable, "-m", "npss.cli.run", *args], capture_output=True,
                          text=True, env=env, timeout=600, cwd=results.parent)


def sweep_results(results: Path) -> dict[str, pd.DataFrame]:
    """Job folder name -> its CSV without timing columns."""
    jobs = {}
    for csv in sorted(results.glob("sweeps/*/*/*/iterations.csv")):
        df = pd.read_csv(csv)
        jobs[csv.parent.name] = df[[c for c in df.columns if not c.startswith("t_")]]
    return jobs


@pytest.fixture(scope="module")
def basic(tmp_path_factory: pytest.TempPathFactory) -> dict[str, pd.DataFrame]:
    results = tmp_path_factory.mktemp("basic") / "results"
    done = npss_run("-m", *SWEEP, results=results)
    assert done.returncode == 0, done.stderr
    jobs = sweep_results(results)
    assert sorted(jobs) == ["0_quadratic_memory", "1_quadratic_memory", "2_quadratic_creps",
                            "3_quadratic_creps"]
    return jobs


def assert_same(jobs: dict[str, pd.DataFrame], basic: dict[str, pd.DataFrame]) -> None:
    assert sorted(jobs) == sorted(basic)
    for name, df in jobs.items():
        pd.testing.assert_frame_equal(df, basic[name])


def require(module: str, extra: str) -> None:
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"the {extra} extra is not installed (pip install -e '.[{extra}]')")


@pytest.mark.slow
@pytest.mark.parametrize(("launcher", "module", "extra"), [
    ("local_parallel", "hydra_plugins.hydra_joblib_launcher", "joblib"),
    ("ray_local", "hydra_plugins.hydra_ray_launcher", "ray"),
    ("slurm_local", "hydra_plugins.hydra_submitit_launcher", "slurm"),
])
def test_launcher_gives_the_basic_launchers_results(
    tmp_path: Path, basic: dict[str, pd.DataFrame], launcher: str, module: str, extra: str
) -> None:
    require(module, extra)
    results = tmp_path / "results"
    done = npss_run("-m", f"hydra/launcher={launcher}", *SWEEP, results=results)
    assert done.returncode == 0, done.stderr[-3000:]
    assert_same(sweep_results(results), basic)


def test_rerunning_a_sweep_with_resume_auto_skips_finished_jobs(tmp_path: Path) -> None:
    results = tmp_path / "results"
    sweep_dir = results / "sweeps" / "fixed"
    args = ["-m", f"hydra.sweep.dir={sweep_dir}", *SWEEP]
    assert npss_run(*args, results=results).returncode == 0
    csvs = sorted(sweep_dir.glob("*/iterations.csv"))
    before = {p: p.read_bytes() for p in csvs}
    for checkpoint in (csvs[0].parent / "checkpoints").glob("trial_000.*"):
        checkpoint.unlink()  # this job must be redone
    again = npss_run(*args, "resume=auto", results=results)
    assert again.returncode == 0, again.stderr
    assert again.stderr.count("already finished") == len(csvs) - 1
    assert all(p.read_bytes() == before[p] for p in csvs[1:])
    redone = pd.read_csv(csvs[0])
    assert len(redone) == len(pd.read_csv(csvs[1]))


def test_a_failing_job_is_reported_with_its_overrides(tmp_path: Path) -> None:
    """Job 0 fails (its returns overflow to inf and the run stops); the sweep goes on with job 1
    and exits non-zero with one line per failure and no traceback."""
    results = tmp_path / "results"
    sweep = results / "sweeps" / "failing"
    done = npss_run("-m", f"hydra.sweep.dir={sweep}", "task.noise_std=1e308,0",
                    "learner=creps", "task=quadratic", "schedule=smoke", "trials=1",
                    results=results)
    assert done.returncode != 0
    assert "npss-run: error in job [task.noise_std=1e+308" in done.stderr
    assert "Traceback" not in done.stderr
    assert (sweep / "1_quadratic_creps" / "iterations.csv").exists()  # the sweep went on
