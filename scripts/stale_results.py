"""Which committed results under data/ are stale against today's simulator and operator.

Every committed result carries a manifest with a simulator fingerprint (a
``manifest.json`` beside it, or a ``manifest`` entry inside the result file).
This script reads them all and prints, for each result and task, whether the
fingerprint matches the current code, why not, and the command that re-makes
it. A result that names no task (or lies under no task folder) is compared
for each task on its own, as the chapters that read it do.

    python scripts/stale_results.py            # every result under data/
    python scripts/stale_results.py --stale    # only the stale ones, with their commands
    python scripts/stale_results.py --check data/course_eval/cube_in_box/A ...
        # exit 0 when every named result is committed and current, else 1
        # (scripts/course_results.sh skips a block of work this way)

The former-region cube results (``data/course_eval/former_region``) are stale
by design: they were made on the former cube region and are kept for comparison.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Row:
    """One committed result, for one task."""

    path: str
    task: str | None
    status: str  # "current", "stale" or "no fingerprint"
    reason: str
    command: str


def _manifest_in(path: Path) -> dict | None:
    """The manifest a JSON file is (``manifest.json``) or carries (a ``manifest`` entry), if any."""
    from uaf_mini.utils.files import read_json

    try:
        obj = read_json(path)
    except (OSError, ValueError):  # missing, unreadable, not JSON, or not a JSON object
        return None
    manifest = obj if path.name == "manifest.json" else obj.get("manifest")
    return manifest if isinstance(manifest, dict) else None


def _manifests(data: Path):
    for path in sorted(data.rglob("*.json")):
        if path.name != "manifest.json" and (path.parent / "manifest.json").is_file():
            continue
        manifest = _manifest_in(path)
        if manifest is not None:
            yield path, manifest


def scan(data: str | Path) -> list[Row]:
    """Classify every manifest under ``data``.

    Args:
        data: The results folder (the repository's ``data/``).

    Returns:
        One row per result and task, in path order.
    """
    from uaf_mini.fingerprint import stale_reason
    from uaf_mini.scale import TASKS

    data = Path(data)
    rows = []
    for path, manifest in _manifests(data):
        rel = path.relative_to(data).as_posix()
        named = manifest.get("task")
        from_path = [t for t in TASKS if t in path.relative_to(data).parts]
        tasks = [named] if named in TASKS else from_path[:1] or list(TASKS)
        commands = manifest.get("commands") or []
        command = manifest.get("command") or "; then ".join(commands) or "(none recorded)"
        for task in tasks:
            stored = manifest.get("sim_fingerprint")
            if not isinstance(stored, dict):  # absent, or a note such as "not recorded (...)"
                why = str(stored) if stored else "made before results carried one"
                rows.append(Row(rel, task, "no fingerprint", why, command))
                continue
            reason = stale_reason(stored, task=task)
            rows.append(Row(rel, task, "stale" if reason else "current", reason or "", command))
    return rows


def check(paths: list[str | Path], task: str | None = None) -> str | None:
    """Why the named results are not all committed and current, or ``None`` if they are.

    Args:
        paths: Result folders (holding ``manifest.json`` or a ``summary.json``
            with a ``manifest`` entry) or result files with a ``manifest`` entry.
        task: The task they are about (default: the task folder in each path).
    """
    from uaf_mini.fingerprint import stale_reason
    from uaf_mini.scale import TASKS

    for path in map(Path, paths):
        candidates = [path / "manifest.json", path / "summary.json"] if path.is_dir() else [path]
        manifest = next((m for m in map(_manifest_in, candidates) if m is not None), None)
        if manifest is None:
            return f"{path}: no committed result with a manifest"
        t = task or next((t for t in TASKS if t in path.parts), None)
        stored = manifest.get("sim_fingerprint")
        reason = stale_reason(stored if isinstance(stored, dict) else None, task=t)
        if reason:
            return f"{path}: {reason}"
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT / "data", help="results folder (default: data/)")
    ap.add_argument("--stale", action="store_true", help="list only the results that are not current")
    ap.add_argument(
        "--check",
        nargs="+",
        metavar="RESULT",
        help="exit 0 if every named result folder or file is committed and current, else 1 (says why)",
    )
    args = ap.parse_args(argv)
    if args.check:
        why = check(args.check)
        if why:
            print(f"stale_results: {why}")
        return 1 if why else 0
    if not args.data.is_dir():
        print(f"stale_results: error: {args.data} is not a folder", file=sys.stderr)
        return 2
    rows = scan(args.data)
    shown = [r for r in rows if r.status != "current"] if args.stale else rows
    for r in shown:
        print(f"{r.status:15s} {r.task or '-':12s} {r.path}")
        if r.status != "current":
            print(f"{'':28s}{r.reason}")
            print(f"{'':28s}re-make: {r.command}")
    counts = {s: sum(r.status == s for r in rows) for s in ("current", "stale", "no fingerprint")}
    print(", ".join(f"{n} {s}" for s, n in counts.items()) + f" (results x tasks, under {args.data.name}/)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
