"""The package's imports flow one way (scripts/import_graph.py), layer by layer.

Every module of ``uaf_mini`` belongs to one layer, and may import only its own
layer and the layers that layer rests on. So learning never imports the
simulator, the operator or the recorder (it reads datasets through
:mod:`uaf_mini.dataset`), and the fingerprint of the simulator is computed
only where a recording or an evaluation writes a result.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("import_graph", ROOT / "scripts" / "import_graph.py")
import_graph = importlib.util.module_from_spec(spec)
spec.loader.exec_module(import_graph)

#: Each layer: the modules (and packages) in it, and the layers it may import.
LAYERS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "base": (("uaf_mini.layout", "uaf_mini.config", "uaf_mini.scale", "uaf_mini.utils"), ()),
    "ablation": (("uaf_mini.ablation",), ("base",)),
    "sim": (("uaf_mini.sim", "uaf_mini.env", "uaf_mini.rollout"), ("base",)),
    "teleop": (("uaf_mini.teleop",), ("base", "sim")),
    "fingerprint": (("uaf_mini.fingerprint",), ("base", "sim", "teleop")),
    "dataset": (("uaf_mini.dataset",), ("base", "ablation")),
    "learn": (("uaf_mini.learn",), ("base", "ablation", "dataset")),
    "recording": (("uaf_mini.recording",), ("base", "sim", "teleop", "fingerprint", "dataset")),
    "evaluation": (
        ("uaf_mini.evaluation",),
        ("base", "ablation", "sim", "teleop", "fingerprint", "dataset", "learn"),
    ),
    "analysis": (("uaf_mini.analysis",), ("base", "ablation", "sim", "teleop", "dataset", "evaluation")),
    "course": (
        ("uaf_mini.course",),
        ("base", "ablation", "fingerprint", "dataset", "learn", "recording", "evaluation"),
    ),
    "experiments": (
        ("uaf_mini.experiments",),
        tuple(["base", "ablation", "sim", "teleop", "fingerprint"])
        + ("dataset", "learn", "recording", "evaluation", "analysis", "course"),
    ),
    "app": (
        ("uaf_mini.cli", "uaf_mini.check"),
        tuple(["base", "ablation", "sim", "teleop", "fingerprint"])
        + ("dataset", "learn", "recording", "evaluation", "analysis", "course", "experiments"),
    ),
}


def layer_of(module: str) -> str | None:
    for name, (members, _) in LAYERS.items():
        if any(module == m or module.startswith(m + ".") for m in members):
            return name
    return None


def layer_violations(g: dict[str, set[str]]) -> list[str]:
    """Every import of a module from a layer its own layer does not rest on, one line each."""
    out = []
    for module, deps in sorted(g.items()):
        own = layer_of(module)
        if own is None:
            continue
        allowed = {own, *LAYERS[own][1]}
        for d in sorted(deps):
            if d != "uaf_mini" and layer_of(d) not in allowed:
                out.append(f"{module} ({own}) imports {d} ({layer_of(d)})")
    return out


@pytest.fixture(scope="module")
def graph():
    return import_graph.graph(ROOT)


def test_no_import_cycle(graph):
    assert "uaf_mini.env" in graph and "uaf_mini.sim.kinematics" in graph
    assert import_graph.find_cycle(graph) is None


def test_every_module_has_a_layer(graph):
    assert [m for m in graph if m != "uaf_mini" and layer_of(m) is None] == []


def test_the_layers_rest_only_on_lower_layers():
    # the layers themselves form a DAG: no layer rests on one that rests on it
    order = list(LAYERS)
    for name, (_, below) in LAYERS.items():
        assert all(order.index(b) < order.index(name) for b in below), name


def test_no_module_imports_a_layer_it_does_not_rest_on(graph):
    assert layer_violations(graph) == []


def test_learning_never_imports_the_simulator_the_operator_or_the_recorder(graph):
    learn = {m: d for m, d in graph.items() if m.startswith("uaf_mini.learn")}
    assert len(learn) >= 8
    banned = ("uaf_mini.sim", "uaf_mini.env", "uaf_mini.teleop", "uaf_mini.recording", "uaf_mini.fingerprint")
    assert {m: sorted(d for d in deps if d.startswith(banned)) for m, deps in learn.items()} == {
        m: [] for m in learn
    }


def test_the_checker_finds_an_upward_import():
    g = {
        "uaf_mini.learn.train": {"uaf_mini.env", "uaf_mini.layout"},
        "uaf_mini.sim.robot": {"uaf_mini.learn"},
    }
    assert layer_violations(g) == [
        "uaf_mini.learn.train (learn) imports uaf_mini.env (sim)",
        "uaf_mini.sim.robot (sim) imports uaf_mini.learn (learn)",
    ]


def test_the_cycle_finder_finds_a_cycle():
    assert import_graph.find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert import_graph.find_cycle({"a": {"b"}, "b": set()}) is None


def test_the_readme_table_of_layers_is_the_enforced_one():
    text = (ROOT / "README.md").read_text()
    block = text.split("layer        modules")[1].split("```")[0]
    rows = {}
    for line in block.strip().splitlines()[1:]:
        name, rest = line.split(None, 1)
        rows[name] = rest
    assert list(rows) == list(reversed(LAYERS))
    for name, (members, below) in LAYERS.items():
        listed = rows[name].rsplit("  ", 1)[-1].strip()
        if name == "app":
            assert listed == "every layer below"
            assert set(below) == set(LAYERS) - {"app"}
        else:
            assert set(listed.split(", ")) - {"-"} == set(below), name
        for m in members:
            assert m.removeprefix("uaf_mini.").replace(".", "/") in rows[name], (name, m)


#: The functions allowed over :data:`MAX_FUNCTION_LINES`, and why: their source is hashed into the
#: simulator fingerprint (uaf_mini/fingerprint.py), so splitting them would mark every committed
#: result stale without changing what it does.
LONG_FUNCTIONS = {
    ("uaf_mini/teleop/operator.py", "_plan_cans"): "the can operator's choreography (operator code hash)",
    ("uaf_mini/sim/tasks.py", "update"): "the trial scorer (scoring hash)",
}
MAX_FUNCTION_LINES = 80


def test_library_functions_fit_on_a_screen():
    import ast

    long = {}
    for path in sorted((ROOT / "uaf_mini").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long[(path.relative_to(ROOT).as_posix(), node.name)] = n
    assert set(long) <= set(LONG_FUNCTIONS), {k: v for k, v in long.items() if k not in LONG_FUNCTIONS}
