"""Add the colour-correct sorting records to ``sort_cans`` evaluations made before ``uaf eval`` wrote them.

    python scripts/add_sorting.py data/course_eval/sort_cans/*/

Every folder given that holds a ``sort_cans`` evaluation gets, per trial, the
cans' colours and where each lifted can came down, and its ``summary.json`` the
``sorting`` block (:func:`uaf_mini.evaluation.evaluate.add_sorting`), from the logged
trajectories and the replayed resets; the trials' results are unchanged.
Folders of another task, or that hold no evaluation, are skipped with a line
saying so.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uaf_mini.evaluation.evaluate import EVAL_FILE, add_sorting, format_summary
from uaf_mini.utils.files import read_json
from uaf_mini.utils.manifest import command_line


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folders", nargs="+", type=Path, help="evaluation folders")
    args = p.parse_args(argv)
    command = command_line(argv, prog="python scripts/add_sorting.py")
    status = 0
    for folder in args.folders:
        if not (folder / EVAL_FILE).is_file():
            print(f"{folder}: skipped (no {EVAL_FILE})", file=sys.stderr)
            continue
        if read_json(folder / EVAL_FILE).get("task") != "sort_cans":
            print(f"{folder}: skipped (not a sort_cans evaluation)", file=sys.stderr)
            continue
        try:
            add_sorting(folder, command=command)
        except ValueError as err:
            print(f"{folder}: error: {err}", file=sys.stderr)
            status = 1
            continue
        print(format_summary(read_json(folder / "summary.json")))
    return status


if __name__ == "__main__":
    sys.exit(main())
