"""The course template: the data bundle, ``uaf handout`` and the graders themselves.

The grader checks of the course template, at smoke scale:

* every solution notebook passes all of its tests (``otter assign`` runs them
  and fails otherwise; the solutions are also graded through the autograder
  zip and get full marks);
* every student notebook fails the hidden tests of every question, which
  shows that the graders can fail;
* a complete grading run: a submission with one exercise solved goes in, and
  the autograder's scores come out, full for that exercise and zero elsewhere.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

from uaf_mini import course
from uaf_mini.course import handout

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ the bundle
def test_read_bundle_without_manifest_says_what_to_do(tmp_path):
    (tmp_path / "datasets").mkdir()
    with pytest.raises(course.BundleMissingError, match="bundle.json is missing.*uaf handout"):
        course.read_bundle(tmp_path)


def test_missing_course_bundle_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.delenv(course.BUNDLE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    with pytest.raises(course.BundleMissingError, match="UAF_BUNDLE is unset.*uaf handout --scale course"):
        course.open_bundle("course")


def test_missing_part_of_a_bundle_names_it(tmp_path):
    (tmp_path / course.MANIFEST).write_text(json.dumps({"scale": "smoke"}))
    bundle = course.read_bundle(tmp_path)
    with pytest.raises(course.BundleMissingError, match="has no checkpoint A of cube_in_box"):
        bundle.checkpoint("cube_in_box", "A")


def test_build_bundle_refuses_a_folder_that_is_not_a_bundle(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a course bundle"):
        course.build_bundle(tmp_path, scale="smoke")
    assert (tmp_path / "notes.txt").read_text() == "mine"


@pytest.fixture(scope="module")
def smoke_bundle(tmp_path_factory):
    """The smoke bundle (built once per user cache; rebuilt when the simulator changed)."""
    return course.open_bundle("smoke")


def test_smoke_bundle_opens_with_plain_lerobot(smoke_bundle):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.act.modeling_act import ACTPolicy

    ds = LeRobotDataset(smoke_bundle.repo_id("cube_in_box"), root=smoke_bundle.dataset("cube_in_box"))
    assert ds.meta.total_episodes == 3 and len(ds) > 0
    policy = ACTPolicy.from_pretrained(smoke_bundle.checkpoint("cube_in_box", "A"))
    assert sum(p.numel() for p in policy.parameters()) > 0
    trials = (smoke_bundle.evaluation("cube_in_box", "A") / "trials.jsonl").read_text().splitlines()
    assert len(trials) == 50
    assert smoke_bundle.manifest["scale"] == "smoke" and course.stale_reason(smoke_bundle) is None


# ------------------------------------------------------------------ the handout and its graders
def _scores(results: Path) -> dict[str, tuple[float, float]]:
    tests = json.loads(results.read_text())["tests"]
    return {t["name"]: (t["score"], t["max_score"]) for t in tests if t["name"] != "Public Tests"}


def _grade(autograder: Path, submission: Path, out: Path) -> dict[str, tuple[float, float]]:
    """Grade one submission the way an instructor does: ``otter run -a <zip> <notebook>``."""
    out.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(
        [sys.executable, "-m", "otter", "run", "--no-logo"]
        + ["-a", str(autograder), "-o", str(out), str(submission)],
        capture_output=True,
        text=True,
        timeout=600,
        env=os.environ.copy(),
    )
    assert proc.returncode == 0, f"otter run failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    return _scores(out / "results.json")


@pytest.fixture(scope="module")
def built(tmp_path_factory, smoke_bundle):
    out = tmp_path_factory.mktemp("handout")
    old = os.environ.get(course.BUNDLE_ENV)
    manifest = handout.build_handout(out, scale="smoke", bundle=smoke_bundle.root, progress=False)
    os.environ[course.BUNDLE_ENV] = str((out / "bundle").resolve())  # the graders read the handed-out bundle
    yield out, manifest
    if old is None:
        os.environ.pop(course.BUNDLE_ENV, None)
    else:
        os.environ[course.BUNDLE_ENV] = old


@pytest.mark.slow
def test_handout_has_every_chapter_and_a_manifest(built):
    out, manifest = built
    assert manifest["chapters"] == list(handout.CHAPTERS)
    assert manifest["tests_run_on_solutions"] is True  # otter assign ran every test on every solution
    for chapter in handout.CHAPTERS:
        zip_ = f"autograder/{chapter}-autograder.zip"
        for rel in (f"student/{chapter}.ipynb", f"solutions/{chapter}.ipynb", zip_):
            assert (out / rel).is_file() and manifest["files"][rel] > 0, rel
    assert json.loads((out / "handout.json").read_text())["total_bytes"] == manifest["total_bytes"]
    assert (out / "bundle" / course.MANIFEST).is_file()


@pytest.mark.slow
def test_student_notebooks_hold_no_solution(built):
    out, _ = built
    for chapter in handout.CHAPTERS:
        nb = nbformat.read(out / "student" / f"{chapter}.ipynb", as_version=4)
        sources = "\n".join(c.source for c in nb.cells)
        assert "BEGIN SOLUTION" not in sources and "hidden: true" not in sources, chapter
        assert 'grader.check("' in sources, f"{chapter}: the student version has no public-test cells"
        raw = (out / "student" / f"{chapter}.ipynb").read_text()  # with the metadata (public tests)
        master = nbformat.read(handout.exercises_dir() / f"{chapter}.ipynb", as_version=4)
        hidden = [
            name
            for c in master.cells
            if c.cell_type == "code" and "hidden: true" in c.source
            for name in re.findall(r"^def (test_\w+)", c.source, flags=re.M)
        ]
        assert hidden, f"{chapter}: no hidden test found in the exercise notebook"
        leaked = [name for name in hidden if name in raw]
        assert not leaked, f"{chapter}: hidden tests {leaked} reached the student notebook"


@pytest.mark.slow
@pytest.mark.parametrize("chapter", handout.CHAPTERS)
def test_solution_gets_full_marks_and_student_version_gets_none(built, chapter, tmp_path):
    out, _ = built
    zip_ = out / "autograder" / f"{chapter}-autograder.zip"
    solved = _grade(zip_, out / "solutions" / f"{chapter}.ipynb", tmp_path / "solution")
    assert solved and all(score == full > 0 for score, full in solved.values()), solved
    stubs = _grade(zip_, out / "student" / f"{chapter}.ipynb", tmp_path / "student")
    assert stubs.keys() == solved.keys()
    assert all(score == 0 for score, _ in stubs.values()), f"{chapter}: a stub passed hidden tests: {stubs}"


@pytest.mark.slow
def test_complete_grading_run_of_one_submission(built, tmp_path):
    """A student solves the first evaluation exercise only; the autograder's scores say so."""
    out, _ = built
    student = nbformat.read(out / "student" / "evaluation.ipynb", as_version=4)
    solution = nbformat.read(out / "solutions" / "evaluation.ipynb", as_version=4)
    assert len(student.cells) == len(solution.cells)
    answered = 0
    for s_cell, sol_cell in zip(student.cells, solution.cells, strict=True):
        if s_cell.cell_type == "code" and "def wilson(" in s_cell.source:
            s_cell.source = "\n".join(
                line for line in sol_cell.source.splitlines() if "SOLUTION" not in line
            )  # what a student writes
            answered += 1
    assert answered == 1
    submission = tmp_path / "evaluation.ipynb"
    nbformat.write(student, submission)
    scores = _grade(out / "autograder" / "evaluation-autograder.zip", submission, tmp_path / "graded")
    assert scores["wilson"][0] == scores["wilson"][1] == 3
    assert all(score == 0 for name, (score, _) in scores.items() if name != "wilson"), scores


