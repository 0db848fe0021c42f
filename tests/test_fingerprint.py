"""Committed results carry a fingerprint of the simulator and operator; a changed simulator is detected."""

from __future__ import annotations

import inspect

import pytest

from uaf_mini import fingerprint
from uaf_mini.fingerprint import safe_fingerprint, staleness_note
from uaf_mini.utils.manifest import make_manifest


@pytest.fixture(autouse=True)
def _fresh_cache():
    fingerprint._cached.cache_clear()
    yield
    fingerprint._cached.cache_clear()


def test_fingerprint_is_stable_and_matches_itself():
    a = fingerprint.sim_fingerprint("smoke")
    fingerprint._cached.cache_clear()
    b = fingerprint.sim_fingerprint("smoke")
    assert a == b
    assert set(a["model"]) == {"sort_cans", "cube_in_box"}
    assert fingerprint.stale_reason(a) is None
    m = make_manifest("uaf eval ...", "smoke", "seeds", 1.0, sim_fingerprint=safe_fingerprint("smoke"))
    assert m["sim_fingerprint"] == a and staleness_note(m) is None


def test_a_changed_operator_makes_results_stale(monkeypatch):
    m = make_manifest(
        "python scripts/expert_success.py", "smoke", "seeds", 1.0, sim_fingerprint=safe_fingerprint("smoke")
    )
    from uaf_mini.teleop import operator

    monkeypatch.setattr(operator, "CAN_SETTLE", operator.CAN_SETTLE + 0.1)
    fingerprint._cached.cache_clear()
    note = staleness_note(m)
    assert note is not None and "operator differ" in note and "python scripts/expert_success.py" in note


def test_a_changed_sensor_model_makes_results_stale(monkeypatch):
    m = make_manifest("c", "smoke", "seeds", 1.0, sim_fingerprint=safe_fingerprint("smoke"))
    from dataclasses import dataclass

    from uaf_mini.sim import sensors

    @dataclass(frozen=True)
    class Noisier(sensors.PressureConfig):
        value_noise: float = sensors.PressureConfig().value_noise * 2

    monkeypatch.setattr(sensors, "PressureConfig", Noisier)
    fingerprint._cached.cache_clear()
    assert "sensors differ" in staleness_note(m)


def test_a_result_without_fingerprint_is_flagged():
    assert "no simulator fingerprint" in staleness_note({"command": "x"})


def test_a_result_made_before_layouts_were_fingerprinted_compares_with_the_former_layout(monkeypatch):
    """Such results had the cube in the former 10 x 40 cm patch and four drop slots per can box."""
    fp = fingerprint.sim_fingerprint("course")
    before = {k: v for k, v in fp.items() if k != "layout"}  # what such a result stored
    m = {"command": "uaf eval ...", "sim_fingerprint": before}
    for task in ("cube_in_box", "sort_cans"):  # today's cube region and three slots differ from both
        assert "layout differ" in fingerprint.stale_reason(before, task=task)
        assert "layout differ" in staleness_note(m, task=task)
    # the recorded layout of that time is what the result is compared with: where it is today's, it is fresh
    values = fingerprint.history()["missing_parts"]["layout"]["values"]
    from uaf_mini.sim import scene

    monkeypatch.setattr(
        scene, "CUBE_REGIONS", dict(scene.CUBE_REGIONS, course=values["cube_in_box"]["cube_rects"])
    )
    fingerprint._cached.cache_clear()
    before = {k: v for k, v in fingerprint.sim_fingerprint("course").items() if k != "layout"}
    assert fingerprint.stale_reason(before, task="cube_in_box") is None
    assert "layout differ" in fingerprint.stale_reason(before, task="sort_cans")  # four slots then, three now


def test_the_recorded_former_layout_is_the_region_the_book_draws():
    """The history's cube patch is ``scene.FORMER_CUBE_REGION``, and its hashes are the committed ones."""
    from uaf_mini.sim import scene

    values = fingerprint.history()["missing_parts"]["layout"]["values"]
    assert values["cube_in_box"]["cube_rects"] == [[list(x), list(y)] for x, y in scene.FORMER_CUBE_REGION]
    assert fingerprint._former("layout") == {
        "cube_in_box": "4218a0020336782d",
        "sort_cans": "b1627152f43ab107",
    }


def test_every_history_entry_names_its_verification():
    record = fingerprint.history()
    entries = [*record["missing_parts"].values(), *record["equivalent_operator_code"]]
    entries += record["equivalent_operator"]
    assert len(entries) == 9
    assert all(len(e["verification"]) > 40 for e in entries)


