"""Kill ``uaf record`` at many points of an episode save and check that nothing is lost.

The child process records a small ``cube_in_box`` dataset (2 episodes,
24 x 32 images). An audit hook in it watches the file operations the
recorder makes in the dataset folder (opening a file for writing, renaming,
removing, making or removing a folder; the per-frame PNG images are left
out) and, at the chosen operation, sends the process ``SIGKILL``, after a
delay so that some kills land in the middle of lerobot's parquet writes
(which no Python hook sees). After each kill the script checks that

1. the folder, once ``uaf record --resume`` has repaired it
   (:func:`uaf_mini.recording.journal.recover`), is consistent (``uaf check``) and
   opens with lerobot, holding every episode finished before the kill;
2. ``uaf record --resume`` then finishes it with the same content as an
   uninterrupted recording: every file, parquet tables and JSON compared by
   content (see :func:`_digest`), all but the wall time in
   ``uaf_recording.json``.

Usage::

    python scripts/kill_test.py                 # every operation of the second episode's save
    python scripts/kill_test.py --points 60 --first-episode   # also kill during the first save

It prints one line per kill point and, at the end, how many points it tried
and how many survived. ``tests/test_kill.py`` runs a short version.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECORD_ARGS = ["--task", "cube_in_box", "--episodes", "2", "--scale", "smoke", "--seed", "5"]
IMAGE_SIZE = ["--image-size", "24", "32"]
SKIP_COMPARE = {"meta/uaf_recording.json"}  # holds the wall time of the last run

_CHILD = r"""
import os, signal, sys, threading
root = os.path.abspath(sys.argv[1]); kill_at = int(sys.argv[2]); delay = float(sys.argv[3])
count_file = sys.argv[4]
n = 0
def hook(event, args):
    global n
    if event == "open":
        path, mode = args[0], args[1]
        if not isinstance(path, str) or not mode or not any(c in mode for c in "wax+"):
            return
    elif event in ("os.rename", "os.remove", "os.rmdir", "os.mkdir", "shutil.rmtree"):
        path = args[0]
    else:
        return
    if not isinstance(path, (str, bytes, os.PathLike)):
        return
    path = os.fspath(path)
    path = os.path.abspath(path.decode() if isinstance(path, bytes) else path)
    if not path.startswith(root + os.sep) or os.sep + "images" + os.sep in path[len(root):]:
        return
    n += 1
    with open(count_file + ".tmp", "w") as f:
        f.write(str(n))
    os.replace(count_file + ".tmp", count_file)
    if n == kill_at:
        if delay <= 0:
            os.kill(os.getpid(), signal.SIGKILL)
        threading.Timer(delay, os.kill, (os.getpid(), signal.SIGKILL)).start()
sys.addaudithook(hook)
from uaf_mini.cli import main
sys.exit(main(["record", "--root", root] + sys.argv[5:]))
"""


def _env() -> dict:
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _record(root: Path, kill_at: int = 0, delay: float = 0.0, count_file: Path | None = None, resume=False):
    count_file = count_file or root.parent / f"{root.name}.count"
    args = [*RECORD_ARGS, *IMAGE_SIZE, *(["--resume"] if resume else [])]
    return subprocess.run(
        [sys.executable, "-c", _CHILD, str(root), str(kill_at), str(delay), str(count_file), *args],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=600,
    )


def _digest(root: Path) -> dict[str, object]:
    """Every file's content: parquet files as tables (schema metadata without the random
    ``datasets`` fingerprint), JSON files parsed, other files as bytes.

    Raw bytes are not comparable even between two uninterrupted recordings: the
    ``datasets`` library writes a random fingerprint into each parquet file's
    metadata, and the key order of ``stats.json`` varies.
    """
    import pyarrow.parquet as pq

    out: dict[str, object] = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if not p.is_file() or rel in SKIP_COMPARE:
            continue
        if p.suffix == ".parquet":
            table = pq.read_table(p)
            meta = dict(table.schema.metadata or {})
            if b"huggingface" in meta:
                hf = json.loads(meta[b"huggingface"])
                hf.pop("fingerprint", None)
                meta[b"huggingface"] = json.dumps(hf, sort_keys=True).encode()
            out[rel] = (table.replace_schema_metadata(None).to_pydict(), meta)
        elif p.suffix == ".json":
            out[rel] = json.loads(p.read_text())
        else:
            out[rel] = p.read_bytes()
    return out


def _episodes_saved(root: Path) -> int:
    log = root / "meta" / "uaf_episodes.jsonl"
    return len([x for x in log.read_text().splitlines() if x.strip()]) if log.is_file() else 0


def reference(work: Path) -> tuple[Path, list[int]]:
    """An uninterrupted recording, and the operation counts at the start of each episode's save."""
    ref = work / "reference"
    counts = work / "reference.count"
    shutil.rmtree(ref, ignore_errors=True)
    proc = _record(ref, count_file=counts)
    if proc.returncode != 0:
        raise RuntimeError(f"the reference recording failed:\n{proc.stderr[-3000:]}")
    total = int(counts.read_text())
    return ref, [total]


