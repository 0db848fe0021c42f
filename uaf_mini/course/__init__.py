"""The course data bundle: what the exercises read, so that students need not record or train.

A bundle is a folder with

* ``datasets/<task>/``: a master dataset (LeRobotDataset v3.0; open it with
  ``LeRobotDataset("uaf_mini/<task>_master", root=...)``),
* ``checkpoints/<task>/<policy>/``: trained ACT checkpoints (open them with
  ``ACTPolicy.from_pretrained(...)``),
* ``results/``: committed evaluation results (trials, summaries, logged
  trajectories) and the operator's success measurement,
* ``bundle.json``: its manifest (scale, seeds, sources, code version, machine,
  wall time, simulator fingerprint).

The exercises find it through :func:`open_bundle`: the folder named by the
environment variable ``UAF_BUNDLE`` (an instructor hands it out with the
assignment), else a per-user cache folder. At the smoke scale a missing
bundle is built on the spot in about a minute (a 3-episode dataset and a
30-step policy); at the course and paper scales it is built by ``uaf handout``
(or :func:`build_bundle`), because recording and training take tens of minutes.
"""

from __future__ import annotations

import fcntl
import logging
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from uaf_mini.scale import get_scale
from uaf_mini.utils.files import read_json, write_json_atomic

log = logging.getLogger(__name__)

BUNDLE_ENV = "UAF_BUNDLE"
MANIFEST = "bundle.json"
#: Raised whenever the bundle's contents change. An older smoke bundle in the cache is rebuilt;
#: an older bundle named by UAF_BUNDLE draws a warning.
BUNDLE_FORMAT = 2
#: Tasks whose master dataset and ``A`` checkpoint the exercises use.
BUNDLE_TASKS = ("cube_in_box",)
#: Policies trained for each bundled task.
BUNDLE_POLICIES = ("A",)
#: Committed evaluations copied into ``results/<task>/`` (from ``data/course_eval``).
BUNDLE_EVALUATIONS = {"cube_in_box": ("A", "expert"), "sort_cans": ("A", "expert")}
_EVAL_FILES = ("summary.json", "trials.jsonl", "trials.csv")


class BundleMissingError(FileNotFoundError):
    """No complete bundle where one was expected."""


@dataclass(frozen=True)
class Bundle:
    """A complete course bundle on disk.

    Attributes:
        root: The bundle folder.
        scale: The scale its dataset and checkpoints were made at.
        manifest: The contents of ``bundle.json``.
    """

    root: Path
    scale: str
    manifest: dict

    def dataset(self, task: str = "cube_in_box") -> Path:
        """Root folder of the bundled master dataset of ``task``."""
        return self._existing(self.root / "datasets" / task, f"master dataset of {task}")

    def repo_id(self, task: str = "cube_in_box") -> str:
        """The lerobot repo id stored in the dataset (``LeRobotDataset(repo_id, root=...)``)."""
        info = read_json(self.dataset(task) / "meta" / "info.json", "rebuild the bundle")
        return info.get("repo_id") or f"uaf_mini/{task}_master"

    def checkpoint(self, task: str = "cube_in_box", policy: str = "A") -> Path:
        """Folder of a bundled checkpoint (``ACTPolicy.from_pretrained(folder)``)."""
        return self._existing(self.root / "checkpoints" / task / policy, f"checkpoint {policy} of {task}")

    def evaluation(self, task: str = "cube_in_box", name: str = "A") -> Path:
        """Folder of a committed evaluation (``trials.jsonl``, ``summary.json``, ``trajectories/``)."""
        return self._existing(self.root / "results" / task / name, f"evaluation {name} of {task}")

    @property
    def paper_table1(self) -> Path:
        """The paper's Table I as committed (``data/paper_table1.csv``)."""
        return self._existing(self.root / "results" / "paper_table1.csv", "paper_table1.csv")

    @property
    def expert_success(self) -> Path:
        """The operator's success measurement (``data/expert_success.json``)."""
        return self._existing(self.root / "results" / "expert_success.json", "expert_success.json")

    def _existing(self, path: Path, what: str) -> Path:
        if not path.exists():
            raise BundleMissingError(
                f"the bundle at {self.root} has no {what} ({path} is missing). "
                f"Rebuild it with `uaf handout --scale {self.scale}` or ask for a complete one."
            )
        return path


def repo_data_dir() -> Path | None:
    """The repository's ``data/`` folder when the library runs from a checkout, else ``None``."""
    here = Path(__file__).resolve().parents[2] / "data"
    return here if (here / "course_eval").is_dir() else None


