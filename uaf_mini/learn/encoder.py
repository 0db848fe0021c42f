"""A per-task image encoder, trained once on the master dataset's frames, then frozen and cached.

Lever (a) of the course recipe. End-to-end ACT spends most of every training
step in the ResNet18 backbone (forward and backward, per camera), and every
configuration of the ablation pays for it again. Here the backbone is trained
once per task, on a *pretext target*, and then frozen:

1. :func:`train_encoder` trains lerobot's backbone (torchvision ResNet18 up to
   ``layer4``, the module ACT builds) with real BatchNorm on frames of every
   dataset camera. The pretext target is privileged information that the
   simulator knows and a camera can see: the start positions ``(x, y)`` of the
   task's objects (for ``sort_cans`` also each can's colour), read from the
   episode metadata. One linear head per camera maps the flattened ``layer4``
   map to the targets, so the map must keep *where* things are. ImageNet
   weights cannot be downloaded on the course machines, so this replaces
   them; it is a stated deviation from the paper (ImageNet ResNet18, trained
   end to end at a backbone learning rate of 1e-5).
2. The BatchNorm statistics are folded into ``FrozenBatchNorm2d`` buffers and
   saved under lerobot's key names (:data:`BACKBONE_FILE`).
3. :func:`build_feature_cache` runs the frozen backbone once over every frame
   and camera of the master dataset and stores the ``layer4`` maps
   (``float16``). All configurations of the task share this cache, so each
   one trains only the transformer side (``uaf train --encoder DIR``).

The trained policy is a plain lerobot ``ACTPolicy`` whose backbone holds the
frozen encoder, so ``ACTPolicy.from_pretrained`` reloads it unchanged and
evaluation computes the features from the images as usual. Random-shift
augmentation is used while the encoder is trained, not while the policy is
trained on cached maps.

An encoder folder::

    <dir>/
      encoder.json                what it was trained on, its validation errors, a manifest
      backbone.safetensors        lerobot's ACT backbone (FrozenBatchNorm2d), key names as in ACT
      checkpoint/                 while training: the newest state (training_state.pt), for --resume
      log.csv                     the training engine's log (uaf_mini.learn.engine.LOG_COLUMNS)
      features/index.npy          the dataset 'index' of every cached row
      features/<camera>.npy       float16 (frames, 512, h, w) layer4 maps
"""

from __future__ import annotations

import hashlib
import logging
import math
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.config import EncoderPreset
from uaf_mini.learn import engine
from uaf_mini.scale import SCALES, Scale, get_scale
from uaf_mini.utils.files import read_json, reading

logger = logging.getLogger(__name__)

INFO_FILE = "encoder.json"
BACKBONE_FILE = "backbone.safetensors"
#: While training: the newest resumable state (an engine checkpoint folder), removed when done.
CHECKPOINT_DIR = "checkpoint"
STATE_FILE = f"{CHECKPOINT_DIR}/{engine.STATE_FILE}"
LOG_FILE = "log.csv"  # the engine's layout (uaf_mini.learn.engine.LOG_COLUMNS), appended as training runs
LOG_EVERY = 25  # steps between log rows
FEATURES_DIR = "features"
#: What an encoder folder may hold (its files, and theirs while they are being written).
ENCODER_FILES = (
    INFO_FILE,
    BACKBONE_FILE,
    BACKBONE_FILE + ".tmp",
    CHECKPOINT_DIR,
    f".tmp-{CHECKPOINT_DIR}",
    f".old-{CHECKPOINT_DIR}",
    "train_state.pt",  # the state file of encoders trained before the engine
    "train_state.tmp",
    LOG_FILE,
    FEATURES_DIR,
)
#: Every dataset camera: the encoder is shared by all configurations of a task.
ALL_CAMERAS_POLICY = "SWA"


#: The encoder preset of every scale (a view of ``get_scale(name).encoder``).
ENCODER_PRESETS: dict[str, EncoderPreset] = {name: sc.encoder for name, sc in SCALES.items()}


def get_encoder_preset(scale: str | Scale | None = None, **overrides) -> EncoderPreset:
    """The encoder preset of a scale, with optional field overrides (``None`` keeps a field)."""
    sc = scale if isinstance(scale, Scale) else get_scale(scale)
    return replace(sc.encoder, **{k: v for k, v in overrides.items() if v is not None})