def test_a_changed_cube_region_makes_cube_results_stale(monkeypatch):
    m = make_manifest(
        "uaf eval --task cube_in_box ...", "course", "seeds", 1.0, sim_fingerprint=safe_fingerprint("course")
    )
    from uaf_mini.sim import scene

    regions = dict(scene.CUBE_REGIONS, course=(((0.27, 0.31), (0.06, 0.18)),))
    monkeypatch.setattr(scene, "CUBE_REGIONS", regions)
    fingerprint._cached.cache_clear()
    assert "layout differ" in staleness_note(m, task="cube_in_box")
    assert staleness_note(m, task="sort_cans") is None
    assert "layout differ" in staleness_note(m)  # without a task, both are compared


def test_the_operator_fingerprint_is_per_task(monkeypatch):
    """A change to how the cans are placed leaves cube results fresh, and the other way round."""
    from uaf_mini.teleop import operator

    m = make_manifest("uaf eval ...", "smoke", "seeds", 1.0, sim_fingerprint=safe_fingerprint("smoke"))
    monkeypatch.setattr(operator, "CAN_SETTLE", operator.CAN_SETTLE + 0.1)
    fingerprint._cached.cache_clear()
    assert "operator differ" in staleness_note(m, task="sort_cans")
    assert staleness_note(m, task="cube_in_box") is None
    monkeypatch.undo()
    monkeypatch.setattr(operator, "SQUEEZE", operator.SQUEEZE + 0.01)  # read by the cube planner only
    fingerprint._cached.cache_clear()
    assert "operator differ" in staleness_note(m, task="cube_in_box")
    assert staleness_note(m, task="sort_cans") is None


def test_results_from_before_per_task_operator_hashes_compare_the_constants(monkeypatch):
    from uaf_mini.teleop import operator

    fp = {k: v for k, v in fingerprint.sim_fingerprint("smoke").items() if k != "operator_code"}
    assert fingerprint.stale_reason(fp, task="sort_cans") is None
    monkeypatch.setattr(operator, "SQUEEZE", operator.SQUEEZE + 0.01)
    fingerprint._cached.cache_clear()
    assert "operator differ" in fingerprint.stale_reason(fp, task="sort_cans")  # the old rule: any constant


def test_a_changed_scoring_rule_makes_results_stale(monkeypatch):
    from uaf_mini.sim import tasks

    fp = fingerprint.sim_fingerprint("smoke")
    before = {k: v for k, v in fp.items() if k != "scoring"}  # a result made before the scoring was hashed
    src = inspect.getsource(tasks).replace("RELEASE_DISTANCE = 0.08", "RELEASE_DISTANCE = 0.09")
    assert src != inspect.getsource(tasks)
    monkeypatch.setattr(
        inspect, "getsource", lambda obj, _real=inspect.getsource: src if obj is tasks else _real(obj)
    )
    fingerprint._cached.cache_clear()
    assert "scoring differ" in fingerprint.stale_reason(fp)
    assert fingerprint.stale_reason(before) is None
    fingerprint._cached.cache_clear()


def test_an_operator_hash_verified_equivalent_is_not_stale(monkeypatch):
    fp = fingerprint.sim_fingerprint("smoke")
    now = fp["operator_code"]["cube_in_box"]
    older = dict(fp, operator_code=dict(fp["operator_code"], cube_in_box="0123456789abcdef"))
    assert "operator differ" in fingerprint.stale_reason(older, task="cube_in_box")
    entry = {"task": "cube_in_box", "was": "0123456789abcdef", "drives_as": now, "verification": "a test"}
    monkeypatch.setattr(fingerprint, "history", lambda: {"equivalent_operator_code": [entry]})
    assert fingerprint.stale_reason(older, task="cube_in_box") is None
    other = dict(fp, operator_code=dict(fp["operator_code"], cube_in_box="fedcba9876543210"))
    assert "operator differ" in fingerprint.stale_reason(other, task="cube_in_box")


def test_a_can_constant_that_another_can_constant_reads_leaves_the_cube_hash(monkeypatch):
    from uaf_mini.teleop import operator

    cube = fingerprint._operator_code("cube_in_box")
    cans = fingerprint._operator_code("sort_cans")
    src = inspect.getsource(operator).replace(
        "CAN_GRASP_ABOVE_CENTRE = 0.02", "CAN_GRASP_ABOVE_CENTRE = 0.03"
    )
    assert src != inspect.getsource(operator)
    monkeypatch.setattr(
        inspect, "getsource", lambda obj, _real=inspect.getsource: src if obj is operator else _real(obj)
    )
    assert fingerprint._operator_code("cube_in_box") == cube
    assert fingerprint._operator_code("sort_cans") != cans


