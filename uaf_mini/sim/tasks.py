"""Task logic: randomisation, subtask scoring and contact events.

Both tasks score every manipulated object with the paper's four subtasks, each
0 to 1 with partial credit:

============================  ==============================================
subtask                       full credit (partial credit)
============================  ==============================================
``move_to_object``            grasp point within 3 cm of the object (6 cm: 0.5)
``grasp``                     object lifted 2 cm while the hand holds it
                              (hand touches it with two or more pads: 0.5)
``move_to_box``               held object over the correct box (within 6 cm
                              of it: 0.5)
``in_box``                    object resting inside the correct box (on its
                              rim or in the wrong box: 0.25)
============================  ==============================================

The success rate of a trial is the mean of these scores over all objects, as in
the paper's evaluation; the return to the home pose (0/1) and the execution
time are reported beside it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from uaf_mini.sim import scene

SUBTASKS = ("move_to_object", "grasp", "move_to_box", "in_box")
HOME_SITE = {"left": np.array([0.24, 0.22, 0.94]), "right": np.array([0.24, -0.22, 0.94])}
HOME_TOLERANCE = 0.05
LIFT_HEIGHT = 0.02
#: A hand that let an object go is releasing it until it is off the object and
#: its grasp point is this far (m) from the object's centre.
RELEASE_DISTANCE = 0.08


def max_duration(task: str, n_cans: int) -> float:
    """Seconds after which a trial is truncated."""
    return 12.0 * n_cans + 10.0 if task == "sort_cans" else 30.0


def region_rects(region):
    """The rectangles of a cube start region: a name in :data:`~uaf_mini.sim.scene.CUBE_REGIONS`,
    or the rectangles themselves (``((x_lo, x_hi), (y_lo, y_hi)), ...``; a point is a rectangle
    of zero size). Raises a ``ValueError`` that lists the names for anything else."""
    if isinstance(region, str):
        if region not in scene.CUBE_REGIONS:
            raise ValueError(
                f"unknown cube region {region!r}; the regions are {', '.join(scene.CUBE_REGIONS)} "
                "(see uaf_mini.sim.scene.CUBE_REGIONS)"
            )
        return scene.CUBE_REGIONS[region]
    try:
        rects = tuple(((float(x0), float(x1)), (float(y0), float(y1))) for (x0, x1), (y0, y1) in region)
    except (TypeError, ValueError):
        rects = ()
    if not rects or any(x0 > x1 or y0 > y1 for (x0, x1), (y0, y1) in rects):
        raise ValueError(
            f"a cube region is a name ({', '.join(scene.CUBE_REGIONS)}) or rectangles "
            f"((x_lo, x_hi), (y_lo, y_hi)) with lo <= hi, got {region!r}"
        )
    return rects


def sample_region(rng: np.random.Generator, name: str) -> tuple[float, float]:
    """A start point drawn uniformly (by area) from the union of a region's rectangles."""
    rects = region_rects(name)
    areas = np.array([(x[1] - x[0]) * (y[1] - y[0]) for x, y in rects])
    pick = int(rng.choice(len(rects), p=areas / areas.sum())) if len(rects) > 1 and areas.sum() > 0 else 0
    (x0, x1), (y0, y1) = rects[pick]
    return float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1))


def in_region(xy, name: str, margin: float = 0.0) -> bool:
    """Whether a table point lies in a cube region (grown by ``margin`` metres)."""
    x, y = float(xy[0]), float(xy[1])
    return any(
        x0 - margin <= x <= x1 + margin and y0 - margin <= y <= y1 + margin
        for (x0, x1), (y0, y1) in region_rects(name)
    )


@dataclass
class ObjectProgress:
    """Scores and bookkeeping for one manipulated object."""

    name: str
    box: str
    side: str
    colour: str | None
    start: np.ndarray
    scores: dict[str, float] = field(default_factory=lambda: {k: 0.0 for k in SUBTASKS})


