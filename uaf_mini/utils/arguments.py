"""Argument types and checks that every ``uaf`` command shares.

The ``argparse`` types (:func:`positive_int`, :func:`non_negative_int`,
:func:`int_at_least`, :func:`float_in`, :func:`torch_device`) refuse a count of
zero, a negative seed or a device this machine lacks in the parser, naming the
flag; :func:`check_folder_arg` refuses a folder argument that is a file or lies
below one, before anything is written. This module imports no other module of
the package, so every command can use it.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path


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


def resolve_device(device: str | None = "auto") -> str:
    """``auto`` picks ``cuda`` if available, else ``mps``, else ``cpu``; other names pass through."""
    import torch

    if device in (None, "", "auto"):
        if torch.cuda.is_available():
            return "cuda"
        if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
            return "mps"
        return "cpu"
    return str(device)
