"""The set-up script and the CI entry point, run for real where it costs nothing (nothing is installed).

``source scripts/bootstrap.sh`` only defines the script's functions, so the tests call them one by
one: the Python finder on a made-up ``PATH`` and pyenv, the list of notebooks the test job runs, and
the error exits. Only the CI file, which installs everything when it runs, is checked by its text.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "bootstrap.sh"


def _bash(snippet: str, env: dict | None = None, path: str | None = None) -> subprocess.CompletedProcess:
    """Run ``snippet`` in a bash that has sourced the script (with ``PATH`` set to ``path`` if given)."""
    run_env = {"HOME": os.environ.get("HOME", "/root"), "PATH": os.environ["PATH"], **(env or {})}
    prefix = f"export PATH={path!r}; " if path is not None else ""
    return subprocess.run(
        ["/bin/bash", "-c", f"source {str(SCRIPT)!r}; {prefix}{snippet}"],
        capture_output=True,
        text=True,
        env=run_env,
        cwd=ROOT,
        timeout=120,
    )


def _tool_dir(tmp_path: Path, *tools: str) -> Path:
    """A folder holding only links to the given system tools (so no Python is found on PATH by chance)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for tool in tools:
        (bin_dir / tool).symlink_to(shutil.which(tool))
    return bin_dir


def _fake_python(path: Path, version: tuple[int, int]) -> Path:
    """A ``python3.12`` stand-in: the real interpreter, or one that reports another version."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if version == sys.version_info[:2]:
        path.symlink_to(sys.executable)
    else:  # an interpreter of another version fails the script's check, as Debian's 3.11 would
        path.write_text(f"#!/bin/bash\necho 'Python {version[0]}.{version[1]}.0' >&2\nexit 1\n")
        path.chmod(0o755)
    return path


def test_scripts_parse():
    for path in (SCRIPT, ROOT / ".ci" / "run"):
        proc = subprocess.run(["bash", "-n", str(path)], capture_output=True, text=True, check=False)
        assert proc.returncode == 0, f"{path.name}: {proc.stderr}"


@pytest.mark.parametrize("args", [["bogus"], []])
def test_unknown_or_missing_command_prints_usage(args):
    proc = subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert lines[0] == "usage: bash scripts/bootstrap.sh {book|test|env}"
    assert [x.split()[0] for x in lines[1:]] == ["book", "test", "env"]  # one line per command
    assert proc.stdout == ""  # nothing ran


def test_sourcing_defines_the_functions_and_runs_nothing():
    proc = _bash("type -t find_python toc_notebooks choose_gl ensure_venv; echo sourced")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["function"] * 4 + ["sourced"]
    assert "==>" not in proc.stdout + proc.stderr  # no step of the job started


def test_die_prints_the_error_and_fails():
    proc = _bash("die 'something is missing'; echo not reached")
    assert proc.returncode == 1
    assert proc.stderr.strip() == "error: something is missing"
    assert "not reached" not in proc.stdout


def test_python_on_path_is_found(tmp_path):
    bin_dir = _tool_dir(tmp_path, "grep", "sort")
    py = _fake_python(bin_dir / "python3.12", sys.version_info[:2])
    proc = _bash("find_python", env={"HOME": str(tmp_path)}, path=str(bin_dir))
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()) == py  # the interpreter reports itself


def test_newest_pyenv_312_is_found_when_path_has_none(tmp_path):
    bin_dir = _tool_dir(tmp_path, "grep", "sort")
    _fake_python(bin_dir / "python3.12", (3, 11))  # a wrong one on PATH is skipped
    root = tmp_path / "pyenv"
    for v in ("3.12.1", "3.12.10", "3.12.9"):
        _fake_python(root / "versions" / v / "bin" / "python3.12", sys.version_info[:2])
    _fake_python(root / "versions" / "3.13.0" / "bin" / "python3.12", sys.version_info[:2])  # not a 3.12
    pyenv = bin_dir / "pyenv"
    pyenv.write_text(
        "#!/bin/bash\n"
        f"if [[ $1 == root ]]; then echo {str(root)!r}; exit 0; fi\n"
        "if [[ $1 == versions && $2 == --bare ]]; then\n"
        '  printf "3.11.9\\n3.12.1\\n3.12.10\\n3.12.9\\n3.13.0\\n"\n'
        "fi\n"
    )
    pyenv.chmod(0o755)
    proc = _bash("find_python", env={"HOME": str(tmp_path)}, path=str(bin_dir))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == str(root / "versions" / "3.12.10" / "bin" / "python3.12")


@pytest.mark.skipif(
    any(Path(p).exists() for p in ("/usr/local/bin/python3.12", "/usr/bin/python3.12")),
    reason="this machine has a Python 3.12 in a system location, which the finder would rightly take",
)
def test_no_python_prints_what_to_install(tmp_path):
    bin_dir = _tool_dir(tmp_path, "grep", "sort", "cat")
    _fake_python(bin_dir / "python3", (3, 11))
    env = {"HOME": str(tmp_path), "PYENV_ROOT": str(tmp_path / "no-pyenv")}
    proc = _bash("py=$(find_python) || no_python; echo not reached", env=env, path=str(bin_dir))
    assert proc.returncode == 1
    assert "error: no Python 3.12 interpreter found" in proc.stderr
    assert "pyenv install 3.12" in proc.stderr and "UAF_PYTHON=" in proc.stderr
    assert "not reached" not in proc.stdout


def test_uaf_python_is_checked(tmp_path):
    good = _bash("find_python", env={"UAF_PYTHON": sys.executable})
    assert good.returncode == 0 and good.stdout.strip() == sys.executable, good.stderr
    wrong = _fake_python(tmp_path / "python3.11", (3, 11))
    bad = _bash("find_python; echo not reached", env={"UAF_PYTHON": str(wrong)})
    assert bad.returncode == 1 and "not reached" not in bad.stdout
    assert bad.stderr.strip() == f"error: UAF_PYTHON={wrong} is not a working Python 3.12 with venv."


def test_toc_notebooks_lists_every_toc_entry_in_reading_order(tmp_path):
    venv = tmp_path / "venv"
    (venv / "bin").mkdir(parents=True)
    (venv / "bin" / "python").write_text(f'#!/bin/bash\nexec {sys.executable!r} "$@"\n')  # the real venv
    (venv / "bin" / "python").chmod(0o755)
    proc = _bash("toc_notebooks", env={"UAF_VENV": str(venv)})
    assert proc.returncode == 0, proc.stderr
    listed = proc.stdout.split()
    toc = yaml.safe_load((ROOT / "_toc.yml").read_text())
    expected = [toc["root"]]
    for chapter in toc["chapters"]:
        expected += [chapter["file"]] + [s["file"] for s in chapter.get("sections", [])]
    assert listed == [f + ".ipynb" for f in expected]
    assert all((ROOT / f).is_file() for f in listed)


def test_ci_runs_the_readme_test_command():
    # .ci/run installs and runs everything, so only its text can be checked here.
    ci = (ROOT / ".ci" / "run").read_text()
    readme = (ROOT / "README.md").read_text()
    assert "set -euo pipefail" in ci
    assert "bash scripts/bootstrap.sh test" in ci
    assert "bash scripts/bootstrap.sh test" in readme and "bash scripts/bootstrap.sh book" in readme