class Task:
    """Scores one trial of ``sort_cans`` or ``cube_in_box``.

    Args:
        model: The compiled scene model.
        info: The scene's object and box names.
    """

    def __init__(self, model: mujoco.MjModel, info: scene.SceneInfo):
        self.model = model
        self.info = info
        self.name = info.task
        self.obj_body = {o: model.body(o).id for o in info.objects}
        self.obj_geom = {o: model.geom(f"{o}_geom").id for o in info.objects}
        self.obj_qadr = {o: model.jnt_qposadr[model.joint(f"{o}_free").id] for o in info.objects}
        self.obj_dadr = {o: model.jnt_dofadr[model.joint(f"{o}_free").id] for o in info.objects}
        self.geom_obj = {g: o for o, g in self.obj_geom.items()}
        self.box_centre = {}
        self.box_half = {}
        boxes = scene.SORT_BOXES if self.name == "sort_cans" else {"box": scene.CUBE_BOX}
        for key, (c, h) in boxes.items():
            bname = f"box_{key}" if self.name == "sort_cans" else "box"
            self.box_centre[bname] = np.array(c)
            self.box_half[bname] = np.array(h)
        self.table_geom = model.geom("table_top").id
        self.box_height = scene.BOX_HEIGHT if self.name == "sort_cans" else scene.CUBE_BOX_HEIGHT
        self.rim_geoms = {i for i in range(model.ngeom) if "_rim_" in (model.geom(i).name or "")}
        self.robot_geom_side = {}
        for i in range(model.ngeom):
            bname = model.body(model.geom_bodyid[i]).name
            for side in ("left", "right"):
                if bname.startswith(side + "_"):
                    self.robot_geom_side[i] = side
        self.grasp_site = {
            s: model.site(f"{s}_{'grasp' if self.name == 'sort_cans' else 'pinch'}").id
            for s in ("left", "right")
        }
        self.progress: list[ObjectProgress] = []
        self.events: dict[str, int] = {}
        self._active_contacts: set = set()
        self._letting_go: dict[str, str] = {}  # object -> the side that last held it, while it still touches
        self.meta: dict = {}

    # ------------------------------------------------------------------ reset
    def reset(self, data: mujoco.MjData, rng: np.random.Generator, n_cans: int, cube_region="course") -> dict:
        """Place the objects for a new trial and return its metadata.

        Args:
            data: The simulation state to write the object poses into.
            rng: The layout generator of the trial.
            n_cans: Cans on the table (``sort_cans``).
            cube_region: The cube's start region (``cube_in_box``): a name in
                :data:`uaf_mini.sim.scene.CUBE_REGIONS` or rectangles, see
                :func:`region_rects`.
        """
        self.events = {"rim_contact": 0, "placed_object_contact": 0, "table_contact_while_holding": 0}
        self._active_contacts = set()
        self._letting_go = {}
        self.progress = []
        if self.name == "sort_cans":
            ys = scene.can_row_y(n_cans)
            # A random colour sequence with both colours present and at most
            # as many cans of one colour as a box has slots.
            cap = min(len(scene.BOX_SLOTS), n_cans - 1) if n_cans >= 2 else 1
            while True:
                colours = [str(c) for c in rng.choice(["red", "green"], size=n_cans)]
                if n_cans < 2 or max(colours.count("red"), colours.count("green")) <= cap:
                    break
            for i, o in enumerate(self.info.objects):
                if i < n_cans:
                    jitter = rng.uniform(-scene.CAN_JITTER, scene.CAN_JITTER, size=2)
                    pos = np.array(
                        [
                            scene.CAN_ROW_X + jitter[0],
                            ys[i] + jitter[1],
                            scene.TABLE_TOP + scene.CAN_HALF_HEIGHT,
                        ]
                    )
                    self.model.geom_rgba[self.obj_geom[o]] = scene.CAN_COLOURS[colours[i]]
                    side = "left" if pos[1] > 0 else "right"
                    self.progress.append(ObjectProgress(o, f"box_{colours[i]}", side, colours[i], pos.copy()))
                else:  # unused cans wait off the table
                    pos = np.array([0.0, 1.5 + 0.1 * i, 0.055])
                self._set_pose(data, o, pos)
            self.meta = {
                "colours": [p.colour for p in self.progress],
                "object_positions": [p.start.tolist() for p in self.progress],
            }
        else:
            x, y = sample_region(rng, cube_region)
            pos = np.array([x, y, scene.TABLE_TOP + scene.CUBE_HALF])
            yaw = rng.uniform(-scene.CUBE_YAW, scene.CUBE_YAW)
            self._set_pose(data, "cube", pos, yaw)
            side = "left" if y > 0 else "right"
            self.progress.append(ObjectProgress("cube", "box", side, None, pos.copy()))
            self.meta = {
                "object_positions": [pos.tolist()],
                "cube_yaw": float(yaw),
                "cube_region": cube_region if isinstance(cube_region, str) else region_rects(cube_region),
            }
        return dict(self.meta)

    def _set_pose(self, data, obj, pos, yaw: float = 0.0):
        a = self.obj_qadr[obj]
        data.qpos[a : a + 3] = pos
        data.qpos[a + 3 : a + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
        d = self.obj_dadr[obj]
        data.qvel[d : d + 6] = 0.0

    # ----------------------------------------------------------------- update
    def _in_footprint(self, xy, box, margin=0.0) -> bool:
        c, h = self.box_centre[box], self.box_half[box]
        return bool(np.all(np.abs(np.asarray(xy) - c) <= h + margin))

    def _dist_to_footprint(self, xy, box) -> float:
        c, h = self.box_centre[box], self.box_half[box]
        d = np.maximum(np.abs(np.asarray(xy) - c) - h, 0.0)
        return float(np.linalg.norm(d))

    def update(self, data: mujoco.MjData) -> list[str]:
        """Update the scores from the current state; return new contact events.

        Contact events count bumps, not the task's own contacts: the table
        under an object counts only once the object has been lifted (not
        while the hand closes on it where it stands), and the pads of the
        hand that just let an object go do not count as touching a placed
        object until they have come off it and the hand has moved
        :data:`RELEASE_DISTANCE` away.
        """
        touching: dict[str, set] = {o: set() for o in self.obj_geom}
        new_events: list[str] = []
        current: set = set()
        placed = {p.name for p in self.progress if p.scores["in_box"] >= 1.0}
        holder = {o: self._holder(o, data) for o in self.obj_geom}
        holding = {o for o, side in holder.items() if side is not None}
        for o in holding:
            self._letting_go[o] = holder[o]
        lifted = {p.name for p in self.progress if p.scores["grasp"] >= 1.0}
        still_touching: set = set()
        for i in range(data.ncon):
            c = data.contact[i]
            g1, g2 = c.geom1, c.geom2
            for ga, gb in ((g1, g2), (g2, g1)):
                if ga in self.geom_obj and gb in self.robot_geom_side:
                    touching[self.geom_obj[ga]].add(gb)
                    if self._letting_go.get(self.geom_obj[ga]) == self.robot_geom_side[gb]:
                        still_touching.add(self.geom_obj[ga])
                is_actor = ga in self.robot_geom_side or (
                    ga in self.geom_obj and self.geom_obj[ga] in holding
                )
                if not is_actor:
                    continue
                if gb in self.rim_geoms:
                    current.add(("rim_contact", ga, gb))
                if (
                    gb == self.table_geom
                    and ga in self.geom_obj
                    and self.geom_obj[ga] in holding
                    and self.geom_obj[ga] in lifted
                ):
                    current.add(("table_contact_while_holding", ga, gb))
                if (
                    gb in self.geom_obj
                    and self.geom_obj[gb] in placed
                    and self.geom_obj.get(ga) != self.geom_obj[gb]
                    and not (
                        ga in self.robot_geom_side
                        and self._letting_go.get(self.geom_obj[gb]) == self.robot_geom_side[ga]
                    )
                ):
                    current.add(("placed_object_contact", ga, gb))
        for o, side in list(self._letting_go.items()):
            # The release ends when the hand is off the object and has moved away from it.
            away = (
                np.linalg.norm(data.site_xpos[self.grasp_site[side]] - data.xpos[self.obj_body[o]])
                > RELEASE_DISTANCE
            )
            if o not in holding and o not in still_touching and away:
                del self._letting_go[o]
        for ev in current - self._active_contacts:
            self.events[ev[0]] += 1
            new_events.append(ev[0])
        self._active_contacts = current
        for p in self.progress:
            pos = data.xpos[self.obj_body[p.name]]
            site = data.site_xpos[self.grasp_site[p.side]]
            dist = self._dist_to_object(p.name, site, data)
            s = p.scores
            s["move_to_object"] = max(
                s["move_to_object"], 1.0 if dist <= 0.03 else 0.5 if dist <= 0.06 else 0.0
            )
            n_touch = len(touching[p.name])
            lifted = pos[2] - p.start[2] >= LIFT_HEIGHT
            held = p.name in holding
            if held and lifted:
                s["grasp"] = 1.0
            elif n_touch >= 2:
                s["grasp"] = max(s["grasp"], 0.5)
            if held and lifted:
                if self._in_footprint(pos[:2], p.box):
                    s["move_to_box"] = 1.0
                elif self._dist_to_footprint(pos[:2], p.box) <= 0.06:
                    s["move_to_box"] = max(s["move_to_box"], 0.5)
            resting = (not held) and np.linalg.norm(
                data.qvel[self.obj_dadr[p.name] : self.obj_dadr[p.name] + 3]
            ) < 0.05
            if resting:
                # Resting inside the footprint, not stacked above the rim.
                inside = (
                    self._in_footprint(pos[:2], p.box) and pos[2] < scene.TABLE_TOP + self.box_height + 0.01
                )
                if inside:
                    s["in_box"] = 1.0
                else:
                    on_rim = (
                        self._dist_to_footprint(pos[:2], p.box) <= 0.02 and pos[2] > scene.TABLE_TOP + 0.02
                    )
                    other = [b for b in self.box_centre if b != p.box and self._in_footprint(pos[:2], b)]
                    s["in_box"] = 0.25 if (on_rim or other) else 0.0
        return new_events

    def _dist_to_object(self, obj: str, point: np.ndarray, data: mujoco.MjData) -> float:
        """Distance from a point to the object's axis (cans) or centre (cube)."""
        pos = data.xpos[self.obj_body[obj]]
        if self.name != "sort_cans":
            return float(np.linalg.norm(point - pos))
        axis = data.xmat[self.obj_body[obj]].reshape(3, 3)[:, 2]
        t = float(np.clip(np.dot(point - pos, axis), -scene.CAN_HALF_HEIGHT, scene.CAN_HALF_HEIGHT))
        return float(np.linalg.norm(point - (pos + t * axis)))

    def _holder(self, obj: str, data: mujoco.MjData) -> str | None:
        """The hand (``left``/``right``) whose pads touch the object on opposite sides, or ``None``."""
        gid = self.obj_geom[obj]
        sides: dict[str, set] = {}
        for i in range(data.ncon):
            c = data.contact[i]
            other = c.geom2 if c.geom1 == gid else c.geom1 if c.geom2 == gid else None
            if other is None or other not in self.robot_geom_side:
                continue
            body = self.model.body(self.model.geom_bodyid[other]).name
            finger = (
                "thumb" if "thumb" in body else "finger" if ("middle" in body or "index" in body) else "palm"
            )
            sides.setdefault(self.robot_geom_side[other], set()).add(finger)
        for side, fingers in sides.items():
            if {"thumb", "finger"} <= fingers:
                return side
        return None

    # ---------------------------------------------------------------- queries
    def at_home(self, data: mujoco.MjData) -> bool:
        """Both grasp points within 5 cm of their home positions."""
        return all(
            np.linalg.norm(data.site_xpos[self.grasp_site[s]] - HOME_SITE[s]) <= HOME_TOLERANCE
            for s in ("left", "right")
        )

    def all_placed(self) -> bool:
        return all(p.scores["in_box"] >= 1.0 for p in self.progress)

    def success(self) -> float:
        """Mean of the four subtask scores over all objects (0 to 1)."""
        if not self.progress:
            return 0.0
        return float(np.mean([[p.scores[k] for k in SUBTASKS] for p in self.progress]))

    def subtask_scores(self) -> list[dict[str, float]]:
        return [dict(p.scores) for p in self.progress]
