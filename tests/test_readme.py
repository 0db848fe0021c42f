"""The README's result statements match the committed results (scripts/readme_results.py renders them)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("readme_results", ROOT / "scripts" / "readme_results.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_readme_results_are_up_to_date():
    script = _script()
    text = (ROOT / "README.md").read_text()
    assert script.render(text) == text, "README.md is out of date: run python scripts/readme_results.py"


def test_check_mode_fails_on_a_stale_readme(tmp_path, capsys):
    script = _script()
    stale = tmp_path / "README.md"
    text = (ROOT / "README.md").read_text()
    stale.write_text(text.replace("<!-- result:cube_reach -->", "<!-- result:cube_reach -->9", 1))
    assert script.main(["--check", "--readme", str(stale)]) == 1
    assert script.main(["--check", "--readme", str(ROOT / "README.md")]) == 0


def test_every_inline_value_is_known():
    script = _script()
    text = (ROOT / "README.md").read_text()
    names = {m.group("name") for m in script.INLINE.finditer(text)}
    assert names, "the README has no inline results"
    assert names <= set(script.inline_values())