def default_bundle_dir(scale: str) -> Path:
    """Where :func:`open_bundle` looks when ``UAF_BUNDLE`` is unset: a per-user cache folder."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "uaf_mini" / "bundles" / scale


def read_bundle(root: str | Path) -> Bundle:
    """Open the bundle in ``root``.

    Raises:
        BundleMissingError: When ``root`` holds no complete bundle.
    """
    root = Path(root).expanduser()
    path = root / MANIFEST
    if not path.is_file():
        raise BundleMissingError(
            f"no course bundle in {root} ({MANIFEST} is missing; a bundle is only complete once "
            "that file is written). Build one with `uaf handout --scale course --out <folder>` "
            f"(its bundle/ folder) and point {BUNDLE_ENV} at it."
        )
    manifest = read_json(path, "rebuild the bundle with `uaf handout`")
    return Bundle(root=root, scale=manifest.get("scale", "?"), manifest=manifest)


def open_bundle(scale: str | None = None, build: bool = True) -> Bundle:
    """The bundle the exercises use.

    Looks in ``$UAF_BUNDLE``, else in :func:`default_bundle_dir` of the scale
    (``UAF_SCALE``). A missing smoke bundle, or a cached one that the
    simulator has outgrown, is built there (about half a minute; concurrent
    callers wait for one build); a missing course or paper bundle is an error
    that says how to get one.

    Args:
        scale: ``smoke``, ``course`` or ``paper``; ``None`` reads ``UAF_SCALE``.
        build: Build a missing smoke bundle.

    Raises:
        BundleMissingError: No bundle, and none can be built here.
    """
    sc = get_scale(scale).name
    given = os.environ.get(BUNDLE_ENV)
    if given:
        bundle = read_bundle(given)
        reason = stale_reason(bundle)
        if reason:
            log.warning("the course bundle in %s may be stale: %s", bundle.root, reason)
        return bundle
    root = default_bundle_dir(sc)
    rebuildable = build and sc == "smoke"

    def cached() -> Bundle | None:  # the cached bundle, if there is one this library can use
        if not (root / MANIFEST).is_file():
            return None
        bundle = read_bundle(root)
        return bundle if not rebuildable or stale_reason(bundle) is None else None

    bundle = cached()
    if bundle is not None:
        return bundle
    if rebuildable:
        root.parent.mkdir(parents=True, exist_ok=True)
        with open(root.parent / f".{root.name}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # another process may be building it: wait for it
            bundle = cached()
            if bundle is not None:
                return bundle
            log.info("building the smoke-scale course bundle in %s (about a minute, once)", root)
            return build_bundle(root, scale="smoke", progress=False)
    raise BundleMissingError(
        f"no course bundle at the {sc} scale: {BUNDLE_ENV} is unset and {root} holds none. "
        f"Set {BUNDLE_ENV} to the bundle folder your instructor handed out, build one with "
        f"`uaf handout --scale {sc} --out <folder>`, or use UAF_SCALE=smoke."
    )


def stale_reason(bundle: Bundle) -> str | None:
    """Why the bundle no longer matches this library (its contents or the simulator), or ``None``."""
    from uaf_mini.fingerprint import stale_reason as _reason

    if bundle.manifest.get("format") != BUNDLE_FORMAT:
        made = bundle.manifest.get("format", 1)
        return f"it was made for bundle format {made}, this library reads {BUNDLE_FORMAT}"
    return _reason(bundle.manifest.get("sim_fingerprint"))


def tree_bytes(path: Path) -> int:
    """Bytes of a file, or of every file under a folder."""
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def build_bundle(
    out: str | Path,
    scale: str | None = None,
    datasets: dict[str, str | Path] | None = None,
    checkpoints: dict[tuple[str, str], str | Path] | None = None,
    seed: int = 0,
    progress: bool = True,
) -> Bundle:
    """Write a complete bundle into ``out``.

    Every dataset and checkpoint is copied from the given folder, or recorded
    and trained at ``scale`` when none is given. Results come from the
    repository's ``data/``. The bundle is assembled in a temporary folder
    beside ``out`` and moved into place only when complete, so a crash or a
    Ctrl-C never leaves a half bundle that :func:`open_bundle` would accept.

    Args:
        out: Bundle folder: new, empty, or holding a bundle (which is replaced).
        scale: Scale of what is recorded and trained (``None`` reads ``UAF_SCALE``).
        datasets: ``{task: dataset folder}`` to copy instead of recording.
        checkpoints: ``{(task, policy): checkpoint folder}`` to copy instead of training.
        seed: Seed of recording and training.
        progress: Show progress bars.

    Raises:
        ValueError: A given folder is not a dataset or checkpoint, or a dataset
            is inconsistent (``uaf check`` says why).
    """
    from uaf_mini.fingerprint import safe_fingerprint
    from uaf_mini.utils.manifest import command_line, make_manifest

    sc = get_scale(scale).name
    out = Path(out).expanduser()
    datasets = {k: Path(v) for k, v in (datasets or {}).items()}
    checkpoints = {k: Path(v) for k, v in (checkpoints or {}).items()}
    data = _check_bundle_inputs(out, checkpoints)
    t0 = time.time()
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    sources: dict[str, str] = {}
    try:
        for task in BUNDLE_TASKS:
            sources |= _stage_task(stage, task, datasets, checkpoints, sc, seed, progress)
        shutil.rmtree(stage / "train", ignore_errors=True)
        sources |= _stage_results(stage, data)
        manifest = make_manifest(
            command=command_line(),
            format=BUNDLE_FORMAT,
            scale=sc,
            seeds=seed,
            wall_time_s=round(time.time() - t0, 1),
            sim_fingerprint=safe_fingerprint(sc),
            tasks=list(BUNDLE_TASKS),
            policies=list(BUNDLE_POLICIES),
            sources=sources,
            size_bytes=tree_bytes(stage),
        )
        write_json_atomic(stage / MANIFEST, manifest, indent=2)
        if out.exists():
            shutil.rmtree(out)
        stage.rename(out)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return read_bundle(out)


def _check_bundle_inputs(out: Path, checkpoints: dict[tuple[str, str], Path]) -> Path:
    """Refuse a bad checkpoint folder or a non-bundle ``out`` before any work; the repository's ``data/``."""
    for (task, policy), ck in checkpoints.items():
        if not (ck / "config.json").is_file():
            raise ValueError(f"{ck} is not a checkpoint folder of {policy} on {task} (no config.json)")
    data = repo_data_dir()
    if data is None:
        raise ValueError(
            "the committed results (data/course_eval) are not beside the library; build the bundle "
            "from a checkout of the repository"
        )
    if out.exists() and any(out.iterdir()) and not (out / MANIFEST).is_file():
        raise ValueError(
            f"{out} exists and is not a course bundle (no {MANIFEST}); choose an empty or new folder"
        )
    return data


