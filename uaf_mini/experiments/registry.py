"""The one list of experiments: every cell the project makes, and the ``uaf`` commands that make it.

A *cell* is one evaluation of one policy on one task: the task, the configuration (a policy name of
:mod:`uaf_mini.ablation.naming`, or ``expert``/``privileged``), the recipe (end to end, or on the
frozen encoder's cached maps), preset overrides, the training seed, the number of demonstrations,
the training steps, the checkpoint evaluated, the evaluation seed set and the trial count. Cells
whose training is the same share one training run (``run``), and every cell of a task shares the
task's master dataset and encoder: these prerequisites are made once, not per cell.

:data:`CELLS` holds the course results committed under ``data/course_eval/`` (as
``scripts/course_results.sh`` makes them) and the Table I campaign (every row of
``data/paper_table1.csv`` with training seeds 0, 1 and 2 on the encoder recipe). A bad cell is
refused when it is defined, with one line naming the cell and the field.
"""

from __future__ import annotations

import csv
import fnmatch
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from uaf_mini.ablation.naming import canonical, parse
from uaf_mini.learn.presets import ActPreset, get_preset
from uaf_mini.scale import SCALES, TASKS, get_scale

ROOT = Path(__file__).resolve().parents[2]

#: How a policy is trained: ``end_to_end`` (the scale's ACT preset on the images), ``encoder`` (the
#: task's frozen encoder, ``uaf encoder``, and the preset on its cached maps), ``privileged`` (the
#: vision-free diagnostic) or ``expert`` (no training: the operator itself).
RECIPES = ("end_to_end", "encoder", "privileged", "expert")
SEED_SETS = ("evaluation", "selection")
CUBE_REGIONS = ("held_out",)  # besides the scale's own region (None)
#: Preset fields a cell may override (``steps`` has its own field).
OVERRIDABLE = tuple(n for n in ActPreset.__dataclass_fields__ if n != "steps")


class CellError(ValueError):
    """A cell definition that cannot be run (the message names the cell and the field)."""


