"""The workcell: table, boxes and objects around the simulated G1.

Coordinates: world x points forward from the robot, y to its left, z up; the
robot's pelvis stands at the origin. The table top is at :data:`TABLE_TOP`.

``sort_cans``: up to six cans stand in a row at predictable positions; each
hand serves the cans on its side and drops them into the red box (left) or the
green box (right) by colour, so every hand has two transport paths.

``cube_in_box``: one small cube anywhere in the reachable workspace and one box
beyond the cube's region, on the robot's midline.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from uaf_mini.sim.robot import WORLD_CONAFFINITY, WORLD_CONTYPE, add_g1

TABLE_TOP = 0.76
TABLE_X = (0.16, 0.72)
TABLE_HALF_Y = 0.48

CAN_RADIUS = 0.033  # a 330 ml drink can
CAN_HALF_HEIGHT = 0.055
CAN_MASS = 0.10
#: Friction of the cans' painted aluminium. It takes priority over the pads'
#: rubber (2.0) so that a can does not wedge between the middle and index
#: fingers when the thumb lets go.
CAN_FRICTION = 0.9
CAN_ROW_X = 0.40
#: Uniform jitter (m) of each can's start position in x and y.
CAN_JITTER = 0.006
CAN_COLOURS = {"red": (0.80, 0.12, 0.10, 1.0), "green": (0.12, 0.62, 0.18, 1.0)}

CUBE_HALF = 0.0075  # 15 mm cube, as in the paper
CUBE_MASS = 0.02
CUBE_RGBA = (0.95, 0.75, 0.10, 1.0)

BOX_WALL = 0.006
BOX_FLOOR = 0.006  # thickness of a box's floor slab
BOX_HEIGHT = 0.055
#: Box centres (x, y) and inner half sizes (x, y), per task.
SORT_BOXES = {
    "red": ((0.250, 0.105), (0.09, 0.10)),
    "green": ((0.250, -0.105), (0.09, 0.10)),
}
CUBE_BOX = ((0.425, 0.0), (0.045, 0.075))
CUBE_BOX_HEIGHT = 0.045
BOX_RGBA = {"red": (0.65, 0.25, 0.22, 1.0), "green": (0.25, 0.55, 0.28, 1.0), "box": (0.45, 0.35, 0.25, 1.0)}

#: Where the cube may start, by region name: a union of axis-aligned table
#: rectangles ``((x_lo, x_hi), (y_lo, y_hi))`` in metres (robot frame; y > 0 is
#: the robot's left, where the left hand picks). A scale names the region it
#: trains on (:attr:`uaf_mini.scale.Scale.cube_region`). The borders were drawn
#: on a map of the operator's success over a 2 cm grid
#: (``scripts/cube_reach.py``; the chapter *Course-scale results* shows the map and the
#: operator's mean and lowest success inside each region):
#:
#: * ``workspace``: the region in which the operator reaches and mostly
#:   completes the task -- in front of the box and beside it, not in the strip
#:   right in front of the box's near wall. The paper randomises the cube
#:   "across the entire workspace"; the paper scale uses it.
#: * ``course``: two 6 x 12 cm patches, one per hand, inside the workspace and
#:   clear of the centre line where the picking hand switches; the course and
#:   smoke scales use it (60 demonstrations cover it far more densely).
#: * ``held_out``: a strip nearer the robot than any training region, used only
#:   for an out-of-distribution check (``uaf eval --cube-region held_out``);
#:   no scale records there.
CUBE_REGIONS: dict[str, tuple[tuple[tuple[float, float], tuple[float, float]], ...]] = {
    "workspace": (
        ((0.24, 0.33), (-0.22, 0.22)),
        ((0.33, 0.37), (0.11, 0.21)),
        ((0.33, 0.37), (-0.21, -0.11)),
    ),
    "course": (
        ((0.26, 0.32), (0.06, 0.18)),
        ((0.26, 0.32), (-0.18, -0.06)),
    ),
    "held_out": (((0.20, 0.235), (-0.16, 0.16)),),
}
#: The one region used before regions were named: the cube results kept in
#: ``data/course_eval/former_region`` were made with it, and the evaluation
#: chapter draws it beside today's regions.
FORMER_CUBE_REGION = (((0.25, 0.35), (-0.20, 0.20)),)
CUBE_YAW = 0.5  # the cube's yaw is drawn from [-CUBE_YAW, CUBE_YAW]

MAX_CANS = 6
#: Drop slots inside a sort_cans box, relative to its centre (x, y): a
#: triangle of three cans, two in the near row and one in the far row. The far
#: can stands 3.6 cm from each near can edge to edge, so that a hand lowering
#: a can into one slot keeps its fingers off the cans in the others; the cans
#: keep 1.2 cm to the near wall, 1.7 cm to the far wall and 1 cm to the side
#: walls of a box 18 x 20 cm inside, which leaves no room for a fourth can
#: with the three-finger hand around it. A trial has at most three cans of one
#: colour.
BOX_SLOTS = ((0.040, 0.0), (-0.045, -0.057), (-0.045, 0.057))


def can_row_y(n_cans: int) -> np.ndarray:
    """The predictable y positions of the cans, from the robot's left to right."""
    if not 1 <= n_cans <= MAX_CANS:
        raise ValueError(f"sort_cans supports 1 to {MAX_CANS} cans, got {n_cans}")
    if n_cans == 1:
        return np.array([0.06])
    pitch = 0.085 if n_cans > 4 else 0.10
    ys = (np.arange(n_cans) - (n_cans - 1) / 2.0) * pitch
    return ys[::-1].copy()


