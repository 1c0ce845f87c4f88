"""Whole hole iterations against the speed targets: fresh lone runs of every learner.

    python benchmarks/iteration_time.py                          # 3 runs per learner
    python benchmarks/iteration_time.py --repeats 5 --learners memory,hybrid
    python benchmarks/iteration_time.py --csv iteration_time.csv
    python benchmarks/iteration_time.py --variant f32:learner.reference_precision=float32

Each ``--variant NAME:KEY=VALUE,...`` adds runs with those overrides beside the defaults' runs
(the variants alternate within every repeat, the A/B protocol of docs/algorithms.md#sec-8.2).

Each run is ``npss-run learner=<name> task=hole trials=1 schedule.iterations=30`` in a fresh
process and a temporary folder: the project's own command with every default, so the numbers
hold the rollouts, the held-out evaluation, the baseline selections and the logs as a user's run
has them. From the run's ``iterations.csv`` the script takes ``t_iteration`` of iterations
11-30 and prints the statistic that each target names: the median for the memory learner and
C-REPS, the mean for the hybrid and eager learners, whose means hold the baseline selection of
iteration 26 (``learner.cv_every``), and beside it the median of each phase (``t_tell``,
``t_ask``, ``t_rollout``, ``t_eval``; on two cores the held-out means of ``t_eval`` run beside
the rollouts, so the phases add up to more than ``t_iteration``). The learners' runs alternate,
since the machine's speed drifts from hour to hour (results/REPORT.md), and the machine's rates
(``speed.rates``: a one-thread GEMM and np.exp) are printed before and after. Run it on an
otherwise idle machine: any other process on the cores slows every number.
"""

from __future__ import annotations

import argparse
import itertools
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd
from speed import rates  # benchmarks/speed.py, beside this script

#: learner -> (statistic of t_iteration over iterations 11-30, target in s per iteration).
TARGETS = {"memory": ("median", 0.15), "hybrid": ("mean", 0.15), "eager": ("mean", 0.25),
           "creps": ("median", 0.08)}
FIRST, LAST = 11, 30
#: The phase columns of iterations.csv printed beside t_iteration (their medians).
PHASES = ("t_tell", "t_ask", "t_rollout", "t_eval")
#: The command: npss-run through the interpreter that runs this script.
COMMAND = [sys.executable, "-c", "import sys; sys.setswitchinterval(float(__import__(\"os\").environ.get(\"SWI\", \"0.005\"))); from npss.cli.run import main; sys.exit(main())"]


def one_run(learner: str, folder: Path, overrides: tuple[str, ...] = ()) -> pd.DataFrame:
    """t_iteration and PHASES (s) of iterations FIRST..LAST of a fresh lone hole run of
    ``learner`` with the command-line ``overrides``."""
    done = subprocess.run([*COMMAND, f"learner={learner}", "task=hole", "trials=1",
                           f"schedule.iterations={LAST}", "progress=false",
                           f"hydra.run.dir={folder}", *overrides], capture_output=True, text=True)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no message"])[-1]
        sys.exit(f"iteration_time.py: npss-run learner={learner} failed: {last}")
    rows = pd.read_csv(folder / "iterations.csv")
    return rows.loc[rows.iteration.between(FIRST, LAST), ["t_iteration", *PHASES]]


def rates_line(label: str) -> str:
    flops, exps = rates()
    return f"{label}: {flops / 1e9:.1f} GFLOP/s (one-thread GEMM), {exps / 1e9:.2f} Gexp/s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3, help="fresh runs per learner")
    parser.add_argument("--learners", default=",".join(TARGETS),
                        help=f"comma-separated, from {', '.join(TARGETS)}")
    parser.add_argument("--csv", type=Path, help="also write the per-run table here")
    parser.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                        help="also time the learners with these overrides (repeatable)")
    args = parser.parse_args()
    variants: dict[str, tuple[str, ...]] = {"defaults": ()}
    for spec in args.variant:
        name, _, overrides = spec.partition(":")
        if not name or not overrides or name in variants or "=" not in overrides:
            parser.error(f"--variant must read NAME:KEY=VALUE[,KEY=VALUE...] with a new NAME, "
                         f"got {spec!r}")
        variants[name] = tuple(overrides.split(","))
    learners = [name.strip() for name in args.learners.split(",") if name.strip()]
    unknown = sorted(set(learners) - set(TARGETS))
    if unknown or not learners:
        parser.error(f"--learners must name some of {', '.join(TARGETS)}, got {args.learners!r}")
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    print(rates_line("machine before"))
    rows = []
    with tempfile.TemporaryDirectory(prefix="npss-iteration-time-") as tmp:
        for run in range(args.repeats):
            for learner, (variant, overrides) in itertools.product(learners, variants.items()):
                frame = one_run(learner, Path(tmp) / f"{learner}_{variant}_{run}", overrides)
                times, phases = frame["t_iteration"], frame[list(PHASES)].median()
                statistic, target = TARGETS[learner]
                value = float(getattr(times, statistic)())
                rows.append({"learner": learner, "variant": variant, "run": run,
                             "statistic": statistic,
                             "t_iteration_s": value, "target_s": target,
                             "within": value <= target, "median_s": float(times.median()),
                             "mean_s": float(times.mean()),
                             **{f"{phase}_median_s": float(phases[phase]) for phase in PHASES}})
                split = ", ".join(f"{phase[2:]} {phases[phase]:.3f}" for phase in PHASES)
                label = learner if variant == "defaults" else f"{learner} [{variant}]"
                print(f"  {label} run {run}: {statistic} t_iteration {value:.3f} s "
                      f"(target {target:.2f} s, {'within' if value <= target else 'over'}; "
                      f"medians {split} s)", flush=True)
    print(rates_line("machine after"))
    table = pd.DataFrame(rows)
    summary = table.groupby(["learner", "variant"], sort=False).agg(
        statistic=("statistic", "first"), runs=("run", "size"), within=("within", "sum"),
        lowest_s=("t_iteration_s", "min"), middle_s=("t_iteration_s", "median"),
        highest_s=("t_iteration_s", "max"), target_s=("target_s", "first"))
    print(f"\nt_iteration over iterations {FIRST}-{LAST} of each run (s):")
    print(summary.round(4).to_string())
    if args.csv is not None:
        table.to_csv(args.csv, index=False)
        print(f"wrote {args.csv}")


if __name__ == "__main__":
    main()
