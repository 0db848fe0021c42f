"""Gymnasium environments of the simulated G1 workcell.

``make_env("sort_cans")`` or ``gymnasium.make("uaf_mini/SortCans-v0")`` give an
environment whose observations are exactly the master-dataset layout of
:mod:`uaf_mini.layout`:

* ``observation.images.<camera>``: uint8 ``(H, W, 3)`` for the six cameras;
* ``observation.state``: float32 ``(110,)``;

and whose action is the 30-D vector of absolute joint-position targets. Every
step's ``info`` carries the subtask scores so far, the success rate, the
elapsed time, the return-home flag and the contact events used by the failure
analyses.
"""

from __future__ import annotations

import time
from collections import defaultdict
from dataclasses import dataclass

import gymnasium as gym
import mujoco
import numpy as np

from uaf_mini import layout
from uaf_mini.scale import check_task, get_scale
from uaf_mini.sim import scene as scene_mod
from uaf_mini.sim.kinematics import home_action
from uaf_mini.sim.render import CameraRig
from uaf_mini.sim.robot import actuator_order, joint_dof_addr, joint_qpos_addr
from uaf_mini.sim.sensors import PressureConfig, PressureSensor, TorqueConfig, TorqueEstimator
from uaf_mini.sim.tasks import Task, region_rects
from uaf_mini.sim.tasks import max_duration as task_max_duration

PHYSICS_DT = 0.002
QVEL_NOISE = 0.01  # rad/s, encoder differentiation noise


@dataclass(frozen=True)
class SceneObject:
    """One manipulated object as the simulator knows it (ground truth).

    Attributes:
        name: Body name (``cube``, ``can_0``, ...).
        side: The hand that handles it (``left`` or ``right``).
        box: The box it belongs in.
        colour: The can's colour (``red`` / ``green``), ``None`` for the cube.
        start: Its position after the reset settled (m, world frame).
        position: Its position now (m, world frame).
    """

    name: str
    side: str
    box: str
    colour: str | None
    start: np.ndarray
    position: np.ndarray


@dataclass(frozen=True)
class PrivilegedState:
    """What a scripted operator knows and a policy does not: the true scene.

    The emulated operator reads the world only through this (as the scripted
    policies of the ACT paper read ``env_state``); everything a policy sees
    goes through the observation.

    Attributes:
        task: The task name.
        objects: The objects in the order the task handles them.
        cube_yaw: The cube's yaw at the reset (rad), ``None`` for the cans.
        qpos: A copy of the full MuJoCo ``qpos`` (robot joints and free objects).
        neck_base: Position of the camera neck's yaw joint, the origin of the gaze (m).
    """

    task: str
    objects: tuple[SceneObject, ...]
    cube_yaw: float | None
    qpos: np.ndarray
    neck_base: np.ndarray