@dataclass(frozen=True)
class Cell:
    """One experiment: a training (shared by cells with the same ``run``) and one evaluation.

    Attributes:
        name: Stable name; the output folder is ``<results root>/<task>/<name>``.
        task: ``sort_cans`` or ``cube_in_box``.
        policy: A policy name of the grammar (``A``, ``WA-P``, ...), ``expert`` or ``privileged``.
        trials: Evaluation trials.
        recipe: One of :data:`RECIPES` (``expert``/``privileged`` follow from the policy).
        seed: Training seed.
        demos: Demonstrations: training takes the first ``demos`` episodes of the master dataset
            (``uaf train --episodes``; ``None``: all of them).
        master: Episodes recorded in the master dataset (``None``: the scale's). Cells with the same
            ``master`` share one recording, so the ``demos`` of a data-scaling curve are nested
            subsets of it.
        dart: Standard deviation (rad) of the DART noise the master dataset is recorded with
            (``uaf record --dart-noise``; ``None``: none). Such a recording is a master dataset of
            its own.
        pressure_noise: Factor of the pressure sensors' noise the master dataset is recorded with
            (``uaf record --pressure-noise``; ``None``: the default model, 1); the evaluation uses
            the same. Such a recording is a master dataset of its own.
        fps: Control and recording rate (Hz) of the master dataset (``uaf record --fps``; ``None``: the
            scale's). Such a recording is a master dataset of its own; the policy is evaluated at
            the rate it was trained at.
        clearance: The operator's carry clearance (m) over the cans in the boxes in the master
            dataset (``uaf record --carry-clearance``; ``None``: its default, 0.04; ``sort_cans``
            only). Such a recording is a master dataset of its own.
        takeover: A DAgger round (``uaf dagger``, :mod:`uaf_mini.experiments.dagger`): the run whose
            final checkpoint begins the takes of the master dataset from episode
            ``takeover_from`` on, which the re-planning operator finishes (``None``: a recording
            of the operator alone). ``cube_in_box`` only; the run must be a cell's whose master
            dataset has ``takeover_from`` episodes, so that the ordinary takes before are its.
        takeover_from: The first episode a policy begins (with ``takeover``).
        steps: Training steps (``None``: the recipe's preset).
        checkpoint: Step of the checkpoint evaluated (``None``: the final one).
        overrides: Preset fields set otherwise, as ``(field, value)`` pairs.
        seed_set: ``evaluation`` (reported results) or ``selection`` (choosing a setting).
        ensemble: How the evaluation executes the chunks: ``None`` (the checkpoint's setting),
            ``"off"`` or a temporal-ensembling coefficient (``uaf eval --ensemble``).
        n_action_steps: Actions executed per query with ensembling off (``uaf eval
            --n-action-steps``; ``None``: the checkpoint's).
        latent: ACT's test-time latent: ``None`` (lerobot's ``z = 0``) or ``"sample"`` (drawn from
            the prior, ``uaf eval --latent sample``; vision policies only).
        blank: Cameras of the policy whose tokens the evaluation zeroes (``uaf eval
            --blank-cameras``; the hovering analysis's intervention; vision policies only).
        cube_region: ``None`` (the scale's region) or ``held_out``.
        policy_class: ``act`` (the paper's policy) or ``diffusion`` (lerobot's Diffusion Policy on the
            same inputs, ``uaf train --policy-class diffusion``; a vision policy, executed open loop:
            no ensembling coefficient, no latent, no blanked cameras).
        video: Whether the evaluation writes its two GIFs.
        shown: Whether its GIFs are published with it (the book shows them); the others stay in the
            work folder.
        scale: ``smoke``, ``course`` or ``paper``.
        run: Name of the training run (default: the cell's name); cells sharing a run must
            describe the same training.
    """

    name: str
    task: str
    policy: str
    trials: int
    recipe: str = "end_to_end"
    seed: int = 0
    demos: int | None = None
    master: int | None = None
    dart: float | None = None
    pressure_noise: float | None = None
    fps: int | None = None
    clearance: float | None = None
    takeover: str | None = None
    takeover_from: int | None = None
    steps: int | None = None
    checkpoint: int | None = None
    overrides: tuple[tuple[str, object], ...] = ()
    seed_set: str = "evaluation"
    ensemble: str | None = None
    n_action_steps: int | None = None
    latent: str | None = None
    blank: tuple[str, ...] = ()
    cube_region: str | None = None
    policy_class: str = "act"
    video: bool = True
    shown: bool = False
    scale: str = "course"
    run: str = ""
    groups: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> CellError:
            return CellError(f"cell {self.name!r}: {name}: {why}")

        if not isinstance(self.name, str) or not self.name or "/" in self.name or self.name.startswith("."):
            raise bad("name", "give a non-empty name without '/' that does not start with '.'")
        if self.task not in TASKS:
            raise bad("task", f"unknown task {self.task!r}; use one of {', '.join(TASKS)}")
        if self.scale not in SCALES:
            raise bad("scale", f"unknown scale {self.scale!r}; use one of {', '.join(SCALES)}")
        if self.policy in ("expert", "privileged"):
            object.__setattr__(self, "recipe", self.policy)
        else:
            try:
                object.__setattr__(self, "policy", canonical(self.policy))
            except ValueError as err:
                first = str(err).strip().splitlines()[0].rstrip(":; ")
                raise bad("policy", f"{first} (uaf train --help shows the policy-name grammar)") from None
            if self.recipe not in RECIPES[:2]:
                raise bad("recipe", f"unknown recipe {self.recipe!r}; use end_to_end or encoder")
        names = ("trials", "seed", "demos", "master", "fps", "steps", "checkpoint", "n_action_steps")
        for name in names + ("takeover_from",):
            v = getattr(self, name)
            if v is None and name != "trials" and name != "seed":
                continue
            if not isinstance(v, int) or isinstance(v, bool) or v < (0 if name == "seed" else 1):
                why = "a non-negative integer" if name == "seed" else "a positive integer"
                raise bad(name, f"{v!r} is not {why}")
        self._check_recording(bad)
        full = self.master_episodes
        if self.demos is not None and self.demos > full:
            raise bad("demos", f"{self.demos} exceeds the {full} episodes of the master dataset")
        if self.recipe == "expert" and (
            self.steps
            or self.checkpoint
            or self.overrides
            or self.demos
            or self.master
            or self.dart
            or self.fps
            or self.clearance
            or self.pressure_noise is not None
        ):
            raise bad(
                "policy",
                "the operator (expert) is not trained: give no steps, checkpoint, demos, master, dart, fps, "
                "clearance, pressure_noise or overrides",
            )
        self._check_execution(bad)
        if self.checkpoint is not None and self.checkpoint > self.train_steps:
            raise bad("checkpoint", f"step {self.checkpoint} is past the run's {self.train_steps} steps")
        self._check_overrides(bad)
        if self.seed_set not in SEED_SETS:
            raise bad("seed_set", f"unknown seed set {self.seed_set!r}; use one of {', '.join(SEED_SETS)}")
        self._check_policy_class(bad)
        if self.cube_region is not None and (
            self.task != "cube_in_box" or self.cube_region not in CUBE_REGIONS
        ):
            raise bad("cube_region", f"{self.cube_region!r}: only cube_in_box takes a region, held_out")
        if not self.run:
            object.__setattr__(self, "run", self.name)

    def _check_recording(self, bad) -> None:
        """The recording options ``dart``, ``pressure_noise``, ``clearance``: in range, or ``None``."""

        def number(v) -> bool:
            return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

        if self.dart is not None and not (number(self.dart) and self.dart > 0):
            raise bad("dart", f"{self.dart!r} is not a positive number of radians (None: no noise)")
        k = self.pressure_noise
        if k is not None and not (number(k) and k >= 0 and k != 1):
            raise bad("pressure_noise", f"{k!r} is not a factor >= 0 other than 1 (None: the default model)")
        m = self.clearance
        if m is not None and not (number(m) and 0 < m <= 0.2 and self.task == "sort_cans"):
            raise bad(
                "clearance", f"{m!r}: give metres in (0, 0.2], on sort_cans only (None: the operator's)"
            )
        if (self.takeover is None) != (self.takeover_from is None):
            raise bad("takeover", "give takeover (a run) and takeover_from (an episode) together")
        if self.takeover is not None:
            if not isinstance(self.takeover, str) or not self.takeover or self.task != "cube_in_box":
                raise bad("takeover", f"{self.takeover!r}: give a run's name, on cube_in_box only")
            if self.dart is not None or self.master is None or self.takeover_from >= self.master:
                raise bad("takeover_from", "needs a master above it and no DART noise")

    def _check_execution(self, bad) -> None:
        """How the evaluation executes the policy: ``ensemble``, ``n_action_steps``, ``latent``, ``blank``."""
        if self.ensemble is not None:
            from uaf_mini.learn.policy import ensemble_setting

            try:
                ensemble_setting(self.ensemble)
            except ValueError as err:
                raise bad("ensemble", str(err)) from None
            if self.n_action_steps is not None and str(self.ensemble).lower() != "off":
                raise bad("n_action_steps", "applies only with ensemble 'off'")
        if self.recipe == "expert" and (self.ensemble is not None or self.n_action_steps is not None):
            raise bad("ensemble", "the operator executes no chunks")
        if self.latent is not None and self.latent != "sample":
            raise bad("latent", f"{self.latent!r}: give 'sample' (None: lerobot's z = 0)")
        if self.latent is not None and self.recipe in ("expert", "privileged"):
            raise bad("latent", f"the {self.recipe} recipe has no ACT latent to sample")
        if not isinstance(self.blank, tuple) or not all(isinstance(c, str) for c in self.blank):
            raise bad("blank", f"{self.blank!r}: give a tuple of camera names")
        if self.blank:
            seen = () if self.recipe in ("expert", "privileged") else parse(self.policy).cameras
            odd = [c for c in self.blank if c not in seen]
            if odd:
                raise bad(
                    "blank",
                    f"{', '.join(map(str, odd))}: not a camera the policy sees ({', '.join(seen) or 'none'})",
                )

    def _check_policy_class(self, bad) -> None:
        """``policy_class``: a known class; a Diffusion Policy is a vision policy executed open loop."""
        from uaf_mini.learn.diffusion import POLICY_CLASSES

        if self.policy_class not in POLICY_CLASSES:
            raise bad("policy_class", f"{self.policy_class!r}: use one of {', '.join(POLICY_CLASSES)}")
        if self.policy_class == "act":
            return
        if self.recipe in ("expert", "privileged") or not parse(self.policy).cameras:
            raise bad("policy_class", "a Diffusion Policy needs a vision policy (a camera), trained here")
        if self.latent is not None or self.blank or str(self.ensemble or "off").lower() != "off":
            raise bad(
                "policy_class",
                "a Diffusion Policy executes open loop: give no latent, blank or ensembling coefficient",
            )

    def _check_overrides(self, bad) -> None:
        """Preset overrides: ``(field, value)`` pairs of preset fields that the recipe has."""
        for pair in self.overrides:
            if not (isinstance(pair, tuple) and len(pair) == 2 and pair[0] in OVERRIDABLE):
                raise bad("overrides", f"{pair!r} is not a (field, value) pair of a preset field")
        if self.recipe == "expert" and self.overrides:
            raise bad("overrides", "the expert recipe has no ACT preset to override")
        if self.recipe == "privileged":
            from uaf_mini.learn.privileged import NOT_APPLICABLE

            odd = [name for name, _ in self.overrides if name in NOT_APPLICABLE]
            if odd:
                raise bad(
                    "overrides", f"{', '.join(odd)}: not a setting of the privileged rung (it sees no image)"
                )

    # -- what the cell trains ---------------------------------------------------------------
    @property
    def master_episodes(self) -> int:
        """The episodes of the cell's master dataset (``master``, or the scale's)."""
        return self.master if self.master is not None else get_scale(self.scale).episodes[self.task]

    @property
    def trained(self) -> bool:
        """Whether the cell needs a training run (every recipe but the operator's)."""
        return self.recipe != "expert"

    @property
    def train_steps(self) -> int:
        """The steps of the cell's training run (its own, or the recipe's preset)."""
        if self.steps is not None:
            return self.steps
        if self.recipe in ("expert", "privileged"):
            return 0
        return get_preset(self.scale, cached_maps=self.recipe == "encoder").steps

    def training(self) -> tuple:
        """What decides the training run; cells sharing a ``run`` must agree on it."""
        return (
            self.task,
            self.scale,
            self.policy,
            self.recipe,
            self.seed,
            self.demos,
            self.master,
            self.dart,
            self.fps,
            self.clearance,
            self.pressure_noise,
            self.takeover,
            self.takeover_from,
            self.steps,
            self.overrides,
            self.policy_class,
        )

    def identity(self) -> tuple:
        """The experiment itself: every field but the names and groups (two cells must differ in it)."""
        skip = ("name", "run", "groups", "shown")
        return tuple(getattr(self, f.name) for f in fields(self) if f.name not in skip)

    # -- where it lives -----------------------------------------------------------------------
    def out(self, results: str | Path | None = None) -> Path:
        """The cell's published folder (default results root: ``data/<scale>_eval``)."""
        return (
            Path(results if results is not None else ROOT / "data" / f"{self.scale}_eval")
            / self.task
            / self.name
        )

    def dataset(self, work: Path) -> Path:
        """The master dataset: the scale's (``<task>``) or one of ``master`` episodes (``<task>@N``),
        recorded with DART noise ``dart`` (``..._dart<rad>``), at another rate ``fps`` (``..._fps<Hz>``),
        another carry clearance (``..._clear<m>``) or with another pressure noise (``..._pn<k>``)."""
        name = self.task if self.master is None else f"{self.task}@{self.master}"
        name += "" if self.dart is None else f"_dart{self.dart:g}"
        name += "" if self.fps is None else f"_fps{self.fps}"
        name += "" if self.clearance is None else f"_clear{self.clearance:g}"
        name += "" if self.takeover is None else f"_dagger-{self.takeover}"
        return work / (name if self.pressure_noise is None else f"{name}_pn{self.pressure_noise:g}")

    def encoder(self, work: Path) -> Path:
        """The task's encoder: one per master dataset, and one per ``demos`` (trained on those episodes
        only, so that a data-scaling point sees no more demonstrations through its encoder)."""
        name = self.dataset(work).name
        return work / "encoder" / (name if self.demos is None else f"{name}@{self.demos}demos")

    def published_suffix(self, what: str) -> str:
        """The suffix of the published record of the cell's ``dataset`` or ``encoder`` (``""``: none)."""
        folder = self.dataset(Path()) if what == "dataset" else self.encoder(Path())
        return folder.name[len(self.task) :]

    def run_dir(self, work: Path) -> Path:
        return work / "train" / self.task / self.run

    def eval_dir(self, work: Path) -> Path:
        return work / "eval" / self.task / self.name

    def checkpoint_dir(self, work: Path) -> Path:
        if self.checkpoint is None or self.checkpoint == self.train_steps:
            return self.run_dir(work) / "final"
        return self.run_dir(work) / "checkpoints" / f"{self.checkpoint:06d}"

    def takeover_checkpoint(self, work: Path) -> Path | None:
        """The final checkpoint of the run that begins the takes of a DAgger recording (``None``: none)."""
        return None if self.takeover is None else work / "train" / self.task / self.takeover / "final"

    # -- how it is made ---------------------------------------------------------------------
    def record_command(self, work: Path) -> list[str]:
        if self.takeover is not None:
            ck = self.takeover_checkpoint(work)
            return ["uaf", "dagger", "--task", self.task, "--checkpoint", str(ck)] + [
                "--root", str(self.dataset(work)), "--episodes", str(self.master),
                "--takeover-from", str(self.takeover_from), "--scale", self.scale, "--no-progress",
            ]  # fmt: skip
        cmd = ["uaf", "record", "--task", self.task, "--scale", self.scale, "--root", str(self.dataset(work))]
        cmd += [] if self.master is None else ["--episodes", str(self.master)]
        cmd += [] if self.dart is None else ["--dart-noise", f"{self.dart:g}"]
        cmd += [] if self.fps is None else ["--fps", str(self.fps)]
        cmd += [] if self.clearance is None else ["--carry-clearance", f"{self.clearance:g}"]
        return cmd + ([] if self.pressure_noise is None else ["--pressure-noise", f"{self.pressure_noise:g}"])

    def encoder_command(self, work: Path) -> list[str]:
        ds, enc = self.dataset(work), self.encoder(work)
        return [
            "uaf",
            "encoder",
            "--dataset",
            str(ds),
            "--out",
            str(enc),
            "--scale",
            self.scale,
            "--no-progress",
        ] + ([] if self.demos is None else ["--episodes", str(self.demos)])

    def train_command(self, work: Path) -> list[str]:
        cmd = ["uaf", "train", "--policy", self.policy, "--dataset", str(self.dataset(work))]
        cmd += ["--scale", self.scale]
        cmd += ["--seed", str(self.seed), "--out", str(self.run_dir(work)), "--no-progress"]
        if self.steps is not None:
            cmd += ["--steps", str(self.steps)]
        if self.demos is not None:
            cmd += ["--episodes", str(self.demos)]
        if self.recipe == "encoder":
            cmd += ["--encoder", str(self.encoder(work))]
        if self.policy_class != "act":
            cmd += ["--policy-class", self.policy_class]
        for name, value in self.overrides:
            cmd += ["--" + name.replace("_", "-"), str(value)]
        return cmd

    def eval_command(self, work: Path) -> list[str]:
        ck = "expert" if self.recipe == "expert" else str(self.checkpoint_dir(work))
        cmd = ["uaf", "eval", "--checkpoint", ck, "--task", self.task, "--scale", self.scale]
        cmd += ["--trials", str(self.trials), "--out", str(self.eval_dir(work)), "--no-progress"]
        if self.seed_set != "evaluation":
            cmd += ["--seed-set", self.seed_set]
        if self.ensemble is not None:
            cmd += ["--ensemble", str(self.ensemble)]
        if self.n_action_steps is not None:
            cmd += ["--n-action-steps", str(self.n_action_steps)]
        if self.latent is not None:
            cmd += ["--latent", self.latent]
        if self.blank:
            cmd += ["--blank-cameras", ",".join(self.blank)]
        if self.cube_region:
            cmd += ["--cube-region", self.cube_region]
        if not self.video:
            cmd.append("--no-video")
        return cmd

    def commands(self, work: str | Path | None = None) -> list[list[str]]:
        """Every ``uaf`` command that makes the cell from nothing, in order.

        Args:
            work: The work root of datasets and runs (default: ``runs/<scale>``).
        """
        work = Path(work) if work is not None else Path("runs") / self.scale
        cmds = []
        base = takeover_base(self)
        if base is not None:  # the run whose policy begins the takes comes first
            cmds += base.commands(work)[:-1]
        if self.trained:
            cmds.append(self.record_command(work))
            if self.recipe == "encoder":
                cmds.append(self.encoder_command(work))
            cmds.append(self.train_command(work))
        return cmds + [self.eval_command(work)]


