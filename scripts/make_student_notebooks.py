"""Generate student (exercise) notebooks from the solution notebooks of the book.

The solution notebook is the only source; the student version is derived from it
(the pattern of the scikit-learn MOOC and of Neuromatch Academy):

* In a code cell, the lines from ``# BEGIN SOLUTION`` to ``# END SOLUTION``
  (both markers included) are replaced by::

      # YOUR CODE HERE
      raise NotImplementedError

  indented like the ``# BEGIN SOLUTION`` line, so a solution inside a function
  body becomes a stub of that function.
* Cells tagged ``solution`` (code or markdown) are removed.
* Every output and execution count is cleared.

Usage::

    python scripts/make_student_notebooks.py book --out _build/student
    python scripts/make_student_notebooks.py book/recording.ipynb

Arguments are notebooks or folders (searched recursively for ``*.ipynb``). The
written notebooks keep their path relative to the folder given (or their file
name, for a notebook given directly).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import nbformat

BEGIN = re.compile(r"^(?P<indent>[ \t]*)#\s*BEGIN SOLUTION\s*$")
END = re.compile(r"^[ \t]*#\s*END SOLUTION\s*$")
SOLUTION_TAG = "solution"
STUB = ("# YOUR CODE HERE", "raise NotImplementedError")
DEFAULT_OUT = Path("_build") / "student"


class SolutionMarkerError(ValueError):
    """A ``# BEGIN SOLUTION`` without its ``# END SOLUTION`` or the other way round."""


def strip_solution(source: str) -> str:
    """Return ``source`` with every marked solution block replaced by a stub.

    Args:
        source: The code of one cell.

    Raises:
        SolutionMarkerError: For unbalanced or nested markers.
    """
    out: list[str] = []
    indent: str | None = None
    for number, line in enumerate(source.splitlines(), start=1):
        begin = BEGIN.match(line)
        if begin:
            if indent is not None:
                raise SolutionMarkerError(f"line {number}: nested '# BEGIN SOLUTION'")
            indent = begin.group("indent")
            out += [indent + s for s in STUB]
        elif END.match(line):
            if indent is None:
                raise SolutionMarkerError(f"line {number}: '# END SOLUTION' without '# BEGIN SOLUTION'")
            indent = None
        elif indent is None:
            out.append(line)
    if indent is not None:
        raise SolutionMarkerError("'# BEGIN SOLUTION' without '# END SOLUTION'")
    return "\n".join(out)


def make_student_notebook(nb: nbformat.NotebookNode) -> nbformat.NotebookNode:
    """Return the student version of a solution notebook (the input is not changed)."""
    student = nbformat.from_dict(nb)  # deep copy
    cells = []
    for index, cell in enumerate(student.cells):
        if SOLUTION_TAG in cell.get("metadata", {}).get("tags", []):
            continue
        if cell.cell_type == "code":
            try:
                cell.source = strip_solution(cell.source)
            except SolutionMarkerError as err:
                raise SolutionMarkerError(f"cell {index}: {err}") from None
            cell.outputs = []
            cell.execution_count = None
            cell.metadata.pop("execution", None)
        cells.append(cell)
    student.cells = cells
    return student


def iter_notebooks(paths: list[Path]):
    """Yield ``(notebook, path relative to the output folder)`` for every input."""
    for path in paths:
        if path.is_dir():
            for nb_path in sorted(path.rglob("*.ipynb")):
                if ".ipynb_checkpoints" in nb_path.parts or "_build" in nb_path.parts:
                    continue
                yield nb_path, nb_path.relative_to(path)
        elif path.suffix == ".ipynb" and path.is_file():
            yield path, Path(path.name)
        else:
            raise FileNotFoundError(f"not a notebook or folder: {path}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "paths",
        nargs="*",
        type=Path,
        default=[Path("book")],
        help="solution notebooks or folders (default: book)",
    )
    parser.add_argument(
        "--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})"
    )
    args = parser.parse_args(argv)

    written = 0
    for src, rel in iter_notebooks(args.paths):
        nb = nbformat.read(src, as_version=4)
        try:
            student = make_student_notebook(nb)
        except SolutionMarkerError as err:
            print(f"{src}: {err}", file=sys.stderr)
            return 1
        dst = args.out / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        nbformat.write(student, dst)
        written += 1
    print(f"wrote {written} student notebook(s) to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
