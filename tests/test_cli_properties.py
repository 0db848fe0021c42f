"""Property-based tests of the ``uaf`` command line: a bad argument fails fast, in one line, changing nothing.

For every command, hypothesis draws argument vectors holding one bad value of one kind
(a misspelled policy name, an unknown task or scale, a count of zero, a negative seed, a file
where a folder is wanted, a folder that is not a dataset or a checkpoint, flags that conflict,
a damaged file...) among valid arguments given in any order. The property:

* :func:`uaf_mini.cli.main` returns status 2 (also for what argparse refuses);
* stderr holds exactly one error line, ``uaf <command>: error: ...`` (after argparse's usage
  lines for an error of the parser), naming what is wrong in the project's words (not a bare
  ``[Errno 20]``), and no traceback; every ``--flag`` that a command's own error line mentions
  exists;
* nothing that existed before changed, and no file appeared;
* no heavy work started: recording, loading frames, building a model, training and evaluating
  are replaced by stand-ins that raise :class:`HeavyWork`, which :func:`main` does not catch.

The files compared are those of a small world built once per module: a master-layout dataset
(:func:`uaf_mini.dataset.synthetic.make_synthetic_master_dataset`, with the metadata ``uaf record``
writes beside lerobot's files), an ``A`` run trained for two steps on it, an earlier evaluation
and handout, a damaged encoder folder, an empty folder, a file and a folder of notes. Files up
to 2 MB are compared by their SHA-256; the larger weights by size, modification time and inode
(any write or replacement changes one of them).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import itertools
import json
import math
import os
import re
import shutil
import string
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uaf_mini import cli
from uaf_mini.ablation import naming
from uaf_mini.learn.presets import ActPreset
from uaf_mini.scale import SCALES, TASKS

SMOKE = SCALES["smoke"]
#: The training of the module's run; ``uaf train --resume`` must be given the same flags.
TINY = {"batch_size": 2, "log_every": 1, "val_every": 2, "val_batches": 1, "checkpoint_every": 2}
TINY_FLAGS = [t for k, v in TINY.items() for t in ("--" + k.replace("_", "-"), str(v))]
COMMANDS = ("record", "train", "encoder", "eval", "check", "handout")
SETTINGS = settings(
    max_examples=6, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)


class HeavyWork(BaseException):
    """Raised by the stand-ins of recording, training and evaluating: a bad argument got that far."""


# ------------------------------------------------------------------ the world
@dataclass
class World:
    """The folders and files the commands are pointed at (see the module docstring)."""

    base: Path
    dataset: Path
    plain: Path  # a dataset without the metadata of uaf record
    run: Path
    ckpt: Path
    empty: Path
    afile: Path
    notes: Path
    old_eval: Path
    old_handout: Path
    bad_encoder: Path
    bad_info: Path  # a dataset whose meta/info.json is cut short
    counter: itertools.count = field(default_factory=itertools.count)

    def fresh(self) -> Path:
        """A path that does not exist yet."""
        return self.base / "fresh" / f"out{next(self.counter)}"

    def not_folders(self) -> list[Path]:
        """Paths where a folder of some kind is wanted but none of that kind is."""
        return [self.base / "missing", self.afile, self.empty, self.notes, self.afile / "below"]


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> World:
    from uaf_mini.dataset.metadata import EPISODE_META_FILE, RECORDING_FILE, episode_seed
    from uaf_mini.dataset.synthetic import make_synthetic_master_dataset
    from uaf_mini.learn import train

    base = tmp_path_factory.mktemp("cli")
    h, w = SMOKE.image_size
    plain = make_synthetic_master_dataset(
        base / "plain", n_episodes=2, frames_per_episode=8, image_size=(h, w), fps=SMOKE.fps, seed=3
    )
    dataset = base / "dataset"
    shutil.copytree(plain, dataset)
    recording = {
        "task": "cube_in_box",
        "seed": 0,
        "image_size": [h, w],
        "fps": SMOKE.fps,
        "use_videos": False,
        "keep_failed": False,
        "scale": "smoke",
    }
    (dataset / RECORDING_FILE).write_text(json.dumps(recording))
    episodes = [
        {
            "episode_index": i,
            "seed": episode_seed(0, i),
            "task": "cube_in_box",
            "object_positions": [[0.3, 0.1 * i - 0.05, 0.8]],
            "cube_yaw": 0.1 * i,
            "expert_success": 1.0,
        }
        for i in range(2)
    ]
    (dataset / EPISODE_META_FILE).write_text("".join(json.dumps(e) + "\n" for e in episodes))
    run = base / "run"
    res = train.train_policy(
        "A", dataset, run, scale="smoke", steps=2, overrides=TINY, threads=1, progress=False, verbose=False
    )
    (base / "empty").mkdir()
    (base / "afile").write_text("not a folder\n")
    (base / "notes").mkdir()
    (base / "notes" / "thesis.tex").write_text("\\section{Results}\n")
    old_eval = base / "old_eval"
    old_eval.mkdir()
    (old_eval / "eval.json").write_text(json.dumps({"policy": "WA", "task": "cube_in_box"}))
    (old_eval / "trials.jsonl").write_text(json.dumps({"index": 0, "seed": 900_000_000}) + "\n")
    old_handout = base / "old_handout"
    (old_handout / "student").mkdir(parents=True)
    (old_handout / "handout.json").write_text(json.dumps({"chapters": ["intro"]}))
    (old_handout / "student" / "intro.ipynb").write_text(json.dumps({"cells": []}))
    bad_encoder = base / "bad_encoder"
    bad_encoder.mkdir()
    (bad_encoder / "encoder.json").write_text('{"identity": {"dataset": ')
    (bad_encoder / "backbone.safetensors").write_bytes(b"\0" * 64)
    bad_info = base / "bad_info"
    shutil.copytree(plain, bad_info)
    info = bad_info / "meta" / "info.json"
    info.write_text(info.read_text()[:40])
    return World(
        base=base,
        dataset=dataset,
        plain=plain,
        run=run,
        ckpt=res.final_dir,
        empty=base / "empty",
        afile=base / "afile",
        notes=base / "notes",
        old_eval=old_eval,
        old_handout=old_handout,
        bad_encoder=bad_encoder,
        bad_info=bad_info,
    )


def _snapshot(root: Path) -> dict[str, tuple]:
    out = {}
    for p in sorted(root.rglob("*")):
        if not p.is_file():
            continue
        s = p.stat()
        if s.st_size <= 2_000_000:
            out[p.relative_to(root).as_posix()] = ("sha256", hashlib.sha256(p.read_bytes()).hexdigest())
        else:
            out[p.relative_to(root).as_posix()] = ("stat", s.st_size, s.st_mtime_ns, s.st_ino)
    return out


@contextlib.contextmanager
def _no_heavy_work():
    """Replace every step that records, loads frames, builds a model, trains or evaluates."""
    from uaf_mini.course import handout
    from uaf_mini.evaluation import evaluate
    from uaf_mini.learn import encoder, loader, privileged, train
    from uaf_mini.recording import record
    from uaf_mini.teleop import operator

    def stop(what: str):
        def stand_in(*args, **kwargs):
            raise HeavyWork(what)

        return stand_in

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(operator, "run_demonstration", stop("recording"))
        mp.setattr(record, "open_master_dataset", stop("writing a dataset"))
        mp.setattr(train, "MaskedDataset", stop("loading the frames"))
        mp.setattr(loader, "MaskedDataset", stop("loading the frames"))
        mp.setattr(train, "_build", stop("building a model"))
        mp.setattr(privileged, "train_privileged", stop("training"))
        mp.setattr(encoder, "PretextNet", stop("building the encoder"))
        mp.setattr(encoder, "build_feature_cache", stop("caching features"))
        mp.setattr(evaluate, "_run_trials", stop("running trials"))
        mp.setattr(handout, "build_bundle", stop("building the bundle"))
        mp.setattr(handout, "assign", stop("assigning notebooks"))
        yield


def run_uaf(argv: list[str]) -> tuple[int, str, str]:
    """``(status, stdout, stderr)`` of ``uaf <argv>``."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = cli.main(argv)
    return status, out.getvalue(), err.getvalue()