def validate(cells: list[Cell]) -> list[Cell]:
    """Check a list of cells as a whole: unique names per task and agreeing shared runs.

    Raises:
        CellError: One line naming the cell and the field at fault.
    """
    seen: dict[tuple, Cell] = {}
    runs: dict[tuple, Cell] = {}
    for c in cells:
        if not isinstance(c, Cell):
            raise CellError(f"{c!r} is not a Cell")
        key = (c.scale, c.task, c.name)
        if key in seen:
            raise CellError(
                f"cell {c.name!r}: name: defined twice for {c.task} at {c.scale} scale; rename one"
            )
        seen[key] = c
        if c.trained:
            rk = (c.scale, c.task, c.run)
            other = runs.setdefault(rk, c)
            if other.training() != c.training():
                raise CellError(
                    f"cell {c.name!r}: run: shares run {c.run!r} with cell {other.name!r} but trains "
                    "differently; give it its own run name"
                )
    for c in cells:
        if c.takeover is not None:
            base = runs.get((c.scale, c.task, c.takeover))
            if base is None or base.master_episodes != c.takeover_from or base.takeover is not None:
                raise CellError(
                    f"cell {c.name!r}: takeover: {c.takeover!r} is not the run of a cell of {c.task} whose "
                    f"master dataset has {c.takeover_from} episodes of the operator alone"
                )
    same = {}
    for c in cells:
        twin = same.setdefault(c.identity(), c)
        if twin is not c:
            raise CellError(f"cell {c.name!r}: name: the same experiment as cell {twin.name!r}; keep one")
    return cells