def test_an_old_operator_hash_verified_equivalent_is_not_stale(monkeypatch):
    fp = {k: v for k, v in fingerprint.sim_fingerprint("smoke").items() if k != "operator_code"}
    old = dict(fp, operator="0123456789abcdef")  # made before the per-task hashes
    assert "operator differ" in fingerprint.stale_reason(old, task="cube_in_box")
    now = fingerprint.sim_fingerprint("smoke")["operator_code"]["cube_in_box"]
    entry = {"was": "0123456789abcdef", "drives_as": {"cube_in_box": now}, "verification": "a test"}
    monkeypatch.setattr(fingerprint, "history", lambda: {"equivalent_operator": [entry]})
    assert fingerprint.stale_reason(old, task="cube_in_box") is None
    assert "operator differ" in fingerprint.stale_reason(old, task="sort_cans")  # verified for the cube only


def test_operator_code_verifications_chain(monkeypatch):
    """Code verified to drive as a hash that was later verified to drive as today's is current."""
    fp = fingerprint.sim_fingerprint("smoke")
    now = fp["operator_code"]["sort_cans"]
    old = dict(fp, operator_code=dict(fp["operator_code"], sort_cans="00000000000000aa"))
    assert "operator differ" in fingerprint.stale_reason(old, task="sort_cans")
    chain = [
        {
            "task": "sort_cans",
            "was": "00000000000000aa",
            "drives_as": "00000000000000bb",
            "verification": "t",
        },
        {"task": "sort_cans", "was": "00000000000000bb", "drives_as": now, "verification": "t"},
    ]
    monkeypatch.setattr(fingerprint, "history", lambda: {"equivalent_operator_code": chain})
    assert fingerprint.stale_reason(old, task="sort_cans") is None
    assert fingerprint.stale_reason(old, task="cube_in_box") is None  # the cube's hash is today's
    loop = [dict(chain[0], drives_as="00000000000000aa")]  # a loop ends, and verifies nothing
    monkeypatch.setattr(fingerprint, "history", lambda: {"equivalent_operator_code": loop})
    assert "operator differ" in fingerprint.stale_reason(old, task="sort_cans")


def test_the_stale_warning_names_the_commands_that_remake_the_result():
    two = {"commands": ["uaf record --task cube_in_box", "uaf train --policy A"], "sim_fingerprint": None}
    assert staleness_note(two).endswith("uaf record --task cube_in_box; then uaf train --policy A")
    assert staleness_note({"sim_fingerprint": None}).endswith("(no command recorded)")


def test_stale_results_script_sorts_committed_results(tmp_path):
    """``scripts/stale_results.py`` tells current, stale and unfingerprinted results apart, per task."""
    import importlib.util
    import json
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "stale_results.py"
    spec = importlib.util.spec_from_file_location("stale_results", script)
    module = importlib.util.module_from_spec(spec)
    sys.modules["stale_results"] = module  # dataclasses look their module up there
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules["stale_results"]

    now = make_manifest(
        "uaf eval --task sort_cans", "course", [0], 1.0, sim_fingerprint=safe_fingerprint("course")
    )
    old = json.loads(json.dumps(now))
    old["sim_fingerprint"]["model"]["sort_cans"] = "0" * 16
    for rel, manifest in {
        "course_eval/sort_cans/A/manifest.json": now,
        "course_eval/sort_cans/B/manifest.json": old,
        "course_eval/cube_in_box/C/manifest.json": dict(old, sim_fingerprint="not recorded"),
    }.items():
        (tmp_path / rel).parent.mkdir(parents=True)
        (tmp_path / rel).write_text(json.dumps(manifest))
    (tmp_path / "both.json").write_text(json.dumps({"manifest": old, "results": {}}))
    rows = {(r.path, r.task): r for r in module.scan(tmp_path)}
    assert rows["course_eval/sort_cans/A/manifest.json", "sort_cans"].status == "current"
    stale = rows["course_eval/sort_cans/B/manifest.json", "sort_cans"]
    assert stale.status == "stale" and "model" in stale.reason
    assert stale.command == "uaf eval --task sort_cans"
    assert rows["course_eval/cube_in_box/C/manifest.json", "cube_in_box"].status == "no fingerprint"
    # a result under no task folder is compared for each task: only the cans' model changed
    assert rows["both.json", "cube_in_box"].status == "current"
    assert rows["both.json", "sort_cans"].status == "stale"
    assert len(rows) == 5
    # --check: what scripts/course_results.sh asks before it re-makes a block
    cans = tmp_path / "course_eval" / "sort_cans"
    (cans / "D").mkdir()
    (cans / "D" / "summary.json").write_text(json.dumps({"mean_success": 0.5, "manifest": now}))
    assert module.check([cans / "A", cans / "D"]) is None
    assert module.main(["--check", str(cans / "A"), str(cans / "D")]) == 0
    assert "model" in module.check([cans / "A", cans / "B"])
    assert module.main(["--check", str(cans / "B")]) == 1
    assert "no committed result" in module.check([cans / "E"])
    assert module.check([tmp_path / "both.json"], task="cube_in_box") is None