@pytest.mark.slow
def test_the_readmes_grading_command_works_as_written(built, tmp_path):
    """The README's command for grading one submission runs as it is printed, in a fresh folder."""
    import re
    import shutil

    out, _ = built
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    m = re.search(r"Grade one submission with\s+`([^`]+)`", readme)
    assert m, "the README no longer gives the grading command"
    command = m.group(1).replace("<chapter>", "evaluation")
    work = tmp_path / "instructor"
    (work / "dist").mkdir(parents=True)
    (work / "dist" / "term").symlink_to(out)
    shutil.copy(out / "student" / "evaluation.ipynb", work / "submission.ipynb")
    env = os.environ.copy()
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"  # otter of this Python
    proc = subprocess.run(
        ["bash", "-c", command], cwd=work, capture_output=True, text=True, timeout=600, env=env
    )
    assert proc.returncode == 0, f"{command}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    scores = _scores(work / "results" / "results.json")
    assert scores and all(score == 0 for score, _ in scores.values()), scores


def test_exercise_table_reads_every_question():
    rows = handout.exercise_table()
    assert {r["chapter"] for r in rows} == set(handout.CHAPTERS)
    for r in rows:
        assert r["points"] and r["public tests"] >= 1 and r["hidden tests"] >= 1, r
        assert "min" in r["time"], f"{r['chapter']}/{r['question']}: no expected time in the exercise table"
    per_chapter = {c: sum(r["chapter"] == c for r in rows) for c in handout.CHAPTERS}
    assert all(2 <= n <= 4 for n in per_chapter.values()), per_chapter


def test_handout_refuses_a_folder_that_is_not_a_handout(tmp_path):
    (tmp_path / "thesis.tex").write_text("x")
    with pytest.raises(ValueError, match="not a handout folder"):
        handout.build_handout(tmp_path, scale="smoke")


def test_handout_cli_unknown_chapter_is_one_line(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "uaf_mini.cli", "handout", "--out", str(tmp_path / "h"), "--chapters", "nope"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "uaf handout: error: unknown chapter(s) nope; choose from " + ", ".join(handout.CHAPTERS)
    ]