# --- today's committed course results (scripts/course_results.sh) --------------------------------
def _course_cells() -> list[Cell]:
    g = ("course",)
    cube, cans = "cube_in_box", "sort_cans"
    k = get_preset("course", cached_maps=True).steps
    cells = [
        Cell("expert", cube, "expert", 50, groups=g),
        Cell("expert@held_out", cube, "expert", 50, cube_region="held_out", groups=g),
        Cell("privileged", cube, "privileged", 50, groups=g),
        Cell(
            "privileged@held_out", cube, "privileged", 50, cube_region="held_out", run="privileged", groups=g
        ),
    ]
    enc = dict(task=cube, policy="A", recipe="encoder", steps=10000, run="A_enc", groups=g)
    for step in (2000, 3000, 4000, 5000, 6000, 8000, 10000):
        cells.append(
            Cell(
                f"A_enc@{step}_selection",
                trials=20,
                checkpoint=step,
                seed_set="selection",
                video=False,
                **enc,
            )
        )
    cells += [
        Cell("A_enc", trials=50, checkpoint=k, **enc),
        Cell("A_enc@held_out", trials=50, checkpoint=k, cube_region="held_out", **enc),
        Cell("A_enc@2000", trials=20, checkpoint=2000, **enc),
        Cell("A_enc@5000", trials=20, checkpoint=5000, **enc),
        Cell("A_enc@10000", trials=50, **enc),
        Cell("WA-P_enc", cube, "WA-P", 50, recipe="encoder", groups=g),
    ]
    e2e = dict(task=cube, policy="A", run="A", groups=g)
    cells += [
        Cell("A", trials=50, **e2e),
        Cell("A@held_out", trials=50, cube_region="held_out", **e2e),
        Cell("A@1000", trials=20, checkpoint=1000, **e2e),
        Cell("A@2000", trials=20, checkpoint=2000, **e2e),
        Cell("WA-P", cube, "WA-P", 50, groups=g),
    ]
    nat = dict(task=cube, policy="A", overrides=(("image_downsample", 1),), run="A_native", groups=g)
    cells += [
        Cell("A_native", trials=50, **nat),
        Cell("A_native@1000", trials=20, checkpoint=1000, **nat),
        Cell("A_native@2000", trials=20, checkpoint=2000, **nat),
        Cell("expert", cans, "expert", 20, groups=g),
        Cell("A_enc", cans, "A", 20, recipe="encoder", groups=g),
        Cell("WA-P_enc", cans, "WA-P", 20, recipe="encoder", groups=g),
        Cell("A", cans, "A", 20, groups=g),
        Cell("WA-P", cans, "WA-P", 20, groups=g),
    ]
    return cells


