"""``uaf check``: is a master dataset, or an evaluation folder, complete and consistent?

A folder holding ``eval.json`` is an evaluation written by ``uaf eval`` and is
checked with :func:`uaf_mini.evaluation.evaluate.check_evaluation`; any other folder is a
dataset, checked with :func:`uaf_mini.dataset.integrity.check_dataset`. The command sits
above both, so that the dataset checks import nothing of the evaluation.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uaf_mini.dataset.integrity import check_dataset
from uaf_mini.evaluation.evaluate import EVAL_FILE, check_evaluation


def add_cli(subparsers) -> None:
    """Register ``uaf check``."""
    p = subparsers.add_parser(
        "check",
        help="check that a master dataset, or an evaluation folder, is complete and consistent",
        description="Check that a LeRobotDataset's info.json, episodes metadata, data files (every "
        "column's name, dtype and shape) and episode log agree; or, for a folder written by uaf eval, "
        "that its trials are complete, unique and agree with eval.json and summary.json. "
        "Exit code 0: consistent; 1: problems found (listed).",
    )
    p.add_argument("dataset", type=Path, help="dataset folder, or an evaluation folder (holds eval.json)")
    p.set_defaults(func=_cli_check)


def _cli_check(args: argparse.Namespace) -> int:
    if (args.dataset / EVAL_FILE).is_file():
        problems = check_evaluation(args.dataset)
        if not problems:
            print(f"{args.dataset}: evaluation -- complete and consistent")
            return 0
        lines = [f"{args.dataset}: evaluation", *(f"  problem: {p}" for p in problems)]
        print("\n".join(lines), file=sys.stderr)
        return 1
    report = check_dataset(args.dataset)
    print(report.format(), file=sys.stdout if report.ok else sys.stderr)
    return 0 if report.ok else 1
