"""Replay trials of a finished evaluation with close-up frames of the object, to look at them.

An evaluation folder keeps, per trial, the trajectory of the hands and the objects
(``trajectories/seed_<s>.npz``) and two short GIFs for the whole evaluation. To look at a
particular trial -- to label it by eye, as the hovering chapter's check of its stall detector
does -- :func:`replay` runs the trial's group again with the same checkpoint (its files' hashes
must be those of ``eval.json``), the same environment settings, seeds, batch and execution, and
keeps the overview frames. The simulation and the policy are deterministic, so the replayed
trial is the evaluated one; :class:`Replayed` says how far its paths came from the stored ones,
so that a reader can check it. The frames are close-ups: the overview camera shows the whole
table, where a 4 cm cube and a hand hovering a few centimetres from it are a few pixels, so each
frame is two views of a free camera aimed at the task's current object (:data:`CLOSEUP`), one
from the side and one from the front.

:func:`contact_sheet` lays a trial's frames out in one image, with the time of each.
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: The close-up views of a frame: (azimuth, elevation) in degrees of a free camera at
#: :data:`CLOSEUP_DISTANCE` (m) from a point :data:`CLOSEUP_ABOVE` (m) above the current object.
CLOSEUP = ((90.0, -20.0), (180.0, -20.0))
CLOSEUP_DISTANCE = 0.32
CLOSEUP_ABOVE = 0.04
#: Size (height, width) of one view.
VIEW_SIZE = (180, 240)


class _Closeups:
    """A callback of :func:`~uaf_mini.rollout.rollout_batch`: the close-up views every ``every`` ticks."""

    def __init__(self, env, every: int):
        import mujoco

        self.env, self.every, self.tick, self.frames = env, every, 0, []
        self.renderer = mujoco.Renderer(env.model, *VIEW_SIZE)

    def __call__(self, obs, action, info) -> None:
        if self.tick % self.every == 0:
            self.frames.append(self.render())
        self.tick += 1

    def render(self) -> np.ndarray:
        import mujoco

        # the first object not yet in its box (the cube; the can being handled)
        progress = self.env.task.progress
        k = next((j for j, p in enumerate(progress) if p.scores["in_box"] < 1.0), len(progress) - 1)
        target = self.env.privileged_state().objects[k].position + np.array([0.0, 0.0, CLOSEUP_ABOVE])
        views = []
        for azimuth, elevation in CLOSEUP:
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.lookat[:] = target
            cam.distance, cam.azimuth, cam.elevation = CLOSEUP_DISTANCE, azimuth, elevation
            self.renderer.update_scene(self.env.data, camera=cam)
            views.append(self.renderer.render().copy())
        return np.concatenate(views, axis=1)

    def close(self) -> None:
        self.renderer.close()


@dataclass
class Replayed:
    """One replayed trial.

    Attributes:
        trial: Its index in the evaluation.
        seed: Its trial seed.
        frames: Close-up frames (``(H, W, 3)`` uint8, the views of :data:`CLOSEUP` side by side), one
            every ``frame_dt`` seconds from the start.
        frame_dt: Seconds between two frames.
        deviation_m: Largest difference (m) between a replayed and a stored coordinate of a hand or
            an object over the trial (0 when the replay is the evaluated trial; ``inf`` for a trial
            of another length).
        success: The replayed trial's success.
    """

    trial: int
    seed: int
    frames: list[np.ndarray]
    frame_dt: float
    deviation_m: float
    success: float


@contextmanager
def _torch_threads(folder: Path):
    """Torch's intra-op threads set to those the evaluation ran with (its manifest's ``torch_threads``):
    another count sums the policy's products in another order, and its actions differ in the last bits."""
    import torch

    summary = folder / "summary.json"
    manifest = json.loads(summary.read_text()).get("manifest", {}) if summary.is_file() else {}
    before, want = torch.get_num_threads(), manifest.get("torch_threads")
    if want:
        torch.set_num_threads(int(want))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _read_identity(folder: Path) -> dict:
    path = folder / "eval.json"
    if not path.is_file():
        raise FileNotFoundError(f"{folder} holds no eval.json; give a folder written by `uaf eval`")
    return json.loads(path.read_text())