#: Trials per Table I cell of the campaign.
TABLE_I_TRIALS = {"cube_in_box": 50, "sort_cans": 30}
TABLE_I_SEEDS = (0, 1, 2)


def table_i_rows(path: str | Path = ROOT / "data" / "paper_table1.csv") -> list[tuple[str, str]]:
    """The ``(task, policy)`` rows of the paper's Table I, in the file's order."""
    with open(path, newline="") as f:
        rows = csv.DictReader(line for line in f if not line.startswith("#"))
        return [(r["task"], r["policy"]) for r in rows]


def _table_i_cells(course: list[Cell]) -> list[Cell]:
    """Every Table I row x training seeds 0, 1, 2 on the encoder recipe, seed 0 first.

    A campaign cell that is the same experiment as a course cell (same training, same evaluation)
    is that cell, under the course name, so it is made once.
    """
    known = {c.identity(): c for c in course}
    cells = []
    for seed in TABLE_I_SEEDS:
        for task, policy in table_i_rows():
            c = Cell(
                f"T1_{policy}_s{seed}",
                task,
                policy,
                TABLE_I_TRIALS[task],
                recipe="encoder",
                seed=seed,
                groups=("table-i",),
            )
            twin = known.get(c.identity())
            cells.append(replace(twin, groups=twin.groups + ("table-i",)) if twin else c)
    return cells


# --- what limits imitation when perception is perfect (the privileged rung) -------------------
#: The cube master dataset of the ceiling diagnosis and the data-scaling curves: the paper's 242
#: demonstrations, recorded with the environment state (the cube's current pose).
CEILING_MASTER = 242
#: Demonstration counts of the privileged rung's data-scaling curve (nested: the first N episodes).
CEILING_DEMOS = (15, 30, 60, 120, 242)
#: The order they are made in: the largest and the smallest first.
CEILING_ORDER = (242, 15, 60, 120, 30)
#: Gradient steps per demonstration: the steps grow with the data (about 55 passes over it at
#: batch 32); every run's checkpoints also give the curve at fixed steps.
CEILING_STEPS_PER_DEMO = 50
CEILING_SEEDS = (0, 1)
#: Closed-loop execution of the largest run's chunks, besides its own (10 of 20 actions open loop).
CEILING_EXECUTIONS = {"exec1": ("off", 1), "exec5": ("off", 5), "exec20": ("off", 20), "ens": ("0.01", None)}


#: The levers tried on a smaller, cheaper base: 60 demonstrations of their own recording and its
#: steps (3 000) ...
LEVER_MASTER = 60
#: ... four times the steps on the same data (data against steps) ...
LEVER_STEPS = 12000
#: ... and a recording with DART noise of this standard deviation (rad) on the executed arm
#: targets: a noise that moves the hand by about a centimetre, so that some takes fail.
LEVER_DART = 0.02
LEVER_SEEDS = (0, 1)


def ceiling_steps(demos: int) -> int:
    """The training steps of a data-scaling point: :data:`CEILING_STEPS_PER_DEMO` per demonstration,
    rounded to the checkpoint interval of 500 (at least one interval)."""
    return max(500, 500 * round(CEILING_STEPS_PER_DEMO * demos / 500))


