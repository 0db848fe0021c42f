"""The ``uaf`` command line: ``record``, ``train``, ``encoder``, ``eval``, ``check``, ``handout``, ``sweep``.

Bad input is refused with one line, ``uaf <command>: error: <what is wrong and what to do>``,
before anything is recorded, trained or overwritten; ``uaf --debug <command> ...`` shows the
traceback instead. The argument types the sub-commands share are in :mod:`uaf_mini.utils.arguments`.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys

#: What ``uaf`` prints after Ctrl-C, per command: how to go on from where it stopped.
AFTER_INTERRUPT = {
    "record": "Everything saved so far is kept; rerun with --resume to continue.",
    "train": "The newest checkpoint is kept; rerun with --resume to continue.",
    "encoder": "The newest saved state is kept; rerun with --resume to continue.",
    "eval": "The finished trials are kept; rerun the same command to continue.",
    "check": "Nothing was changed.",
    "handout": "Rerun the same command to build the handout again.",
    "sweep": "Published cells are kept and finished steps are resumed; rerun the same command to continue.",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uaf",
        description="Unified Ablation Framework on a simulated Unitree G1 (uaf_mini).",
    )
    parser.add_argument("--debug", action="store_true", help="show the full traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    from uaf_mini import check
    from uaf_mini.course import handout
    from uaf_mini.evaluation import evaluate
    from uaf_mini.experiments import dagger, sweep
    from uaf_mini.learn import encoder, train
    from uaf_mini.recording import record

    record.add_cli(sub)
    train.add_cli(sub)
    encoder.add_cli(sub)
    evaluate.add_cli(sub)
    check.add_cli(sub)
    handout.add_cli(sub)
    sweep.add_cli(sub)
    dagger.add_cli(sub)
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
        after the command's usage lines when ``argparse`` refused an argument; 130 after Ctrl-C;
        141, silently, when the reader of its output went away (``uaf sweep --dry-run | head``).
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
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # output still buffered goes now, where a reader gone away is caught below
        return status
    except KeyboardInterrupt:
        after = AFTER_INTERRUPT.get(args.command, "")
        print(f"\nuaf {args.command}: interrupted. {after}".rstrip(), file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader left (uaf ... | head): stop quietly, as the shell's tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 141  # 128 + SIGPIPE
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
