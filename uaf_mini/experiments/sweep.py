"""``uaf sweep``: make the missing or stale cells of the registry, each step a Ray task.

A cell is *current* when its published folder holds ``summary.json``, the simulator fingerprint
of its manifest matches today's code (:func:`uaf_mini.fingerprint.stale_reason`, the rule of
``scripts/stale_results.py``) and, on the encoder recipe, its training used the encoder its task
has now (:func:`encoder_reason`: a task's cells must share one frozen encoder to be compared);
current cells are skipped. The others are made step by step, each
step one Ray task that depends on the steps before it: the task's master dataset and encoder (one
per task, shared by its cells), the training run (one per ``run``, shared by the cells that
evaluate its checkpoints), then the cell's evaluation, which is published into the results root by
a rename, so a published folder is always complete.

Every step works in its own folder under the work root (``runs/<scale>``), resumes there
(``--resume``; ``uaf eval`` continues by itself), and holds an exclusive lock on that folder while
it runs, so two sweeps never run the same step: the second waits, then finds it done. Each step's
start and end are appended to ``<work>/sweep.jsonl``. A killed sweep is resumed by running it again.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from uaf_mini.experiments.registry import ROOT, Cell, select, takeover_base


# --- is it current? ---------------------------------------------------------------------------
def _manifest(folder: Path) -> dict | None:
    for name in ("manifest.json", "summary.json"):
        try:
            obj = json.loads((folder / name).read_text())
        except (OSError, ValueError):
            continue
        m = obj if name == "manifest.json" else obj.get("manifest")
        if isinstance(m, dict):
            return m
    return None


def _manifest_of(path: Path) -> dict | None:
    try:
        m = json.loads(path.read_text()).get("manifest")
    except (OSError, ValueError, AttributeError):
        return None
    return m if isinstance(m, dict) else None


def stale_reason(folder: Path, task: str) -> str | None:
    """Why the result in ``folder`` is missing or stale, or ``None`` when it is current."""
    from uaf_mini.fingerprint import stale_reason as sim_stale

    if not (folder / "summary.json").is_file():
        return "not made yet"
    m = _manifest(folder)
    if m is None:
        return "it has no manifest"
    stored = m.get("sim_fingerprint")
    return sim_stale(stored if isinstance(stored, dict) else None, task=task)


def encoder_reason(cell: Cell, results: Path, work: Path) -> str | None:
    """Why a published cell on the encoder recipe does not share its task's encoder, or ``None``.

    The task's encoder is the one in the work root when it exists (the one a training would use
    now), else the published record beside the cells (``<task>/encoder``). A cell trained on
    another encoder (one retrained since, or a recording made again) is stale: comparing it with
    the task's other cells would compare encoders as well as sensors
    (:func:`uaf_mini.analysis.campaign.encoder_mismatch`; the chapters leave such cells out).
    """
    from uaf_mini.analysis.campaign import encoder_mismatch, encoder_sha

    return encoder_mismatch(cell, results, now=encoder_sha(cell.encoder(work)))


# --- the steps --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Step:
    """One unit of work of a sweep: a command that makes ``folder``, done when ``done`` says so."""

    kind: str  # record | encoder | train | eval
    key: str  # unique within a sweep, e.g. "train cube_in_box/A"
    folder: str
    command: tuple[str, ...]
    cell: Cell
    work: str
    cwd: str = "."

    def stale(self) -> str | None:
        """Why the finished work in the step's folder is stale, if it is: made by other simulator
        code, a training on another encoder than the cell's now, or an evaluation of other weights
        than the checkpoint's now."""
        from uaf_mini.fingerprint import stale_reason as sim_stale

        f = Path(self.cwd) / self.folder
        moved = self._inputs_changed(f)
        if moved:
            return moved
        if self.kind == "record":
            try:
                stored = json.loads((f / "meta" / "uaf_recording.json").read_text()).get("sim_fingerprint")
            except (OSError, ValueError):
                return None
        elif self.kind == "encoder":
            m = _manifest_of(f / "encoder.json")
            stored = m.get("sim_fingerprint") if m else None
        else:
            m = _manifest(f)
            stored = m.get("sim_fingerprint") if m else None
        return sim_stale(stored, task=self.cell.task) if isinstance(stored, dict) else None

    def _inputs_changed(self, f: Path) -> str | None:
        """A training whose encoder, an evaluation whose checkpoint, or a DAgger recording whose
        policy is not the one there now."""
        c, work = self.cell, Path(self.cwd) / self.work
        if self.kind == "record" and c.takeover is not None:
            return _takeover_changed(c, f, work)
        if self.kind == "train" and c.recipe == "encoder":
            from uaf_mini.analysis.campaign import encoder_sha, trained_encoder

            trained, now = trained_encoder(f / "run.json"), encoder_sha(c.encoder(work))
            if trained and now and trained != now:
                return f"trained on encoder {trained}, the encoder is now {now}"
        if self.kind == "eval" and c.trained and (f / "eval.json").is_file():
            from uaf_mini.utils.files import hash_files

            try:
                weights = json.loads((f / "eval.json").read_text()).get("weights")
                now = hash_files(c.checkpoint_dir(work))
            except (OSError, ValueError, AttributeError):
                return None
            if weights and weights != now:
                return "it evaluated other weights than the checkpoint's now"
        return None

    def done(self) -> bool:
        f = Path(self.cwd) / self.folder
        if self.kind == "record":
            log = f / "meta" / "uaf_episodes.jsonl"
            want = self.cell.master_episodes
            return log.is_file() and len(log.read_text().splitlines()) >= want
        if self.kind == "encoder":
            return (f / "encoder.json").is_file() and (f / "features" / "cam_right_active.npy").is_file()
        return (f / "summary.json").is_file()