def one_point(work: Path, ref: Path, kill_at: int, delay: float) -> tuple[bool, str]:
    """Kill at operation ``kill_at`` (after ``delay`` s), repair, resume, compare.

    Returns:
        ``(survived, note)``.
    """
    from lerobot.datasets import LeRobotDataset

    from uaf_mini.dataset.integrity import check_dataset
    from uaf_mini.recording.journal import cut_back, recover

    root = work / f"kill_{kill_at}_{int(delay * 1000)}"
    shutil.rmtree(root, ignore_errors=True)
    proc = _record(root, kill_at=kill_at, delay=delay)
    killed = proc.returncode == -signal.SIGKILL
    if not killed:
        return proc.returncode == 0 and _digest(root) == _digest(ref), f"not killed (exit {proc.returncode})"
    before = _episodes_saved(root)
    if not (root / "meta" / "info.json").is_file():
        # killed before lerobot wrote the dataset's first file: there is nothing to keep
        note = "killed before the dataset existed"
        shutil.rmtree(root, ignore_errors=True)
        proc = _record(root)
    else:
        copy = work / "inspect"
        shutil.rmtree(copy, ignore_errors=True)
        shutil.copytree(root, copy)
        what = [w for w in [recover(copy)] if w]
        if json.loads((copy / "meta" / "info.json").read_text())["total_episodes"] == 0:
            # killed during the first episode: nothing had finished; --resume starts afresh
            proc = _record(root, resume=True)
            if proc.returncode != 0:
                return False, f"resume failed: {proc.stderr.strip().splitlines()[-1:]}"
            same = _digest(root) == _digest(ref)
            return same, "no episode had finished; resume started afresh" + ("" if same else ", but differs")
        what += [w for w in [cut_back(copy)] if w]
        report = check_dataset(copy)
        if not report.ok:
            return False, f"inconsistent after repair: {report.problems[0]}"
        ds = LeRobotDataset("uaf_mini/cube_in_box_master", root=copy, video_backend="pyav")
        if ds.meta.total_episodes < before - 1:  # at worst the episode being saved is lost
            return False, f"lost finished episodes: {ds.meta.total_episodes} kept, {before} were logged"
        note = f"{ds.meta.total_episodes} episode(s) kept" + (f"; {what[0]}" if what else "")
        proc = _record(root, resume=True)
    if proc.returncode != 0:
        return False, f"resume failed: {proc.stderr.strip().splitlines()[-1:]}"
    a, b = _digest(ref), _digest(root)
    if a != b:
        diff = sorted(set(a) ^ set(b)) or [k for k in a if a[k] != b[k]]
        return False, f"resumed dataset differs from the uninterrupted one: {diff[:4]}"
    return True, note


def run(
    points: int | None = None, delays=(0.0, 0.004, 0.015), first_episode: bool = False, work=None
) -> dict:
    """Try kill points spread over the file operations of the recording; return the tally."""
    work = Path(work or tempfile.mkdtemp(prefix="uaf-kill-"))
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    ref, (total,) = reference(work)
    # The second half of the operations belongs to the second episode (its journal, save, commit).
    start = 1 if first_episode else total // 2
    ops = list(range(start, total + 1))
    if points is not None and points < len(ops):
        step = (len(ops) - 1) / max(points - 1, 1)
        ops = sorted({ops[round(i * step)] for i in range(points)})
    tried, survived, failures = 0, 0, []
    for i, op in enumerate(ops):
        delay = delays[i % len(delays)]
        ok, note = one_point(work, ref, op, delay)
        tried += 1
        survived += ok
        verdict = "ok  " if ok else "FAIL"
        print(f"kill at file operation {op:3d}/{total} (+{delay * 1000:.0f} ms): {verdict} {note}")
        if not ok:
            failures.append((op, delay, note))
    result = {
        "operations": total,
        "tried": tried,
        "survived": survived,
        "failures": failures,
        "wall_time_s": round(time.time() - t0, 1),
    }
    print(
        f"{survived} of {tried} kill points survived ({total} file operations in the recording; "
        f"{result['wall_time_s']:.0f} s)"
    )
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--points", type=int, default=None, help="at most this many kill points (default: all)")
    p.add_argument("--first-episode", action="store_true", help="also kill during the first episode")
    p.add_argument("--work", default=None, help="scratch folder (default: a new temporary one)")
    p.add_argument("--json", default=None, help="write the tally to this file")
    args = p.parse_args(argv)
    result = run(args.points, first_episode=args.first_episode, work=args.work)
    if args.json:
        from uaf_mini.utils.files import write_json_atomic

        write_json_atomic(args.json, result, indent=2)
    return 0 if result["survived"] == result["tried"] else 1


if __name__ == "__main__":
    sys.exit(main())
