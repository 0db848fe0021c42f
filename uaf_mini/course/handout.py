"""``uaf handout``: build a term's assignment bundle from the book's exercise notebooks.

Each chapter has an exercise notebook, ``book/exercises/<chapter>.ipynb``,
written once with its solutions and tests in otter-grader's notebook format
(``# BEGIN QUESTION`` / ``# BEGIN SOLUTION`` / ``# BEGIN TESTS`` raw cells).
`otter assign <https://otter-grader.readthedocs.io>`_ turns each into a
student notebook (solutions replaced by ``...``, public tests kept behind
``grader.check``), a solution notebook and an autograder zip with the
hidden tests; it also runs every test against the solution and fails if one
does not pass. This module runs it for every chapter and adds the data
bundle (:mod:`uaf_mini.course`), so that one command gives::

    <out>/student/<chapter>.ipynb            hand these out
    <out>/solutions/<chapter>.ipynb          keep these
    <out>/autograder/<chapter>-autograder.zip  grade with: otter run -a <zip> <submission.ipynb>
    <out>/bundle/                            hand out; students set UAF_BUNDLE=<path>
    <out>/handout.json                       manifest: command, scale, code version, sizes, wall time
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from uaf_mini.course import BUNDLE_ENV, Bundle, build_bundle, read_bundle, tree_bytes
from uaf_mini.scale import get_scale
from uaf_mini.utils.files import read_json, reading

log = logging.getLogger(__name__)

#: The exercise notebooks in reading order (the chapters' order in the book).
CHAPTERS = ("intro", "simulated_g1", "recording", "sensor_masking", "augmented_act", "evaluation")
HANDOUT_MANIFEST = "handout.json"
#: Written first, so that a handout folder whose build failed can be built into again.
HANDOUT_MARKER = ".uaf-handout"


class AssignError(ValueError):
    """``otter assign`` failed on an exercise notebook (its report is in the message)."""


def exercises_dir() -> Path:
    """``book/exercises`` of the checkout the library runs from."""
    path = Path(__file__).resolve().parents[2] / "book" / "exercises"
    if not path.is_dir():
        raise FileNotFoundError(
            f"{path} is missing: `uaf handout` builds from the book's exercise notebooks, so run it "
            "from a checkout of the repository (pip install -e .)"
        )
    return path


def exercise_notebooks(chapters: tuple[str, ...] | None = None) -> list[Path]:
    """The exercise notebooks of ``chapters`` (default: all, in reading order)."""
    folder = exercises_dir()
    chosen = CHAPTERS if chapters is None else chapters
    unknown = [c for c in chosen if c not in CHAPTERS]
    if unknown:
        raise ValueError(f"unknown chapter(s) {', '.join(unknown)}; choose from {', '.join(CHAPTERS)}")
    return [folder / f"{c}.ipynb" for c in chosen]


@dataclass(frozen=True)
class Assignment:
    """The three files ``otter assign`` makes for one chapter."""

    chapter: str
    student: Path
    solution: Path
    autograder: Path


def assign(notebook: Path, out: Path, run_tests: bool = True) -> Assignment:
    """Run ``otter assign`` on one exercise notebook and file its outputs under ``out``.

    Args:
        notebook: An exercise notebook (otter format).
        out: The handout folder (``student/``, ``solutions/``, ``autograder/`` are made).
        run_tests: Let otter run every test against the solution (and fail if one fails).

    Raises:
        AssignError: otter assign failed (for example, a test failed on the solution);
            the message holds otter's report.
    """
    from otter.assign import main as otter_assign

    chapter = notebook.stem
    with tempfile.TemporaryDirectory(prefix=f"uaf-assign-{chapter}-") as tmp:
        dist = Path(tmp) / "dist"
        failure = None
        with _captured_output() as report:
            try:
                otter_assign(str(notebook), str(dist), no_pdfs=True, no_run_tests=not run_tests)
            except Exception as err:  # otter raises plain exceptions with its report in the message
                failure = (err, report()[-3000:])
        if failure is not None:
            err, output = failure
            raise AssignError(f"otter assign failed for {notebook.name}: {err}\n{output}") from err
        zips = sorted((dist / "autograder").glob("*-autograder_*.zip"))
        if len(zips) != 1:
            raise AssignError(
                f"otter assign made {len(zips)} autograder zips for {notebook.name}, expected 1"
            )
        files = Assignment(
            chapter=chapter,
            student=out / "student" / f"{chapter}.ipynb",
            solution=out / "solutions" / f"{chapter}.ipynb",
            autograder=out / "autograder" / f"{chapter}-autograder.zip",
        )
        for path in (files.student, files.solution, files.autograder):
            path.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(dist / "student" / f"{chapter}.ipynb", files.student)
        shutil.copy2(dist / "autograder" / f"{chapter}.ipynb", files.solution)
        shutil.copy2(zips[0], files.autograder)
    return files


@contextlib.contextmanager
def _captured_output():
    """Send this process's stdout and stderr, and its children's (otter's kernels), to a buffer.

    Yields a function that returns what was written so far.
    """
    import sys

    buf = tempfile.TemporaryFile(mode="w+b")
    sys.stdout.flush()
    sys.stderr.flush()
    saved = (os.dup(1), os.dup(2))
    os.dup2(buf.fileno(), 1)
    os.dup2(buf.fileno(), 2)

    def read() -> str:
        sys.stdout.flush()
        sys.stderr.flush()
        buf.seek(0)
        return buf.read().decode(errors="replace")

    try:
        yield read
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        buf.close()


def build_handout(
    out: str | Path,
    scale: str | None = None,
    dataset: str | Path | None = None,
    checkpoint: str | Path | None = None,
    bundle: str | Path | None = None,
    chapters: tuple[str, ...] | None = None,
    run_tests: bool = True,
    seed: int = 0,
    progress: bool = True,
) -> dict:
    """Build the assignment bundle of a term into ``out``.

    The data bundle comes first (an existing one given by ``bundle``, else
    one built from ``dataset`` / ``checkpoint`` or recorded and trained at
    ``scale``); the exercise notebooks are then assigned and their tests
    run with ``UAF_BUNDLE`` pointing at it, so the solutions are checked on
    the data the students get.

    Args:
        out: Handout folder: new, empty, or an earlier handout (replaced).
        scale: Scale of the data bundle (``None`` reads ``UAF_SCALE``).
        dataset: A ``cube_in_box`` master dataset to bundle instead of recording one.
        checkpoint: An ``A`` checkpoint of it to bundle instead of training one.
        bundle: An existing bundle folder to copy as it is.
        chapters: Only these chapters (default: all).
        run_tests: Run every test against the solutions.
        seed: Seed of recording and training.
        progress: Progress bars while recording and training.

    Returns:
        The manifest written to ``handout.json``.
    """
    from uaf_mini.fingerprint import safe_fingerprint
    from uaf_mini.utils.files import write_json_atomic
    from uaf_mini.utils.manifest import command_line, make_manifest

    sc = get_scale(scale).name
    out = Path(out).expanduser()
    _check_handout_args(out, chapters, seed)
    notebooks = exercise_notebooks(chapters)
    _check_sources(dataset, checkpoint, bundle)  # all before anything in out is replaced
    t0 = time.time()
    out.mkdir(parents=True, exist_ok=True)
    (out / HANDOUT_MARKER).write_text("a uaf handout folder (uaf handout may replace its contents)\n")
    for sub in ("student", "solutions", "autograder"):
        shutil.rmtree(out / sub, ignore_errors=True)
    (out / HANDOUT_MANIFEST).unlink(missing_ok=True)

    target = out / "bundle"
    data = _put_bundle(target, bundle, dataset, checkpoint, sc, seed, progress)
    made = _assign_all(notebooks, out, target, run_tests)

    files = {}
    for a in made:
        for kind in ("student", "solution", "autograder"):
            p = getattr(a, kind)
            files[str(p.relative_to(out))] = tree_bytes(p)
    files["bundle/"] = tree_bytes(target)
    manifest = make_manifest(
        command=command_line(),
        scale=sc,
        seeds=seed,
        wall_time_s=round(time.time() - t0, 1),
        sim_fingerprint=safe_fingerprint(sc),
        chapters=[a.chapter for a in made],
        tests_run_on_solutions=run_tests,
        bundle_scale=data.scale,
        files=files,
        total_bytes=sum(files.values()),
    )
    write_json_atomic(out / HANDOUT_MANIFEST, manifest, indent=2)
    return manifest


def _put_bundle(target: Path, bundle, dataset, checkpoint, sc: str, seed: int, progress: bool) -> Bundle:
    """Copy ``bundle`` to ``target``, or build one there from ``dataset`` and ``checkpoint``."""
    if bundle is not None:
        src = _read_bundle(bundle)
        if src.root.resolve() != target.resolve():
            shutil.rmtree(target, ignore_errors=True)
            shutil.copytree(src.root, target)
    else:
        datasets = {"cube_in_box": dataset} if dataset else None
        checkpoints = {("cube_in_box", "A"): checkpoint} if checkpoint else None
        build_bundle(
            target, scale=sc, datasets=datasets, checkpoints=checkpoints, seed=seed, progress=progress
        )
    return read_bundle(target)


def _check_handout_args(out: Path, chapters: tuple[str, ...] | None, seed: int) -> None:
    """Refuse an ``out`` that is not a handout folder, an empty or repeated chapter list, a negative seed."""
    from uaf_mini.utils.arguments import check_folder_arg

    check_folder_arg(out, "--out", "the handout")
    ours = (out / HANDOUT_MANIFEST).is_file() or (out / HANDOUT_MARKER).is_file()
    if out.exists() and any(out.iterdir()) and not ours:
        raise ValueError(
            f"{out} exists and is not a handout folder (no {HANDOUT_MANIFEST}); choose a new or empty one"
        )
    if chapters is not None and not chapters:
        raise ValueError(f"--chapters names no chapter; choose from {', '.join(CHAPTERS)}")
    if chapters is not None and len(set(chapters)) != len(chapters):
        twice = sorted({c for c in chapters if chapters.count(c) > 1})
        raise ValueError(f"--chapters lists {', '.join(twice)} more than once; list each chapter once")
    if int(seed) < 0:
        raise ValueError(f"--seed must be 0 or more, got {seed}")


def _assign_all(notebooks: list[Path], out: Path, target: Path, run_tests: bool) -> list[Assignment]:
    """``otter assign`` every notebook into ``out`` with ``UAF_BUNDLE`` set to the bundle ``target``."""
    made: list[Assignment] = []
    old = os.environ.get(BUNDLE_ENV)
    os.environ[BUNDLE_ENV] = str(target.resolve())
    try:
        for nb in notebooks:
            log.info(
                "otter assign %s%s", nb.name, " (running its tests on the solution)" if run_tests else ""
            )
            made.append(assign(nb, out, run_tests=run_tests))
    finally:
        if old is None:
            os.environ.pop(BUNDLE_ENV, None)
        else:
            os.environ[BUNDLE_ENV] = old
    return made


def _read_bundle(folder: str | Path):
    """:func:`uaf_mini.course.read_bundle`, with a damaged ``bundle.json`` reported in one line."""
    from uaf_mini.course import MANIFEST

    manifest = Path(folder).expanduser() / MANIFEST
    if not manifest.is_file():
        return read_bundle(folder)  # its own message: no bundle there, and how to build one
    with reading(manifest, "build the bundle again with uaf handout"):
        return read_bundle(folder)


def _check_sources(dataset, checkpoint, bundle) -> None:
    """Refuse a ``--dataset``, ``--checkpoint`` or ``--bundle`` that cannot be bundled (one line each).

    Raises:
        ValueError: ``--bundle`` together with ``--dataset`` or ``--checkpoint``, a dataset of
            another task or an inconsistent one, a checkpoint of another policy or task.
        FileNotFoundError: A folder that does not exist or is not a dataset, checkpoint or bundle.
    """
    if bundle is not None:
        given = [f for f, v in (("--dataset", dataset), ("--checkpoint", checkpoint)) if v is not None]
        if given:
            raise ValueError(
                f"--bundle copies an existing bundle as it is, so {' and '.join(given)} would be ignored; "
                f"drop {'it' if len(given) == 1 else 'them'} or drop --bundle"
            )
        _read_bundle(bundle)
    if dataset is not None:
        from uaf_mini.dataset.integrity import require_consistent
        from uaf_mini.learn.train import dataset_task

        root = Path(dataset).expanduser()
        if not (root / "meta" / "info.json").is_file():
            what = (
                "does not exist"
                if not root.exists()
                else "is not a LeRobotDataset (meta/info.json is missing)"
            )
            raise FileNotFoundError(f"--dataset {root} {what}; give a cube_in_box master dataset")
        task = dataset_task(root)
        if task not in (None, "cube_in_box"):
            raise ValueError(f"--dataset {root} holds {task}; the bundle needs a cube_in_box dataset")
        require_consistent(root)
    if checkpoint is not None:
        from uaf_mini.learn.policy import SENSOR_FILE

        ck = Path(checkpoint).expanduser()
        if not (ck / "config.json").is_file():
            what = "does not exist" if not ck.exists() else "is not a policy checkpoint (no config.json)"
            raise FileNotFoundError(f"--checkpoint {ck} {what}; give the final/ folder of an A training run")
        sensors = (
            read_json(ck / SENSOR_FILE, "retrain or restore the checkpoint")
            if (ck / SENSOR_FILE).is_file()
            else {}
        )
        if sensors.get("policy", "A") != "A" or sensors.get("task") not in (None, "cube_in_box"):
            raise ValueError(
                f"--checkpoint {ck} is {sensors.get('policy')} on {sensors.get('task')}; the bundle needs "
                "an A checkpoint of cube_in_box"
            )


def format_handout(out: Path, manifest: dict) -> str:
    """What ``uaf handout`` prints: every file with its size, and how to use them."""
    from uaf_mini.learn.loader import human_bytes

    lines = [f"wrote {out}/ ({human_bytes(manifest['total_bytes'])}, {manifest['wall_time_s']:.0f} s):"]
    for name, size in manifest["files"].items():
        lines.append(f"  {name:48s} {human_bytes(size):>9s}")
    lines += [
        f"  {HANDOUT_MANIFEST}",
        "",
        "hand out student/*.ipynb and bundle/ (students: export UAF_BUNDLE=<path of bundle>);",
        "grade a submission:  otter run -a autograder/<chapter>-autograder.zip -o <results folder> \\",
        "                       <submission.ipynb>",
    ]
    return "\n".join(lines)


def add_cli(subparsers) -> None:
    """Register ``uaf handout``."""
    from uaf_mini.utils.arguments import non_negative_int

    p = subparsers.add_parser(
        "handout",
        help="build the assignment bundle of a term (student notebooks, autograders, solutions, data)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--out", required=True, help="handout folder (new, empty, or an earlier handout)")
    p.add_argument(
        "--scale", default=None, help="scale of the data bundle: smoke, course or paper (default: UAF_SCALE)"
    )
    p.add_argument(
        "--dataset", default=None, help="a cube_in_box master dataset to bundle instead of recording one"
    )
    p.add_argument(
        "--checkpoint", default=None, help="an A checkpoint of that dataset to bundle instead of training"
    )
    p.add_argument("--bundle", default=None, help="copy this existing data bundle instead of building one")
    p.add_argument("--chapters", default=None, help=f"comma-separated subset of: {','.join(CHAPTERS)}")
    p.add_argument("--no-run-tests", action="store_true", help="do not run the tests against the solutions")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cli_handout)


def _cli_handout(args: argparse.Namespace) -> int:
    chapters = (
        tuple(c.strip() for c in args.chapters.split(",") if c.strip()) if args.chapters is not None else None
    )
    out = Path(args.out)
    manifest = build_handout(
        out,
        scale=args.scale,
        dataset=args.dataset,
        checkpoint=args.checkpoint,
        bundle=args.bundle,
        chapters=chapters,
        run_tests=not args.no_run_tests,
        seed=args.seed,
        progress=not args.no_progress,
    )
    print(format_handout(out, manifest))
    return 0


# ------------------------------------------------------------------ the exercise map
def _raw_config(source: str, marker: str) -> dict | None:
    import yaml

    lines = source.strip().splitlines()
    if not lines or lines[0].strip().upper() != f"# {marker}":
        return None
    return yaml.safe_load("\n".join(lines[1:])) or {}


def _test_config(source: str) -> dict:
    import re

    import yaml

    m = re.match(r'\s*"""\s*# BEGIN TEST CONFIG\n(.*?)\n"""\s*# END TEST CONFIG', source, flags=re.S)
    return (yaml.safe_load(m.group(1)) or {}) if m else {}


def _times(first_markdown: str) -> list[str]:
    """The "time" column of the exercise table in a notebook's first Markdown cell."""
    import re

    return re.findall(r"^\|\s*\d+\s*\|.*\|\s*([^|]*\bmin\b[^|]*)\|\s*$", first_markdown, flags=re.M)


def exercise_table(chapters: tuple[str, ...] | None = None) -> list[dict]:
    """One row per exercise of the exercise notebooks: chapter, question, points, tests, time.

    Read from the notebooks themselves (the otter question and test configs),
    so the table in the instructors' chapter cannot drift from the exercises.
    """
    import nbformat

    rows = []
    for path in exercise_notebooks(chapters):
        nb = nbformat.read(path, as_version=4)
        first_md = next((c.source for c in nb.cells if c.cell_type == "markdown"), "")
        times = _times(first_md)
        question, in_tests, k = None, False, 0
        for cell in nb.cells:
            if cell.cell_type == "raw":
                cfg = _raw_config(cell.source, "BEGIN QUESTION")
                if cfg is not None:
                    question = {
                        "chapter": path.stem,
                        "question": cfg.get("name"),
                        "points": cfg.get("points"),
                        "public tests": 0,
                        "hidden tests": 0,
                        "hidden points": 0,
                        "time": times[k].strip() if k < len(times) else "",
                    }
                    k += 1
                elif cell.source.strip().upper() == "# BEGIN TESTS":
                    in_tests = True
                elif cell.source.strip().upper() == "# END TESTS":
                    in_tests = False
                elif cell.source.strip().upper() == "# END QUESTION" and question:
                    rows.append(question)
                    question = None
            elif in_tests and question is not None and cell.cell_type == "code":
                tc = _test_config(cell.source)
                if tc.get("hidden"):
                    question["hidden tests"] += 1
                    question["hidden points"] += tc.get("points", 0) or 0
                else:
                    question["public tests"] += 1
    return rows