def _takeover_changed(c: Cell, f: Path, work: Path) -> str | None:
    """Why a DAgger recording is stale: its takes were begun by other weights than the run's now."""
    from uaf_mini.utils.files import hash_files

    try:
        had = json.loads((f / "meta" / "uaf_recording.json").read_text())["takeover"]["weights"]
        now = hash_files(c.takeover_checkpoint(work))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return None if had == now else f"its takes were begun by other weights than {c.takeover}'s now"


def plan(cells: list[Cell], work: Path) -> tuple[list[Step], dict[str, list[str]]]:
    """The steps that make ``cells`` (shared ones once) and, per cell, the keys of its steps."""
    steps: dict[str, Step] = {}
    chain: dict[str, list[str]] = {}
    for c in cells:
        keys = []

        def add(kind: str, name: str, folder: Path, cmd: list[str], c: Cell = c, keys: list = keys) -> None:
            key = f"{kind} {name}"
            steps.setdefault(key, Step(kind, key, str(folder), tuple(cmd), c, str(work), os.getcwd()))
            keys.append(key)

        base = takeover_base(c)
        if base is not None:  # a DAgger recording: the run whose policy begins the takes first
            add("record", base.dataset(work).name, base.dataset(work), base.record_command(work), base)
            add("train", f"{base.task}/{base.run}", base.run_dir(work), base.train_command(work), base)
        if c.trained:
            add("record", c.dataset(work).name, c.dataset(work), c.record_command(work))
            if c.recipe == "encoder":
                add("encoder", c.encoder(work).name, c.encoder(work), c.encoder_command(work))
            add("train", f"{c.task}/{c.run}", c.run_dir(work), c.train_command(work))
        add("eval", f"{c.task}/{c.name}", c.eval_dir(work), c.eval_command(work))
        chain[f"{c.task}/{c.name}"] = keys
    return list(steps.values()), chain


def _journal(work: Path, **event) -> None:
    work.mkdir(parents=True, exist_ok=True)
    with open(work / "sweep.jsonl", "a") as f:  # one short line per write: appends do not interleave
        f.write(json.dumps({"time": round(time.time(), 3), **event}) + "\n")


