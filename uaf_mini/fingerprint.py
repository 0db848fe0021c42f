"""A fingerprint of the simulator and the operator, so that results know when they are stale.

A committed result (expert success, a dataset's manifest, a training or an
evaluation run) was made by one version of the simulated workcell and of the
emulated operator. :func:`sim_fingerprint` hashes what decides the data:

* the compiled MuJoCo model of each task (its binary ``mjModel``: geometry,
  masses, joints, actuators, cameras, options);
* the object layout of each task (where objects may start: the cube's region
  at the scale, the can row and its jitter);
* the operator's parameters (:class:`~uaf_mini.teleop.operator.OperatorStyle`
  and the module's choreography constants), and per task the operator's code
  that task runs (the module's syntax tree without docstrings and without the
  other task's planner and constants), so that a change to how the cans are
  placed does not make cube results stale;
* the sensor parameters (:class:`~uaf_mini.sim.sensors.PressureConfig`,
  :class:`~uaf_mini.sim.sensors.TorqueConfig`);
* the code that scores a trial (:mod:`uaf_mini.sim.tasks`: the subtask scores
  and the contact events). Results made before it was hashed carry no such
  entry and are not compared on it.

:func:`stale_reason` compares a stored fingerprint with the current code's; a
chapter that reads a committed result shows a warning when they differ. What
the fingerprints of older results are compared with (the layout of results
made before layouts were hashed, older operator hashes verified equivalent,
each with its verification) is data, not code: ``data/fingerprint_history.json``,
read by :func:`history`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from functools import lru_cache
from pathlib import Path

from uaf_mini.scale import TASKS
from uaf_mini.utils.files import read_json


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _layout(task: str, scale: str) -> str:
    """Hash of where a task's objects may start at a scale."""
    from uaf_mini.sim import scene

    if task == "cube_in_box":
        from uaf_mini.scale import get_scale

        cube_rects = scene.CUBE_REGIONS[get_scale(scale).cube_region]
        return _hash({"cube_rects": cube_rects, "cube_yaw": scene.CUBE_YAW})
    # the slots cap the cans of one colour
    return _hash({"can_row_x": scene.CAN_ROW_X, "can_jitter": scene.CAN_JITTER, "box_slots": scene.BOX_SLOTS})


#: The record of older fingerprints (see :func:`history`).
HISTORY = Path(__file__).resolve().parent.parent / "data" / "fingerprint_history.json"


@lru_cache(maxsize=1)
def history() -> dict:
    """The record of what older results' fingerprints are compared with (``data/fingerprint_history.json``).

    It holds, each with the verification it rests on:

    * ``missing_parts``: for a part that older fingerprints lack (``layout``),
      the values of that time, hashed as the part is hashed today;
    * ``equivalent_operator_code``: per-task operator-code hashes of older code
      verified to drive the operator exactly as the code of a later hash does;
    * ``equivalent_operator``: the same for results made before the per-task
      hashes, which carry only the hash of all the operator's constants.
    """
    return read_json(HISTORY, fix="restore it from the repository")


def _former(part: str) -> dict:
    """Per task, the hash of ``part`` for a stored fingerprint that lacks it (from :func:`history`)."""
    return {task: _hash(values) for task, values in history()["missing_parts"][part]["values"].items()}


def _verified_operator_code(task: str, was: str | None) -> str | None:
    """The newest operator-code hash that code of hash ``was`` was verified to drive as, if any.

    Verifications chain: code verified to drive as a hash that was itself later verified to drive as
    another drives as that one too.
    """
    seen, out = set(), None
    while was is not None and was not in seen:
        seen.add(was)
        was = next(
            (
                e["drives_as"]
                for e in history().get("equivalent_operator_code", [])
                if e["task"] == task and e["was"] == was
            ),
            None,
        )
        out = was if was is not None else out
    return out


def _verified_operator(was: str | None) -> dict:
    """Per task, the operator-code hash an old all-constants hash ``was`` was verified to drive as."""
    for entry in history()["equivalent_operator"]:
        if entry["was"] == was:
            return entry["drives_as"]
    return {}


#: The methods of :class:`~uaf_mini.teleop.operator.EmulatedOperator` that only
#: one task's planner runs.
_PLANNERS = {
    "sort_cans": ("_plan_cans", "_look_again", "_clear_yaw", "_pick_slot", "_reachable"),
    "cube_in_box": ("_plan_cube", "_cube_specs", "_add_spec"),
}


def _drop_docstrings(tree) -> None:
    """Replace every docstring in a syntax tree by ``pass`` (docstrings do not change behaviour)."""
    import ast

    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(getattr(body[0], "value", None), ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            body[0] = ast.Pass()


def _scoring_code() -> str:
    """Hash of the code that scores a trial: :mod:`uaf_mini.sim.tasks` without docstrings."""
    import ast
    import inspect

    from uaf_mini.sim import tasks

    tree = ast.parse(inspect.getsource(tasks))
    _drop_docstrings(tree)
    return _hash(ast.dump(tree))


def _operator_code(task: str) -> str:
    """Hash of the operator code that ``task`` runs (see the module docstring)."""
    import ast
    import inspect

    from uaf_mini.teleop import operator

    tree = ast.parse(inspect.getsource(operator))
    other = {m for t, ms in _PLANNERS.items() if t != task for m in ms}
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef) and node.name == "EmulatedOperator":
            node.body = [n for n in node.body if not (isinstance(n, ast.FunctionDef) and n.name in other)]
    _drop_docstrings(tree)

    def loads(nodes) -> set:
        return {
            n.id
            for node in nodes
            for n in ast.walk(node)
            if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)
        }

    def constant_names(n) -> list:
        if isinstance(n, ast.Assign):
            targets = n.targets
        elif isinstance(n, ast.AnnAssign):
            targets = [n.target]
        else:
            return []
        names = [t.id for t in targets if isinstance(t, ast.Name)]
        return names if names and all(x.isupper() for x in names) else []

    # Drop the upper-case constants that nothing kept reads, until none is
    # left: a constant read only by another dropped constant goes too.
    while True:
        used = loads(tree.body)
        drop = [
            n for n in tree.body if constant_names(n) and not (set(constant_names(n)) & (used - loads([n])))
        ]
        if not drop:
            break
        tree.body = [n for n in tree.body if n not in drop]
    used = loads(tree.body)
    # the values the kept code reads at run time, and the style's defaults
    values = {k: getattr(operator, k) for k in sorted(used) if k.isupper() and hasattr(operator, k)}
    return _hash({"code": ast.dump(tree), "constants": values, "style": asdict(operator.OperatorStyle())})