class G1TaskEnv(gym.Env):
    """The simulated G1 at the table, for one task.

    Args:
        task: ``sort_cans`` or ``cube_in_box``.
        seed: Seed of the first reset (later resets continue the stream).
        image_size: ``(height, width)`` of the dataset cameras; default from
            the scale.
        fps: Control rate in Hz; default from the scale.
        n_cans: Cans per ``sort_cans`` trial; default from the scale.
        scale: Scale name; default ``UAF_SCALE``.
        render_cameras: Render the six cameras (disable for fast state-only
            rollouts; the image entries are then black).
        pressure: Pressure-sensor parameters.
        pressure_noise: Multiplier of the pressure noise (1 = default model).
        torque: ``tau_est`` model parameters.
        max_duration: Truncation time in seconds; default per task.
        cube_region: The cube's start region: a name in
            :data:`uaf_mini.sim.scene.CUBE_REGIONS` (default from the scale),
            or rectangles ``((x_lo, x_hi), (y_lo, y_hi)), ...``.
        render_mode: ``rgb_array`` renders the overview camera in
            :meth:`render`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        task: str,
        seed: int | None = None,
        image_size=None,
        fps=None,
        n_cans=None,
        scale: str | None = None,
        render_cameras: bool = True,
        pressure: PressureConfig | None = None,
        pressure_noise: float = 1.0,
        torque: TorqueConfig | None = None,
        max_duration: float | None = None,
        cube_region: str | None = None,
        render_mode: str | None = "rgb_array",
        overview_size=(240, 320),
    ):
        check_task(task)
        sc = get_scale(scale)
        self.task_name = task
        self.image_size = self._check_size(image_size if image_size is not None else sc.image_size)
        self.fps = int(fps if fps is not None else sc.fps)
        if self.fps <= 0 or self.fps > 100:
            raise ValueError(f"fps must be between 1 and 100, got {fps}")
        self.n_cans = int(n_cans if n_cans is not None else sc.n_cans) if task == "sort_cans" else 1
        #: The cube's start region: a name in :data:`uaf_mini.sim.scene.CUBE_REGIONS` (the scale's by
        #: default) or rectangles (see :func:`uaf_mini.sim.tasks.region_rects`).
        self.cube_region = cube_region or sc.cube_region
        region_rects(self.cube_region)  # a bad region fails here, before anything is built
        largest = (max(self.image_size[0], overview_size[0]), max(self.image_size[1], overview_size[1]))
        spec, self.scene_info = scene_mod.build_spec(task, n_cans=max(self.n_cans, 1), image_size=largest)
        self.n_sub = max(1, int(round(1.0 / (self.fps * PHYSICS_DT))))
        spec.option.timestep = 1.0 / (self.fps * self.n_sub)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.render_mode = render_mode
        self.metadata = dict(self.metadata, render_fps=self.fps)
        self.render_cameras = render_cameras
        self.overview_size = tuple(overview_size)
        self._rig: CameraRig | None = None
        self._overview_rig: CameraRig | None = None
        self.task = Task(self.model, self.scene_info)
        pcfg = pressure or PressureConfig()
        self.pressure = PressureSensor(self.model, pcfg.scaled(pressure_noise))
        self.torque = TorqueEstimator(self.model, torque)
        self.act_ids = actuator_order(self.model)
        self.ctrl_lo = self.model.actuator_ctrlrange[self.act_ids, 0].astype(np.float32)
        self.ctrl_hi = self.model.actuator_ctrlrange[self.act_ids, 1].astype(np.float32)
        self.qadr = {p: joint_qpos_addr(self.model, layout.PART_JOINTS[p]) for p in layout.PARTS}
        self._neck_body = self.model.body("camera_yaw_link").id
        self.dadr = {p: joint_dof_addr(self.model, layout.PART_JOINTS[p]) for p in layout.PARTS}
        self.max_duration = float(
            max_duration if max_duration is not None else task_max_duration(task, self.n_cans)
        )
        h, w = self.image_size
        spaces = {layout.image_key(c): gym.spaces.Box(0, 255, (h, w, 3), np.uint8) for c in layout.CAMERAS}
        spaces[layout.STATE_KEY] = gym.spaces.Box(-np.inf, np.inf, (layout.STATE_DIM,), np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = gym.spaces.Box(self.ctrl_lo, self.ctrl_hi, dtype=np.float32)
        self.home_action = home_action(self.model, task)
        self._pending_seed = seed
        self._rendered: tuple[str, ...] = tuple(layout.CAMERAS) if render_cameras else ()
        self._black: np.ndarray | None = None
        # The same generators as reset(seed=seed) makes (gymnasium's seeding).
        self._np_random, _ = gym.utils.seeding.np_random(seed)
        self.sensor_rng = self._sensor_rng(seed)
        self.t = 0.0
        self.steps = 0
        self.episode_meta: dict = {}
        self._done_time: float | None = None
        self._left_home = False
        #: Seconds spent in physics, sensors and rendering (read by benchmarks).
        self.timers: dict[str, float] = defaultdict(float)

    @staticmethod
    def _sensor_rng(seed: int | None) -> np.random.Generator:
        """The sensor-noise generator of a trial: its own stream, derived from the seed."""
        return np.random.default_rng(None if seed is None else [int(seed), 1])

    def set_rendered_cameras(self, cameras=None) -> None:
        """Choose which dataset cameras :meth:`step` renders.

        Args:
            cameras: Camera names, or ``None`` for all six. Cameras not in the
                list appear as black images (rendering is about a third of a
                control step, so a policy's rollout renders only what it sees).
                Has no effect when the environment was made with
                ``render_cameras=False``.
        """
        if not self.render_cameras:
            return
        if cameras is None:
            self._rendered = tuple(layout.CAMERAS)
            return
        unknown = [c for c in cameras if c not in layout.CAMERAS]
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown}; the dataset cameras are {list(layout.CAMERAS)}")
        self._rendered = tuple(c for c in layout.CAMERAS if c in cameras)

    @staticmethod
    def _check_size(size) -> tuple[int, int]:
        try:
            h, w = (int(v) for v in size)
        except (TypeError, ValueError):
            raise ValueError(f"image_size must be (height, width), got {size!r}") from None
        if not (8 <= h <= 1080 and 8 <= w <= 1920):
            raise ValueError(
                f"image_size {size!r} is impossible: height must be 8..1080 and width 8..1920 pixels "
                "(the paper recorded 480x640; the course scale uses 96x128)"
            )
        return h, w

    # ------------------------------------------------------------------ setup
    def _set_robot(self, action: np.ndarray) -> None:
        for p in layout.PARTS:
            self.data.qpos[self.qadr[p]] = action[layout.action_slice(p)]
            self.data.qvel[self.dadr[p]] = 0.0
        self.data.ctrl[self.act_ids] = action

    # -------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start a trial. ``seed`` fixes the object layout and all sensor noise."""
        if seed is None:
            seed, self._pending_seed = self._pending_seed, None
        # gymnasium's seeding sets self.np_random (the object layout) from the seed.
        super().reset(seed=seed)
        if seed is not None:
            self.sensor_rng = self._sensor_rng(seed)
        mujoco.mj_resetData(self.model, self.data)
        self._set_robot(self.home_action)
        self.episode_meta = self.task.reset(self.data, self._np_random, self.n_cans, self.cube_region)
        self.episode_meta["seed"] = seed
        mujoco.mj_forward(self.model, self.data)
        # Let the objects settle under gravity with the robot holding still.
        for _ in range(int(0.2 / self.model.opt.timestep)):
            mujoco.mj_step(self.model, self.data)
        for obj in self.task.progress:
            obj.start = self.data.xpos[self.task.obj_body[obj.name]].copy()
        self.pressure.reset()
        self.torque.reset(self.sensor_rng)
        self.t = 0.0
        self.steps = 0
        self._done_time = None
        self._left_home = False
        self.task.update(self.data)
        obs = self._observe()
        return obs, self._info([])

    def step(self, action):
        a = np.asarray(action, dtype=np.float32).reshape(-1)
        if a.shape != (layout.ACTION_DIM,):
            raise ValueError(f"action must have {layout.ACTION_DIM} values, got shape {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action contains NaN or infinite values")
        a = np.clip(a, self.ctrl_lo, self.ctrl_hi)
        self.data.ctrl[self.act_ids] = a
        t0 = time.perf_counter()
        for _ in range(self.n_sub):
            mujoco.mj_step(self.model, self.data)
        self.t += self.n_sub * self.model.opt.timestep
        self.steps += 1
        events = self.task.update(self.data)
        self.timers["physics"] += time.perf_counter() - t0
        finished = self.task.all_placed() and self.task.at_home(self.data)
        if finished and self._done_time is None:
            self._done_time = self.t
        terminated = bool(finished)
        truncated = bool(not terminated and self.t >= self.max_duration - 1e-9)
        obs = self._observe()
        info = self._info(events)
        return obs, float(info["success"]), terminated, truncated, info

    def _info(self, events: list[str]) -> dict:
        at_home = bool(self.task.at_home(self.data))
        if not at_home:
            self._left_home = True
        return {
            "task": self.task_name,
            "elapsed_time": self.t,
            "subtasks": self.task.subtask_scores(),
            "success": self.task.success(),
            # The trial's return to the home pose (0/1 in the paper): the hands
            # left home at some point and are back there now.
            "returned_home": bool(self._left_home and at_home),
            "at_home": at_home,
            "execution_time": self._done_time,
            "events": list(events),
            "event_counts": dict(self.task.events),
        }

    # ---------------------------------------------------------- privileged view
    def privileged_state(self) -> PrivilegedState:
        """The true scene (object poses, joint positions), for the scripted operator only."""
        d = self.data
        objects = tuple(
            SceneObject(
                name=p.name,
                side=p.side,
                box=p.box,
                colour=p.colour,
                start=np.array(p.start, dtype=float),
                position=d.xpos[self.task.obj_body[p.name]].copy(),
            )
            for p in self.task.progress
        )
        yaw = self.episode_meta.get("cube_yaw")
        return PrivilegedState(
            task=self.task_name,
            objects=objects,
            cube_yaw=None if yaw is None else float(yaw),
            qpos=d.qpos.copy(),
            neck_base=d.xpos[self._neck_body].copy(),
        )

    def environment_state(self) -> np.ndarray | None:
        """The true object state of :data:`uaf_mini.layout.ENV_STATE_NAMES` now, float32; ``None`` for a
        task that has none.

        It is recorded beside the sensors (``observation.environment_state``) and read by the privileged
        diagnostic only; it is not part of the observation.
        """
        names = layout.ENV_STATE_NAMES.get(self.task_name)
        if names is None:
            return None
        d, body = self.data, self.task.obj_body[self.task.progress[0].name]
        pos = d.xpos[body]
        w, x, y, z = d.xquat[body]
        yaw = float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))
        rel = [pos - d.site_xpos[self.task.grasp_site[side]] for side in layout.SIDES]
        return np.concatenate([pos, [np.sin(4 * yaw), np.cos(4 * yaw)], *rel]).astype(np.float32)

    # ---------------------------------------------------------- observation
    def state_parts(self) -> layout.StateParts:
        """The current sensor readings as :class:`uaf_mini.layout.StateParts`."""
        d, rng = self.data, self.sensor_rng
        tau = self.torque.read(d, rng)
        pres = self.pressure.read(d, 1.0 / self.fps, rng)
        q = {p: d.qpos[self.qadr[p]].astype(np.float32) for p in layout.PARTS}
        dq = {
            p: (d.qvel[self.dadr[p]] + rng.normal(0, QVEL_NOISE, len(self.dadr[p]))).astype(np.float32)
            for p in layout.PARTS
        }
        return layout.StateParts(
            arm_qpos={s: q[f"{s}_arm"] for s in layout.SIDES},
            arm_qvel={s: dq[f"{s}_arm"] for s in layout.SIDES},
            arm_torque={s: tau[f"{s}_arm"] for s in layout.SIDES},
            hand_qpos={s: q[f"{s}_hand"] for s in layout.SIDES},
            hand_qvel={s: dq[f"{s}_hand"] for s in layout.SIDES},
            hand_torque={s: tau[f"{s}_hand"] for s in layout.SIDES},
            hand_pressure=pres,
            camera_qpos=q["camera"],
        )

    def _observe(self) -> dict:
        t0 = time.perf_counter()
        obs = {layout.STATE_KEY: self.state_parts().to_vector()}
        t1 = time.perf_counter()
        self.timers["sensors"] += t1 - t0
        if self._black is None:
            self._black = np.zeros((*self.image_size, 3), np.uint8)
        if self._rendered and self._rig is None:
            self._rig = CameraRig(self.model, self.image_size)
        for cam in layout.CAMERAS:
            obs[layout.image_key(cam)] = (
                self._rig.render(self.data, cam) if cam in self._rendered else self._black
            )
        if self._rendered:
            self.timers["render"] += time.perf_counter() - t1
        return obs

    def render(self):
        """The overview camera (not part of the dataset), uint8 HxWx3."""
        if self._overview_rig is None:
            self._overview_rig = CameraRig(self.model, self.overview_size)
        return self._overview_rig.render(self.data, layout.OVERVIEW_CAMERA)

    def close(self):
        for rig in (self._rig, self._overview_rig):
            if rig is not None:
                rig.close()
        self._rig = self._overview_rig = None


def make_env(task: str, seed: int | None = None, image_size=None, fps=None, **options) -> G1TaskEnv:
    """Create the environment of a task.

    Args:
        task: ``sort_cans`` or ``cube_in_box``.
        seed: Seed of the first reset.
        image_size: ``(height, width)`` of the six dataset cameras.
        fps: Control rate in Hz.
        **options: Passed to :class:`G1TaskEnv` (``n_cans``, ``scale``,
            ``render_cameras``, ``pressure_noise``, ``max_duration`` ...).
    """
    return G1TaskEnv(task, seed=seed, image_size=image_size, fps=fps, **options)
