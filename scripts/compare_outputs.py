"""Compare two output folders of ``scripts/same_outputs.sh`` file by file.

Weights, processors, cached maps, dataset frames, trials, trajectories and GIFs
must be byte-identical (parquet files by content: the ``datasets`` library
writes a random fingerprint into each). JSON files are compared without what
differs on every run: manifests, wall times, rates, paths and commands.
``log.csv`` files are skipped (they hold wall times).

    python scripts/compare_outputs.py OLD_OUT NEW_OUT

Prints one line per file that differs or exists on one side only, then a count;
exits 1 if anything differs.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

#: JSON keys whose values differ on every run (or name the folder), dropped before comparing.
VOLATILE = {
    "manifest",
    "weights",  # eval.json: the checkpoint's file hashes, which include its dataset path
    "command",
    "checkpoint",
    "dataset",
    "dataset_root",
    "root",
    "out",
    "encoder",
    "final_dir",
    "code_version",
    "uaf_mini_version",
}


def _normal(x, roots: tuple[str, ...]):
    if isinstance(x, dict):
        return {
            k: _normal(v, roots)
            for k, v in x.items()
            if k not in VOLATILE and not any(w in k for w in ("time", "_ms", "per_s", "wait"))
        }
    if isinstance(x, list):
        return [_normal(v, roots) for v in x]
    if isinstance(x, str):
        for r in roots:
            x = x.replace(r, "<out>")
    return x


def digest(path: Path, roots: tuple[str, ...]) -> str | None:
    """What is compared of one file (``None``: skipped)."""
    if path.name == "log.csv" or path.suffix in (".lock", ".pt"):
        return None  # wall times; training_state.pt holds one (its tensors are checked by the weights)
    if path.suffix == ".json":
        return json.dumps(_normal(json.loads(path.read_text()), roots), sort_keys=True)
    if path.suffix == ".jsonl":
        lines = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        return json.dumps(_normal(lines, roots), sort_keys=True)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return hashlib.sha256(str(pq.read_table(path).to_pydict()).encode()).hexdigest()
    return hashlib.sha256(path.read_bytes()).hexdigest()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2 or not all(Path(a).is_dir() for a in args):
        print("usage: python scripts/compare_outputs.py OLD_OUT NEW_OUT (two folders)", file=sys.stderr)
        return 2
    a, b = (Path(x) for x in args)
    roots = (str(a.resolve()), str(b.resolve()), str(a), str(b))
    fa = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    fb = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    bad = 0
    for r in sorted(fa ^ fb):
        print(f"only in {'old' if r in fa else 'new'}: {r}")
        bad += 1
    same = 0
    for r in sorted(fa & fb):
        if digest(a / r, roots) == digest(b / r, roots):
            same += 1
        else:
            print(f"differs: {r}")
            bad += 1
    print(f"{same} files the same, {bad} differ or exist on one side only")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