_OPTIONS: dict[str, set[str]] = {}


def options_of(command: str) -> set[str]:
    """The option strings of ``uaf <command>`` (and the top-level ones)."""
    if not _OPTIONS:
        parser = cli.build_parser()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        top = set(parser._option_string_actions)
        for name, p in sub.choices.items():
            _OPTIONS[name] = set(p._option_string_actions) | top
    return _OPTIONS[command]


_MENTION = re.compile(r"\buaf (" + "|".join(COMMANDS) + r")\b|(?<![\w-])(--[a-z][a-z0-9-]*)")


def assert_flags_exist(command: str, line: str) -> None:
    """Every ``--flag`` in ``line`` is an option of the command it is mentioned for."""
    context = command
    for m in _MENTION.finditer(line):
        if m.group(1):
            context = m.group(1)
        else:
            assert m.group(2) in options_of(context), (
                f"{line!r} mentions {m.group(2)}, not a flag of {context}"
            )


def assert_refused(world: World, command: str, argv: list[str], hint: str) -> str:
    """Run ``uaf argv`` and check the property of the module docstring; returns the error line."""
    before = _snapshot(world.base)
    try:
        with _no_heavy_work():
            status, out, err = run_uaf(argv)
    except HeavyWork as work:
        pytest.fail(f"uaf {' '.join(argv)} started {work} before refusing the argument")
    after = _snapshot(world.base)
    changed = sorted(k for k in before if after.get(k) != before[k])
    added = sorted(set(after) - set(before))
    assert not changed and not added, f"uaf {' '.join(argv)} changed {changed} and wrote {added}"
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err + out, err + out
    prefix = f"uaf {command}: error: "
    assert status == 2, f"status {status} for {argv}: {err}"
    if lines and lines[0].startswith("usage: uaf"):  # argparse: usage lines, then one error line
        assert [line for line in lines if ": error: " in line] == [lines[-1]], err
        line = lines[-1]
    else:
        assert len(lines) == 1, f"{len(lines)} lines for {argv}:\n{err}"
        line = lines[0]
        assert_flags_exist(command, line[len(prefix) :])
    assert line.startswith(prefix), line
    assert "(this is a bug;" not in line, line  # main's last resort for a fault of uaf itself
    assert "[Errno" not in line, line  # the operating system's words say neither which flag nor what to do
    assert re.search(hint, line), f"the error line does not name {hint!r}: {line}"
    return line