# ------------------------------------------------------------- targets
def pretext_targets(episode_meta: Sequence[Mapping]) -> tuple[np.ndarray, list[str]]:
    """The pretext target of every episode: object start positions (and can colours).

    Args:
        episode_meta: The rows of ``meta/uaf_episodes.jsonl``, in episode order.

    Returns:
        ``(targets, names)``: ``float32 (n_episodes, k)`` and the ``k`` names,
        e.g. ``object0_x, object0_y`` and, for cans, ``object0_red``.
    """
    rows, names = [], None
    for m in episode_meta:
        vals, ns = [], []
        for i, pos in enumerate(m["object_positions"]):
            vals += [float(pos[0]), float(pos[1])]
            ns += [f"object{i}_x", f"object{i}_y"]
        for i, colour in enumerate(m.get("colours") or []):
            vals.append(1.0 if colour == "red" else 0.0)
            ns.append(f"object{i}_red")
        if names is None:
            names = ns
        elif ns != names:
            raise ValueError(
                f"episode {m.get('episode_index')} has pretext targets {ns}, the first episode {names}; "
                "the encoder needs the same objects in every episode"
            )
        rows.append(vals)
    if not rows:
        raise ValueError("the dataset has no episodes")
    return np.asarray(rows, dtype=np.float32), list(names)


# ---------------------------------------------------------------- model
def lerobot_backbone(norm: str = "frozen") -> torch.nn.Module:
    """The module lerobot's ACT builds as ``model.backbone`` (ResNet18 to ``layer4``).

    Args:
        norm: ``"frozen"`` (lerobot's ``FrozenBatchNorm2d``) or ``"batchnorm"`` (trainable).
    """
    import torchvision
    from torchvision.models._utils import IntermediateLayerGetter
    from torchvision.ops.misc import FrozenBatchNorm2d

    layer = FrozenBatchNorm2d if norm == "frozen" else torch.nn.BatchNorm2d
    net = torchvision.models.resnet18(weights=None, norm_layer=layer)
    return IntermediateLayerGetter(net, return_layers={"layer4": "feature_map"})


class PretextNet(torch.nn.Module):
    """The backbone with one linear head per camera on its flattened ``layer4`` map."""

    def __init__(self, cameras: Sequence[str], n_targets: int, map_hw: tuple[int, int]) -> None:
        super().__init__()
        self.backbone = lerobot_backbone("batchnorm")
        self.cameras = list(cameras)
        n_in = 512 * map_hw[0] * map_hw[1]
        self.heads = torch.nn.ModuleDict({c: torch.nn.Linear(n_in, n_targets) for c in self.cameras})

    def forward(self, images: torch.Tensor, camera_ids: torch.Tensor) -> torch.Tensor:
        f = self.backbone(images)["feature_map"].flatten(1)
        out = torch.empty(len(images), next(iter(self.heads.values())).out_features, dtype=f.dtype)
        for i, c in enumerate(self.cameras):
            sel = camera_ids == i
            if sel.any():
                out[sel] = self.heads[c](f[sel])
        return out


def folded_backbone_state(backbone: torch.nn.Module) -> dict[str, torch.Tensor]:
    """A trained BatchNorm backbone's state dict as lerobot's frozen backbone holds it."""
    import copy

    from uaf_mini.learn.backbone_norm import _swap, _to_frozen

    frozen = copy.deepcopy(backbone).eval()
    _swap(frozen, _to_frozen)
    return {k: v.detach().contiguous() for k, v in frozen.state_dict().items()}


def map_size(image_size: tuple[int, int]) -> tuple[int, int]:
    """The ``layer4`` map of ResNet18 for an ``(H, W)`` image (stride 32, rounded up)."""
    return math.ceil(image_size[0] / 32), math.ceil(image_size[1] / 32)


def _random_shift(x: torch.Tensor, pad: int, g: torch.Generator) -> torch.Tensor:
    """DrQ-style random shift: replicate-pad by ``pad`` and crop back at a random offset per image."""
    if pad == 0:
        return x
    n, _, h, w = x.shape
    padded = torch.nn.functional.pad(x, (pad, pad, pad, pad), mode="replicate")
    off = torch.randint(0, 2 * pad + 1, (n, 2), generator=g)
    return torch.stack([padded[i, :, oy : oy + h, ox : ox + w] for i, (oy, ox) in enumerate(off.tolist())])


