"""Cheap checks of the set-up script and the CI entry point (nothing is installed)."""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "bootstrap.sh"


def test_scripts_parse():
    for path in (SCRIPT, ROOT / ".ci" / "run"):
        proc = subprocess.run(["bash", "-n", str(path)], capture_output=True, text=True, check=False)
        assert proc.returncode == 0, f"{path.name}: {proc.stderr}"


def test_unknown_command_prints_usage():
    proc = subprocess.run(["bash", str(SCRIPT), "bogus"], capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    assert "usage: bash scripts/bootstrap.sh {book|test|env}" in proc.stderr


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    readme = (ROOT / "README.md").read_text()
    assert "set -euo pipefail" in ci
    assert "bash scripts/bootstrap.sh test" in ci
    assert "bash scripts/bootstrap.sh test" in readme and "bash scripts/bootstrap.sh book" in readme