# ---------------------------------------------------------------- values
_PRINTABLE = st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp"))


def _is_int(text: str) -> bool:
    try:
        int(text)
    except ValueError:
        return False
    return True


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


NOT_AN_INT = st.text(alphabet=string.ascii_letters + ".,+_ ", min_size=1, max_size=6).filter(
    lambda t: not _is_int(t)
)
BAD_COUNT = st.one_of(st.integers(-(10**6), 0).map(str), NOT_AN_INT, st.sampled_from(["1.5", "1e3", "0x10"]))
BAD_SEED = st.one_of(st.integers(-(10**6), -1).map(str), NOT_AN_INT)


def bad_float(low: float, high: float = math.inf, low_open: bool = False):
    """Strings that are no number in ``[low, high)`` (``(low, high)`` if ``low_open``)."""

    def inside(x: float) -> bool:
        return math.isfinite(x) and (x > low if low_open else x >= low) and x < high

    numbers = st.floats(allow_nan=True, allow_infinity=True).filter(lambda x: not inside(x)).map(repr)
    words = st.text(alphabet=string.ascii_letters + ".,", min_size=1, max_size=6).filter(
        lambda t: not _is_float(t) or not inside(float(t))
    )
    return st.one_of(numbers, words, st.sampled_from(["nan", "inf", "-inf"]))


def _policy_is_bad(text: str) -> bool:
    """Whether ``uaf train --policy text`` must be refused (by the grammar of uaf_mini.ablation.naming)."""
    t = text.strip()
    if t == "privileged" or t.lower() in ("table-i", "table1", "all"):
        return False
    names = [n.strip() for n in text.split(",") if n.strip()]
    try:
        canonical = [naming.canonical(n) for n in names]
    except ValueError:
        return True
    return not names or len(set(canonical)) != len(canonical)


BAD_POLICY = st.one_of(
    st.text(alphabet="SWAPVTR_-LHx, ", max_size=9),
    st.sampled_from(["WA-X", "AS", "A--P", "R-", "P", "W_Q", "A-PP", "table-ii", "Privileged", "A,A"]),
    st.sampled_from(["WA-P,R-WA-P", "a", "S_LWA-PV_AT_A_", " , ", "SWA-TV", "A-P_A", "privileged,A"]),
).filter(_policy_is_bad)
BAD_SCALE = st.text(alphabet=_PRINTABLE, max_size=8).filter(lambda t: t.strip().lower() not in SCALES)
BAD_TASK = st.text(alphabet=_PRINTABLE, max_size=12).filter(lambda t: t not in TASKS)
MISSPELLED = st.sampled_from(
    ["--epsiodes", "--sead", "--task-name", "--frames", "--polcy", "--outdir", "--gpu"]
)
BAD_DEVICES = ["tpu", "gpu", "cuda:99", "cpu:x", "metal", "cuda:-1"] + (
    [] if torch.cuda.is_available() else ["cuda"]
)


@dataclass(frozen=True)
class Bad:
    """One bad argument: the flags to set (``None`` removes one, ``[]`` is a switch), what the error names."""

    flags: dict
    hint: str


def argv_of(command: str, base: dict, bad: Bad, order: list[int]) -> list[str]:
    """``[command, flags...]``: ``base`` updated by ``bad``, the flags in the drawn order."""
    items = [(k, v) for k, v in {**base, **bad.flags}.items() if v is not None]
    assert sorted(order) == list(range(len(items)))
    argv = [command]
    for i in order:
        argv += [items[i][0], *items[i][1]]
    return argv


def _draw_argv(data, command: str, base: dict, bad: Bad) -> list[str]:
    n = sum(v is not None for v in {**base, **bad.flags}.values())
    order = data.draw(st.permutations(range(n)), label="flag order")
    return argv_of(command, base, bad, order)


def _kinds(cases) -> list[str]:
    """The kinds of bad argument a ``*_cases`` function draws (for ``parametrize``)."""
    p = Path("/nowhere")
    dummy = World(**{f: p for f in World.__dataclass_fields__ if f != "counter"})
    return list(cases(dummy))


def _path(p: Path) -> str:
    return re.escape(str(p))


def _paths(ps) -> st.SearchStrategy:
    return st.sampled_from([str(p) for p in ps])


