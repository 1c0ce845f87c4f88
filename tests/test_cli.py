"""npss-run: composing the real conf/, validation of bad configs, end-to-end runs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from hydra import compose, initialize_config_module

import npss
from npss.cli.run import ConfigError, compose_run_config
from npss.experiment.config import RunConfig, from_hydra, register_schemas

register_schemas()


def npss_run(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "npss.cli.run", *args], cwd=cwd, capture_output=True, text=True,
        env={**os.environ, "NPSS_RESULTS": str(cwd / "results"), **(env or {})}, timeout=300,
    )


@pytest.mark.parametrize("task", ["hole", "cartpole", "quadratic"])
@pytest.mark.parametrize("learner", ["eager", "memory", "hybrid", "creps"])
def test_compose_every_task_and_learner(task: str, learner: str) -> None:
    with initialize_config_module(config_module="npss.conf", version_base="1.3"):
        cfg = compose("config", overrides=[f"task={task}", f"learner={learner}"])
    config = from_hydra(cfg)
    assert (config.task, config.learner) == (task, learner)
    assert config.trials == 5 and config.jobs == 1


def test_choosing_a_task_selects_its_paper_schedule() -> None:
    hole = compose_run_config(["task=hole"])
    assert (hole.schedule.initial, hole.schedule.per_iteration, hole.schedule.keep,
            hole.schedule.iterations) == (3000, 600, 3000, 500)
    cartpole = compose_run_config(["task=cartpole"])
    assert (cartpole.schedule.initial, cartpole.schedule.per_iteration,
            cartpole.schedule.keep) == (300, 60, 300)
    assert compose_run_config(["task=hole", "schedule=smoke"]).schedule.initial == 40


@pytest.mark.parametrize("task", ["hole", "hole_toolbox", "cartpole", "quadratic"])
def test_the_python_paper_schedule_is_the_command_line_s(task: str) -> None:
    from npss.experiment.config import Schedule

    assert Schedule.paper(task) == compose_run_config([f"task={task}"]).schedule
    with pytest.raises(ValueError, match="no paper schedule for task 'pole'"):
        Schedule.paper("pole")


def test_a_learner_s_task_defaults_apply_under_the_user_s_options() -> None:
    from npss.learners.hybrid import HybridLearner

    shared = {"local_features": "squares", "epsilon": 1.0, "epsilon_final": 0.15}
    assert HybridLearner.task_defaults["hole_toolbox"] == {
        **shared, "epsilon": 1.5, "epsilon_decay_iterations": 250, "gamma_per_dim": 0.04,
        "gamma_per_dim_final": 0.02, "gamma_decay_iterations": 250, "steps_share": 0.25}
    assert HybridLearner.task_defaults["hole"] == {**shared, "bandwidth_scales": (3.0, 0.65, 0.65),
                                                   "local_features": "quadratic",
                                                   "steps_share": 0.25}
    hole = compose_run_config(["learner=hybrid", "task=hole"]).learner_options
    assert (hole["local_features"], hole["epsilon_final"]) == ("quadratic", 0.15)
    assert hole["steps_share"] == 0.25
    assert hole["bandwidth_scales"] == [3.0, 0.65, 0.65]
    toolbox = compose_run_config(["learner=hybrid", "task=hole_toolbox"]).learner_options
    assert toolbox["bandwidth_scales"] is None and toolbox["local_features"] == "squares"
    assert (toolbox["steps_share"], toolbox["epsilon"], toolbox["gamma_per_dim_final"]) == (
        0.25, 1.5, 0.02)
    assert hole["gamma_per_dim_final"] == 0.0  # constant on hole
    cartpole = compose_run_config(["learner=hybrid", "task=cartpole"]).learner_options
    assert (cartpole["local_features"], cartpole["epsilon_final"]) == ("linear", 0.0)
    assert (cartpole["gamma_per_dim"], hole["gamma_per_dim"]) == (0.04, 0.02)
    mine = compose_run_config(["learner=hybrid", "task=hole", "learner.local_features=linear"])
    assert (mine.learner_options["local_features"], mine.learner_options["epsilon_final"]) == (
        "linear", 0.15)
    # the same options as the Python API's (RunConfig by hand, npss.make_learner)
    by_hand = RunConfig(task="hole", learner="hybrid").resolved().learner_options
    assert by_hand == hole
    learner = npss.make_learner("hybrid", npss.make_task("hole"), epsilon_final=0.0)
    assert (learner.config.local_features, learner.config.epsilon_final) == ("quadratic", 0.0)
    memory = compose_run_config(["learner=memory", "task=hole_toolbox"]).learner_options
    assert (memory["epsilon"], memory["epsilon_final"]) == (1.0, 0.15)
    memory = compose_run_config(["learner=memory", "task=cartpole"]).learner_options
    assert (memory["epsilon"], memory["epsilon_final"]) == (0.5, 0.0)
    eager = {task: compose_run_config(["learner=eager", f"task={task}"]).learner_options
             for task in ("hole", "hole_toolbox", "cartpole")}
    assert [eager[task]["epsilon_final"] for task in eager] == [0.075, 0.05, 0.05]


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (["learner=foo"], "learner=foo"),
        (["task=nope"], "task=nope"),
        (["schedule=nope"], "schedule=nope"),
        (["trials=abc"], "trials"),
        (["trials=0"], "trials"),
        (["seed=-1"], "seed"),
        (["jobs=0"], "jobs"),
        (["schedule.per_iteration=-5"], "schedule.per_iteration"),
        (["schedule.keep=10", "schedule.per_iteration=20"], "schedule.keep"),
        (["schedule.iterations=1.5"], "schedule.iterations"),
        (["learner.epsilon=0"], "epsilon"),
        (["learner.epsilon=-1"], "epsilon"),
        (["learner.epsilonn=1"], "epsilonn"),
        (["+learner.typo=1"], "typo"),
        (["task.max_steps=-1"], "max_steps"),
        (["task.x_threshold=abc"], "x_threshold"),
        (["on_bad_return=ignore"], "on_bad_return"),
        (["nonsense=1"], "nonsense"),
    ],
)
def test_bad_configs_are_rejected_naming_the_key(overrides: list[str], expected: str) -> None:
    with pytest.raises(ConfigError) as info:
        compose_run_config(["learner=hybrid", "task=cartpole", *overrides])
    message = str(info.value)
    assert expected in message
    assert "\n" not in message


@pytest.mark.parametrize(
    ("overrides", "expected"),
    [
        (["tiral=3"], "tiral: no such key; did you mean trials?"),
        (["learner=memory", "learner.epsilonn=1"],
         "learner.epsilonn: no such key for learner=memory; did you mean learner.epsilon "),
        (["task=hole", "task.init_goal_stdd=0.1"],
         "task.init_goal_stdd: no such key for task=hole; did you mean task.init_goal_std "),
        (["schedule.qqq=1"], "schedule.qqq: no such key in schedule; allowed: "
                             "schedule.eval_contexts, schedule.eval_every, schedule.initial,"),
        (["learner=memory", "learner.cv_every=5"], "learner.cv_every: no such key for "
                                                   "learner=memory (npss-run --cfg job"),
    ],
)
def test_misspelt_keys_name_the_group_and_the_closest_keys(
    overrides: list[str], expected: str
) -> None:
    with pytest.raises(ConfigError) as info:
        compose_run_config(["learner=hybrid", "task=cartpole", *overrides])
    assert str(info.value).startswith(expected), str(info.value)


@pytest.mark.parametrize("overrides", [["task=hole", "task.init_goals.foo=1"],
                                       ["task.init_goals.foo=1", "task=hole"]])
def test_an_override_that_fails_without_a_key_is_named(overrides: list[str]) -> None:
    """OmegaConf's list indexing fails with a bare ValueError; the line names the override."""
    with pytest.raises(ConfigError) as info:
        compose_run_config(overrides)
    assert str(info.value).startswith("task.init_goals.foo=1: "), str(info.value)
    assert "\n" not in str(info.value)


