"""The ``uaf`` command line: ``uaf record``, ``train``, ``encoder``, ``eval``, ``check`` and ``handout``.

Bad input is refused with one line, ``uaf <command>: error: <what is wrong and what to do>``,
before anything is recorded, trained or overwritten; ``uaf --debug <command> ...`` shows the
traceback instead. The ``argparse`` types below (:func:`positive_int`, :func:`non_negative_int`,
:func:`int_at_least`, :func:`float_in`) are shared by the sub-commands, so that a count of
zero or a negative seed is refused by the parser, naming the flag; :func:`check_folder_arg`
refuses a folder argument that is a file or lies below one.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

#: What ``uaf`` prints after Ctrl-C, per command: how to go on from where it stopped.
AFTER_INTERRUPT = {
    "record": "Everything saved so far is kept; rerun with --resume to continue.",
    "train": "The newest checkpoint is kept; rerun with --resume to continue.",
    "encoder": "The newest saved state is kept; rerun with --resume to continue.",
    "eval": "The finished trials are kept; rerun the same command to continue.",
    "check": "Nothing was changed.",
    "handout": "Rerun the same command to build the handout again.",
}


def int_at_least(low: int):
    """An ``argparse`` type: an integer of at least ``low``.

    Example:
        >>> int_at_least(2)("3")
        3
    """

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    parse.__name__ = f"int >= {low}"
    return parse


#: ``argparse`` type of counts (steps, episodes, trials, threads...): 1 or more.
positive_int = int_at_least(1)
#: ``argparse`` type of seeds: 0 or more.
non_negative_int = int_at_least(0)


def float_in(low: float, high: float = math.inf, *, low_open: bool = False, high_open: bool = True):
    """An ``argparse`` type: a finite number in an interval (closed at ``low`` unless ``low_open``).

    Example:
        >>> float_in(0.0, 1.0)("0.5")
        0.5
    """
    left, right = ("(" if low_open else "["), (")" if high_open else "]")
    span = f"{left}{low:g}, {high:g}{right}" if math.isfinite(high) else None

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        inside = (
            math.isfinite(value)
            and (value > low if low_open else value >= low)
            and (value < high if high_open else value <= high)
        )
        if not inside:
            want = f"a number in {span}" if span else f"a finite number {'>' if low_open else '>='} {low:g}"
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return value

    parse.__name__ = "number"
    return parse


def torch_device(text: str) -> str:
    """An ``argparse`` type: ``auto`` or a torch device this machine has (checked before any work)."""
    import torch

    t = str(text).strip()
    if t == "auto":
        return t
    try:
        dev = torch.device(t)
    except (RuntimeError, ValueError):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a torch device; use cpu, cuda, cuda:N, mps or auto"
        ) from None
    if dev.type == "cpu":
        return t
    if dev.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0:
            raise argparse.ArgumentTypeError(
                f"{text!r}: no CUDA GPU is available here; use --device cpu, or auto (a GPU if there is one)"
            )
        if dev.index is not None and dev.index >= n:
            raise argparse.ArgumentTypeError(
                f"{text!r}: this machine has {n} CUDA GPU(s), cuda:0 to cuda:{n - 1}"
            )
        return t
    if dev.type == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise argparse.ArgumentTypeError(f"{text!r}: MPS is not available here; use --device cpu or auto")
        return t
    raise argparse.ArgumentTypeError(f"{text!r}: uaf runs on cpu, cuda or mps; use one of those or auto")


def check_folder_arg(path: str | Path, flag: str, purpose: str) -> Path:
    """Refuse a folder argument that is a file or lies below a file, before anything is written.

    Args:
        path: The folder (it need not exist).
        flag: The flag that gave it, for the message (``--out``).
        purpose: What the folder is for (``the training run``).

    Raises:
        NotADirectoryError: One line naming the file.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{flag} {path} is a file; give a folder for {purpose}")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise NotADirectoryError(
                    f"{flag} {path} is inside {parent}, which is a file; give another {flag}"
                )
            break
    return path


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uaf",
        description="Unified Ablation Framework on a simulated Unitree G1 (uaf_mini).",
    )
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    from uaf_mini import encoder, evaluate, handout, integrity, record, train

    record.add_cli(sub)
    train.add_cli(sub)
    encoder.add_cli(sub)
    evaluate.add_cli(sub)
    integrity.add_cli(sub)
    handout.add_cli(sub)
    return parser


class _StderrHandler(logging.StreamHandler):
    """A stream handler that writes to whatever ``sys.stderr`` is at the time of each message.

    A plain ``StreamHandler(sys.stderr)`` keeps the stream it was made with; when
    ``main`` runs inside a notebook or a test that swaps ``sys.stderr``, later
    messages would go to a closed stream ("--- Logging error ---").
    """

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # StreamHandler.__init__ assigns it; the property wins
        pass


def _show_library_messages() -> None:
    """Show uaf_mini's INFO messages on stderr (other libraries' loggers are left as they are)."""
    logger = logging.getLogger("uaf_mini")
    if not any(getattr(h, "_uaf_cli", False) for h in logger.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("%(message)s"))
        handler._uaf_cli = True
        logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    logger.propagate = False


def _unrecognized(parser: argparse.ArgumentParser, command: str, extra: list[str]) -> None:
    """Exit as ``uaf <command>`` does for arguments it does not know, naming a close flag if there is one."""
    import difflib

    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    flags = [f for f in sub._option_string_actions if f.startswith("--")]
    close = {w: m[0] for w in extra if w.startswith("-") and (m := difflib.get_close_matches(w, flags, n=1))}
    if len(close) == 1:
        hint = f" (did you mean {next(iter(close.values()))}?)"
    else:
        hint = f" (did you mean {', '.join(f'{m} for {w}' for w, m in close.items())}?)" if close else ""
    sub.error(f"unrecognized arguments: {' '.join(extra)}{hint}")


def main(argv: list[str] | None = None) -> int:
    """Run one ``uaf`` command.

    Args:
        argv: The arguments after ``uaf`` (default: ``sys.argv[1:]``).

    Returns:
        The exit status: 0 on success (and after ``--help``); 2 for an error: one line on stderr,
        after the command's usage lines when ``argparse`` refused an argument; 130 after Ctrl-C.
    """
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:  # reported by the command's own parser, with the flag meant if one is close
            _unrecognized(parser, args.command, extra)
    except SystemExit as done:  # --help (0), or arguments argparse refused (2): usage and one error line
        return done.code if isinstance(done.code, int) else 0 if done.code is None else 2
    args.argv = argv
    _show_library_messages()
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        after = AFTER_INTERRUPT.get(args.command, "")
        print(f"\nuaf {args.command}: interrupted. {after}".rstrip(), file=sys.stderr)
        return 130
    except (ValueError, OSError) as err:
        if args.debug:
            raise
        print(f"uaf {args.command}: error: {err}", file=sys.stderr)
        return 2
    except Exception as err:  # a fault of uaf itself, not of the input: still no traceback by default
        if args.debug:
            raise
        text = " ".join(str(err).split())
        print(
            f"uaf {args.command}: error: unexpected {type(err).__name__}"
            f"{': ' + text[:300] if text else ''} (this is a bug; uaf --debug {args.command} ... "
            "shows the traceback)",
            file=sys.stderr,
        )
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
