"""Recording throughput benchmark: control steps per second, split by stage.

Records ``--episodes`` cube_in_box (or ``--task``) episodes with all six
cameras at the course image size into a temporary LeRobotDataset and prints
control steps per second and the time per step spent in physics, sensors,
rendering, the operator (IK and planning) and writing (add_frame, save_episode,
finalize). Target: at least 40 control steps per second with six 96x128
cameras on a 2-core CPU. Figures are from one run; the machine may be shared,
so compare stages as shares of the same run.

    python scripts/bench_record.py --episodes 3
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="cube_in_box")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--image-size", type=int, nargs=2, default=None, metavar=("H", "W"))
    ap.add_argument("--video", action="store_true", help="encode AV1 video instead of PNG")
    args = ap.parse_args(argv)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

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

    t_start = time.perf_counter()
    with quiet_datasets():  # the datasets library's per-episode "Map" bars, as in uaf record
        for k in range(args.episodes):
            # The same loop and agent as uaf record (all six cameras rendered).
            rollout(env, TimedOperator(env, cameras=None), episode_seed(0, k), callback=store)
            t0 = time.perf_counter()
            hide_map_bars()  # lerobot switches them back on after every episode
            ds.save_episode()
            ds.finalize()
            if k + 1 < args.episodes:
                ds = open_master_dataset(root, "uaf_mini/bench", create=False)
            timers["write"] += time.perf_counter() - t0
    total = time.perf_counter() - t_start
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
    size_mb = sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 1e6
    print(f"dataset size: {size_mb:.1f} MB ({size_mb / steps * 1000:.1f} kB per step)")
    import shutil

    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
