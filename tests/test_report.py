"""npss-report: figures, summary (against pandas on the CSVs), page, MCAP fallback, bad input."""

from __future__ import annotations

import base64
import io
import re
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pandas as pd
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import NonSeekingReader

from npss.cli.report import main
from npss.experiment.config import RunConfig, Schedule
from npss.experiment.runner import run
from npss.registry import learner_class
from npss.report import figures as report_figures
from npss.report import learner_styles, rollouts_to_fraction, summarize
from npss.report.load import ReportError, Run, check_comparable, load_runs, read_run, variant_labels
from npss.report.load import load_runs as _load_runs

TINY = Schedule(initial=30, per_iteration=10, keep=30, iterations=3, eval_contexts=5)
PHASES = ("t_weighting", "t_fitting", "t_sampling", "t_rollout", "t_tell", "t_ask", "t_eval",
          "t_iteration")
FIGURES = ("returns", "selection_time", "total_time", "query_time")


#: Every built-in learner: a learner that fails to import fails these tests, it is not dropped.
LEARNERS = ["eager", "memory", "hybrid", "creps"]
FAST = "memory"


def tiny_run(out: Path, learner: str, task: str = "quadratic", **changes: object) -> Path:
    config = dict(task=task, learner=learner, schedule=TINY, trials=2, progress=False)
    config.update(changes)
    return run(RunConfig(**config), out)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A Hydra-like multirun folder: one tiny quadratic run per available learner."""
    root = tmp_path_factory.mktemp("sweep") / "2026-01-01" / "10-00-00"
    for num, learner in enumerate(LEARNERS):
        tiny_run(root / f"{num}_quadratic_{learner}", learner)
    return root


@pytest.fixture(scope="module")
def report(sweep: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("report")
    main([str(sweep), "--out", str(out)])
    return out


def copy_run(sweep: Path, dest: Path) -> Path:
    source = next(p for p in sorted(sweep.iterdir()) if p.is_dir())
    return Path(shutil.copytree(source, dest))


def expected_summary(folders: list[Path]) -> pd.DataFrame:
    """The summary recomputed directly with pandas/numpy from the CSVs."""
    frames = []
    for folder in folders:
        learner = yaml.safe_load((folder / "config.yaml").read_text())["learner"]
        frames.append(pd.read_csv(folder / "iterations.csv").assign(run=str(folder),
                                                                    learner=learner))
    records = []
    for learner, g in pd.concat(frames).groupby("learner"):
        final = g[g.iteration == g.iteration.max()]
        means = g.groupby("iteration").mean_return.mean().to_numpy()
        rollouts = g.groupby("iteration").rollouts.mean().to_numpy()
        gap = means[-1] - means[0]
        to_95 = next(r for r, m in zip(rollouts, means, strict=True)
                     if (m - means[0]) * np.sign(gap) >= 0.95 * abs(gap))
        evals = g[g.eval_return.notna()]
        evals = evals[evals.iteration == evals.iteration.max()].eval_return.to_numpy()
        records.append({
            "learner": learner, "trials": len(g[["run", "trial"]].drop_duplicates()),
            "final_return_mean": final.mean_return.mean(),
            "final_return_std": np.std(final.mean_return.to_numpy()),
            "best_return": means.max(), "rollouts_to_95pct": to_95,
            **{f"{p}_median_s": np.median(g[g.iteration >= 1][p]) for p in PHASES},
            **{f"{p}_mean_s": np.mean(g[g.iteration >= 1][p]) for p in PHASES},
            "wall_time_s": g.t_iteration.sum(),
            "final_eval_return_mean": evals.mean(), "final_eval_return_std": evals.std(),
        })
    return pd.DataFrame.from_records(records).set_index("learner")


def test_figures_are_valid_png_and_pdf(report: Path) -> None:
    for name in FIGURES:
        png = (report / f"{name}.png").read_bytes()
        assert png.startswith(b"\x89PNG\r\n\x1a\n")
        image = matplotlib.image.imread(io.BytesIO(png))
        assert image.ndim == 3 and min(image.shape[:2]) > 200
        assert image.std() > 0  # not a blank canvas
        pdf = (report / f"{name}.pdf").read_bytes()
        assert pdf.startswith(b"%PDF") and pdf.rstrip().endswith(b"%%EOF")


def _drawn(ax) -> dict[str, np.ndarray]:
    """label -> y data of every curve drawn on ``ax`` (legend label without the trial count)."""
    return {line.get_label().split(" (")[0]: np.asarray(line.get_ydata(), dtype=float)
            for line in ax.get_lines()}


def test_every_panel_draws_every_learner_with_the_logged_numbers(sweep: Path) -> None:
    df, _ = _load_runs([sweep])
    styles = learner_styles(df)
    trials = dict.fromkeys(styles, 2)
    figures = {
        "returns": report_figures.returns_figure(df, "quadratic", 2.0, 0, styles, trials),
        "time": report_figures.time_figure(df, "quadratic", ("t_weighting", "t_fitting"), "t",
                                           2.0, 0, styles, trials),
        "details": report_figures.details_figure(df, "quadratic", 2.0, 0, styles, trials),
    }
    try:
        left, right = figures["returns"].axes
        for ax, column in ((left, "mean_return"), (right, "eval_return")):
            drawn = _drawn(ax)
            assert sorted(drawn) == sorted(LEARNERS)
            for learner, y in drawn.items():
                expected = df[df.learner == learner].groupby("iteration")[column].mean()
                np.testing.assert_allclose(y, expected.to_numpy(), rtol=1e-12)
            assert len(ax.collections) == len(LEARNERS)  # one band per learner
        drawn = _drawn(figures["time"].axes[0])
        assert sorted(drawn) == sorted(LEARNERS)
        assert all(len(y) == TINY.iterations and np.all(np.isfinite(y)) for y in drawn.values())
        distance_panel = figures["details"].axes[2]  # the quadratic task logs a distance
        assert sorted(_drawn(distance_panel)) == sorted(LEARNERS)
    finally:
        import matplotlib.pyplot as plt

        for fig in figures.values():
            plt.close(fig)


def test_curves_csv_holds_the_logged_numbers_exactly(sweep: Path, report: Path) -> None:
    """curves.csv: one row per learner x trial x iteration, the values of iterations.csv read
    back bit for bit (times to the microsecond), runs named relative to the sweep folder."""
    curves = pd.read_csv(report / "curves.csv")
    assert list(curves.learner.unique()) == LEARNERS
    assert len(curves) == len(LEARNERS) * 2 * (TINY.iterations + 1)
    assert not any(Path(run).is_absolute() for run in curves.run)
    for folder in sorted(p for p in sweep.iterdir() if p.is_dir()):
        logged = pd.read_csv(folder / "iterations.csv")
        rows = curves[curves.run == folder.name].reset_index(drop=True)
        assert len(rows) == len(logged)
        for column in ("seed", "trial", "iteration", "rollouts", "mean_return", "eval_return",
                       "distance_mean", "eval_distance_mean"):
            np.testing.assert_array_equal(rows[column].to_numpy(), logged[column].to_numpy(),
                                          err_msg=f"{folder.name}: {column}")
        np.testing.assert_allclose(rows.t_iteration, logged.t_iteration, atol=5e-7, rtol=0)


def test_summary_equals_pandas_on_the_csvs(sweep: Path, report: Path) -> None:
    summary = pd.read_csv(report / "summary.csv").set_index("learner")
    assert list(summary.index) == LEARNERS  # the fixed learner order
    expected = expected_summary(sorted(p for p in sweep.iterdir() if p.is_dir()))
    expected = expected.loc[summary.index]
    assert (summary.task == "quadratic").all()
    assert (summary.runs == 1).all() and (summary.incomplete_trials == 0).all()
    assert (summary.final_iteration == TINY.iterations).all()
    for column in expected.columns:
        np.testing.assert_allclose(summary[column], expected[column], rtol=1e-12,
                                   err_msg=column)
    assert "final_success_mean" not in summary  # the quadratic task logs no success
    assert (report / "details.png").exists()  # but a distance to its optimum


def test_page_embeds_every_figure_and_the_table(report: Path) -> None:
    page = (report / "index.html").read_text()
    for name in FIGURES:
        data = base64.b64encode((report / f"{name}.png").read_bytes()).decode()
        assert f"data:image/png;base64,{data}" in page
        assert f'href="{name}.pdf"' in page
    for learner in LEARNERS:
        assert f"<td>{learner}</td>" in page
    markdown = (report / "summary.md").read_text()
    assert markdown.count("| quadratic |") == len(LEARNERS)


def test_run_without_csv_is_reported_from_its_mcap(sweep: Path, tmp_path: Path) -> None:
    folder = copy_run(sweep, tmp_path / "run")
    (folder / "iterations.csv").unlink()
    (folder / "config.yaml").unlink()  # the config comes from the MCAP metadata too
    df, warnings = load_runs([folder])
    assert warnings == []
    got = summarize(df).set_index("learner")
    source = next(p for p in sorted(sweep.iterdir()) if p.is_dir())
    want = expected_summary([source])
    for column in want.columns:
        np.testing.assert_allclose(got[column], want[column], rtol=1e-12, err_msg=column)


def test_an_empty_csv_falls_back_to_the_mcap_and_says_so(sweep: Path, tmp_path: Path) -> None:
    folder = copy_run(sweep, tmp_path / "run")
    full = pd.read_csv(folder / "iterations.csv")
    (folder / "iterations.csv").write_text("")
    df, warnings = load_runs([folder])
    np.testing.assert_array_equal(df.mean_return, full.mean_return)
    assert any("holds no finished iteration; using log.mcap" in w for w in warnings)


def test_malformed_csv_lines_are_dropped_with_a_warning(sweep: Path, tmp_path: Path) -> None:
    folder = copy_run(sweep, tmp_path / "run")
    lines = (folder / "iterations.csv").read_text().splitlines(keepends=True)
    lines[3] = "1,2,3\n"  # too few fields, newline-terminated
    (folder / "iterations.csv").write_text("".join(lines))
    df, warnings = load_runs([folder])
    assert len(df) == len(lines) - 2
    assert any("1 malformed line(s) of iterations.csv dropped" in w for w in warnings)


def _mcap_iterations(path: Path) -> int:
    """Finished /iterations messages of a possibly truncated MCAP (the reader stops there)."""
    count = 0
    with open(path, "rb") as f:
        try:
            for _, channel, _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                count += channel.topic == "/iterations"
        except Exception:  # noqa: BLE001 - the end of the cut file
            pass
    return count


def test_truncated_mcap_contributes_its_finished_iterations(sweep: Path, tmp_path: Path) -> None:
    folder = copy_run(sweep, tmp_path / "run")
    full = pd.read_csv(folder / "iterations.csv")
    (folder / "iterations.csv").unlink()
    data = (folder / "log.mcap").read_bytes()
    (folder / "log.mcap").write_bytes(data[: len(data) // 2])
    n = _mcap_iterations(folder / "log.mcap")
    assert 0 < n < len(full)
    df, warnings = load_runs([folder])
    assert len(df) == n
    np.testing.assert_array_equal(df.mean_return, full.mean_return[:n])
    assert any("truncated" in w and str(folder.resolve()) in w for w in warnings)
    summary = summarize(df)
    assert summary.final_iteration[0] == full.iteration[:n].max()
    assert summary.trials[0] == full.trial[:n].nunique()


def test_a_trial_reported_twice_counts_once(sweep: Path, tmp_path: Path) -> None:
    """The same folder copied (or a killed run next to its rerun): its trials are the same
    numbers, each kept once, where the most of its iterations were logged, with a warning."""
    first, second = copy_run(sweep, tmp_path / "a"), copy_run(sweep, tmp_path / "b")
    csv = first / "iterations.csv"
    lines = csv.read_text().splitlines(keepends=True)
    csv.write_text("".join(lines[:-1]))  # the first copy lacks the last row of its last trial
    df, warnings = load_runs([first, second])
    assert sum("left out" in w for w in warnings) == 2
    summary = summarize(df)
    assert summary.trials[0] == 2
    owners = df.groupby("trial").run.unique()
    assert [list(owners[t]) for t in (0, 1)] == [[str(first.resolve())], [str(second.resolve())]]


def test_several_runs_of_one_learner_are_pooled_as_trials(sweep: Path, tmp_path: Path) -> None:
    first, second = copy_run(sweep, tmp_path / "a"), copy_run(sweep, tmp_path / "b")
    config = second / "config.yaml"  # another seed: its trials are trials of their own
    config.write_text(re.sub(r"(?m)^seed: 0$", "seed: 1", config.read_text()))
    df, warnings = load_runs([first, second])
    assert not any("left out" in w for w in warnings)
    summary = summarize(df)
    assert (summary.runs[0], summary.trials[0]) == (2, 4)
    np.testing.assert_allclose(summary.wall_time_s[0],
                               2 * expected_summary([first]).wall_time_s.iloc[0])


def test_runs_with_other_learner_options_are_labelled_apart(tmp_path: Path) -> None:
    default = tiny_run(tmp_path / "a", FAST)
    changed = tiny_run(tmp_path / "b", FAST, learner_options={"epsilon": 2.0})
    summary = summarize(load_runs([default, changed])[0])
    epsilon = learner_class(FAST).Config().epsilon  # config.yaml spells out every default
    assert set(summary.learner) == {f"{FAST} epsilon={epsilon}", f"{FAST} epsilon=2.0"}
    assert (summary.trials == 2).all()


def fake_run(name: str, learner_options: dict, task_options: dict) -> Run:
    config = {"task": "quadratic", "learner": "memory", "trials": 1, "schedule": {"keep": 30},
              "learner_options": learner_options, "task_options": task_options}
    return Run(Path(name), config, pd.DataFrame(), "iterations.csv", ())


def test_unset_options_count_as_defaults_and_set_ones_must_agree() -> None:
    hand_made = fake_run("a", {}, {})  # npss.experiment.runner.run stores only the overrides
    full = fake_run("b", {"epsilon": 1.0, "ridge": 0.1}, {"noise_std": 0.0})
    other = fake_run("c", {"epsilon": 2.0, "ridge": 0.1}, {"noise_std": 0.0})
    check_comparable([hand_made, full, other])  # tasks: unset options are not a conflict
    assert variant_labels([full, fake_run("e", {"epsilon": 1.0, "ridge": 0.1}, {})]) == [
        "memory", "memory"]
    assert variant_labels([hand_made, full, other]) == [  # labels: unset is its own value
        "memory epsilon=default ridge=default", "memory epsilon=1.0 ridge=0.1",
        "memory epsilon=2.0 ridge=0.1"]
    noisy = fake_run("d", {}, {"noise_std": 0.5})
    with pytest.raises(ReportError, match=r"^d: cannot be compared with b .*noise_std=0.5"):
        check_comparable([hand_made, full, noisy])


def test_several_tasks_get_one_figure_set_each_and_warnings_are_printed(
    sweep: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cartpole = tiny_run(tmp_path / "cartpole", FAST, task="cartpole")
    full = pd.read_csv(cartpole / "iterations.csv")
    text = (cartpole / "iterations.csv").read_text()
    (cartpole / "iterations.csv").write_text(text[: len(text) - 40])  # a killed run
    np.testing.assert_array_equal(read_run(cartpole).rows.mean_return, full.mean_return[:-1])
    main([str(sweep), str(cartpole), "--out", str(tmp_path / "out")])
    for name in FIGURES:
        for task in ("quadratic", "cartpole"):
            assert (tmp_path / "out" / f"{name}_{task}.png").exists()
        assert not (tmp_path / "out" / f"{name}.png").exists()
    summary = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert sorted(set(summary.task)) == ["cartpole", "quadratic"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("npss-report: warning: ")
    assert str(cartpole.resolve()) in err[0] and "partial line" in err[0]


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "npss.cli.report", *args],
                          capture_output=True, text=True, timeout=60)


def test_folder_without_logs_is_one_line_and_exit_2(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    result = cli(str(tmp_path / "empty"))
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert str(tmp_path / "empty") in result.stderr and "no npss run logs" in result.stderr


def test_mixed_schedules_for_one_task_are_refused(
    sweep: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = tiny_run(tmp_path / "short", FAST,
                     schedule=Schedule(initial=30, per_iteration=10, keep=30, iterations=2,
                                       eval_contexts=5))
    with pytest.raises(SystemExit) as exit_info:
        main([str(sweep), str(other), "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("npss-report: error: ")
    assert str(other.resolve()) in err and "iterations=" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("damage", ["config only", "unreadable mcap", "bad band"])
def test_other_bad_inputs_exit_2_with_one_line(
    damage: str, sweep: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = copy_run(sweep, tmp_path / "run")
    args = [str(folder)]
    if damage == "config only":
        (folder / "iterations.csv").unlink()
        (folder / "log.mcap").unlink()
    elif damage == "unreadable mcap":
        (folder / "iterations.csv").unlink()
        (folder / "log.mcap").write_bytes(b"not an mcap file")
    else:
        args += ["--band", "0"]
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("npss-report: error: ")
    assert damage == "bad band" or str(folder.resolve()) in err


def test_a_report_that_cannot_be_finished_leaves_the_previous_one_as_it_was(
    sweep: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch
) -> None:
    """The disk fills while the page is written: one line, exit 2, and the previous report's
    files are byte for byte as they were, with no half-written or staged file beside them."""
    import errno

    from npss.report import page as report_page

    out = tmp_path / "out"
    main([str(sweep), "--out", str(out)])
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def full_disk(*args: object, **kwargs: object) -> list[Path]:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(report_page, "write_pages", full_disk)
    with pytest.raises(SystemExit) as exit_info:
        main([str(sweep), "--out", str(out), "--band", "1"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_learner_colours_are_fixed_and_variants_differ_in_line_style() -> None:
    labels = ["zeta", "hybrid epsilon=1.0", "creps", "hybrid epsilon=0.5", "memory", "alpha"]
    learners = ["zeta", "hybrid", "creps", "hybrid", "memory", "alpha"]
    styles = learner_styles(pd.DataFrame({"label": labels, "learner": learners}))
    assert list(styles) == ["memory", "hybrid epsilon=0.5", "hybrid epsilon=1.0", "creps",
                            "alpha", "zeta"]
    assert styles["memory"][0] == "C1" and styles["creps"][0] == "C3"
    assert styles["hybrid epsilon=0.5"] == ("C2", "-")
    assert styles["hybrid epsilon=1.0"] == ("C2", "--")
    assert (styles["alpha"][0], styles["zeta"][0]) == ("C4", "C5")


curves = st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=1, max_size=30)


@given(curves, st.sampled_from([0.25, 2.0, 8.0]))
def test_rollouts_to_fraction_matches_a_loop_and_ignores_sign_and_scale(
    values: list[float], scale: float
) -> None:
    means = np.array(values)
    rollouts = 30.0 + 10.0 * np.arange(len(means))
    threshold = means[0] + 0.95 * (means[-1] - means[0])
    rising = means[-1] >= means[0]
    want = next(r for r, m in zip(rollouts, means, strict=True)
                if (m >= threshold if rising else m <= threshold))
    assert rollouts_to_fraction(rollouts, means) == want
    assert rollouts_to_fraction(rollouts, scale * means) == want  # exact: a power of two
    if means[-1] != means[0]:
        assert rollouts_to_fraction(rollouts, -means) == want  # negative returns alike


def test_hole_summary_has_the_detail_rates_of_the_logs(tmp_path: Path) -> None:
    folder = tiny_run(tmp_path / "0_hole_creps", "creps", task="hole")
    report = tmp_path / "report"
    assert main([str(folder), "--out", str(report)]) is None
    summary = pd.read_csv(report / "summary.csv").iloc[0]
    log = pd.read_csv(folder / "iterations.csv")
    final = log[log.iteration == log.iteration.max()]
    for column in ("success_mean", "collided_mean", "eval_success_mean", "eval_collided_mean",
                   "eval_distance_mean"):
        assert summary[f"final_{column}"] == pytest.approx(final[column].mean(), rel=1e-12)
    assert 0 < summary.final_eval_distance_mean < 5  # metres, the tip to the hole bottom
    assert "final eval distance" in (report / "summary.md").read_text()
    png = (report / "details.png").read_bytes()
    assert png.startswith(b"\x89PNG") and (report / "details.pdf").exists()
    assert base64.b64encode(png).decode() in (report / "index.html").read_text()


def test_cartpole_report_has_no_detail_columns(tmp_path: Path) -> None:
    folder = tiny_run(tmp_path / "0_cartpole", FAST, task="cartpole")
    assert main([str(folder), "--out", str(tmp_path / "report")]) is None
    summary = pd.read_csv(tmp_path / "report" / "summary.csv")
    assert not any(c.startswith(("final_success", "final_eval_distance")) for c in summary)
    assert not (tmp_path / "report" / "details.png").exists()
    lines = (tmp_path / "report" / "summary.md").read_text().splitlines()
    header = next(line for line in lines if line.startswith("| task"))
    assert "success" not in header and "distance" not in header


def _hostile(folder: Path, damage: str) -> None:
    csv_path, mcap_path = folder / "iterations.csv", folder / "log.mcap"
    text = csv_path.read_text()
    header, first, *rest = text.splitlines(keepends=True)
    if damage == "truncated csv":
        csv_path.write_text(text[: len(text) // 2])
    elif damage == "garbage csv":
        csv_path.write_bytes(bytes(range(256)) * 8)
    elif damage == "missing column":
        csv_path.write_text(text.replace("mean_return", "mean_retrun", 1))
    elif damage == "extra column":
        csv_path.write_text(header + first.rstrip("\n") + ",1,2\n" + "".join(rest))
    elif damage in ("non-numeric", "nan", "inf"):
        cells = first.rstrip("\n").split(",")
        column = header.rstrip("\n").split(",").index("mean_return")
        cells[column] = {"non-numeric": "abc", "nan": "nan", "inf": "inf"}[damage]
        csv_path.write_text(header + ",".join(cells) + "\n" + "".join(rest))
    elif damage in ("truncated mcap", "garbage mcap"):
        csv_path.unlink()
        data = mcap_path.read_bytes()
        mcap_path.write_bytes(data[: len(data) // 3] if damage == "truncated mcap"
                              else bytes(reversed(data)))
    elif damage == "another tool":
        for p in folder.iterdir():
            p.unlink() if p.is_file() else shutil.rmtree(p)
        (folder / "iterations.csv").write_text("epoch,loss\n1,0.5\n")
        (folder / "config.yaml").write_text("model: resnet\nlr: 0.1\n")


@pytest.mark.parametrize("damage", [
    "truncated csv", "garbage csv", "missing column", "extra column", "non-numeric", "nan", "inf",
    "truncated mcap", "garbage mcap", "another tool"])
def test_hostile_logs_give_one_line_and_exit_2_or_a_report_naming_the_run(
    damage: str, sweep: Path, tmp_path: Path
) -> None:
    folder = copy_run(sweep, tmp_path / "run")
    _hostile(folder, damage)
    result = cli(str(folder), "--out", str(tmp_path / "out"))
    assert "Traceback" not in result.stderr
    if result.returncode == 2:
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("npss-report: error: ")
        assert str(folder) in lines[0] or str(folder.resolve()) in lines[0]
        assert not (tmp_path / "out").exists()
    else:
        assert result.returncode == 0, result.stderr
        assert damage in ("truncated csv", "extra column", "truncated mcap")
        assert str(folder.name) in result.stderr  # the damaged run is named in a warning
        assert (tmp_path / "out" / "summary.csv").exists()


def test_non_finite_band_is_refused(sweep: Path, tmp_path: Path) -> None:
    result = cli(str(sweep), "--band", "inf", "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and result.stderr.count("\n") == 1


def test_rate_bands_stay_in_the_unit_interval_and_log_bands_stay_positive() -> None:
    """Bands of rates are clipped to [0, 1]; on log axes the band is taken in log space, so a
    large spread does not reach zero (it would fill the axis down to its floor)."""
    import matplotlib.pyplot as plt

    rows = []
    for trial, (rate, seconds) in enumerate([(0.0, 0.01), (1.0, 100.0), (0.0, 1.0)]):
        for iteration in range(3):
            rows.append({"label": "memory", "learner": "memory", "run": "r", "trial": trial,
                         "iteration": iteration, "rollouts": 10 * (iteration + 1),
                         "collided_mean": rate, "eval_collided_mean": rate,
                         "eval_success_mean": 1 - rate, "eval_distance_mean": seconds,
                         "t_weighting": seconds, "t_fitting": seconds})
    df = pd.DataFrame(rows)
    styles, trials = {"memory": ("C0", "-")}, {"memory": 3}
    details = report_figures.details_figure(df, "hole", 4.0, 0, styles, trials)
    timing = report_figures.time_figure(df, "hole", ("t_weighting",), "t", 4.0, 0, styles, trials)
    try:
        for ax in details.axes[:2] + details.axes[3:]:  # the three rate panels
            band = ax.collections[0].get_paths()[0].vertices[:, 1]
            assert band.min() >= 0.0 and band.max() <= 1.0
            assert band.max() - band.min() > 0.5  # the band is drawn, only clipped
        for ax in (details.axes[2], timing.axes[0]):
            band = ax.collections[0].get_paths()[0].vertices[:, 1]
            line = ax.get_lines()[0].get_ydata()
            assert band.min() > 0 and np.all(band.min() <= line) and np.all(line <= band.max())
            np.testing.assert_allclose(line, 1.0)  # the geometric mean of 0.01, 100 and 1
    finally:
        plt.close(details)
        plt.close(timing)


def test_the_legend_says_when_trials_end_early() -> None:
    df = pd.DataFrame({"label": ["memory"] * 5 + ["creps"] * 2, "run": ["r"] * 7,
                       "trial": [0, 0, 0, 1, 1, 0, 0], "iteration": [0, 1, 2, 0, 1, 0, 1]})
    assert report_figures.trial_counts(df) == {"memory": "2 trials, 1 ending early",
                                               "creps": "1 trial"}


def test_one_trial_shows_no_spread(sweep: Path) -> None:
    from npss.report.page import table_rows

    df, _ = load_runs([next(p for p in sorted(sweep.iterdir()) if p.is_dir())])
    one = summarize(df[df.trial == 0])
    _, rows = table_rows(one)
    assert "± – (1 trial)" in rows[0][3]
