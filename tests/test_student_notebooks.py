"""Tests of scripts/make_student_notebooks.py on a small notebook built here."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "make_student_notebooks.py"


@pytest.fixture(scope="module")
def tool():
    spec = importlib.util.spec_from_file_location("make_student_notebooks", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def solution_notebook() -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    intro = nbformat.v4.new_markdown_cell("# Exercise\nWrite `double`.")
    code = nbformat.v4.new_code_cell(
        "def double(x):\n"
        "    # BEGIN SOLUTION\n"
        "    y = 2 * x\n"
        "    return y\n"
        "    # END SOLUTION\n"
        "\n"
        "print(double(3))",
        execution_count=4,
        outputs=[nbformat.v4.new_output("stream", name="stdout", text="6\n")],
    )
    top_level = nbformat.v4.new_code_cell("# BEGIN SOLUTION\nanswer = 42\n# END SOLUTION\nanswer")
    hidden_code = nbformat.v4.new_code_cell("assert double(2) == 4", metadata={"tags": ["solution"]})
    hidden_text = nbformat.v4.new_markdown_cell("The answer is 2x.", metadata={"tags": ["solution", "x"]})
    kept = nbformat.v4.new_code_cell("import math", metadata={"tags": ["remove-input"]})
    nb.cells = [intro, code, top_level, hidden_code, hidden_text, kept]
    return nb


def test_solution_blocks_become_stubs(tool):
    student = tool.make_student_notebook(solution_notebook())
    sources = [c.source for c in student.cells]
    assert sources[1] == (
        "def double(x):\n    # YOUR CODE HERE\n    raise NotImplementedError\n\nprint(double(3))"
    )
    assert sources[2] == "# YOUR CODE HERE\nraise NotImplementedError\nanswer"
    assert not any("2 * x" in s or "42" in s for s in sources)


def test_solution_cells_removed_others_kept(tool):
    student = tool.make_student_notebook(solution_notebook())
    assert len(student.cells) == 4
    assert all("solution" not in c.metadata.get("tags", []) for c in student.cells)
    assert student.cells[-1].source == "import math"
    assert student.cells[0].cell_type == "markdown"


def test_outputs_stripped_and_input_unchanged(tool):
    nb = solution_notebook()
    student = tool.make_student_notebook(nb)
    for cell in student.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None
    assert nb.cells[1].execution_count == 4 and "2 * x" in nb.cells[1].source
    nbformat.validate(student)


@pytest.mark.parametrize(
    "source",
    [
        "# BEGIN SOLUTION\nx = 1",
        "x = 1\n# END SOLUTION",
        "# BEGIN SOLUTION\n# BEGIN SOLUTION\n# END SOLUTION",
    ],
)
def test_unbalanced_markers_are_an_error(tool, source):
    with pytest.raises(tool.SolutionMarkerError):
        tool.strip_solution(source)


def test_command_line_writes_output_folder(tmp_path):
    src = tmp_path / "book" / "part"
    src.mkdir(parents=True)
    nbformat.write(solution_notebook(), src / "ex.ipynb")
    out = tmp_path / "student"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "book"), "--out", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    written = nbformat.read(out / "part" / "ex.ipynb", as_version=4)
    assert "raise NotImplementedError" in written.cells[1].source
    # the stub raises NotImplementedError when the student runs it unchanged
    namespace: dict = {}
    exec(written.cells[1].source.replace("print(double(3))", ""), namespace)
    with pytest.raises(NotImplementedError):
        namespace["double"](3)


def test_command_line_reports_bad_markers(tmp_path):
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("# BEGIN SOLUTION\nx = 1")]
    nbformat.write(nb, tmp_path / "bad.ipynb")
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path / "bad.ipynb"), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 1
    assert "bad.ipynb" in proc.stderr and "END SOLUTION" in proc.stderr
