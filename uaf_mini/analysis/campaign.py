"""The Table I campaign's committed cells, read back per row and set beside the paper's Table I.

The campaign (group ``table-i`` of :mod:`uaf_mini.experiments.registry`) is 15 rows of the paper's
Table I, each trained with seeds 0, 1 and 2 and evaluated on the shared evaluation seeds. Every
finished cell is a folder under ``data/<scale>_eval/<task>/<name>`` with its ``summary.json``,
``trials.jsonl`` and trajectories. This module reads those folders (and nothing else), so the
ablation chapter, the guidelines chapter and the README all see the same numbers:

* :func:`load`: one :class:`SeedResult` per committed cell of the campaign (the cells come from
  the registry, which sits above this module);
* :class:`Campaign`: the results grouped by row, with :meth:`Campaign.trials` in the form that
  :func:`uaf_mini.analysis.findings.verdict` reads;
* :func:`side_by_side`: Table I of the paper beside the simulation's rows: success with its
  nested-bootstrap interval over seeds and trials, completed trials, the execution time of the
  completed trials and the training time.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uaf_mini.analysis import stats
from uaf_mini.analysis.findings import PAPER_TABLE_I


@dataclass(frozen=True)
class SeedResult:
    """One committed campaign cell: one training seed of one row, evaluated.

    Attributes:
        name: The cell's name (its folder), e.g. ``T1_A_s0``.
        task: ``sort_cans`` or ``cube_in_box``.
        policy: The Table I row (sensor configuration), e.g. ``A-P``.
        seed: The training seed.
        success: Each trial's score (0-1, the paper's partial-credit mean).
        completed: Whether each trial completed the task.
        execution_time_s: The execution time of each completed trial.
        training_time_s: Wall time of the training run (``None`` where its manifest lacks it).
        sorting: The ``sorting`` block of the summary (``sort_cans`` only).
        sorting_per_trial: Each trial's ``sorting`` record (cans, cans in their own box, where the
            lifted cans came down; ``sort_cans`` only, else ``None``).
        folder: The cell's folder.
        manifest: The evaluation's manifest (with its training's; ``fingerprint.staleness_note``
            says whether it was made with today's simulator).
    """

    name: str
    task: str
    policy: str
    seed: int
    success: np.ndarray
    completed: np.ndarray
    execution_time_s: np.ndarray
    training_time_s: float | None
    sorting: dict | None
    sorting_per_trial: list[dict] | None
    folder: Path
    manifest: dict


def read_cell(folder: str | Path, name: str, task: str, policy: str, seed: int) -> SeedResult:
    """The :class:`SeedResult` of one published evaluation folder.

    Raises:
        FileNotFoundError: The folder has no ``summary.json`` (the cell is not made).
    """
    from uaf_mini.evaluation import evaluate as ev

    folder = Path(folder)
    summary_file = folder / "summary.json"
    if not summary_file.is_file():
        raise FileNotFoundError(f"{folder} has no summary.json: the cell {name} is not made yet")
    summary = json.loads(summary_file.read_text())
    manifest = summary.get("manifest", {})
    t = ev.load_trials(folder)
    done = t["completed"].astype(bool).to_numpy()
    times = t["execution_time"].to_numpy(dtype=float) if "execution_time" in t else np.full(len(t), np.nan)
    train = (manifest.get("training") or {}).get("wall_time_s")
    return SeedResult(
        name=name,
        task=task,
        policy=policy,
        seed=seed,
        success=t["success"].astype(float).to_numpy(),
        completed=done,
        execution_time_s=times[done & np.isfinite(times)],
        training_time_s=float(train) if train is not None else None,
        sorting=summary.get("sorting"),
        sorting_per_trial=list(t["sorting"]) if "sorting" in t else None,
        folder=folder,
        manifest=manifest,
    )


#: What identifies a trained run in an evaluation's record (``manifest["training"]``) where the
#: evaluation holds no hash of its weights: its inputs and recipe, and the losses its training logged
#: last, which another run of the same inputs matches only when it is the same computation.
RUN_IDENTITY = ("policy", "seed", "n_episodes", "train_frames", "preset", "steps", "final_l1", "final_val_l1")


def _weights(r: SeedResult) -> dict | None:
    """The hashes of the checkpoint files an evaluation ran (``eval.json``'s ``weights``), if stored."""
    try:
        w = json.loads((Path(r.folder) / "eval.json").read_text()).get("weights")
    except (OSError, ValueError, AttributeError, TypeError):
        return None
    return w if isinstance(w, dict) and w else None


def same_run(a: SeedResult, b: SeedResult) -> str | None:
    """Whether two committed evaluations were made with the same trained run, or why not.

    A test-time intervention (ensembling off, a sampled latent, a blanked camera) is set against its
    base run by run (:func:`uaf_mini.analysis.stats.compare_paired`), which holds only where both
    evaluations ran the same weights. ``uaf sweep`` re-trains a cell's run when its weights are not in
    the work folder (another machine or session), and the re-made run is the same run only when it
    is the same computation. The evidence is the hash of every checkpoint file that each evaluation
    stored (``eval.json``); where either has none, the training records must match in every field of
    :data:`RUN_IDENTITY`, the final losses included.

    Returns:
        ``None`` when they match, else one line that says what differs.
    """
    wa, wb = _weights(a), _weights(b)
    if wa and wb:
        differ = sorted(k for k in set(wa) | set(wb) if wa.get(k) != wb.get(k))
        return None if not differ else f"{a.name} and {b.name} ran other weights ({', '.join(differ)} differ)"
    ta, tb = (r.manifest.get("training") or {} for r in (a, b))
    if not ta or not tb:
        return f"{a.name if not ta else b.name} has no training record"
    differ = [k for k in RUN_IDENTITY if ta.get(k) != tb.get(k)]
    if not differ:
        return None
    shown = ", ".join(f"{k} {ta.get(k)!r} against {tb.get(k)!r}" for k in differ if k != "preset")
    return f"{a.name} and {b.name} were made with different runs ({shown or 'the preset differs'})"


def encoder_sha(folder: str | Path) -> str | None:
    """The ``backbone_sha256`` of an encoder folder (or of its published record), if it has one."""
    try:
        return json.loads((Path(folder) / "encoder.json").read_text()).get("backbone_sha256")
    except (OSError, ValueError, AttributeError):
        return None


def trained_encoder(run_json: str | Path) -> str | None:
    """The encoder a training run was made on (``run.json``'s ``encoder.backbone_sha256``), if any."""
    try:
        enc = json.loads(Path(run_json).read_text()).get("encoder")
    except (OSError, ValueError, AttributeError):
        return None
    return enc.get("backbone_sha256") if isinstance(enc, dict) else None


def encoder_record(task_dir: str | Path, sha: str | None) -> Path | None:
    """The published encoder record (``<task>/encoder*``) whose ``backbone_sha256`` is ``sha``.

    The record beside a task's cells is its newest encoder's; one that a later encoder replaced is
    kept as ``encoder@<sha>`` (``uaf sweep``), so the cells trained on it can still be read with it.
    """
    if sha is None:
        return None
    for folder in sorted(Path(task_dir).glob("encoder*")):
        if encoder_sha(folder) == sha:
            return folder
    return None


def encoder_mismatch(cell, eval_root: str | Path | None = None, now: str | None = None) -> str | None:
    """Why a committed cell on the encoder recipe was trained on another encoder than its task's.

    Args:
        cell: A registry cell (its ``recipe``, ``run``, ``task`` and published folder).
        eval_root: Results root (``data/course_eval``); ``None``: the cell's default.
        now: The task's encoder (default: the published record beside the task's cells,
            ``<task>/encoder``, which the last published cell's encoder wrote).

    Returns:
        ``None`` when it shares the task's encoder (or either is unknown), else one line.
    """
    if getattr(cell, "recipe", None) != "encoder":
        return None
    folder = cell.out(eval_root)
    trained = trained_encoder(folder.parent / "train" / cell.run / "run.json")
    now = now or encoder_sha(folder.parent / f"encoder{cell.published_suffix('encoder')}")
    if trained is None or now is None or trained == now:
        return None
    return f"trained on encoder {trained}, but the task's encoder is now {now}"


class Campaign:
    """The committed results of the campaign, by row ``(task, policy)`` and training seed.

    ``skipped`` lists the committed cells left out because they were trained on another encoder
    than their task's (:func:`encoder_mismatch`): a row mixing two encoders would compare the
    encoders as well as the sensors.
    """

    def __init__(self, results: Sequence[SeedResult], skipped: Sequence[str] = ()):
        self.results = list(results)
        self.skipped = list(skipped)
        self.by_row: dict[tuple[str, str], list[SeedResult]] = {}
        for r in sorted(self.results, key=lambda r: (r.task, r.policy, r.seed)):
            self.by_row.setdefault((r.task, r.policy), []).append(r)

    def row(self, task: str, policy: str) -> list[SeedResult]:
        """The row's committed seeds (empty when none is made)."""
        return self.by_row.get((task, policy), [])

    def trials(self, task: str, policy: str) -> list[np.ndarray] | None:
        """The row's trial scores, one array per committed seed; ``None`` when no seed is made."""
        seeds = [r.success for r in self.row(task, policy)]
        return seeds or None

    def stale(self, note) -> list[str]:
        """One line per committed cell made with another simulator than today's, and one per cell
        left out for its encoder (:attr:`skipped`).

        Args:
            note: ``note(manifest, task)``: a line for a stale manifest, else ``None``
                (:func:`uaf_mini.fingerprint.staleness_note`).
        """
        lines = ((r, note(r.manifest, task=r.task)) for r in self.results)
        return [f"{r.task}/{r.name}: {n}" for r, n in lines if n] + [f"not read: {s}" for s in self.skipped]


def load(cells, eval_root: str | Path | None = None) -> Campaign:
    """The committed cells among ``cells`` under ``eval_root``, but those trained on another encoder
    than their task's (:attr:`Campaign.skipped`).

    Args:
        cells: The registry cells to read, e.g. ``registry.select(patterns=["table-i"])`` (anything
            with ``name``, ``task``, ``policy``, ``seed`` and ``out(root)``, the cell's folder).
        eval_root: Results root (``data/course_eval``); ``None``: each cell's default.
    """
    found, skipped = [], []
    for c in cells:
        folder = c.out(eval_root)
        if not (folder / "summary.json").is_file():
            continue
        why = encoder_mismatch(c, eval_root)
        if why:
            skipped.append(f"{c.task}/{c.name}: {why}")
        else:
            found.append(read_cell(folder, c.name, c.task, c.policy, c.seed))
    return Campaign(found, skipped)


def row_numbers(seeds: Sequence[SeedResult], n_boot: int = 2000, seed: int = 0) -> dict:
    """A row's numbers over its committed seeds.

    Returns:
        ``success`` / ``success_lo`` / ``success_hi`` (mean of seed means, nested 95 % interval),
        ``per_seed`` (each seed's mean), ``seeds``, ``trials``, ``completed``,
        ``completed_fraction``, ``execution_s`` with ``execution_s_lo`` / ``execution_s_hi`` (mean
        execution time of the completed trials, pooled, bootstrap interval), ``training_min``
        (mean over the seeds that record it).
    """
    summary = stats.row_summary([r.success for r in seeds], n_boot=n_boot, seed=seed)
    from uaf_mini.evaluation.evaluate import bootstrap_ci

    times = np.concatenate([r.execution_time_s for r in seeds])
    ex = float(times.mean()) if times.size else np.nan
    ex_lo, ex_hi = bootstrap_ci(times, resamples=n_boot, seed=seed)
    train = [r.training_time_s for r in seeds if r.training_time_s is not None]
    n = int(sum(r.success.size for r in seeds))
    done = int(sum(int(r.completed.sum()) for r in seeds))
    return {
        "success": summary.mean,
        "success_lo": summary.ci95[0],
        "success_hi": summary.ci95[1],
        "per_seed": summary.per_seed,
        "seeds": len(seeds),
        "trials": n,
        "completed": done,
        "completed_fraction": done / n,
        "execution_s": ex,
        "execution_s_lo": ex_lo,
        "execution_s_hi": ex_hi,
        "training_min": float(np.mean(train)) / 60 if train else np.nan,
    }


def _share(pairs: list[tuple[np.ndarray, np.ndarray]], n_boot: int, seed: int) -> tuple[float, float, float]:
    """A nested-bootstrap share of things over seeds and trials, with its 95 % interval (NaNs: none)."""
    if not any(d.sum() > 0 for _, d in pairs):
        return (np.nan, np.nan, np.nan)
    value, boot = stats.nested_ratio_bootstrap(pairs, n_boot=n_boot, seed=seed)
    lo, hi = np.nanpercentile(boot, [2.5, 97.5])
    return value, float(lo), float(hi)


def sorting_numbers(seeds: Sequence[SeedResult], n_boot: int = 2000, seed: int = 0) -> dict:
    """Colour-correct sorting of a can row over its seeds, counted per can, resampled per trial.

    Returns:
        ``cans``, ``lifted`` (counts over every seed and trial) and, each as a share with ``_lo`` and
        ``_hi`` (nested bootstrap over seeds, then trials: :func:`stats.nested_ratio_bootstrap`):
        ``own_box`` (cans resting in their own box at the end, of all cans) and, of the lifted
        cans, ``lifted_correct``, ``lifted_wrong`` and ``lifted_between`` (came down in the correct
        box, the wrong box, or between the boxes).

    Raises:
        ValueError: A seed without per-trial sorting records (not a ``sort_cans`` evaluation).
    """
    if any(r.sorting_per_trial is None for r in seeds):
        raise ValueError("sorting needs sort_cans evaluations whose trials carry their sorting records")
    recs = [r.sorting_per_trial for r in seeds]

    cans = [np.array([t["cans"] for t in trials], float) for trials in recs]
    own = [np.array([t["in_correct_box"] for t in trials], float) for trials in recs]
    place = {
        p: [np.array([t["lifted"].get(p, 0) for t in trials], float) for trials in recs]
        for p in ("correct box", "wrong box", "between the boxes", "elsewhere")
    }
    lifted = [sum(place[p][i] for p in place) for i in range(len(recs))]
    out = {"cans": int(sum(c.sum() for c in cans)), "lifted": int(sum(v.sum() for v in lifted))}
    parts = {
        "own_box": list(zip(own, cans, strict=True)),
        "lifted_correct": list(zip(place["correct box"], lifted, strict=True)),
        "lifted_wrong": list(zip(place["wrong box"], lifted, strict=True)),
        "lifted_between": list(zip(place["between the boxes"], lifted, strict=True)),
    }
    for key, pairs in parts.items():
        out[key], out[f"{key}_lo"], out[f"{key}_hi"] = _share(pairs, n_boot, seed)
    return out


def paper_rows(path: str | Path = PAPER_TABLE_I):
    """The paper's Table I as a DataFrame (one row per task and policy, in the file's order)."""
    import pandas as pd

    return pd.read_csv(path, comment="#")


def side_by_side(campaign: Campaign, path: str | Path = PAPER_TABLE_I, n_boot: int = 2000):
    """Table I of the paper beside the simulation, one row per Table I row (in the paper's order).

    Columns ``paper_*`` are the paper's (success %, trials, execution time in min, training time in
    h); the others are :func:`row_numbers` of the committed seeds in percent, seconds and minutes
    (NaN, and ``seeds`` 0, for a row not made yet).
    """
    import pandas as pd

    out = []
    for p in paper_rows(path).itertuples():
        row = {
            "task": p.task,
            "policy": p.policy,
            "paper_success": p.success_rate_pct,
            "paper_trials": p.trials,
            "paper_execution_min": p.execution_time_min,
            "paper_training_h": p.training_time_h,
        }
        seeds = campaign.row(p.task, p.policy)
        if seeds:
            nums = row_numbers(seeds, n_boot=n_boot)
            for k in ("success", "success_lo", "success_hi", "completed_fraction"):
                nums[k] = 100 * nums[k]
            nums["per_seed"] = [100 * v for v in nums["per_seed"]]
            row.update(nums)
        else:
            row.update(seeds=0, trials=0, completed=0)
        out.append(row)
    return pd.DataFrame(out)


def rank_agreement(table, task: str) -> dict:
    """Whether the simulation orders a task's rows as the paper does: Kendall's tau between the
    paper's success and the simulation's mean success over the rows made so far.

    Args:
        table: :func:`side_by_side`.
        task: ``sort_cans`` or ``cube_in_box``.

    Returns:
        ``{"rows", "tau", "p_value"}`` (``scipy.stats.kendalltau``, two-sided; NaN with fewer than 3
        rows, where an order says nothing).
    """
    from scipy.stats import kendalltau

    part = table[(table.task == task) & (table.seeds > 0)]
    if len(part) < 3:
        return {"rows": len(part), "tau": float("nan"), "p_value": float("nan")}
    tau, p = kendalltau(part.paper_success, part.success)
    return {"rows": len(part), "tau": float(tau), "p_value": float(p)}