def _stage_task(
    stage: Path,
    task: str,
    datasets: dict[str, Path],
    checkpoints: dict[tuple[str, str], Path],
    sc: str,
    seed: int,
    progress: bool,
) -> dict[str, str]:
    """Copy (or record and train) one task's dataset and checkpoints into ``stage``; their sources."""
    from uaf_mini.dataset.integrity import require_consistent
    from uaf_mini.learn.train import train_policy
    from uaf_mini.recording.record import record_dataset

    sources = {}
    ds = stage / "datasets" / task
    if task in datasets:
        require_consistent(datasets[task])
        shutil.copytree(datasets[task], ds)
        sources[f"datasets/{task}"] = str(datasets[task])
    else:
        record_dataset(task, ds, scale=sc, seed=seed, progress=progress)
        sources[f"datasets/{task}"] = f"recorded: uaf record --task {task} --scale {sc} --seed {seed}"
    for policy in BUNDLE_POLICIES:
        ck = stage / "checkpoints" / task / policy
        if (task, policy) in checkpoints:
            shutil.copytree(checkpoints[(task, policy)], ck)
            sources[f"checkpoints/{task}/{policy}"] = str(checkpoints[(task, policy)])
        else:
            run = stage / "train" / task / policy
            train_policy(policy, ds, run, scale=sc, seed=seed, progress=progress, verbose=False)
            shutil.copytree(run / "final", ck)
            sources[f"checkpoints/{task}/{policy}"] = (
                f"trained: uaf train --policy {policy} --scale {sc} --seed {seed}"
            )
    return sources


def _stage_results(stage: Path, data: Path) -> dict[str, str]:
    """Copy the committed results the exercises read into ``stage/results``; their sources."""
    sources = {}
    results = stage / "results"
    results.mkdir()
    shutil.copy2(data / "expert_success.json", results / "expert_success.json")
    shutil.copy2(data / "paper_table1.csv", results / "paper_table1.csv")
    for task, names in BUNDLE_EVALUATIONS.items():
        for name in names:
            src = data / "course_eval" / task / name
            if not (src / "trials.jsonl").is_file():
                raise ValueError(f"the committed evaluation {src} is missing (trials.jsonl)")
            dst = results / task / name
            dst.mkdir(parents=True)
            for f in _EVAL_FILES:
                if (src / f).is_file():
                    shutil.copy2(src / f, dst / f)
            if (src / "trajectories").is_dir():
                shutil.copytree(src / "trajectories", dst / "trajectories")
            sources[f"results/{task}/{name}"] = f"data/course_eval/{task}/{name}"
    return sources