# ---------------------------------------------------------------- uaf record
def record_cases(w: World) -> dict[str, st.SearchStrategy]:
    resume = {"--root": [str(w.dataset)], "--resume": []}
    return {
        "task": BAD_TASK.map(lambda t: Bad({"--task": [t]}, "--task")),
        "scale": BAD_SCALE.map(lambda t: Bad({"--scale": [t]}, "scale")),
        "episodes": BAD_COUNT.map(lambda t: Bad({"--episodes": [t]}, "--episodes")),
        "seed": BAD_SEED.map(lambda t: Bad({"--seed": [t]}, "--seed")),
        "fps": BAD_COUNT.map(lambda t: Bad({"--fps": [t]}, "--fps")),
        "image_size_count": st.tuples(BAD_COUNT, st.integers(8, 64).map(str)).map(
            lambda hw: Bad({"--image-size": list(hw)}, "--image-size")
        ),
        "image_size_range": st.one_of(st.integers(1, 7), st.integers(1081, 10**5)).map(
            lambda h: Bad({"--image-size": [str(h), "32"]}, "image_size")
        ),
        "root_not_a_folder": _paths([w.afile, w.afile / "below"]).map(
            lambda p: Bad({"--root": [p]}, re.escape(p))
        ),
        "root_not_empty": _paths([w.notes, w.run, w.dataset]).map(
            lambda p: Bad({"--root": [p]}, re.escape(p))
        ),
        "resume_no_dataset": _paths([w.base / "missing", w.empty, w.notes, w.run]).map(
            lambda p: Bad({"--root": [p], "--resume": []}, re.escape(p))
        ),
        "resume_other_settings": st.sampled_from(
            [
                ["--task", "sort_cans"],
                ["--seed", "5"],
                ["--fps", "20"],
                ["--image-size", "24", "32"],
                ["--video"],
            ]
        ).map(lambda f: Bad({**resume, f[0]: f[1:]}, "cannot resume")),
        "resume_fewer_episodes": st.just(Bad({**resume, "--episodes": ["1"]}, "already holds 2 episodes")),
        "misspelled_flag": MISSPELLED.filter(lambda f: f not in options_of("record")).map(
            lambda f: Bad({f: ["3"]}, "unrecognized arguments")
        ),
    }


@pytest.mark.parametrize("kind", _kinds(record_cases))
@SETTINGS
@given(data=st.data())
def test_record_refuses_bad_arguments(world, kind, data):
    bad = data.draw(record_cases(world)[kind], label=kind)
    base = {"--task": ["cube_in_box"], "--root": [str(world.fresh())], "--scale": ["smoke"]}
    assert_refused(world, "record", _draw_argv(data, "record", base, bad), bad.hint)