def _ceiling_cells() -> list[Cell]:
    """The privileged rung on the current cube pose: data scaling (steps in proportion), the steps of
    the largest run read at its checkpoints, and how its chunks are executed; all on the selection
    seeds, so that the recipe is chosen before the evaluation seeds are used."""
    g = ("ceiling",)
    base = dict(
        task="cube_in_box", policy="privileged", master=CEILING_MASTER, seed_set="selection", video=False
    )
    # the operator on the same seeds: the line the rung is measured against
    cells = [
        Cell("expert_selection", "cube_in_box", "expert", 50, seed_set="selection", video=False, groups=g)
    ]
    for seed in CEILING_SEEDS:
        for n in CEILING_ORDER:
            run = f"priv_n{n}_s{seed}"
            steps = ceiling_steps(n)
            demos = None if n == CEILING_MASTER else n
            cells.append(Cell(run, trials=50, seed=seed, demos=demos, steps=steps, run=run, groups=g, **base))
            if n == CEILING_MASTER:
                for k in (steps // 4, steps // 2):
                    cells.append(
                        Cell(
                            f"{run}@{k}",
                            trials=50,
                            seed=seed,
                            steps=steps,
                            checkpoint=k,
                            run=run,
                            groups=g,
                            **base,
                        )
                    )
                if seed == CEILING_SEEDS[0]:
                    for tag, (ens, n_act) in CEILING_EXECUTIONS.items():
                        cells.append(
                            Cell(
                                f"{run}_{tag}",
                                trials=50,
                                seed=seed,
                                steps=steps,
                                run=run,
                                groups=g,
                                ensemble=ens,
                                n_action_steps=n_act,
                                **base,
                            )
                        )
    return cells + _lever_cells()


#: The control rate of the rate lever (Hz; the course records at 10, the paper at 30).
LEVER_FPS = 20


def _faster(steps: int) -> dict:
    """The rate lever: a recording at :data:`LEVER_FPS`, with the chunk and its executed part covering
    the same seconds as the preset's and the steps in proportion to the frames."""
    course = get_scale("course")
    k = LEVER_FPS // course.fps
    p = course.privileged
    return {
        "steps": k * steps,
        "fps": LEVER_FPS,
        "overrides": (("chunk_size", k * p.chunk_size), ("n_action_steps", k * p.n_action_steps)),
    }


def _lever_cells() -> list[Cell]:
    """Levers on the privileged rung at :data:`LEVER_MASTER` demonstrations: its own recording and
    steps (``priv60``), four times the steps (``priv60_steps12000``), demonstrations with
    recoveries (``priv60_dart``, a recording with DART noise), actions relative to the state at
    each chunk's start (``priv60_relative``, ``--action-frame relative``) and a faster control rate
    (``priv60_fps20``, :func:`_faster`), each with training seeds 0 and 1."""
    base = dict(
        task="cube_in_box", policy="privileged", master=LEVER_MASTER, seed_set="selection", video=False
    )
    g = ("levers",)
    steps = ceiling_steps(LEVER_MASTER)
    cells = []
    for seed in LEVER_SEEDS:
        for tag, extra in (
            ("", {"steps": steps}),
            ("_dart", {"steps": steps, "dart": LEVER_DART}),
            (f"_steps{LEVER_STEPS}", {"steps": LEVER_STEPS}),
            ("_relative", {"steps": steps, "overrides": (("action_frame", "relative"),)}),
            (f"_fps{LEVER_FPS}", _faster(steps)),
        ):
            run = f"priv{LEVER_MASTER}{tag}_s{seed}"
            cells.append(Cell(run, trials=50, seed=seed, run=run, groups=g, **base, **extra))
    return cells


# --- data-scaling curves per sensor set (the paper's open question) ------------------------------
#: Demonstration counts of the curves, per task: nested subsets (the first N episodes) of one master
#: dataset of the largest count (the paper recorded 242 cube and 20 can demonstrations) ...
SCALING_DEMOS = {"cube_in_box": (15, 30, 60, 120, 242), "sort_cans": (5, 10, 20, 40)}
#: ... made in this order: the largest and the smallest first.
SCALING_ORDER = {"cube_in_box": (242, 15, 60, 120, 30), "sort_cans": (40, 5, 20, 10)}
#: The sensor sets of the curves, per task.
SCALING_POLICIES = {"cube_in_box": ("A", "WA-P"), "sort_cans": ("A", "WA-P", "A-P")}
SCALING_SEEDS = (0, 1)


def scaling_steps(task: str, demos: int) -> int:
    """The steps of a data-scaling point: the course preset on cached maps per course demonstration,
    times the demonstrations (so every point makes as many passes over its data as the course
    preset does over the course dataset), rounded to the checkpoint interval of 500."""
    per_demo = get_preset("course", cached_maps=True).steps / get_scale("course").episodes[task]
    return max(500, 500 * round(per_demo * demos / 500))


def _scaling_cells() -> list[Cell]:
    """Success against the number of demonstrations, one curve per sensor set and task, on the
    encoder recipe (each point with its own encoder, trained on its demonstrations only), seeds
    0 and 1, on the evaluation seeds with the Table I trial counts; seed 0 of every point first."""
    cells = []
    for seed in SCALING_SEEDS:
        for task, order in SCALING_ORDER.items():
            master = max(SCALING_DEMOS[task])
            for n in order:
                for policy in SCALING_POLICIES[task]:
                    cells.append(
                        Cell(
                            f"scale_{policy}_n{n}_s{seed}",
                            task,
                            policy,
                            TABLE_I_TRIALS[task],
                            recipe="encoder",
                            seed=seed,
                            master=master,
                            demos=None if n == master else n,
                            steps=scaling_steps(task, n),
                            video=False,
                            groups=("scaling",),
                        )
                    )
    return cells


# --- the pressure sensors' signal-to-noise ratio (F2's mechanism) -------------------------------
#: Factors of the pressure noise besides the default (1, the Table I cells): a recording per factor.
SNR_NOISE = (0.0, 2.0, 8.0)
#: The rows with pressure whose success is measured against the factor; their rows without
#: pressure (``A``, ``WA``) see no pressure reading, so the Table I cells serve every factor.
SNR_POLICIES = ("A-P", "WA-P")
SNR_SEEDS = (0, 1)


def _snr_cells() -> list[Cell]:
    """``A-P`` and ``WA-P`` on the cans with the pressure noise scaled by each of :data:`SNR_NOISE`,
    on the encoder recipe of the campaign, seeds 0 and 1, on the evaluation seeds with the Table I
    trials; the factor 1 and the rows without pressure are the campaign's cells."""
    cells = []
    for seed in SNR_SEEDS:
        for k in SNR_NOISE:
            for policy in SNR_POLICIES:
                cells.append(
                    Cell(
                        f"snr_{policy}_pn{k:g}_s{seed}",
                        "sort_cans",
                        policy,
                        TABLE_I_TRIALS["sort_cans"],
                        recipe="encoder",
                        seed=seed,
                        pressure_noise=k,
                        video=False,
                        groups=("snr",),
                    )
                )
    return cells


# --- what changes mode averaging on the cans (chapter *Mode averaging*) -------------------------
#: Training seeds of the mode-averaging interventions (the campaign's ``A`` runs of the cans).
MODES_SEEDS = (0, 1)
#: Chunk sizes trained besides the preset's (20) for the interventions.
MODES_CHUNKS = (10, 40)


def _modes_cells() -> list[Cell]:
    """Interventions on the campaign's ``A`` row of the cans, seeds 0 and 1, on the evaluation seeds
    with the Table I trials. On the campaign's own runs (``T1_A_s<seed>``, evaluated again): temporal
    ensembling off (each chunk executed open loop), and ensembling off with the CVAE latent drawn from
    the prior once per chunk instead of lerobot's ``z = 0``. Trained anew: chunk sizes 10 and 40
    (ensembling as the preset)."""
    cells = []
    for seed in MODES_SEEDS:
        run = dict(task="sort_cans", policy="A", recipe="encoder", seed=seed, run=f"T1_A_s{seed}")
        base = dict(trials=TABLE_I_TRIALS["sort_cans"], video=False, groups=("modes",))
        cells += [
            Cell(f"modes_A_ens_off_s{seed}", ensemble="off", **run, **base),
            Cell(f"modes_A_latent_s{seed}", ensemble="off", latent="sample", **run, **base),
        ]
        for chunk in MODES_CHUNKS:
            cells.append(
                Cell(
                    f"modes_A_chunk{chunk}_s{seed}",
                    "sort_cans",
                    "A",
                    recipe="encoder",
                    seed=seed,
                    overrides=(("chunk_size", chunk),),
                    **base,
                )
            )
    return cells


# --- the steps lever on the vision rung (chapter *What limits imitation*) ------------------------
#: Steps per run of the lever: four times the course preset's on cached maps, as on the privileged rung.
VISION_STEPS_FACTOR = 4
VISION_STEPS_SEEDS = (0, 1)


def _vision_steps_cells() -> list[Cell]:
    """``A`` on the cube with the frozen encoder, seeds 0 and 1, on the selection seeds: the campaign's
    own runs (``T1_A_s<seed>``, evaluated again there) against runs with four times the steps. The
    levers of the privileged rung established the steps; this measures them where the campaign's
    recipe is decided."""
    steps = VISION_STEPS_FACTOR * get_preset("course", cached_maps=True).steps
    base = dict(recipe="encoder", seed_set="selection", video=False, groups=("vision-steps",))
    cells = []
    for seed in VISION_STEPS_SEEDS:
        cells += [
            Cell(f"vsteps_A_s{seed}", "cube_in_box", "A", 50, seed=seed, run=f"T1_A_s{seed}", **base),
            Cell(f"vsteps_A_steps{steps}_s{seed}", "cube_in_box", "A", 50, seed=seed, steps=steps, **base),
        ]
    return cells


# --- what causes hovering on the cube (chapter *Hovering*) ---------------------------------------
#: The campaign's rows that put the static wide-angle camera beside the active ones, and that camera.
HOVER_ROWS = ("S_LWA-P", "S_LWA-PV_AT_A")
HOVER_BLANK = ("cam_left_high",)
HOVER_SEEDS = (0, 1)


def _hover_cells() -> list[Cell]:
    """The campaign's static-camera rows of the cube, seeds 0 and 1, evaluated again with the static
    camera's tokens zeroed at test time (``uaf eval --blank-cameras``): if the static view causes the
    stall, the hover rate falls without it."""
    return [
        Cell(
            f"hover_{policy}_blank_s{seed}",
            "cube_in_box",
            policy,
            TABLE_I_TRIALS["cube_in_box"],
            recipe="encoder",
            seed=seed,
            run=f"T1_{policy}_s{seed}",
            blank=HOVER_BLANK,
            video=False,
            groups=("hover",),
        )
        for seed in HOVER_SEEDS
        for policy in HOVER_ROWS
    ]


# --- the fourth guideline: demonstrations with clearance (chapter *Mode averaging*) ---------------
#: The operator's carry clearance (m) over the cans in the boxes in the clearance recording: half
#: again the default 0.04. Higher, the operator begins to miss cans: at 0.07, 2 of the first 8 course
#: takes of seed 0 left their last can in the row (``run_demonstration(env, episode_seed(0, k),
#: style=OperatorStyle(carry_clearance=0.07))``); at 0.06 none did.
CLEARANCE_M = 0.06
CLEARANCE_SEEDS = (0, 1)


def _clearance_cells() -> list[Cell]:
    """``A`` on the cans on the campaign's encoder recipe, trained on a master dataset recorded with
    the carry clearance :data:`CLEARANCE_M`, seeds 0 and 1, on the evaluation seeds with the Table I
    trials: its rim contacts and clearances against the campaign's ``A`` (the default clearance)."""
    return [
        Cell(
            f"clear_A_s{seed}",
            "sort_cans",
            "A",
            TABLE_I_TRIALS["sort_cans"],
            recipe="encoder",
            seed=seed,
            clearance=CLEARANCE_M,
            video=False,
            groups=("clearance",),
        )
        for seed in CLEARANCE_SEEDS
    ]


# --- a policy class that models several modes (chapter *Mode averaging*) -------------------------
DIFFUSION_SEEDS = (0, 1)


#: DAgger (a diagnostic of the privileged rung): the levers' base run begins the takes from its own
#: master's end on, and the re-planning operator finishes them, up to this many episodes in all ...
DAGGER_MASTER = 2 * LEVER_MASTER
#: ... trained with the steps of as many ordinary demonstrations, with these training seeds (one
#: round, from the policy of the base's first seed).
DAGGER_SEEDS = (0, 1)


def _dagger_cells() -> list[Cell]:
    """One DAgger round on the privileged rung: ``priv60_s0`` begins takes 60 to 119, the
    re-planning operator finishes them, and the rung is trained on all 120 episodes with the steps
    of 120 ordinary demonstrations (``priv_n120`` of the ceiling group, the comparison), on the
    selection seeds."""
    base = f"priv{LEVER_MASTER}_s{LEVER_SEEDS[0]}"
    return [
        Cell(
            f"priv{LEVER_MASTER}_dagger_s{seed}",
            "cube_in_box",
            "privileged",
            50,
            seed=seed,
            master=DAGGER_MASTER,
            takeover=base,
            takeover_from=LEVER_MASTER,
            steps=ceiling_steps(DAGGER_MASTER),
            seed_set="selection",
            video=False,
            groups=("dagger",),
        )
        for seed in DAGGER_SEEDS
    ]


def _diffusion_cells() -> list[Cell]:
    """lerobot's Diffusion Policy on the campaign's ``A`` inputs of the cans (the frozen encoder's cached
    maps, the same training loop), seeds 0 and 1, on the evaluation seeds with the Table I trials: the
    paper's first limitation, a policy class that can model both transport modes."""
    return [
        Cell(
            f"dp_A_s{seed}",
            "sort_cans",
            "A",
            TABLE_I_TRIALS["sort_cans"],
            recipe="encoder",
            seed=seed,
            policy_class="diffusion",
            video=False,
            groups=("diffusion",),
        )
        for seed in DIFFUSION_SEEDS
    ]


#: The course evaluations whose GIFs the book's chapter *Course-scale results* shows (and so are published).
SHOWN = ("A", "WA-P", "expert", "A_native", "privileged", "A_enc")


def _build() -> list[Cell]:
    course = [replace(c, shown=c.name in SHOWN) for c in _course_cells()]
    campaign = _table_i_cells(course)
    shared = {c.name for c in campaign} & {c.name for c in course}
    merged = [next((t for t in campaign if t.name == c.name and t.task == c.task), c) for c in course]
    extra = (
        _ceiling_cells()
        + _scaling_cells()
        + _snr_cells()
        + _modes_cells()
        + _hover_cells()
        + _vision_steps_cells()
        + _clearance_cells()
        + _diffusion_cells()
        + _dagger_cells()
    )
    return validate(merged + [c for c in campaign if c.name not in shared] + extra)


#: The single list of experiments.
CELLS: list[Cell] = _build()


def takeover_base(cell: Cell, cells: list[Cell] | None = None) -> Cell | None:
    """The cell whose run begins the takes of ``cell``'s DAgger recording (``None``: it has none)."""
    if cell.takeover is None:
        return None
    pool = CELLS if cells is None else cells
    return next(
        (c for c in pool if c.trained and (c.scale, c.task, c.run) == (cell.scale, cell.task, cell.takeover)),
        None,
    )


def select(
    cells: list[Cell] | None = None,
    patterns: list[str] | None = None,
    task: str | None = None,
    scale: str | None = None,
    seeds: list[int] | None = None,
) -> list[Cell]:
    """The cells matching every given filter.

    Args:
        cells: The cells to choose from (default: :data:`CELLS`).
        patterns: Globs matched against ``<task>/<name>``, the name alone, or a group
            (``course``, ``table-i``); a cell matching any of them is kept.
        task: Keep only this task's cells.
        scale: Keep only the cells of this scale.
        seeds: Keep only cells with one of these training seeds.

    Raises:
        ValueError: A pattern or task that matches nothing, with what there is.
    """
    cells = list(CELLS if cells is None else cells)
    if task is not None and task not in TASKS:
        raise ValueError(f"unknown task {task!r}; use one of {', '.join(TASKS)}")
    if scale is not None and scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; use one of {', '.join(SCALES)}")
    out = []
    for c in cells:
        if task and c.task != task or scale and c.scale != scale or seeds is not None and c.seed not in seeds:
            continue
        if patterns and not any(
            fnmatch.fnmatchcase(f"{c.task}/{c.name}", p) or fnmatch.fnmatchcase(c.name, p) or p in c.groups
            for p in patterns
        ):
            continue
        out.append(c)
    for p in patterns or []:
        if not any(
            fnmatch.fnmatchcase(f"{c.task}/{c.name}", p) or fnmatch.fnmatchcase(c.name, p) or p in c.groups
            for c in cells
        ):
            raise ValueError(f"--cells {p!r} matches no cell; uaf sweep --dry-run lists them")
    return out


__all__ = ["CELLS", "Cell", "CellError", "RECIPES", "select", "table_i_rows", "takeover_base", "validate"]