def _agents_as_evaluated(identity: dict, checkpoint: Path, device: str):
    """The agents of the evaluation: its checkpoint (with the same files) executed as ``execution`` says."""
    from uaf_mini.evaluation.evaluate import _make_agents, describe_target
    from uaf_mini.utils.files import hash_files

    target = describe_target(checkpoint)
    if target.checkpoint is None:
        raise ValueError("the operator's evaluations need no replay: run the operator on the seed instead")
    if identity.get("weights") and hash_files(target.checkpoint) != identity["weights"]:
        raise ValueError(
            f"the files of {target.checkpoint} are not those the evaluation ran (eval.json's weights "
            "differ); give the checkpoint it was made with"
        )
    ex = identity.get("execution") or {}
    latent = ex.get("latent", "zero")
    blank = tuple(ex.get("blank_cameras", ()))
    agents = _make_agents(target, device, None, None, latent, blank)
    if agents.execution != ex:  # the evaluation overrode the checkpoint's chunk execution
        coeff = ex.get("temporal_ensemble_coeff")
        n_act = ex.get("n_action_steps") if coeff is None else None
        agents = _make_agents(target, device, "off" if coeff is None else coeff, n_act, latent, blank)
    if {k: v for k, v in agents.execution.items() if k != "latent_seed"} != {
        k: v for k, v in ex.items() if k != "latent_seed"
    }:
        raise ValueError(f"cannot execute the checkpoint as evaluated: {ex}")
    return agents


def replay(
    folder: str | Path,
    trials: list[int],
    checkpoint: str | Path | None = None,
    frame_every: int = 5,
    device: str = "cpu",
) -> list[Replayed]:
    """Run trials of an evaluation again, keeping close-up frames, with torch's threads as evaluated.

    Args:
        folder: The evaluation folder (``eval.json``, ``trajectories/``).
        trials: Indices of the trials to replay; each is run in its whole group of ``batch``
            trials (the lockstep batch decides the policy's forward passes).
        checkpoint: The checkpoint folder (default: the one ``eval.json`` names).
        frame_every: Control ticks between two frames.
        device: Torch device of the policy.

    Returns:
        The replayed trials, in the order given.

    Raises:
        FileNotFoundError: No evaluation or checkpoint there.
        ValueError: A trial index out of range, or a checkpoint whose files differ from the evaluated.
    """
    folder = Path(folder)
    identity = _read_identity(folder)
    seeds, batch = list(identity["seeds"]), int(identity["batch"])
    bad = [i for i in trials if not 0 <= int(i) < len(seeds)]
    if bad:
        raise ValueError(
            f"trials {bad} are not in the evaluation (it has {len(seeds)}: 0 to {len(seeds) - 1})"
        )
    agents = _agents_as_evaluated(identity, Path(checkpoint or identity["checkpoint"]), device)
    out: dict[int, Replayed] = {}
    with _torch_threads(folder):
        for g0 in sorted({int(i) // batch * batch for i in trials}):
            out |= _replay_group(
                folder, identity, agents, list(range(g0, min(g0 + batch, len(seeds)))), frame_every
            )
    return [out[int(i)] for i in trials]


def _replay_group(
    folder: Path, identity: dict, agents, idx: list[int], frame_every: int
) -> dict[int, Replayed]:
    """Replay the group of trials ``idx`` (a whole lockstep batch of the evaluation)."""
    from uaf_mini.env import make_env
    from uaf_mini.rollout import rollout_batch

    seeds = identity["seeds"]
    env_kw = dict(identity["env"], image_size=tuple(identity["env"]["image_size"]))
    envs = [make_env(identity["task"], **env_kw) for _ in idx]
    views = [_Closeups(e, frame_every) for e in envs]
    try:
        res = rollout_batch(
            envs, [seeds[i] for i in idx], trajectory=True, callbacks=views, **agents.for_group(envs)
        )
    finally:
        for v, e in zip(views, envs):
            v.close()
            e.close()
    out: dict[int, Replayed] = {}
    for i, r, v in zip(idx, res, views):
        stored = np.load(folder / "trajectories" / f"seed_{r.seed}.npz")
        now = r.trajectory.arrays()
        n = min(len(now["t"]), len(stored["t"]))
        dev = max(
            float(np.abs(now[k][:n] - stored[k][:n]).max()) for k in now if k.startswith(("ee_", "object_"))
        )
        if len(now["t"]) != len(stored["t"]):
            dev = float("inf")  # a trial of another length is another trial
        out[i] = Replayed(i, r.seed, v.frames, frame_every / env_kw["fps"], dev, float(r.success))
    return out


def contact_sheet(
    frames: list[np.ndarray], frame_dt: float, columns: int = 6, times: list[float] | None = None
) -> np.ndarray:
    """The frames in rows of ``columns``, each stamped with its time in seconds (top left): ``k *
    frame_dt`` for frame ``k``, or ``times[k]`` when given."""
    from PIL import Image, ImageDraw

    if not frames:
        raise ValueError("no frames to lay out")
    h, w = frames[0].shape[:2]
    rows = -(-len(frames) // columns)
    sheet = Image.new("RGB", (columns * w, rows * h), "white")
    draw = ImageDraw.Draw(sheet)
    for k, f in enumerate(frames):
        x, y = (k % columns) * w, (k // columns) * h
        sheet.paste(Image.fromarray(f), (x, y))
        draw.rectangle([x, y, x + 44, y + 14], fill="black")
        draw.text((x + 3, y + 2), f"{times[k] if times else k * frame_dt:5.1f} s", fill="white")
    return np.asarray(sheet)
