"""Recording throughput benchmark: control steps per second, one worker against several.

By default it records the same ``--episodes`` cube_in_box (or ``--task``)
episodes, all six cameras at the course image size, twice with ``uaf record``
in a child process, as a user would run it: once on the sequential path
(``--workers 1``) and once in shards on ``--workers`` processes (default 2),
merge included. It prints the control steps per second of both (frames of
the saved episodes over the command's wall time, start-up and imports
included) and their ratio. Target: at least 40 control steps per second with
six 96x128 cameras on a 2-core CPU.

``--stages`` instead times one sequential recording stage by stage: physics,
sensors, rendering, the operator (IK and planning) and writing (add_frame,
save_episode, finalize, and reopening the dataset for the next episode, as the
recorder does after every episode). It also prints the process's CPU time per
control step (every thread, lerobot's image writers included), split into the
per-episode save (save_episode, finalize, reopening) and the rest, and the
throughput that bounds: with C cores, no recording of this kind runs faster
than C / (CPU seconds per step), however it is split over workers. CPU time,
unlike wall time, is not stretched by another job on the machine. Figures are
from one run; the machine may be shared, so compare figures of the same run.

    python scripts/bench_record.py --episodes 8
    python scripts/bench_record.py --stages --episodes 3
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="cube_in_box")
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2, help="workers of the sharded run (default 2)")
    ap.add_argument("--image-size", type=int, nargs=2, default=None, metavar=("H", "W"))
    ap.add_argument("--video", action="store_true", help="encode AV1 video instead of PNG")
    ap.add_argument("--stages", action="store_true", help="time one sequential recording stage by stage")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.workers < 2:
        ap.error("--episodes must be at least 1 and --workers at least 2")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    return stages(args) if args.stages else workers(args)


def _uaf_record(root: Path, args, workers: int) -> tuple[float, int]:
    """Run ``uaf record`` in a child process; its wall time and the frames it saved."""
    cmd = [sys.executable, "-m", "uaf_mini.cli", "record", "--task", args.task, "--root", str(root)]
    cmd += ["--scale", "course", "--episodes", str(args.episodes), "--workers", str(workers)]
    cmd += (["--image-size", *map(str, args.image_size)] if args.image_size else []) + (
        ["--video"] if args.video else []
    )
    t0 = time.perf_counter()
    done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"bench_record: uaf record --workers {workers} failed: {done.stderr.strip()[-500:]}")
    return wall, int(json.loads((root / "meta" / "info.json").read_text())["total_frames"])


def workers(args) -> int:
    """Sequential against sharded recording of the same episodes, in one run."""
    tmp = Path(tempfile.mkdtemp(prefix="uaf_bench_"))
    try:
        seq_s, seq_steps = _uaf_record(tmp / "seq", args, 1)
        par_s, par_steps = _uaf_record(tmp / "par", args, args.workers)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if seq_steps != par_steps:
        raise SystemExit(f"bench_record: the two runs saved {seq_steps} and {par_steps} frames")
    seq, par = seq_steps / seq_s, par_steps / par_s
    print(
        f"task {args.task}, {args.episodes} episodes, {seq_steps} control steps, 6 cameras at "
        f"{'x'.join(map(str, args.image_size)) if args.image_size else 'the course size'}, "
        f"{'video' if args.video else 'png'} storage, {os.cpu_count()} CPU cores"
    )
    print(f"sequential (--workers 1): {seq:6.1f} control steps/s  ({seq_s:.1f} s)")
    print(
        f"sharded (--workers {args.workers}):   {par:6.1f} control steps/s  ({par_s:.1f} s, merge included)"
    )
    print(f"ratio sharded / sequential: {par / seq:.2f}  (target >= 40 control steps/s)")
    return 0


def stages(args) -> int:
    """One sequential recording, timed stage by stage."""
    import uaf_mini
    from uaf_mini import layout
    from uaf_mini.dataset.metadata import TASK_STRINGS, episode_seed
    from uaf_mini.recording.record import hide_map_bars, open_master_dataset, quiet_datasets
    from uaf_mini.rollout import rollout
    from uaf_mini.teleop.operator import OperatorAgent

    scale = uaf_mini.get_scale("course")
    size = tuple(args.image_size) if args.image_size else scale.image_size
    env = uaf_mini.make_env(args.task, image_size=size, fps=scale.fps, scale="course")
    tmp = Path(tempfile.mkdtemp(prefix="uaf_bench_"))
    root = tmp / "ds"
    ds = open_master_dataset(
        root, "uaf_mini/bench", create=True, fps=env.fps, image_size=size, use_videos=args.video
    )
    timers = {"operator": 0.0, "write": 0.0}
    cpu = {"save": 0.0}  # process CPU seconds in the per-episode save, every thread
    steps = 0

    class TimedOperator(OperatorAgent):
        """The recorder's agent, with its own time measured."""

        def act(self, observation=None):
            t = time.perf_counter()
            out = super().act(observation)
            timers["operator"] += time.perf_counter() - t
            return out

    def store(obs, action, info):
        nonlocal steps
        t = time.perf_counter()
        frame = dict(obs)
        frame[layout.ACTION_KEY] = action
        frame["task"] = TASK_STRINGS[args.task]
        ds.add_frame(frame)
        timers["write"] += time.perf_counter() - t
        steps += 1

    t_start, cpu_start = time.perf_counter(), time.process_time()
    with quiet_datasets():  # the datasets library's per-episode "Map" bars, as in uaf record
        for k in range(args.episodes):
            # The same loop and agent as uaf record (all six cameras rendered).
            rollout(env, TimedOperator(env, cameras=None), episode_seed(0, k), callback=store)
            t0, c0 = time.perf_counter(), time.process_time()
            hide_map_bars()  # lerobot switches them back on after every episode
            ds.save_episode()
            ds.finalize()
            if k + 1 < args.episodes:
                ds = open_master_dataset(root, "uaf_mini/bench", create=False)
            timers["write"] += time.perf_counter() - t0
            cpu["save"] += time.process_time() - c0
    total, cpu_total = time.perf_counter() - t_start, time.process_time() - cpu_start
    env.close()
    parts = {
        "physics": env.timers["physics"],
        "sensors": env.timers["sensors"],
        "render": env.timers["render"],
        **timers,
    }
    other = total - sum(parts.values())
    print(
        f"task {args.task}, {args.episodes} episodes, {steps} control steps, "
        f"6 cameras at {size[0]}x{size[1]}, "
        f"{'video' if args.video else 'png'} storage, {os.cpu_count()} CPU cores"
    )
    print(f"throughput: {steps / total:.1f} control steps/s  (target >= 40)")
    print(f"{'stage':<10} {'ms/step':>8} {'share':>7}")
    for name, sec in list(parts.items()) + [("other", other)]:
        print(f"{name:<10} {1000 * sec / steps:8.2f} {100 * sec / total:6.1f}%")
    print(f"render per camera frame: {1000 * parts['render'] / (6 * steps):.2f} ms")
    cores = os.cpu_count() or 1
    per_step, save = cpu_total / steps, cpu["save"] / steps
    print(
        f"CPU per control step: {1000 * per_step:.1f} ms, of it {1000 * save:.1f} ms "
        f"({100 * save / per_step:.0f} %) in the per-episode save (save_episode, finalize, reopening) "
        f"and {1000 * (per_step - save):.1f} ms in the rest (simulation, rendering, operator, add_frame "
        "and the image writers' encoding that overlaps them)"
    )
    print(
        f"CPU bound on {cores} cores: at most {cores / per_step:.1f} control steps/s with every core busy; "
        f"{cores / (per_step - save):.1f} without the per-episode save"
    )
    size_mb = sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 1e6
    print(f"dataset size: {size_mb:.1f} MB ({size_mb / steps * 1000:.1f} kB per step)")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
