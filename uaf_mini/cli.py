"""The ``uaf`` command line: ``uaf record``, ``uaf train`` and friends."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uaf",
        description="Unified Ablation Framework on a simulated Unitree G1 (uaf_mini).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    from uaf_mini import record

    record.add_cli(sub)
    try:
        from uaf_mini import train
    except ImportError:  # pragma: no cover - during development only
        train = None
    if train is not None and hasattr(train, "add_cli"):
        train.add_cli(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("\nInterrupted. Everything saved so far is kept; rerun with --resume to continue.",
              file=sys.stderr)
        return 130
    except (ValueError, FileExistsError, FileNotFoundError) as err:
        print(f"uaf {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