def _model_hash(task: str, scale: str) -> str:
    import mujoco
    import numpy as np

    from uaf_mini.env import make_env

    env = make_env(task, scale=scale, render_cameras=False)
    buf = np.zeros(mujoco.mj_sizeModel(env.model), np.uint8)
    mujoco.mj_saveModel(env.model, None, buf)
    env.close()
    return hashlib.sha256(buf.tobytes()).hexdigest()[:16]


@lru_cache(maxsize=8)
def _cached(scale: str) -> tuple:
    from uaf_mini.sim.sensors import PressureConfig, TorqueConfig
    from uaf_mini.teleop import operator

    constants = {k: getattr(operator, k) for k in dir(operator) if k.isupper() and not k.startswith("_")}
    fp = {
        "scale": scale,
        "model": {task: _model_hash(task, scale) for task in TASKS},
        "layout": {task: _layout(task, scale) for task in TASKS},
        "operator": _hash({"style": asdict(operator.OperatorStyle()), "constants": constants}),
        "operator_code": {task: _operator_code(task) for task in TASKS},
        "sensors": _hash({"pressure": asdict(PressureConfig()), "torque": asdict(TorqueConfig())}),
        "scoring": _scoring_code(),
    }
    return tuple(sorted((k, json.dumps(v, sort_keys=True)) for k, v in fp.items()))


def sim_fingerprint(scale: str) -> dict:
    """The fingerprint of the simulator and operator at a scale (a small dict of hashes)."""
    return {k: json.loads(v) for k, v in _cached(scale)}


def stale_reason(stored: dict | None, task: str | None = None) -> str | None:
    """Why a result with fingerprint ``stored`` is stale, or ``None`` if it matches the current code.

    Args:
        stored: The fingerprint a result recorded (``manifest["sim_fingerprint"]``).
        task: The task the result is about; only that task's model, layout
            and operator code are compared then (a change to the other task
            does not make it stale). ``None`` compares both.

    A result without a fingerprint (made before fingerprints existed) is
    reported as unknown; one without a ``layout`` entry is compared with the
    layout of that time, and older operator hashes verified equivalent are
    accepted (both recorded in :func:`history`).
    """
    if not stored:
        return "it carries no simulator fingerprint (made before fingerprints were recorded)"
    scale = stored.get("scale", "course")
    now = sim_fingerprint(scale)
    tasks = [task] if task else list(TASKS)
    stored_layout = stored.get("layout") or _former("layout")
    changed = []
    for part, was, is_ in (
        ("model", stored.get("model") or {}, now["model"]),
        ("layout", stored_layout, now["layout"]),
    ):
        if any(was.get(t) != is_.get(t) for t in tasks):
            changed.append(part)
    if "operator_code" in stored:  # per task; results made before it compare the module constants

        def same_operator(t: str) -> bool:
            was, is_ = stored["operator_code"].get(t), now["operator_code"].get(t)
            return was == is_ or _verified_operator_code(t, was) == is_

        if not all(same_operator(t) for t in tasks):
            changed.append("operator")
    elif stored.get("operator") != now.get("operator"):
        verified = _verified_operator(stored.get("operator"))
        if not all(
            now["operator_code"].get(t) in (verified.get(t), _verified_operator_code(t, verified.get(t)))
            for t in tasks
        ):
            changed.append("operator")
    changed += [k for k in ("sensors",) if stored.get(k) != now.get(k)]
    if "scoring" in stored and stored["scoring"] != now["scoring"]:  # recorded since the scoring was hashed
        changed.append("scoring")
    if not changed:
        return None
    return "the simulator has changed since it was made (" + ", ".join(changed) + " differ)"


def safe_fingerprint(scale: str) -> dict | None:
    """:func:`sim_fingerprint`, or ``None`` if it cannot be computed (never raises)."""
    try:
        return sim_fingerprint(scale)
    except Exception:  # a result must be saved even if the fingerprint fails
        return None


def staleness_note(manifest: dict, task: str | None = None) -> str | None:
    """A one-line warning for a committed result whose simulator fingerprint differs from today's.

    Args:
        manifest: The result's manifest (with ``sim_fingerprint`` and its
            ``command``, or a list of ``commands`` run one after the other).
        task: The task the result is about (default: the manifest's ``task``,
            if it names one); only that task's simulator parts are compared.
    """
    task = task or manifest.get("task")
    reason = stale_reason(manifest.get("sim_fingerprint"), task=task if task in TASKS else None)
    if reason is None:
        return None
    command = (
        manifest.get("command") or "; then ".join(manifest.get("commands") or []) or "(no command recorded)"
    )
    return f"warning: this result may be stale: {reason}. Re-make it with: {command}"
