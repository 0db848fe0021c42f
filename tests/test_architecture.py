"""The package's imports flow one way (scripts/import_graph.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("import_graph", ROOT / "scripts" / "import_graph.py")
import_graph = importlib.util.module_from_spec(spec)
spec.loader.exec_module(import_graph)


def test_no_import_cycle():
    g = import_graph.graph(ROOT)
    assert "uaf_mini.env" in g and "uaf_mini.sim.kinematics" in g
    assert import_graph.find_cycle(g) is None


def test_lower_rooms_do_not_import_higher_ones():
    g = import_graph.graph(ROOT)
    assert not any(d.startswith("uaf_mini.teleop") for d in g["uaf_mini.env"])
    assert "uaf_mini.env" not in g["uaf_mini.teleop.operator"]
    higher = ("uaf_mini.teleop", "uaf_mini.env", "uaf_mini.train")
    for m, deps in g.items():
        if m.startswith("uaf_mini.sim"):
            assert not any(d.startswith(higher) for d in deps), m


def test_the_cycle_finder_finds_a_cycle():
    assert import_graph.find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert import_graph.find_cycle({"a": {"b"}, "b": set()}) is None