# ----------------------------------------------------------------- uaf train
_INT_FIELDS = sorted(
    n
    for n, f in ActPreset.__dataclass_fields__.items()
    if str(f.type) == "int" and n not in ("steps", "val_batches")
)
_FLOAT_RANGES = {
    "optimizer_lr": (0.0, math.inf, True),
    "optimizer_lr_backbone": (0.0, math.inf, False),
    "optimizer_weight_decay": (0.0, math.inf, False),
    "kl_weight": (0.0, math.inf, False),
    "dropout": (0.0, 1.0, False),
    "grad_clip": (0.0, math.inf, True),
    "val_fraction": (0.0, 1.0, False),
}


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def train_cases(w: World) -> dict[str, st.SearchStrategy]:
    resume = {
        "--out": [str(w.run)],
        "--resume": [],
        **{TINY_FLAGS[i]: [TINY_FLAGS[i + 1]] for i in range(0, 10, 2)},
    }
    floats = st.sampled_from(sorted(_FLOAT_RANGES)).flatmap(
        lambda n: bad_float(*_FLOAT_RANGES[n]).map(lambda v: Bad({_flag(n): [v]}, _flag(n)))
    )
    return {
        "policy": BAD_POLICY.map(lambda t: Bad({"--policy": [t]}, "policy")),
        "dataset_not_a_dataset": _paths(w.not_folders() + [w.run]).map(
            lambda p: Bad({"--dataset": [p]}, re.escape(p))
        ),
        "dataset_damaged": st.just(
            Bad({"--dataset": [str(w.bad_info)]}, _path(w.bad_info / "meta" / "info.json"))
        ),
        "out_not_a_folder": _paths([w.afile, w.afile / "below"]).map(
            lambda p: Bad({"--out": [p]}, re.escape(p))
        ),
        "out_not_empty": _paths([w.notes, w.run, w.old_eval]).map(
            lambda p: Bad({"--out": [p]}, re.escape(p))
        ),
        "resume_not_a_run": _paths([w.notes, w.old_eval, w.dataset]).map(
            lambda p: Bad({"--out": [p], "--resume": []}, re.escape(p))
        ),
        "resume_other_settings": st.sampled_from(
            [
                ["--seed", "3"],
                ["--policy", "WA"],
                ["--chunk-size", "4", "--n-action-steps", "4"],
                ["--optimizer-lr", "0.5"],
            ]
        ).map(lambda f: Bad({**resume, **{f[i]: [f[i + 1]] for i in range(0, len(f), 2)}}, "cannot resume")),
        "resume_fewer_steps": st.just(Bad({**resume, "--steps": ["1"]}, "--steps")),
        "steps": BAD_COUNT.map(lambda t: Bad({"--steps": [t]}, "--steps")),
        "threads": BAD_COUNT.map(lambda t: Bad({"--threads": [t]}, "--threads")),
        "seed": BAD_SEED.map(lambda t: Bad({"--seed": [t]}, "--seed")),
        "preset_count": st.tuples(st.sampled_from(_INT_FIELDS), BAD_COUNT).map(
            lambda nv: Bad({_flag(nv[0]): [nv[1]]}, _flag(nv[0]))
        ),
        "val_batches": BAD_SEED.map(lambda t: Bad({"--val-batches": [t]}, "--val-batches")),
        "preset_number": floats,
        "ensemble_coefficient": bad_float(0.0)
        .filter(lambda t: t.lower() not in ("off", "none"))
        .map(lambda t: Bad({"--temporal-ensemble-coeff": [t]}, "--temporal-ensemble-coeff")),
        "backbone_norm": BAD_TASK.filter(lambda t: t not in ("batchnorm", "frozen")).map(
            lambda t: Bad({"--backbone-norm": [t]}, "--backbone-norm")
        ),
        "pretrained_backbone": st.sampled_from(["maybe", "2", "", "yes please", "T"]).map(
            lambda t: Bad({"--pretrained-backbone": [t]}, "--pretrained-backbone")
        ),
        "chunk_conflict": st.integers(1, 8).flatmap(
            lambda c: st.integers(c + 1, 20).map(
                lambda n: Bad({"--chunk-size": [str(c)], "--n-action-steps": [str(n)]}, "n_action_steps")
            )
        ),
        "heads_conflict": st.sampled_from([(30, 4), (10, 3), (33, 2)]).map(
            lambda dh: Bad({"--dim-model": [str(dh[0])], "--n-heads": [str(dh[1])]}, "dim_model")
        ),
        "ensemble_conflict": st.floats(0.0, 1.0).map(
            lambda k: Bad({"--temporal-ensemble-coeff": [repr(k)]}, "temporal ensembling")
        ),
        "batch_too_big": st.integers(9, 10**4).map(lambda b: Bad({"--batch-size": [str(b)]}, "--batch-size")),
        "scale": BAD_SCALE.map(lambda t: Bad({"--scale": [t]}, "scale")),
        "device": st.sampled_from(BAD_DEVICES).map(lambda d: Bad({"--device": [d]}, "--device")),
        "encoder_not_an_encoder": _paths(w.not_folders() + [w.run]).map(
            lambda p: Bad({"--encoder": [p]}, re.escape(p))
        ),
        "encoder_damaged": st.just(
            Bad({"--encoder": [str(w.bad_encoder)]}, _path(w.bad_encoder / "encoder.json"))
        ),
        "privileged_flags": st.sampled_from(
            [
                ["--encoder", str(w.bad_encoder)],
                ["--image-downsample", "2"],
                ["--backbone-norm", "frozen"],
                ["--val-batches", "2"],
                ["--optimizer-lr-backbone", "0.1"],
                ["--pretrained-backbone", "true"],
            ]
        ).map(lambda f: Bad({"--policy": ["privileged"], f[0]: f[1:]}, re.escape(f[0]))),
        "privileged_resume_not_a_run": _paths([w.notes, w.dataset]).map(
            lambda p: Bad({"--policy": ["privileged"], "--resume": [], "--out": [p]}, re.escape(p))
        ),
        "privileged_bad_value": st.sampled_from(
            [["--batch-size", "0"], ["--threads", "-1"], ["--device", "tpu"], ["--scale", "huge"]]
        ).map(lambda f: Bad({"--policy": ["privileged"], f[0]: f[1:]}, "batch-size|threads|device|scale")),
        "privileged_dataset": _paths(w.not_folders() + [w.plain]).map(
            lambda p: Bad({"--policy": ["privileged"], "--dataset": [p]}, re.escape(p))
        ),
        "privileged_out": _paths([w.afile, w.notes, w.run]).map(
            lambda p: Bad({"--policy": ["privileged"], "--out": [p]}, re.escape(p))
        ),
        "misspelled_flag": MISSPELLED.filter(lambda f: f not in options_of("train")).map(
            lambda f: Bad({f: ["3"]}, "unrecognized arguments")
        ),
    }


@pytest.mark.parametrize("kind", _kinds(train_cases))
@SETTINGS
@given(data=st.data())
def test_train_refuses_bad_arguments(world, kind, data):
    bad = data.draw(train_cases(world)[kind], label=kind)
    base = {"--policy": ["A"], "--dataset": [str(world.dataset)], "--out": [str(world.fresh())]}
    if not bad.flags.get("--policy") == ["privileged"]:
        base["--scale"] = ["smoke"]
    base["--no-progress"] = []
    assert_refused(world, "train", _draw_argv(data, "train", base, bad), bad.hint)


# --------------------------------------------------------------- uaf encoder
def encoder_cases(w: World) -> dict[str, st.SearchStrategy]:
    return {
        "dataset_not_a_dataset": _paths(w.not_folders() + [w.run]).map(
            lambda p: Bad({"--dataset": [p]}, re.escape(p))
        ),
        "dataset_without_episode_log": st.just(Bad({"--dataset": [str(w.plain)]}, "uaf_episodes.jsonl")),
        "out_not_a_folder": _paths([w.afile, w.afile / "below"]).map(
            lambda p: Bad({"--out": [p]}, re.escape(p))
        ),
        "out_not_an_encoder": st.tuples(_paths([w.notes, w.run, w.old_eval]), st.booleans()).map(
            lambda pr: Bad({"--out": [pr[0]], "--resume": [] if pr[1] else None}, re.escape(pr[0]))
        ),
        "out_damaged": st.just(Bad({"--out": [str(w.bad_encoder)]}, _path(w.bad_encoder / "encoder.json"))),
        "steps": BAD_COUNT.map(lambda t: Bad({"--steps": [t]}, "--steps")),
        "batch_size": st.one_of(BAD_COUNT, st.just("1")).map(
            lambda t: Bad({"--batch-size": [t]}, "--batch-size")
        ),
        "seed": BAD_SEED.map(lambda t: Bad({"--seed": [t]}, "--seed")),
        "scale": BAD_SCALE.map(lambda t: Bad({"--scale": [t]}, "scale")),
        "misspelled_flag": MISSPELLED.filter(lambda f: f not in options_of("encoder")).map(
            lambda f: Bad({f: ["3"]}, "unrecognized arguments")
        ),
    }