def _kill_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    import ctypes
    import signal

    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def run_step(step: Step, cpus: int, gpu: bool) -> str:
    """Make one step unless it is done, under the lock of its folder; returns what happened."""
    folder, work = Path(step.cwd) / step.folder, Path(step.cwd) / step.work
    folder.parent.mkdir(parents=True, exist_ok=True)
    lock = open(folder.parent / f".{folder.name}.lock", "a")
    fcntl.flock(lock, fcntl.LOCK_EX)  # a second sweep waits here, then finds the step done
    try:
        if step.done():
            why = step.stale()
            if why is None:
                return "done"
            aside = f"{folder}.stale-{int(time.time())}"  # kept, not deleted
            shutil.move(str(folder), aside)
            _journal(work, step=step.key, event="stale", reason=why, moved_to=aside)
        cmd = list(step.command)
        if gpu:
            import torch

            gpu = torch.cuda.is_available()
        if folder.exists() and step.kind != "eval":  # uaf eval continues by itself
            cmd.append("--resume")
        if step.kind in ("train", "eval"):
            cmd += ["--device", "cuda" if gpu else "cpu"]
        if step.kind == "train":
            cmd += ["--threads", str(cpus)]
        _journal(work, step=step.key, event="start", command=" ".join(cmd))
        env = dict(os.environ, OMP_NUM_THREADS=str(cpus))
        argv = [sys.executable, "-m", "uaf_mini.cli", *cmd[1:]]
        log = folder.parent / f".{folder.name}.log"
        with open(log, "a") as out:
            rc = subprocess.run(
                argv,
                cwd=step.cwd,
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT,
                pass_fds=(lock.fileno(),),  # the lock lives as long as the command
                preexec_fn=_kill_with_parent,
            ).returncode
        if rc != 0 or not step.done():
            _journal(work, step=step.key, event="fail", rc=rc)
            tail = log.read_text().strip().splitlines()[-1:] or ["(no output)"]
            raise RuntimeError(f"{step.key}: {' '.join(cmd)} exited with {rc}: {tail[0]} (log: {log})")
        _journal(work, step=step.key, event="done")
        return "made"
    finally:
        lock.close()


# --- publishing --------------------------------------------------------------------------------
EVAL_FILES = ("summary.json", "eval.json", "trials.jsonl", "trials.csv")


def _relative(folder: Path) -> None:
    """Name files relative to the checkout in the published copies, not by this machine's paths."""
    prefix = str(Path.cwd().resolve()) + "/"
    for p in folder.rglob("*"):
        if p.suffix in (".json", ".jsonl", ".csv") and p.is_file():
            text = p.read_text()
            if prefix in text:
                p.write_text(text.replace(prefix, ""))


def _swap_in(tmp: Path, dest: Path) -> None:
    """Put the complete folder ``tmp`` at ``dest``; a former ``dest`` is kept beside it until then."""
    old = dest.with_name(f".{dest.name}.old")
    if old.exists():
        shutil.rmtree(old)
    if dest.exists():
        os.replace(dest, old)
    os.replace(tmp, dest)
    shutil.rmtree(old, ignore_errors=True)


#: The fields of a training record (``summary.json``) that say which run it is; its wall time, code
#: version and machine do not.
TRAINING_IDENTITY = (
    "policy",
    "seed",
    "n_episodes",
    "steps",
    "batch_size",
    "first_l1",
    "final_l1",
    "final_val_l1",
)


def same_training(made: Path, committed: Path) -> bool:
    """Whether a committed training record already describes the run just made.

    A cell that reuses another cell's run (an evaluation with ensembling off, a blanked camera)
    re-trains it where its weights are not in the work folder; the training is deterministic, so
    the run comes out the same, and the committed record of its first making -- the one the cells
    evaluated on it cite -- is kept. A run whose losses differ is another run, and its record replaces
    the old one.
    """
    try:
        a, b = json.loads(made.read_text()), json.loads(committed.read_text())
    except (OSError, ValueError):
        return False
    return all(a.get(k) == b.get(k) for k in TRAINING_IDENTITY)


def _copy_record(files: dict[str, Path], manifest: dict | None, dest: Path) -> None:
    """Publish a few record files (and a manifest) as the folder ``dest``, atomically."""
    tmp = dest.with_name(f".{dest.name}.new")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name, src in files.items():
        if src.is_file():
            shutil.copy2(src, tmp / name)
    if manifest:
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    _relative(tmp)
    _swap_in(tmp, dest)


def _dataset_manifest(recording: dict) -> dict:
    """The manifest of a master dataset, from its ``uaf_recording.json`` (as course_results.sh writes it)."""
    r = recording
    command = r.get("command") or (
        f"uaf record --task {r['task']} --scale {r['scale']} --root runs/{r['scale']}/{r['task']} "
        f"--seed {r['seed']}"
    )
    return {
        "command": command,
        "scale": r["scale"],
        "seeds": f"episode_seed({r['seed']}, take) = {r['seed']} * 100003 + take",
        "code_version": r.get("uaf_mini_version"),
        "machine": r.get("machine"),
        "wall_time_s": r.get("last_run_wall_time_s"),
        "sim_fingerprint": r.get("sim_fingerprint"),
        "libraries": r.get("libraries"),
    }


