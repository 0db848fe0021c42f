"""The short kill test: ``uaf record`` killed with SIGKILL at file operations of an episode save.

``scripts/kill_test.py`` kills the recorder at a chosen file operation (in a child process),
repairs the folder as ``uaf record --resume`` does, and checks that the resumed dataset is the
same as an uninterrupted recording; here three kill points run, the full test is the script
(its tally is in the README). It has a file of its own, so that a second test worker runs the
other reliability tests beside it.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _kill_test():
    spec = importlib.util.spec_from_file_location("kill_test", ROOT / "scripts" / "kill_test.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_kill_at_file_operations_of_an_episode_save(tmp_path):
    """SIGKILL at three file operations of the second episode's save."""
    result = _kill_test().run(points=3, work=tmp_path)
    assert result["tried"] == 3
    assert result["survived"] == 3, result["failures"]