@pytest.mark.parametrize("kind", _kinds(encoder_cases))
@SETTINGS
@given(data=st.data())
def test_encoder_refuses_bad_arguments(world, kind, data):
    bad = data.draw(encoder_cases(world)[kind], label=kind)
    base = {"--dataset": [str(world.dataset)], "--out": [str(world.fresh())], "--scale": ["smoke"]}
    base["--no-progress"] = []
    assert_refused(world, "encoder", _draw_argv(data, "encoder", base, bad), bad.hint)


# ------------------------------------------------------------------ uaf eval
def eval_cases(w: World) -> dict[str, st.SearchStrategy]:
    return {
        "task": BAD_TASK.map(lambda t: Bad({"--task": [t]}, "--task")),
        "trials": BAD_COUNT.map(lambda t: Bad({"--trials": [t]}, "--trials")),
        "batch": BAD_COUNT.map(lambda t: Bad({"--batch": [t]}, "--batch")),
        "n_action_steps": st.one_of(BAD_COUNT, st.integers(6, 10**4).map(str)).map(
            lambda t: Bad({"--n-action-steps": [t]}, "--n-action-steps")
        ),
        "ensemble_word": st.text(alphabet=string.ascii_letters, min_size=1, max_size=6)
        .filter(lambda t: not _is_float(t) and t.lower() not in ("off", "none"))
        .map(lambda t: Bad({"--ensemble": [t]}, "--ensemble")),
        "scale": BAD_SCALE.filter(bool).map(lambda t: Bad({"--scale": [t]}, "scale")),
        "cube_region": st.text(alphabet=string.ascii_lowercase + "_", min_size=1, max_size=9)
        .filter(lambda t: t not in ("workspace", "course", "held_out"))
        .map(lambda t: Bad({"--cube-region": [t]}, "cube region")),
        "cube_region_on_cans": st.just(
            Bad(
                {"--task": ["sort_cans"], "--checkpoint": ["expert"], "--cube-region": ["held_out"]},
                "--cube-region",
            )
        ),
        "seed_set": BAD_TASK.filter(lambda t: t not in ("evaluation", "selection")).map(
            lambda t: Bad({"--seed-set": [t]}, "--seed-set")
        ),
        "checkpoint_not_a_checkpoint": _paths(w.not_folders() + [w.dataset, w.run / "checkpoints"]).map(
            lambda p: Bad({"--checkpoint": [p]}, re.escape(p))
        ),
        "out_not_a_folder": _paths([w.afile]).map(lambda p: Bad({"--out": [p]}, re.escape(p))),
        "out_not_this_evaluation": _paths([w.notes, w.run, w.old_eval]).map(
            lambda p: Bad({"--out": [p]}, re.escape(p))
        ),
        "expert_with_policy_flags": st.sampled_from([["--ensemble", "off"], ["--n-action-steps", "2"]]).map(
            lambda f: Bad({"--checkpoint": ["expert"], f[0]: f[1:]}, "--ensemble")
        ),
        "misspelled_flag": MISSPELLED.filter(lambda f: f not in options_of("eval")).map(
            lambda f: Bad({f: ["3"]}, "unrecognized arguments")
        ),
    }


#: Bad execution settings of ``uaf eval`` (argv, what the error must name), refused before the
#: policy is loaded.
EVAL_BAD_EXECUTION = {
    "negative ensembling coefficient": (["--ensemble", "-1"], "--ensemble"),
    "ensembling coefficient nan": (["--ensemble", "nan"], "--ensemble"),
    "ensembling coefficient inf": (["--ensemble", "inf"], "--ensemble"),
    "ensembling with several actions per query": (
        ["--ensemble", "0.01", "--n-action-steps", "3"],
        "--ensemble",
    ),
    "unknown device": (["--device", "tpu"], "--device"),
    "empty scale": (["--scale", ""], "scale"),
    "out below a file": (["--out", "{afile}/below"], "below"),
}
if not torch.cuda.is_available():
    EVAL_BAD_EXECUTION["cuda without a GPU"] = (["--device", "cuda"], "--device")


@pytest.mark.parametrize("kind", _kinds(eval_cases))
@settings(SETTINGS, max_examples=4)
@given(data=st.data())
def test_eval_refuses_bad_arguments(world, kind, data):
    bad = data.draw(eval_cases(world)[kind], label=kind)
    base = {"--checkpoint": [str(world.ckpt)], "--task": ["cube_in_box"], "--out": [str(world.fresh())]}
    base |= {"--trials": ["2"], "--batch": ["2"], "--no-video": [], "--no-progress": []}
    assert_refused(world, "eval", _draw_argv(data, "eval", base, bad), bad.hint)


