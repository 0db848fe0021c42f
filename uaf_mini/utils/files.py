"""Small file helpers shared by every writer and reader of results.

* :func:`read_json` reads a JSON file and turns every way it can fail into one
  :class:`DamagedFileError` line that names the file and says what to do.
* :func:`reading` does the same for any loader (weights, configs, parquet): a
  library's exception becomes one line naming the file.
* :func:`read_jsonl` reads a JSON-lines file (one record a line, appended as
  work finishes) and is told what to do with a line cut by a crash.
* :func:`write_text_atomic`, :func:`write_json_atomic` and
  :func:`write_bytes_atomic` replace a file in one step, so that a crash
  leaves the old file or the new one, never half of one.
* :func:`exclusive_lock` holds an advisory ``flock`` that a second writer of the
  same folder fails on at once, with a message naming the holder's pid.
* :func:`hash_files` is the content hash of a folder's files (a checkpoint's
  weights and configs), so that results can name the weights they were made with.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np


class DamagedFileError(ValueError):
    """A file exists but cannot be read: missing fields, cut short, not the format it should be."""


class BusyError(OSError):
    """Another process holds the lock of a folder this process wants to write."""


def read_json(path: str | Path, fix: str = "restore or delete it") -> dict:
    """Read a JSON object from ``path``.

    Args:
        path: The file.
        fix: What the user can do about a damaged file (ends the error line).

    Raises:
        FileNotFoundError: The file does not exist (the message names it).
        DamagedFileError: The file is empty, cut short, not JSON or not a JSON object.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise DamagedFileError(f"{path} cannot be read ({_one_line(err)}); {fix}") from None
    if not text.strip():
        raise DamagedFileError(f"{path} is empty; {fix}")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as err:
        raise DamagedFileError(f"{path} is not valid JSON ({err}); {fix}") from None
    if not isinstance(doc, dict):
        raise DamagedFileError(f"{path} holds a JSON {type(doc).__name__}, not an object; {fix}")
    return doc


#: What :func:`read_jsonl` does with a line that is not a whole JSON object.
JSONL_DAMAGED = ("raise", "skip", "keep")


def read_jsonl(path: str | Path, fix: str = "restore or delete it", damaged: str = "raise") -> list:
    """The JSON objects of a JSON-lines file, one per non-blank line, in order (``[]`` if it is absent).

    Args:
        path: The file.
        fix: What the user can do about a damaged line (ends the error line).
        damaged: What to do with a line that is not a whole JSON object:
            ``"raise"`` a :class:`DamagedFileError` naming the file and the
            line; ``"skip"`` it (a line cut by a crash, whose record is made
            again); ``"keep"`` ``None`` in its place, for a caller that
            reports which lines are damaged.

    Raises:
        DamagedFileError: The file cannot be read, or (``damaged="raise"``) a line is damaged.
    """
    if damaged not in JSONL_DAMAGED:
        raise ValueError(f"damaged must be one of {', '.join(JSONL_DAMAGED)}, got {damaged!r}")
    path = Path(path)
    if not path.is_file():
        return []
    try:
        lines = [line for line in path.read_text().splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError) as err:
        raise DamagedFileError(f"{path} cannot be read ({_one_line(err)}); {fix}") from None
    out = []
    for k, line in enumerate(lines):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            rec = None
        if isinstance(rec, dict):
            out.append(rec)
        elif damaged == "keep":
            out.append(None)
        elif damaged == "raise":
            raise DamagedFileError(f"{path}: line {k + 1} of {len(lines)} is not a whole JSON record; {fix}")
    return out


@contextlib.contextmanager
def reading(path: str | Path, fix: str) -> Iterator[None]:
    """Turn any error raised while loading ``path`` into one line that names it.

    Errors that already are one-line messages of this project (:class:`DamagedFileError`,
    :class:`BusyError`) pass through unchanged; ``KeyboardInterrupt`` is never caught.

    Args:
        path: The file (or folder) being loaded.
        fix: What the user can do about it (ends the error line).

    Example:
        >>> with reading(ckpt / "model.safetensors", "retrain or restore the checkpoint"):  # doctest: +SKIP
        ...     policy = ACTPolicy.from_pretrained(ckpt)
    """
    try:
        yield
    except (DamagedFileError, BusyError):
        raise
    except FileNotFoundError as err:
        raise FileNotFoundError(f"{path}: {_one_line(err)}; {fix}") from None
    except Exception as err:  # safetensors, pyarrow, json, torch: each library raises its own kinds
        raise DamagedFileError(
            f"{path} cannot be read ({type(err).__name__}: {_one_line(err)}); {fix}"
        ) from None


def _one_line(err: BaseException, limit: int = 200) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Replace ``path`` by ``text`` in one step (a temporary file beside it, then ``os.replace``).

    The data is flushed to disk before the rename, so a crash or a power cut
    leaves either the old file or the new one. The parent folder is created.
    """
    return _replace(path, text, "w")


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """:func:`write_text_atomic` for bytes (an image, an archive)."""
    return _replace(path, data, "wb")


def _replace(path: str | Path, data: str | bytes, mode: str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, mode) as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


def write_json_atomic(path: str | Path, obj, indent: int | None = 1) -> Path:
    """:func:`write_text_atomic` of ``obj`` as JSON (with a final newline)."""
    return write_text_atomic(path, json.dumps(obj, indent=indent) + "\n")


@contextlib.contextmanager
def exclusive_lock(lock_path: str | Path, busy: str, error: type[BusyError] = BusyError) -> Iterator[None]:
    """Hold an advisory lock on ``lock_path`` for the duration of the block.

    The lock file holds the holder's pid and is removed on release. A second
    process that asks for the same lock fails at once with :class:`BusyError`.

    Args:
        lock_path: The lock file (created; its folder must exist).
        busy: The error message when another process holds it; ``{pid}`` is
            replaced by the holder's pid.
        error: The :class:`BusyError` subclass raised then.
    """
    import fcntl

    path = Path(lock_path)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                pid = os.read(fd, 32).decode().strip() or "?"
            finally:
                os.close(fd)
            raise error(busy.replace("{pid}", pid)) from None
        # The file may have been removed by a holder that just finished: lock the one on disk.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        os.close(fd)


def hash_files(folder: str | Path) -> dict[str, str]:
    """``{relative path: sha256}`` of every regular file under ``folder`` (sorted, recursive).

    Raises:
        FileNotFoundError: ``folder`` is not a folder.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder} is not a folder")
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and not p.name.startswith("."):
            h = hashlib.sha256()
            with open(p, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
            out[p.relative_to(folder).as_posix()] = h.hexdigest()
    return out


__all__ = [
    "BusyError",
    "DamagedFileError",
    "exclusive_lock",
    "hash_files",
    "read_json",
    "read_jsonl",
    "reading",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_text_atomic",
]


def to_jsonable(x):
    """``x`` with numpy scalars and arrays (inside dicts, lists and tuples) turned into Python values."""
    if isinstance(x, dict):
        return {k: to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return x
