"""Where a committed result came from: command, code version, machine, wall time."""

from __future__ import annotations

import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path


def code_version() -> str:
    """Package version plus the git commit of the checkout (``+dirty`` if the library has local edits)."""
    from uaf_mini import __version__

    here = Path(__file__).resolve().parents[1]  # the package folder: edits anywhere in it make the code dirty
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = (
            subprocess.run(
                ["git", "status", "--porcelain", "."], cwd=here, capture_output=True, text=True, timeout=5
            ).stdout.strip()
            if rev
            else ""
        )
    except (OSError, subprocess.SubprocessError):
        rev, dirty = "", ""
    if not rev:
        return __version__
    return f"{__version__}+{rev}" + (".dirty" if dirty else "")


def machine() -> str:
    """A short description of this machine (CPU count, architecture, accelerator)."""
    desc = f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}"
    try:
        import torch

        if torch.cuda.is_available():
            desc += f", GPU {torch.cuda.get_device_name(0)}"
        else:
            desc += ", no GPU"
    except ImportError:  # pragma: no cover
        pass
    return desc


#: The libraries whose versions a result depends on (the simulator's contacts, the
#: operator's planning and the policy's arithmetic can differ in their last bits
#: from one release to the next, and a grazing contact with them).
LIBRARIES = ("mujoco", "numpy", "torch", "lerobot")


def library_versions() -> dict[str, str]:
    """The installed versions of :data:`LIBRARIES` (``"not installed"`` for one that is missing)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in LIBRARIES:
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def command_line(argv: list[str] | None = None, prog: str | None = None) -> str:
    """The command that is running, as a user would type it."""
    args = sys.argv[1:] if argv is None else argv
    prog = prog or Path(sys.argv[0]).name
    return " ".join([prog, *(shlex.quote(a) for a in args)])


def make_manifest(
    command: str, scale: str, seeds, wall_time_s: float, *, sim_fingerprint: dict | None, **extra
) -> dict:
    """The manifest that every committed result carries.

    Args:
        command: The command line that re-makes the result.
        scale: The scale it was made at.
        seeds: Its seeds, as a value or a sentence.
        wall_time_s: Its wall time.
        sim_fingerprint: The simulator fingerprint the result rests on: a
            recording or an evaluation passes
            :func:`uaf_mini.fingerprint.safe_fingerprint` of its scale, a
            training run its dataset's (``meta/uaf_recording.json``), so that
            learning never builds a scene. ``None`` where there is none.
        **extra: More fields of the manifest.
    """
    import torch

    return {
        "command": command,
        "scale": scale,
        "seeds": seeds,
        "code_version": code_version(),
        "machine": machine(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cpu_kernels": {v: os.environ.get(v) for v in ("ONEDNN_MAX_CPU_ISA", "ATEN_CPU_CAPABILITY")},
        "libraries": library_versions(),
        "wall_time_s": round(float(wall_time_s), 1),
        "sim_fingerprint": sim_fingerprint,
        **extra,
    }


def write_result(path: str | Path, result: dict, indent: int = 1) -> Path:
    """Write a result (with its manifest) as JSON, atomically: a crash never leaves half a file.

    Args:
        path: Target file; its folder is created.
        result: The JSON-serialisable result.
        indent: JSON indentation.
    """
    from uaf_mini.utils.files import write_json_atomic

    return write_json_atomic(path, result, indent=indent)