@pytest.mark.parametrize(("extra", "hint"), [pytest.param(*v, id=k) for k, v in EVAL_BAD_EXECUTION.items()])
def test_eval_refuses_bad_execution_settings(world, extra, hint):
    argv = ["eval", "--checkpoint", str(world.ckpt), "--task", "cube_in_box", "--out", str(world.fresh())]
    extra = [e.format(afile=world.afile) for e in extra]
    assert_refused(world, "eval", argv + ["--trials", "1", "--no-video", "--no-progress", *extra], hint)


# ----------------------------------------------------------------- uaf check
@SETTINGS
@given(data=st.data())
def test_check_reports_what_is_not_a_dataset(world, data):
    """``uaf check`` reports (status 1): the folder, then one ``problem:`` line per problem."""
    path = data.draw(_paths(world.not_folders() + [world.run]))
    before = _snapshot(world.base)
    status, out, err = run_uaf(["check", path])
    assert _snapshot(world.base) == before
    lines = err.splitlines()
    assert status == 1 and out == "" and "Traceback" not in err, err
    assert lines[0].startswith(f"{path}: ") and len(lines) == 2 and lines[1].startswith("  problem: "), err


@pytest.mark.parametrize("argv", [["check"], ["check", "a", "b"], ["check", "--strict", "x"]])
def test_check_refuses_bad_arguments(world, argv):
    assert_refused(world, "check", argv, "required|unrecognized")


# --------------------------------------------------------------- uaf handout
def handout_cases(w: World) -> dict[str, st.SearchStrategy]:
    from uaf_mini.course.handout import CHAPTERS

    old = {"--out": [str(w.old_handout)]}
    chapter_lists = st.one_of(
        st.lists(
            st.text(alphabet=string.ascii_lowercase + "_", min_size=1, max_size=8), min_size=1, max_size=3
        )
        .filter(lambda cs: any(c not in CHAPTERS for c in cs))
        .map(",".join),
        st.sampled_from([",", " , ", "intro,intro", "evaluation,intro,evaluation"]),
    )
    return {
        "out_not_a_folder": _paths([w.afile, w.afile / "below"]).map(
            lambda p: Bad({"--out": [p]}, re.escape(p))
        ),
        "out_not_a_handout": _paths([w.notes, w.run, w.dataset]).map(
            lambda p: Bad({"--out": [p]}, re.escape(p))
        ),
        "chapters": st.tuples(chapter_lists, st.booleans()).map(
            lambda cb: Bad({"--chapters": [cb[0]], **(old if cb[1] else {})}, "chapter")
        ),
        "scale": BAD_SCALE.map(lambda t: Bad({"--scale": [t]}, "scale")),
        "seed": BAD_SEED.map(lambda t: Bad({"--seed": [t]}, "--seed")),
        "bundle_missing": st.tuples(_paths(w.not_folders()), st.booleans()).map(
            lambda pb: Bad({"--bundle": [pb[0]], **(old if pb[1] else {})}, re.escape(pb[0]))
        ),
        "bundle_with_sources": st.sampled_from(
            [["--dataset", str(w.dataset)], ["--checkpoint", str(w.ckpt)]]
        ).map(lambda f: Bad({"--bundle": [str(w.empty)], f[0]: f[1:], **old}, "--bundle")),
        "dataset_not_a_dataset": st.tuples(_paths(w.not_folders() + [w.run]), st.booleans()).map(
            lambda pb: Bad({"--dataset": [pb[0]], **(old if pb[1] else {})}, re.escape(pb[0]))
        ),
        "checkpoint_not_a_checkpoint": st.tuples(
            _paths(w.not_folders() + [w.dataset, w.run]), st.booleans()
        ).map(lambda pb: Bad({"--checkpoint": [pb[0]], **(old if pb[1] else {})}, re.escape(pb[0]))),
        "misspelled_flag": MISSPELLED.filter(lambda f: f not in options_of("handout")).map(
            lambda f: Bad({f: ["3"]}, "unrecognized arguments")
        ),
    }


@pytest.mark.parametrize("kind", _kinds(handout_cases))
@SETTINGS
@given(data=st.data())
def test_handout_refuses_bad_arguments(world, kind, data):
    bad = data.draw(handout_cases(world)[kind], label=kind)
    base = {"--out": [str(world.fresh())], "--scale": ["smoke"], "--no-run-tests": [], "--no-progress": []}
    assert_refused(world, "handout", _draw_argv(data, "handout", base, bad), bad.hint)


# ----------------------------------------------------------------- uaf itself
@SETTINGS
@given(
    name=st.text(alphabet=_PRINTABLE, max_size=10).filter(
        lambda t: t not in COMMANDS and not t.startswith("-")
    )
)
def test_unknown_commands_are_refused(name):
    status, out, err = run_uaf([name])
    lines = err.splitlines()
    assert status == 2 and out == "" and "Traceback" not in err
    assert lines[-1].startswith("uaf: error: argument COMMAND: invalid choice"), err


