"""``npss-report PATH... [--out DIR] [--band K]``: figures and a summary table from run logs.

PATH is a run folder or any folder below which run folders lie (a Hydra multirun folder, a
results tree), in any mix; see :mod:`npss.report` for the files written and their definitions.
Warnings (a truncated or unfinished log) go to stderr, one line each; logs that cannot be
reported end with one line on stderr naming the folder, and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

EXIT_BAD_INPUT = 2


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="npss-report",
        description="Figures (learning curves, phase times) and a summary table from npss run "
                    "logs (config.yaml, iterations.csv, or log.mcap where the CSV is missing).",
        epilog="Writes returns, selection_time, query_time and total_time (and details for "
               "hole reaching) as .png and .pdf, curves.csv (one row per learner x trial x "
               "iteration), summary.csv, summary.md and index.html. With several tasks, each "
               "figure name gets the task as a suffix (returns_hole.png). Runs of the same "
               "task x learner are pooled as trials; definitions: "
               "python -c 'import npss.report; help(npss.report)'.")
    parser.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                        help="run folders or folders below which run folders lie")
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help="output folder (default: <first PATH>/report)")
    parser.add_argument("--band", type=float, metavar="K",
                        help="band of mean +- K std over trials for every task (default: the "
                             "paper's 4 for hole, 2 for cartpole, 2 otherwise)")
    return parser


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of ``npss-report``."""
    args = _parser().parse_args(sys.argv[1:] if argv is None else list(argv))
    from npss.report import ReportError, write_report

    try:
        report = write_report(args.paths, args.out, args.band)
    except ReportError as error:
        print(f"npss-report: error: {_one_line(str(error))}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    for warning in report.warnings:
        print(f"npss-report: warning: {_one_line(warning)}", file=sys.stderr)
    print(f"npss-report: wrote {len(report.files)} files to {report.out_dir} "
          f"(open {report.out_dir / 'index.html'})")


if __name__ == "__main__":
    main()