def _publish_prerequisites(cell: Cell, work: Path, results: Path) -> None:
    """The records of the task's master dataset and encoder beside its cells (not their frames or weights).

    An encoder record that another encoder's replaces is kept as ``encoder@<its sha>``.
    """
    task = results / cell.task
    meta = cell.dataset(work) / "meta"
    suffix = cell.published_suffix("dataset")
    if (meta / "uaf_recording.json").is_file():
        names = ("info.json", "uaf_recording.json", "uaf_episodes.jsonl", "uaf_skipped_takes.jsonl")
        recording = json.loads((meta / "uaf_recording.json").read_text())
        _copy_record({n: meta / n for n in names}, _dataset_manifest(recording), task / f"dataset{suffix}")
    enc = cell.encoder(work)
    if cell.recipe == "encoder" and (enc / "encoder.json").is_file():
        from uaf_mini.analysis.campaign import encoder_sha

        dest = task / f"encoder{cell.published_suffix('encoder')}"
        old, new = encoder_sha(dest), encoder_sha(enc)
        kept = dest.with_name(f"{dest.name}@{old}")
        if old and new and old != new and not kept.exists():  # cells trained on it keep their record
            shutil.copytree(dest, kept)
        files = {n: enc / n for n in ("encoder.json", "log.csv")}
        _copy_record(files, _manifest_of(enc / "encoder.json"), dest)


def publish(cell: Cell, work: Path, results: Path) -> Path:
    """Copy a finished evaluation into the results root, atomically, with the records around it.

    Beside the cell go its training's record (``train/<run>``; kept where it already describes the
    same run, :func:`same_training`) and those of the task's master dataset and encoder
    (``dataset/``, ``encoder/``): manifests and logs, not frames or weights.
    """
    src, dest = cell.eval_dir(work), cell.out(results)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.new")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    for f in EVAL_FILES:
        shutil.copy2(src / f, tmp / f)
    manifest = json.loads((src / "summary.json").read_text()).get("manifest")
    if manifest:
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    for sub in ("trajectories", "videos") if cell.shown else ("trajectories",):
        if (src / sub).is_dir():
            shutil.copytree(src / sub, tmp / sub)
    _relative(tmp)
    _swap_in(tmp, dest)
    run, record = cell.run_dir(work), dest.parent / "train" / cell.run
    if cell.trained and (run / "summary.json").is_file():
        if not same_training(run / "summary.json", record / "summary.json"):
            files = {f: run / f for f in ("run.json", "summary.json", "log.csv")}
            _copy_record(files, _manifest_of(run / "summary.json"), record)
        _publish_prerequisites(cell, work, results)
    return dest


# --- the sweep -----------------------------------------------------------------------------------
def _ray_init(address: str | None, cpus: int | None):
    import ray

    address = address or os.environ.get("RAY_ADDRESS")
    if address:
        ray.init(address=address, log_to_driver=False)
    else:  # a local instance of its own, that stops with the sweep
        ray.init(address="local", num_cpus=cpus, include_dashboard=False, log_to_driver=False)
    return ray