@dataclass(frozen=True)
class SceneInfo:
    """Names of what a scene contains, for the task logic."""

    task: str
    objects: tuple[str, ...]
    boxes: tuple[str, ...]


def _world_geom(body, **kw):
    kw.setdefault("contype", WORLD_CONTYPE)
    kw.setdefault("conaffinity", WORLD_CONAFFINITY)
    return body.add_geom(**kw)


def _add_box(wb, name: str, centre, inner_half, rgba, height: float = BOX_HEIGHT) -> None:
    x, y = centre
    hx, hy = inner_half
    body = wb.add_body(name=name, pos=[x, y, TABLE_TOP])
    t, h = BOX_WALL, height / 2
    _world_geom(
        body,
        name=f"{name}_floor",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx + t, hy + t, BOX_FLOOR / 2],
        pos=[0, 0, BOX_FLOOR / 2],
        rgba=rgba,
    )
    walls = {
        "front": ([hx + t, t / 2, h], [0, hy + t / 2, h]),
        "back": ([hx + t, t / 2, h], [0, -hy - t / 2, h]),
        "left": ([t / 2, hy, h], [hx + t / 2, 0, h]),
        "right": ([t / 2, hy, h], [-hx - t / 2, 0, h]),
    }
    for wname, (size, pos) in walls.items():
        _world_geom(
            body, name=f"{name}_rim_{wname}", type=mujoco.mjtGeom.mjGEOM_BOX, size=size, pos=pos, rgba=rgba
        )
    body.add_site(name=f"{name}_centre", pos=[0, 0, height], size=[0.005, 0, 0], rgba=[0, 0, 0, 0])


def build_spec(task: str, n_cans: int = MAX_CANS, image_size=(96, 128)) -> tuple[mujoco.MjSpec, SceneInfo]:
    """Build the MjSpec of a task's workcell with the G1 in it.

    Args:
        task: ``sort_cans`` or ``cube_in_box``.
        n_cans: Number of cans for ``sort_cans``.
        image_size: Largest ``(height, width)`` any renderer will ask for.
    """
    spec = mujoco.MjSpec()
    _set_options(spec, image_size)
    wb = spec.worldbody
    _add_room(wb)
    if task == "sort_cans":
        objects, boxes = _add_cans(wb, n_cans)
    elif task == "cube_in_box":
        objects, boxes = _add_cube(wb)
    else:
        raise ValueError(f"unknown task '{task}'. Available tasks: sort_cans, cube_in_box.")
    add_g1(spec)
    return spec, SceneInfo(task=task, objects=objects, boxes=boxes)


