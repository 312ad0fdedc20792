"""Writing result files atomically: a temporary name in the same folder, then a rename.

A reader (or a user after a full disk, a kill, a crash) sees either the old file or the
complete new one, never a truncated one: ``os.replace`` within one folder is atomic on POSIX
and Windows. The temporary files are hidden (``.name.XXXX.suffix``, keeping the suffix so
writers that go by it, as ``numpy.savez`` and ``matplotlib`` do, still work) and removed when
the write fails.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = ["atomic_path", "json_default", "read_input_text", "staged_dir", "write_json",
           "write_text"]


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed to ``path`` on success.

    On an exception (``OSError`` of a full disk included) the temporary file is removed and
    ``path`` is left as it was.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix or ".tmp",
                               dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp makes the file private (0600): give it the mode a new file gets here.
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, path)
    except OSError as exc:
        tmp_path.unlink(missing_ok=True)
        if exc.filename is None or exc.filename == str(tmp_path):
            # Name the file the caller asked for, not the temporary one.
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def read_input_text(path: str | Path, what: str, expected: str) -> str:
    """The text of a file a user hands in, read the way spreadsheets and editors write it.

    UTF-8 with or without a byte-order mark (Excel's "CSV UTF-8" starts with one), or UTF-16
    with one; CRLF and CR line ends become LF. A binary file (a NUL byte) or one that is not
    text in those encodings raises ValueError naming the file, ``what`` it was read as and
    the ``expected`` format, as does a file that cannot be read.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read the {what} {str(path)!r}: {exc.strerror}") from None
    text = None
    try:
        if data.startswith((b"\xff\xfe", b"\xfe\xff")):
            text = data.decode("utf-16")
        elif b"\0" not in data:
            text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = None
    if text is None or "\0" in text:
        raise ValueError(f"the {what} {path.name!r} is not a text file in UTF-8 or UTF-16 "
                         f"({expected} expected)")
    return text.replace("\r\n", "\n").replace("\r", "\n")


def _umask() -> int:
    """The process's umask (from /proc where there is one: setting it to read it is not
    thread-safe)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (flushed to disk before the rename)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with tmp.open("w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
    return path


def json_default(o):
    """``json.dumps`` fallback: numpy arrays as lists, numpy scalars as Python numbers."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"cannot write {type(o).__name__} to JSON")


def write_json(path: str | Path, data: dict, *, indent: int | None = 1) -> Path:
    """Write ``data`` as JSON atomically (numpy arrays as lists)."""
    return write_text(path, json.dumps(data, indent=indent, default=json_default))


@contextmanager
def staged_dir(out: str | Path) -> Iterator[Path]:
    """A hidden temporary folder in ``out`` whose files move into ``out`` on success.

    For writers that produce several files at once (a set of figures): each file is renamed
    into ``out`` (atomic per file); on an exception the folder and its files are removed.
    """
    out = Path(out)
    stage = Path(tempfile.mkdtemp(prefix=".staging.", dir=out))
    try:
        yield stage
        for f in sorted(stage.iterdir()):
            os.replace(f, out / f.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