def sweep(
    cells: list[Cell],
    results: Path,
    work: Path,
    cpus_per_cell: int,
    address: str | None = None,
    dry_run: bool = False,
    out=None,
) -> int:
    """Make every cell of ``cells`` that is missing or stale; returns 0, or 1 if a cell failed.

    Args:
        cells: The cells to consider (:func:`uaf_mini.experiments.registry.select`).
        results: The results root the cells are published into.
        work: The work root of datasets, encoders, training runs and evaluations.
        cpus_per_cell: CPUs each Ray task asks for (and the torch threads of a training).
        address: A Ray cluster to join (default: ``$RAY_ADDRESS``, else a local instance).
        dry_run: Only print what would run, with the commands.
        out: Where progress goes (default: standard output).
    """
    out = out or sys.stdout
    todo, current = [], []
    for c in cells:
        why = stale_reason(c.out(results), c.task) or encoder_reason(c, results, work)
        (todo if why else current).append((c, why))
    print(f"[sweep] {len(cells)} cells: {len(current)} current (skipped), {len(todo)} to make", file=out)
    steps, chain = plan([c for c, _ in todo], work)
    if dry_run:
        for c, why in todo:
            print(f"{c.task}/{c.name}: {why}", file=out)
            for key in chain[f"{c.task}/{c.name}"]:
                s = next(s for s in steps if s.key == key)
                print(f"    {'(done) ' if s.done() else ''}{' '.join(s.command)}", file=out)
        return 0
    if not todo:
        return 0
    ray = _ray_init(address, None)
    try:
        gpu = ray.cluster_resources().get("GPU", 0) > 0
        remote = ray.remote(max_retries=0)(run_step_after)
        started = time.time()
        refs: dict[str, object] = {}
        by_key = {s.key: s for s in steps}
        cell_refs = {}
        for c, _ in todo:
            keys = chain[f"{c.task}/{c.name}"]
            for i, key in enumerate(keys):
                if key not in refs:
                    s = by_key[key]
                    deps = [refs[k] for k in keys[:i]]
                    use_gpu = gpu and s.kind != "record"
                    opts = dict(num_cpus=cpus_per_cell, num_gpus=1 if use_gpu else 0)
                    refs[key] = remote.options(**opts).remote(s, cpus_per_cell, use_gpu, *deps)
            cell_refs[refs[keys[-1]]] = c
        failed, done = [], 0
        pending = list(cell_refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)  # SIGINT handled between waits
            if not ready:
                continue
            c = cell_refs[ready[0]]
            try:
                ray.get(ready[0])
                publish(c, work, results)
                done += 1
                _journal(work, step=f"publish {c.task}/{c.name}", event="done")
                print(
                    f"[sweep] published {c.task}/{c.name}: {done} done, {running(work, started)} steps "
                    f"running, {len(pending)} cells remaining, {len(failed)} failed",
                    file=out,
                    flush=True,
                )
            except Exception as err:  # one failed cell does not stop the others
                failed.append(c)
                text = str(err).strip().splitlines()
                print(f"[sweep] FAILED {c.task}/{c.name}: {text[-1] if text else err}", file=out, flush=True)
        print(f"[sweep] {done} made, {len(failed)} failed, {len(current)} were current", file=out)
        return 1 if failed else 0
    finally:
        ray.shutdown()


def running(work: Path, since: float) -> int:
    """How many steps started since ``since`` have not ended yet (from ``sweep.jsonl``)."""
    open_steps: set[str] = set()
    try:
        lines = (work / "sweep.jsonl").read_text().splitlines()
    except OSError:
        return 0
    for line in lines:
        try:
            e = json.loads(line)
        except ValueError:  # a line cut by a crash
            continue
        if e.get("time", 0) >= since:
            (open_steps.add if e.get("event") == "start" else open_steps.discard)(e.get("step"))
    return len(open_steps)


def run_step_after(step: Step, cpus: int, gpu: bool, *deps) -> str:  # noqa: ARG001 - deps order the DAG
    return run_step(step, cpus, gpu)


def add_cli(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="make the registry's missing or stale cells, each step a Ray task",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument(
        "--cells",
        nargs="+",
        default=None,
        help="globs or names (task/name, name, or a group: course, table-i)",
    )
    p.add_argument("--task", default=None, help="only this task's cells")
    p.add_argument("--scale", default=None, help="only the cells of this scale")
    p.add_argument("--seeds", default=None, help="only these training seeds, a comma list (0,1,2)")
    p.add_argument("--results", type=Path, default=None, help="results root (default: data/<scale>_eval)")
    p.add_argument(
        "--work", type=Path, default=None, help="work root for datasets and runs (default: runs/<scale>)"
    )
    p.add_argument("--cpus-per-cell", type=int, default=min(2, os.cpu_count() or 1), help="CPUs per Ray task")
    p.add_argument(
        "--address", default=None, help="a Ray cluster to join (default: $RAY_ADDRESS, else a local one)"
    )
    p.add_argument(
        "--dry-run", action="store_true", help="print the cells that would run, with their commands"
    )
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    seeds = None
    if args.seeds:
        try:
            seeds = [int(s) for s in args.seeds.split(",")]
        except ValueError:
            raise ValueError(f"--seeds {args.seeds!r}: give a comma list of integers such as 0,1,2") from None
    if args.cpus_per_cell < 1:
        raise ValueError(f"--cpus-per-cell {args.cpus_per_cell}: give a positive number of CPUs")
    cells = select(patterns=args.cells, task=args.task, scale=args.scale, seeds=seeds)
    if not cells:
        raise ValueError("no cell matches the selection; uaf sweep --dry-run lists them")
    scales = {c.scale for c in cells}
    if len(scales) > 1 and (args.results or args.work):
        raise ValueError("the selection spans scales; pick one with --scale when giving --results or --work")
    scale = scales.pop() if len(scales) == 1 else "course"
    results = args.results or ROOT / "data" / f"{scale}_eval"
    work = args.work or Path("runs") / scale
    return sweep(cells, results.absolute(), work, args.cpus_per_cell, args.address, args.dry_run)