def test_cli_bad_config_exits_2_with_one_line_and_no_folder(tmp_path: Path) -> None:
    result = npss_run("learner.epsilon=-1", "schedule=smoke", cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "epsilon" in lines[0]
    assert not (tmp_path / "results").exists()


def test_cli_check_that_needs_the_task_exits_2_with_one_line_and_no_folder(
    tmp_path: Path,
) -> None:
    """One bandwidth scale per context dimension: known only with the task (cart-pole has 2)."""
    result = npss_run("learner=hybrid", "task=cartpole", "learner.bandwidth_scales=[3,1,1]",
                      "schedule=smoke", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert lines == ["npss-run: error: learner.bandwidth_scales must have one value per context "
                     "dimension (2 for this task), got [3.0, 1.0, 1.0]"], result.stderr
    assert not (tmp_path / "results").exists()


@pytest.mark.parametrize("override", ["learner.epsilon=inf", "learner.epsilon=-inf",
                                      "learner.epsilon=nan", "task.gravity=inf",
                                      "task.context_low=[0.8,nan]", "schedule.iterations=inf"])
def test_cli_non_finite_value_exits_2_with_one_line_and_no_folder(
    tmp_path: Path, override: str
) -> None:
    result = npss_run("learner=hybrid", "task=cartpole", override, "schedule=smoke", cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    key = override.split("=")[0]
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in result.stderr
    assert not (tmp_path / "results").exists()


def test_cli_bad_sweep_value_exits_2_before_any_job(tmp_path: Path) -> None:
    result = npss_run("-m", "learner=memory,bogus", "schedule=smoke", cwd=tmp_path)
    assert result.returncode == 2
    assert "bogus" in result.stderr
    assert not (tmp_path / "results").exists()


def test_cli_sweep_check_names_the_job_that_fails(tmp_path: Path) -> None:
    result = npss_run("-m", "task=quadratic,cartpole", "learner=hybrid", "schedule=smoke",
                      "learner.bandwidth_scales=[1.0,1.0]", "task.context_dim=3", cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("npss-run: error: job 0 [task=quadratic]:")
    assert not (tmp_path / "results").exists()


def test_cli_run_writes_a_run_folder(tmp_path: Path) -> None:
    result = npss_run("task=quadratic", "learner=memory", "schedule=smoke", "trials=2",
                      cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    runs = list((tmp_path / "results" / "runs").glob("*/*_quadratic_memory"))
    assert len(runs) == 1
    df = pd.read_csv(runs[0] / "iterations.csv")
    assert len(df) == 2 * 4
    assert (runs[0] / "log.mcap").exists() and (runs[0] / "config.yaml").exists()


def test_cli_multirun_gives_one_folder_per_job(tmp_path: Path) -> None:
    result = npss_run("-m", "learner=eager,memory,hybrid", "task=quadratic", "schedule=smoke",
                      "trials=1", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    jobs = sorted(p.name for p in (tmp_path / "results" / "sweeps").glob("*/*/*")
                  if p.is_dir() and (p / "iterations.csv").exists())
    assert jobs == ["0_quadratic_eager", "1_quadratic_memory", "2_quadratic_hybrid"]


def test_cli_multirun_with_the_joblib_launcher(tmp_path: Path) -> None:
    import hydra_plugins.hydra_joblib_launcher  # noqa: F401 - in the test extra: must import

    result = npss_run("-m", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
                      "learner=memory,creps", "task=quadratic", "schedule=smoke", "trials=1",
                      cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    jobs = list((tmp_path / "results" / "sweeps").glob("*/*/*/iterations.csv"))
    assert len(jobs) == 2


def test_help_describes_npss_not_hydra(tmp_path: Path) -> None:
    result = npss_run("--help", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("npss-run: one experiment")
    assert "powered by Hydra" not in result.stdout
    for text in ("learner: creps, eager, hybrid, memory", "resume=<run folder>", "Examples:"):
        assert text in result.stdout


def test_sweep_expansion_is_hydras_own() -> None:
    from npss.cli.compose import ConfigError, expand

    jobs = expand(["learner=eager,memory", "seed=1,2", "task=hole"], multirun=True)
    assert jobs == [[f"learner={learner}", f"seed={seed}", "task=hole"]
                    for learner in ("eager", "memory") for seed in (1, 2)]
    with pytest.raises(ConfigError, match="needs -m"):
        expand(["learner=eager,memory"], multirun=False)


@pytest.mark.parametrize(("argv", "flags", "overrides"), [
    (["--cfg", "job", "learner=eager"], {"--cfg"}, ["learner=eager"]),
    (["--cfg=job", "learner=eager"], {"--cfg"}, ["learner=eager"]),
    (["-cn", "config", "seed=1", "-m"], {"-cn", "-m"}, ["seed=1"]),
    (["--info", "defaults", "seed=1"], {"--info"}, ["seed=1"]),
    (["--info", "seed=1"], {"--info"}, ["seed=1"]),
    (["seed=1", "-p", "learner", "--cfg", "job"], {"-p", "--cfg"}, ["seed=1"]),
])
def test_the_values_of_hydras_flags_are_not_overrides(argv, flags, overrides) -> None:
    from npss.cli.run import _split_argv

    assert _split_argv(argv) == (flags, overrides)


@pytest.mark.parametrize("sweep", [False, True])
def test_ctrl_c_names_the_command_that_continues(tmp_path: Path, sweep: bool,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """A run's own resume command; in a sweep, the re-run with resume=auto (a job's own resume
    would leave the jobs not started)."""
    from npss.cli.run import EXIT_INTERRUPTED, _reported

    with pytest.raises(SystemExit) as info, _reported(tmp_path / "3_job", sweep=sweep):
        raise KeyboardInterrupt
    assert info.value.code == EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert ("resume=auto" in err) == sweep and (f"resume={tmp_path / '3_job'}" in err) != sweep
