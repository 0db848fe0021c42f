"""What a sweep will cost, projected from what committed cells cost.

A cell of the frozen-encoder recipe trains ACT on cached maps and evaluates it in closed loop. Both
grow with the cameras of the configuration: training reads one cached map per camera, the
evaluation renders every camera the policy sees. :func:`measured` reads, per task, the wall times
of every committed course cell of that recipe (ACT, the course scale) from its manifests -- the
training time per step of each run, the evaluation time per trial of each evaluation -- and fits a
line in the camera count through them with the Theil-Sen estimator (``scipy.stats.theilslopes``,
the median of the pairwise slopes): a cell that ran beside another job takes longer, and a median
is not pulled by a few such cells as a least-squares line is. :func:`project` applies the lines to
any cells, adding each task's master dataset and encoder once. It is a projection on the machine
that made the measured cells, and says so: a cell's own manifest holds what it really took.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from uaf_mini.ablation.naming import parse
from uaf_mini.experiments.registry import ROOT, Cell

#: The committed cells the projection falls back on where a task has fewer committed cells of the
#: recipe than two camera counts (a line needs two).
MEASURED = ("A_enc", "WA-P_enc")


@dataclass(frozen=True)
class Line:
    """``a + b * cameras``."""

    a: float
    b: float

    def __call__(self, cameras: int) -> float:
        return self.a + self.b * cameras


def _read(path: Path) -> dict:
    return json.loads(path.read_text())


def _points(task: str, base: Path, cells: list[Cell] | None) -> tuple[list, list]:
    """``(cameras, seconds per step)`` of every committed training and ``(cameras, seconds per trial)``
    of every committed evaluation of a task's ACT cells of the encoder recipe at course scale."""
    from uaf_mini.experiments.registry import select

    train, ev, runs = [], [], set()
    for c in select(cells, task=task, scale="course"):
        if c.recipe != "encoder" or c.policy_class != "act":
            continue
        cams = len(parse(c.policy).cameras)
        summary = base / c.name / "summary.json"
        if summary.is_file():
            s = _read(summary)
            wall = (s.get("manifest") or {}).get("wall_time_s")
            if wall and s.get("trials"):
                ev.append((cams, wall / s["trials"]))
        record = base / "train" / c.run / "summary.json"
        if c.trained and c.run not in runs and record.is_file():
            runs.add(c.run)
            t = _read(record)
            if t.get("wall_time_s") and t.get("steps"):
                train.append((cams, t["wall_time_s"] / t["steps"]))
    return train, ev


def _fit(points: list[tuple[int, float]]) -> Line | None:
    """The Theil-Sen line through the points, or ``None`` with fewer than two camera counts."""
    from scipy.stats import theilslopes

    if len({c for c, _ in points}) < 2:
        return None
    x, y = zip(*points, strict=True)
    slope, intercept, *_ = theilslopes(y, x)
    return Line(float(intercept), float(slope))


def _pair(base: Path) -> tuple[Line, Line]:
    """The lines through the two :data:`MEASURED` cells (the fallback of :func:`measured`)."""
    pts = []
    for name in MEASURED:
        train, ev = _read(base / "train" / name / "summary.json"), _read(base / name / "summary.json")
        cams = len(parse(name.split("_")[0]).cameras)
        pts.append(
            (cams, train["wall_time_s"] / train["steps"], ev["manifest"]["wall_time_s"] / ev["trials"])
        )
    (c0, t0, e0), (c1, t1, e1) = pts
    return (
        Line(t0 - (t1 - t0) / (c1 - c0) * c0, (t1 - t0) / (c1 - c0)),
        Line(e0 - (e1 - e0) / (c1 - c0) * c0, (e1 - e0) / (c1 - c0)),
    )