def _set_options(spec: mujoco.MjSpec, image_size) -> None:
    """Physics options and the offscreen renderer's settings (fast on a CPU)."""
    spec.compiler.degree = False
    # The physics timestep is set by the environment (uaf_mini.env.PHYSICS_DT and the control rate).
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
    spec.option.noslip_iterations = 3  # keeps fingertip pinches from creeping
    h, w = image_size
    spec.visual.global_.offwidth = max(640, int(w))
    spec.visual.global_.offheight = max(480, int(h))
    spec.visual.quality.offsamples = 0  # no MSAA: ~30x faster offscreen rendering on CPU
    spec.visual.quality.shadowsize = 0
    # Coarser tessellation of capsules, cylinders and spheres: at 96x128 the
    # difference is invisible and a frame renders about 2.5x faster on CPU.
    spec.visual.quality.numslices = 12
    spec.visual.quality.numstacks = 6
    spec.visual.quality.numquads = 1
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]


def _add_room(wb) -> None:
    """The light, the floor, the table (top slab and four legs) and the overview camera."""
    wb.add_light(
        name="sun",
        pos=[0.3, 0.2, 2.5],
        dir=[-0.1, -0.1, -1],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        castshadow=False,
        diffuse=[0.6, 0.6, 0.6],
    )
    _world_geom(
        wb, name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], rgba=[0.42, 0.44, 0.47, 1]
    )
    tx0, tx1 = TABLE_X
    table = wb.add_body(name="table", pos=[(tx0 + tx1) / 2, 0, TABLE_TOP])
    _world_geom(
        table,
        name="table_top",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[(tx1 - tx0) / 2, TABLE_HALF_Y, 0.02],
        pos=[0, 0, -0.02],
        rgba=[0.86, 0.84, 0.80, 1],
        friction=[0.9, 0.02, 0.002],
    )
    for sx in (-1, 1):
        for sy in (-1, 1):
            _world_geom(
                table,
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                size=[0.02, (TABLE_TOP - 0.04) / 2, 0],
                pos=[sx * ((tx1 - tx0) / 2 - 0.04), sy * (TABLE_HALF_Y - 0.04), -TABLE_TOP / 2 - 0.02],
                rgba=[0.3, 0.3, 0.3, 1],
                contype=0,
                conaffinity=0,
            )
    wb.add_camera(
        name="overview", pos=[1.25, 0.55, 1.45], xyaxes=[-0.40, 0.92, 0, -0.45, -0.2, 0.87], fovy=48
    )


def _add_cans(wb, n_cans: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The sort_cans boxes and a row of ``n_cans`` cans; the names of the cans and of the boxes."""
    for colour, (centre, half) in SORT_BOXES.items():
        _add_box(wb, f"box_{colour}", centre, half, BOX_RGBA[colour])
    objects = []
    for i, y in enumerate(can_row_y(n_cans)):
        b = wb.add_body(name=f"can_{i}", pos=[CAN_ROW_X, float(y), TABLE_TOP + CAN_HALF_HEIGHT])
        b.add_freejoint(name=f"can_{i}_free")
        _world_geom(
            b,
            name=f"can_{i}_geom",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[CAN_RADIUS, CAN_HALF_HEIGHT, 0],
            mass=CAN_MASS,
            rgba=CAN_COLOURS["red"],
            friction=[CAN_FRICTION, 0.02, 0.002],
            condim=4,
            priority=1,
        )
        objects.append(f"can_{i}")
    return tuple(objects), tuple(f"box_{c}" for c in SORT_BOXES)


def _add_cube(wb) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The cube_in_box box and the cube; the names of the cube and of the box."""
    _add_box(wb, "box", CUBE_BOX[0], CUBE_BOX[1], BOX_RGBA["box"], height=CUBE_BOX_HEIGHT)
    b = wb.add_body(name="cube", pos=[0.36, 0.12, TABLE_TOP + CUBE_HALF])
    b.add_freejoint(name="cube_free")
    _world_geom(
        b,
        name="cube_geom",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[CUBE_HALF] * 3,
        mass=CUBE_MASS,
        rgba=CUBE_RGBA,
        friction=[2.0, 0.05, 0.003],
        condim=4,
    )
    return ("cube",), ("box",)