# -------------------------------------------------------------- helpers
def _normaliser(features, stats, image_downsample: int):
    """lerobot's ACT pre-processor for every camera, so images are normalised exactly as in training."""
    from uaf_mini.learn.policy import act_config, build_policy

    # only the processors are used; a smoke-sized config keeps building the model cheap
    cfg = act_config(ALL_CAMERAS_POLICY, "smoke", features=features, image_downsample=image_downsample)
    _, pre, _ = build_policy(cfg, stats, backbone_norm="frozen")
    return pre


def _file_sha(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def read_info(encoder_dir: str | Path) -> dict:
    """``encoder.json`` of a trained encoder; a clear error if the folder holds none."""
    path = Path(encoder_dir) / INFO_FILE
    if not path.is_file() or not (Path(encoder_dir) / BACKBONE_FILE).is_file():
        raise FileNotFoundError(
            f"{encoder_dir} holds no trained encoder ({INFO_FILE} and {BACKBONE_FILE}); make one with "
            f"uaf encoder --dataset DATASET --out {encoder_dir}"
        )
    return read_json(path, f"train the encoder again with uaf encoder --dataset DATASET --out {encoder_dir}")


def _check_arguments(root: Path, out: Path, resume: bool) -> None:
    """Refuse, before anything is loaded or written, what :func:`train_encoder` cannot work with.

    Raises:
        FileNotFoundError: ``root`` is no dataset of ``uaf record`` (one line naming it).
        ValueError: The dataset is inconsistent (``uaf check`` lists why).
        NotADirectoryError: ``out`` is a file or lies below one.
        FileExistsError: ``out`` holds files that are not an encoder's, or (without ``resume``) any.
    """
    from uaf_mini.dataset.integrity import require_consistent
    from uaf_mini.dataset.metadata import EPISODE_META_FILE
    from uaf_mini.utils.arguments import check_folder_arg

    if not (root / "meta" / "info.json").is_file():
        what = (
            "does not exist" if not root.exists() else "is not a LeRobotDataset (meta/info.json is missing)"
        )
        raise FileNotFoundError(f"--dataset {root} {what}; record one with uaf record")
    if not (root / EPISODE_META_FILE).is_file():
        raise FileNotFoundError(
            f"--dataset {root} has no {EPISODE_META_FILE}: the encoder learns the objects' start positions "
            "that uaf record writes there; use a dataset recorded with uaf record"
        )
    require_consistent(root)
    check_folder_arg(out, "--out", "the encoder")
    foreign = sorted(q.name for q in out.iterdir() if q.name not in ENCODER_FILES) if out.is_dir() else []
    if foreign:
        raise FileExistsError(
            f"--out {out} holds files that are not an encoder's ({', '.join(foreign[:3])}); "
            "give a new or empty folder"
        )
    if not resume and out.is_dir() and any(out.iterdir()) and not (out / INFO_FILE).is_file():
        raise FileExistsError(f"{out} is not empty; pass --resume to continue it, or another --out")


# ---------------------------------------------------------------- train
def train_encoder(
    dataset_root: str | Path,
    out_dir: str | Path,
    scale: str | None = None,
    seed: int = 0,
    preset: EncoderPreset | None = None,
    resume: bool = False,
    progress: bool = True,
    verbose: bool = True,
    build_cache: bool = True,
    episodes: int | None = None,
) -> dict:
    """Train the task's image encoder on the pretext target, save it frozen, and cache its maps.

    The steps run through the training engine (:mod:`uaf_mini.learn.engine`): its progress bar,
    ``log.csv`` layout, checkpoint writer (``checkpoint/`` while training, removed when done) and
    resume check.

    Args:
        dataset_root: The master dataset.
        out_dir: The encoder folder (absent or empty unless ``resume``).
        scale: Scale of the preset (``None`` reads ``UAF_SCALE``).
        seed: Seed of initialisation, batch order, augmentation and episode split.
        preset: Settings (default: the scale's :data:`ENCODER_PRESETS` entry).
        resume: Continue an interrupted run from its newest state.
        progress: Show progress bars.
        verbose: Log what is trained.
        build_cache: Also run :func:`build_feature_cache`.
        episodes: Train on (and cache) the first ``episodes`` episodes only, as ``uaf train
            --episodes`` takes them: the encoder of a data-scaling point sees only that point's
            demonstrations, and a policy trained on its maps must take the same episodes.
            ``None``: every episode.

    Returns:
        The contents of ``encoder.json``.
    """
    sc = get_scale(scale)
    p = preset or get_encoder_preset(sc)
    root, out = Path(dataset_root), Path(out_dir)
    if int(seed) < 0:
        raise ValueError(f"--seed must be 0 or more, got {seed}")
    _check_arguments(root, out, resume)
    identity = {"dataset": str(root.resolve()), "scale": sc.name, "seed": int(seed), "preset": asdict(p)}
    if episodes is not None:  # absent for the whole dataset, as in encoders made before the option
        identity["episodes"] = int(episodes)
    done = _trained_before(out, identity)
    if done is not None:
        if verbose:
            logger.info(f"[encoder] {out} is already trained with these settings")
        if build_cache:
            build_feature_cache(out, root, progress=progress, verbose=verbose)
        return done
    state = _resume_state(out, identity) if resume else None
    out.mkdir(parents=True, exist_ok=True)
    t = _EncoderRun(sc.name, p, int(seed), root, out, identity, episodes=episodes)
    _load_data(t, verbose)
    _build(t, state)
    if verbose:
        h, w = t.image_size
        logger.info(
            f"[encoder] {sc.name}: ResNet18 on {len(t.cams)} cameras at {h}x{w}, pretext target "
            f"{t.names}; {len(t.train_rows)} train / {len(t.val_rows)} val frames; "
            f"steps {t.start}->{p.steps}, batch {p.batch_size}"
        )
    outcome = _loop(t, progress)
    info = _save(t, outcome, _validate(t), verbose)
    t.data = None  # free the frame cache before the feature cache loads its own
    if build_cache:
        build_feature_cache(out, root, progress=progress, verbose=verbose)
    return info


@dataclass
class _EncoderRun:
    """Everything one call of :func:`train_encoder` works with, filled in stage by stage."""

    scale: str
    p: EncoderPreset
    seed: int
    root: Path
    out: Path
    identity: dict
    episodes: int | None = None  # the first episodes taken (None: all)
    targets: Any = None
    names: Any = None
    split: Any = None
    data: Any = None
    image_size: Any = None
    pre: Any = None
    cams: Any = None
    keys: Any = None
    train_rows: Any = None
    val_rows: Any = None
    ep_of_row: Any = None
    t_mean: Any = None
    t_std: Any = None
    net: Any = None
    opt: Any = None
    start: int = 0
    wall_before: float = 0.0


def _trained_before(out: Path, identity: dict) -> dict | None:
    """``encoder.json`` of a finished encoder with these settings; ``None`` if there is none yet.

    Raises:
        FileExistsError: The folder holds an encoder trained with other settings.
    """
    if not (out / INFO_FILE).is_file():
        return None
    info = read_json(out / INFO_FILE, f"delete {out} and train the encoder again")
    if info.get("identity") == identity:
        return info
    why = "; ".join(engine.identity_differences(info.get("identity") or {}, identity)[:3])
    raise FileExistsError(f"{out} holds an encoder trained with other settings ({why}); pass another --out")


def _resume_state(out: Path, identity: dict) -> dict | None:
    """The newest state of an interrupted run, checked against ``identity`` before any data is loaded."""
    folder = out / CHECKPOINT_DIR
    if not (folder / engine.STATE_FILE).is_file():
        return None
    with reading(
        folder / engine.STATE_FILE, f"delete it to train {out} from the start, or pass another --out"
    ):
        state = torch.load(folder / engine.STATE_FILE, weights_only=False)
        old = state["identity"]
    engine.check_identity(old, identity, out)
    return state


def _load_data(t: _EncoderRun, verbose: bool) -> None:
    """Pretext targets, split, frames of every camera, their normaliser, rows and target statistics."""
    from uaf_mini.ablation.masking import policy_image_size, split_episodes
    from uaf_mini.dataset.metadata import EPISODE_META_FILE, load_episode_metadata
    from uaf_mini.learn.loader import MaskedDataset

    p = t.p
    with reading(t.root / EPISODE_META_FILE, "record the dataset again with uaf record"):
        episodes = load_episode_metadata(t.root)
    n = engine.first_episodes(len(episodes), t.episodes, t.root)
    episodes = episodes[:n]
    t.targets, t.names = pretext_targets(episodes)
    t.split = split_episodes(n, p.val_fraction, t.seed)
    t.data = data = MaskedDataset(
        t.root, ALL_CAMERAS_POLICY, verbose=verbose, episodes=None if t.episodes is None else range(n)
    )
    t.image_size = policy_image_size(data.meta.features, p.image_downsample) or tuple(
        data.meta.features[layout.image_key(layout.CAMERAS[0])]["shape"][:2]
    )
    data.image_size = tuple(t.image_size) if p.image_downsample > 1 else None
    t.pre = _normaliser(data.meta.features, data.stats, p.image_downsample)
    t.cams = list(layout.CAMERAS)
    t.keys = [layout.image_key(c) for c in t.cams]
    t.train_rows, t.val_rows = data.rows_of_episodes(t.split.train), data.rows_of_episodes(t.split.val)
    t.ep_of_row = data._episode_index.numpy()
    t.t_mean = t.targets[list(t.split.train)].mean(0)
    t.t_std = t.targets[list(t.split.train)].std(0) + 1e-6


def _build(t: _EncoderRun, state: dict | None) -> None:
    """The pretext network and its optimiser, from the interrupted run's state if there is one."""
    torch.manual_seed(t.seed)
    t.net = PretextNet(t.cams, len(t.names), map_size(t.image_size))
    t.opt = torch.optim.AdamW(t.net.parameters(), lr=t.p.lr, weight_decay=t.p.weight_decay)
    if state is not None:
        fix = f"delete it to train {t.out} from the start, or pass another --out"
        with reading(t.out / CHECKPOINT_DIR / engine.STATE_FILE, fix):
            t.net.load_state_dict(state["net"])
        restored = engine.restore(t.out / CHECKPOINT_DIR, t.opt, fix)
        t.start, t.wall_before = restored["step"], restored["wall_time_s"]


def _images_of(t: _EncoderRun, rows: np.ndarray, cam_ids: np.ndarray) -> torch.Tensor:
    """The normalised image of camera ``cam_ids[i]`` at row ``rows[i]``, for every ``i``."""
    batch = t.pre(t.data.get_batch(rows))
    return torch.stack([batch[t.keys[c]][i] for i, c in enumerate(cam_ids.tolist())])


def _loop(t: _EncoderRun, progress: bool) -> engine.Outcome:
    """The pretext steps through the engine; the batch of a step depends on ``(seed, step)`` only."""
    p, net, opt = t.p, t.net, t.opt
    tn = torch.from_numpy((t.targets - t.t_mean) / t.t_std)

    def draw(step: int):
        rng = np.random.default_rng([t.seed, step])
        rows = t.train_rows[rng.integers(0, len(t.train_rows), p.batch_size)]
        cam_ids = rng.integers(0, len(t.cams), p.batch_size)
        g = torch.Generator().manual_seed(t.seed * 1_000_003 + step)
        return _random_shift(_images_of(t, rows, cam_ids), p.shift, g), cam_ids, tn[t.ep_of_row[rows]]

    def update(batch):
        x, cam_ids, y = batch
        loss = torch.nn.functional.mse_loss(net(x, torch.from_numpy(cam_ids)), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return loss, {}

    def checkpoint(step: int, wall: float) -> Path:
        extra = {"identity": t.identity, "net": net.state_dict()}
        needed = engine.tensor_bytes(extra["net"])
        return engine.save_checkpoint(t.out / CHECKPOINT_DIR, step, opt, wall, needed=needed, extra=extra)

    job = engine.Job(
        name="train encoder",
        steps=p.steps,
        batch_size=p.batch_size,
        draw=draw,
        update=update,
        optimizer=opt,
        log_every=LOG_EVERY,
        checkpoint_every=p.checkpoint_every,
        checkpoint=checkpoint,
        start_step=t.start,
        wall_before=t.wall_before,
        checkpoint_at_end=False,  # the finished encoder is encoder.json and backbone.safetensors
        last_checkpoint=t.out / CHECKPOINT_DIR if t.start else None,
    )
    log = engine.RunLog(t.out / LOG_FILE, keep_until_step=t.start)  # rows past the state are written again
    net.train()
    return engine.run(job, log, progress)


@torch.no_grad()
def _validate(t: _EncoderRun) -> dict:
    """Per camera, on held-out frames, in metres; and the cube's side for every start frame."""
    t.net.eval()
    val = {}
    val_rows = t.val_rows
    rng = np.random.default_rng(t.seed)
    pick = (
        np.sort(rng.choice(val_rows, min(t.p.val_frames, len(val_rows)), replace=False))
        if len(val_rows)
        else []
    )
    first = np.array([r for r in val_rows if int(t.data._frame_index[r]) == 0], dtype=np.int64)
    for c, cam in enumerate(t.cams):
        entry = {}
        for label, rows in (("all_frames", pick), ("first_frames", first)):
            if len(rows):
                entry[label] = _camera_errors(t, c, rows)
        val[cam] = entry
    return val


def _camera_errors(t: _EncoderRun, c: int, rows: np.ndarray) -> dict:
    """Position error, side accuracy and the mean guess's error of camera ``c`` on some rows."""
    chunks = [rows[s : s + 64] for s in range(0, len(rows), 64)]
    pred = (
        torch.cat(
            [t.net(_images_of(t, r, np.full(len(r), c)), torch.full((len(r),), c)) for r in chunks]
        ).numpy()
        * t.t_std
        + t.t_mean
    )
    true = t.targets[t.ep_of_row[rows]]
    xy = [i for i, n in enumerate(t.names) if n.endswith(("_x", "_y"))]
    return {
        "frames": int(len(rows)),
        "position_rmse_cm": round(float(np.sqrt(np.mean((pred[:, xy] - true[:, xy]) ** 2)) * 100), 2),
        "side_accuracy": round(float(np.mean(np.sign(pred[:, 1]) == np.sign(true[:, 1]))), 3),
        # the error of always answering the training mean, for comparison
        "mean_guess_rmse_cm": round(float(np.sqrt(np.mean((t.t_mean[xy] - true[:, xy]) ** 2)) * 100), 2),
    }


def _save(t: _EncoderRun, outcome: engine.Outcome, val: dict, verbose: bool) -> dict:
    """The folded backbone and ``encoder.json`` (with its manifest); the training state is removed."""
    import shutil

    from safetensors.torch import save_file

    from uaf_mini.dataset.metadata import recording_info
    from uaf_mini.utils.manifest import command_line, make_manifest, write_result

    out, losses, wall = t.out, outcome.losses, outcome.wall_time_s
    tmp = out / (BACKBONE_FILE + ".tmp")
    save_file(folded_backbone_state(t.net.backbone), str(tmp))
    tmp.replace(out / BACKBONE_FILE)
    recording = recording_info(t.root)
    info = {
        "identity": t.identity,
        "task": recording.get("task"),
        "dataset": str(t.root),
        "n_frames": int(len(t.data)),
        "episodes": t.episodes,  # the first episodes taken (None: all)
        "image_size": list(t.image_size),
        "map_size": list(map_size(t.image_size)),
        "cameras": t.cams,
        "targets": t.names,
        "target_mean": t.t_mean.tolist(),
        "target_std": t.t_std.tolist(),
        "split": asdict(t.split),
        "steps": t.p.steps,
        "first_loss": round(float(np.mean(losses[:20])), 4) if losses else None,
        "final_loss": round(float(np.mean(losses[-20:])), 4) if losses else None,
        "validation": val,
        "backbone_sha256": _file_sha(out / BACKBONE_FILE),
        "wall_time_s": round(wall, 1),
        "manifest": make_manifest(
            command_line(prog="uaf"),
            t.scale,
            f"encoder seed {t.seed}; split seed {t.seed}",
            wall,
            sim_fingerprint=recording.get("sim_fingerprint"),  # the data's: learning builds no scene
            task=recording.get("task"),
        ),
    }
    write_result(out / INFO_FILE, info)
    shutil.rmtree(out / CHECKPOINT_DIR, ignore_errors=True)
    if verbose:
        act = {c: v.get("first_frames", {}).get("side_accuracy") for c, v in val.items()}
        logger.info(
            f"[encoder] trained in {wall / 60:.1f} min; loss {info['first_loss']} -> "
            f"{info['final_loss']}; side accuracy at the first frame {act}"
        )
    return info


# ---------------------------------------------------------------- cache
def load_frozen_backbone(encoder_dir: str | Path) -> torch.nn.Module:
    """The trained encoder as lerobot's frozen ACT backbone (eval mode, no gradients)."""
    from safetensors.torch import load_file

    bb = lerobot_backbone("frozen")
    bb.load_state_dict(load_file(str(Path(encoder_dir) / BACKBONE_FILE)))
    for q in bb.parameters():
        q.requires_grad_(False)
    return bb.eval()


def build_feature_cache(
    encoder_dir: str | Path,
    dataset_root: str | Path,
    batch_size: int = 64,
    progress: bool = True,
    verbose: bool = True,
) -> Path:
    """Compute the frozen encoder's ``layer4`` maps for every frame and camera of the dataset.

    Cameras already cached are kept (the work resumes per camera). Each file
    is written under a temporary name and renamed when complete.

    Returns:
        The cache folder.
    """
    from tqdm import tqdm

    from uaf_mini.learn.loader import MaskedDataset

    enc, root = Path(encoder_dir), Path(dataset_root)
    info = read_info(enc)
    cache = enc / FEATURES_DIR
    cache.mkdir(exist_ok=True)
    todo = [c for c in info["cameras"] if not (cache / f"{c}.npy").is_file()]
    if not todo:
        return cache
    h, w = info["image_size"]
    limit = info.get("episodes")
    data = MaskedDataset(
        root,
        ALL_CAMERAS_POLICY,
        verbose=verbose,
        image_size=(h, w),
        episodes=None if limit is None else range(int(limit)),
    )
    if len(data) != info["n_frames"]:
        raise ValueError(
            f"the dataset at {root} has {len(data)} frames, the encoder was trained on {info['n_frames']}; "
            "train an encoder for this dataset"
        )
    if data.image_size == tuple(data.meta.features[layout.image_key(layout.CAMERAS[0])]["shape"][:2]):
        data.image_size = None
    pre = _normaliser(data.meta.features, data.stats, info["identity"]["preset"]["image_downsample"])
    bb = load_frozen_backbone(enc)
    np.save(cache / "index.npy", data._index.numpy())
    mh, mw = info["map_size"]
    started = time.perf_counter()
    bar = tqdm(total=len(todo) * len(data), desc="feature cache", disable=not progress, dynamic_ncols=True)
    with torch.no_grad():
        for cam in todo:
            key = layout.image_key(cam)
            arr = np.lib.format.open_memmap(
                cache / f"{cam}.npy.tmp", mode="w+", dtype=np.float16, shape=(len(data), 512, mh, mw)
            )
            for s in range(0, len(data), batch_size):
                rows = np.arange(s, min(s + batch_size, len(data)))
                batch = pre(data.get_batch(rows))
                arr[rows] = bb(batch[key])["feature_map"].numpy().astype(np.float16)
                bar.update(len(rows))
            arr.flush()
            del arr
            (cache / f"{cam}.npy.tmp").replace(cache / f"{cam}.npy")
    bar.close()
    from uaf_mini.utils.manifest import write_result

    info["cache_wall_time_s"] = round(
        float(info.get("cache_wall_time_s") or 0.0) + time.perf_counter() - started, 1
    )
    write_result(enc / INFO_FILE, info)
    if verbose:
        logger.info(
            f"[encoder] cached {len(todo)} camera(s) x {len(data)} frames in "
            f"{(time.perf_counter() - started) / 60:.1f} min: {cache}"
        )
    return cache


class FeatureCache:
    """The cached ``layer4`` maps of some cameras, looked up by dataset row.

    Args:
        encoder_dir: A trained encoder with its cache.
        image_keys: ``observation.images.<cam>`` keys to load.
        index: The dataset ``index`` of every row of the :class:`MaskedDataset`
            that will look features up (it must list the same frames in the same order).
    """

    def __init__(self, encoder_dir: str | Path, image_keys: Sequence[str], index: np.ndarray) -> None:
        self.dir = Path(encoder_dir)
        self.info = read_info(self.dir)
        cache = self.dir / FEATURES_DIR
        missing = [
            k for k in image_keys if not (cache / f"{k[len(layout.IMAGE_KEY_PREFIX) :]}.npy").is_file()
        ]
        if missing:
            raise FileNotFoundError(
                f"{cache} lacks the maps of {missing}; build them with "
                f"uaf encoder --dataset DATASET --out {self.dir}"
            )
        cached_index = np.load(cache / "index.npy")
        if not np.array_equal(cached_index, np.asarray(index)):
            limit = self.info.get("episodes")
            took = f"the first {limit} episodes" if limit is not None else "every episode"
            raise ValueError(
                f"the feature cache in {cache} lists other frames than the dataset being trained "
                f"({len(cached_index)} against {len(index)}): the encoder took {took} of its dataset; "
                "train the policy on the same episodes (--episodes), or use the encoder of this dataset"
            )
        self.maps = {
            k: torch.from_numpy(np.load(cache / f"{k[len(layout.IMAGE_KEY_PREFIX) :]}.npy"))
            for k in image_keys
        }
        self.nbytes = sum(m.numel() * m.element_size() for m in self.maps.values())

    def lookup(self, rows) -> dict[str, torch.Tensor]:
        """The maps of the given rows, as ``float32 (B, 512, h, w)`` under each image key."""
        r = torch.as_tensor(np.asarray(rows, dtype=np.int64))
        return {k: m.index_select(0, r).to(torch.float32) for k, m in self.maps.items()}


class _Precomputed(torch.nn.Module):
    """Stands in for the backbone while training on cached maps: returns its input as the map."""

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"feature_map": x}


def use_encoder(policy, encoder_dir: str | Path) -> int:
    """Load the frozen encoder into an ``ACTPolicy``'s backbone and stop its gradients.

    Returns:
        The number of backbone parameters frozen.
    """
    from safetensors.torch import load_file

    bb = policy.model.backbone
    bb.load_state_dict(load_file(str(Path(encoder_dir) / BACKBONE_FILE)))
    n = 0
    for q in bb.parameters():
        q.requires_grad_(False)
        n += q.numel()
    return n


@contextmanager
def replaced_backbone(holder: torch.nn.Module, stand_in: torch.nn.Module) -> Iterator[None]:
    """Inside the block ``holder.backbone`` is ``stand_in``; the real one is put back after it."""
    real = holder.backbone
    holder.backbone = stand_in
    try:
        yield
    finally:
        holder.backbone = real


def cached_backbone(policy):
    """Inside the block the policy takes cached maps in place of images (its backbone is bypassed)."""
    return replaced_backbone(policy.model, _Precomputed())


# ------------------------------------------------------------------ CLI
def _run_cli(args) -> int:
    overrides = {"steps": args.steps, "batch_size": args.batch_size}
    p = get_encoder_preset(args.scale, **overrides)
    info = train_encoder(
        args.dataset,
        args.out,
        scale=args.scale,
        seed=args.seed,
        preset=p,
        resume=args.resume,
        progress=not args.no_progress,
        episodes=args.episodes,
    )
    first = {c: v.get("first_frames", {}).get("position_rmse_cm") for c, v in info["validation"].items()}
    print(
        f"encoder: {info['steps']} steps in {info['wall_time_s'] / 60:.1f} min; held-out position error at "
        f"the first frame (cm) {first}; saved {args.out}"
    )
    return 0


def add_cli(subparsers) -> None:
    """Register ``uaf encoder`` on an ``argparse`` sub-parser collection."""
    from uaf_mini.utils.arguments import int_at_least, non_negative_int, positive_int

    p = subparsers.add_parser(
        "encoder",
        help="train a task's frozen image encoder on a pretext target and cache its feature maps",
        description=(
            "Train lerobot's ResNet18 backbone once on the master dataset's frames of every camera, with "
            "the objects' start positions (and can colours) as the target, fold its BatchNorm into "
            "FrozenBatchNorm2d, and cache its layer4 maps for every frame. uaf train --encoder OUT then "
            "trains any configuration of the task on the cached maps."
        ),
    )
    p.add_argument("--dataset", required=True, help="root folder of the master LeRobotDataset")
    p.add_argument("--out", required=True, help="encoder folder (must be absent or empty unless --resume)")
    p.add_argument("--scale", default=None, help="smoke | course | paper (default: $UAF_SCALE or course)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    defaults = {
        k: ", ".join(f"{n} {getattr(sc.encoder, k)}" for n, sc in SCALES.items())
        for k in ("steps", "batch_size")
    }
    p.add_argument(
        "--steps",
        type=positive_int,
        default=None,
        help=f"gradient steps (default: the scale's encoder preset, {defaults['steps']})",
    )
    p.add_argument(
        "--batch-size",
        type=int_at_least(2),
        default=None,
        help=f"frames per step, at least 2 for BatchNorm (default: the scale's, {defaults['batch_size']})",
    )
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=None,
        help="train on (and cache) the first N episodes only, as uaf train --episodes N (default: all)",
    )
    p.add_argument("--resume", action="store_true", help="continue an interrupted run")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_cli)