def measured(task: str, results: Path | None = None, cells: list[Cell] | None = None) -> dict:
    """The per-camera cost lines of one task and its one-off costs, from committed cells (seconds).

    Args:
        task: ``cube_in_box`` or ``sort_cans``.
        results: Results root (default ``data/course_eval``).
        cells: The registry cells whose committed records are read (default: every cell).

    Returns:
        ``{"train_per_step": Line, "eval_per_trial": Line, "points": (trainings, evaluations),
        "once": seconds, "machine": str, ...}``.

    Raises:
        FileNotFoundError: The task's dataset or encoder record is not committed, or too few cells
            are for a line and a fallback cell of :data:`MEASURED` is missing too.
    """
    base = Path(results if results is not None else ROOT / "data" / "course_eval") / task
    train_pts, eval_pts = _points(task, base, cells)
    train_line, eval_line = _fit(train_pts), _fit(eval_pts)
    if train_line is None or eval_line is None:
        pair = _pair(base)
        train_line, eval_line = train_line or pair[0], eval_line or pair[1]
    enc = _read(base / "encoder" / "encoder.json")
    rec = _read(base / "dataset" / "manifest.json")
    episodes = len((base / "dataset" / "uaf_episodes.jsonl").read_text().splitlines())
    once = rec["wall_time_s"] + enc["manifest"]["wall_time_s"]
    once += enc.get("cache_wall_time_s") or 0.0
    return {
        "train_per_step": train_line,
        "eval_per_trial": eval_line,
        "points": (len(train_pts), len(eval_pts)),
        "once": once,
        "record_per_episode": rec["wall_time_s"] / episodes,
        "encoder_train": enc["manifest"]["wall_time_s"],
        "cache_per_episode": (enc.get("cache_wall_time_s") or 0.0) / episodes,
        "base": base,
        "machine": rec.get("machine", "unknown"),
    }


def _once(c: Cell, m: dict) -> dict[str, float]:
    """The one-off costs of a cell (seconds): its master dataset and its encoder, by folder name.

    A master dataset whose record is committed (``dataset@242``) costs what its manifest says;
    another is projected from the task's course dataset, per episode (recording slows as a dataset
    grows, so this underestimates a large one). An encoder trains in fixed steps and caches every
    frame of its episodes.
    """
    suffix = c.published_suffix("dataset")
    folder = m["base"] / f"dataset{suffix}" / "manifest.json"
    record = _read(folder)["wall_time_s"] if folder.is_file() else m["record_per_episode"] * c.master_episodes
    out = {f"dataset{suffix}": record}
    if c.recipe == "encoder":
        demos = c.demos or c.master_episodes
        out[f"encoder{c.published_suffix('encoder')}"] = m["encoder_train"] + m["cache_per_episode"] * demos
    return out


def project(cells: list[Cell], results: Path | None = None) -> dict:
    """The projected wall time of every cell and of the whole sweep (seconds).

    Only cells of the encoder recipe are projected (the lines are measured on it); a cell sharing a
    training run with another pays for its evaluation only, and each master dataset and encoder is
    paid for once (:func:`_once`).

    Returns:
        ``{"cells": [{"task", "name", "cameras", "train_s", "eval_s", "total_s"}], "once_s": {task: s},
        "total_s": float, "machine": {task: str}}``.

    Raises:
        ValueError: A cell of another recipe.
    """
    lines, rows, runs, once = {}, [], set(), {}
    for c in cells:
        if c.recipe != "encoder":
            raise ValueError(
                f"cell {c.name!r}: only cells of the encoder recipe are projected, not {c.recipe}"
            )
        m = lines.setdefault(c.task, measured(c.task, results))
        cams = len(parse(c.policy).cameras)
        train = 0.0 if (c.task, c.run) in runs else m["train_per_step"](cams) * c.train_steps
        runs.add((c.task, c.run))
        for what, seconds in _once(c, m).items():
            once.setdefault(c.task, {})[what] = seconds
        ev = m["eval_per_trial"](cams) * c.trials
        rows.append(
            {
                "task": c.task,
                "name": c.name,
                "cameras": cams,
                "train_s": train,
                "eval_s": ev,
                "total_s": train + ev,
            }
        )
    once = {t: sum(parts.values()) for t, parts in once.items()}
    return {
        "cells": rows,
        "once_s": once,
        "total_s": sum(r["total_s"] for r in rows) + sum(once.values()),
        "machine": {t: m["machine"] for t, m in lines.items()},
    }