@pytest.mark.parametrize("command", COMMANDS)
def test_interrupt_says_how_to_go_on(command, monkeypatch):
    """After Ctrl-C each command says how to continue, naming only flags it has."""
    from uaf_mini import check
    from uaf_mini.course import handout
    from uaf_mini.evaluation import evaluate
    from uaf_mini.learn import encoder, train
    from uaf_mini.recording import record

    funcs = {
        "record": (record, "_cli_record"),
        "train": (train, "_run_cli"),
        "encoder": (encoder, "_run_cli"),
        "eval": (evaluate, "_cli_eval"),
        "check": (check, "_cli_check"),
        "handout": (handout, "_cli_handout"),
    }

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(*funcs[command], interrupted)
    argv = {
        "record": ["record", "--task", "cube_in_box", "--root", "x"],
        "train": ["train", "--policy", "A", "--dataset", "d", "--out", "o"],
        "encoder": ["encoder", "--dataset", "d", "--out", "o"],
        "eval": ["eval", "--checkpoint", "expert", "--task", "cube_in_box", "--out", "o"],
        "check": ["check", "d"],
        "handout": ["handout", "--out", "o"],
    }[command]
    status, _, err = run_uaf(argv)
    line = err.strip()
    assert status == 130 and "\n" not in line and line.startswith(f"uaf {command}: interrupted."), err
    assert_flags_exist(command, line)
    resumes = "--resume" in options_of(command)
    assert ("rerun with --resume" in line) == resumes, line
    if command == "eval":
        assert "rerun the same command to continue" in line


def test_a_fault_of_uaf_is_one_line_and_debug_shows_it(monkeypatch):
    from uaf_mini.learn import train

    def broken(args):
        return {}["missing"]

    monkeypatch.setattr(train, "_run_cli", broken)
    argv = ["train", "--policy", "A", "--dataset", "d", "--out", "o"]
    status, _, err = run_uaf(argv)
    assert status == 2 and err.strip().splitlines() == [
        "uaf train: error: unexpected KeyError: 'missing' "
        "(this is a bug; uaf --debug train ... shows the traceback)"
    ]
    with pytest.raises(KeyError):
        run_uaf(["--debug", *argv])


# ----------------------------------------------------------------- damaged files
def _damaged_run(world: World, tmp: Path, damage: str) -> Path:
    """A copy of the module's run with one file of its newest checkpoint (or its run.json) damaged.

    The weights are hard links to the run's own files; the damaged file is written anew.
    """
    run = tmp / "run"
    shutil.copytree(world.run, run, ignore=shutil.ignore_patterns("final"), copy_function=os.link)
    for p in run.rglob("*"):  # the small files are copies: a resumed run may rewrite them
        if p.is_file() and p.stat().st_size < 2_000_000:
            data = p.read_bytes()
            p.unlink()
            p.write_bytes(data)
    target = run / damage
    data = target.read_bytes()
    target.unlink()
    target.write_bytes(data[: max(8, len(data) // 50)])
    return run


@pytest.mark.slow
@pytest.mark.parametrize(
    "damage", ["checkpoints/000002/model.safetensors", "checkpoints/000002/training_state.pt", "run.json"]
)
def test_resume_names_the_damaged_file(world, tmp_path, damage):
    """``uaf train --resume`` on a cut-short checkpoint or run.json: one line naming the file."""
    run = _damaged_run(world, tmp_path, damage)
    before = _snapshot(tmp_path)
    argv = ["train", "--policy", "A", "--dataset", str(world.dataset), "--out", str(run), "--scale", "smoke"]
    status, out, err = run_uaf([*argv, "--resume", "--steps", "4", "--no-progress", *TINY_FLAGS])
    lines = [line for line in err.splitlines() if line.startswith("uaf train: error: ")]
    assert status == 2 and "Traceback" not in err and len(lines) == 1, err
    assert str(run / damage) in lines[0] and "(this is a bug;" not in lines[0], lines[0]
    assert _snapshot(tmp_path) == before


def test_record_resume_names_a_damaged_recording_file(world, tmp_path):
    from uaf_mini.dataset.metadata import RECORDING_FILE

    root = tmp_path / "dataset"
    shutil.copytree(world.dataset, root)
    (root / RECORDING_FILE).write_text('{"task": "cube_in_box", "seed"')
    base = World(**{**world.__dict__, "base": tmp_path})
    argv = ["record", "--task", "cube_in_box", "--root", str(root), "--resume", "--scale", "smoke"]
    line = assert_refused(base, "record", argv, _path(root / RECORDING_FILE))
    assert "not valid JSON" in line


def test_encoder_names_a_damaged_episode_log(world, tmp_path):
    from uaf_mini.dataset.metadata import EPISODE_META_FILE

    root = tmp_path / "dataset"
    shutil.copytree(world.dataset, root)
    log = root / EPISODE_META_FILE
    log.write_text(log.read_text().replace("}\n", "\n", 1))
    base = World(**{**world.__dict__, "base": tmp_path})
    argv = ["encoder", "--dataset", str(root), "--out", str(tmp_path / "enc"), "--scale", "smoke"]
    assert_refused(base, "encoder", argv, _path(log))
