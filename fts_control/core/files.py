"""Files named by a parameter or a message: regular files of bounded size, read without blocking.

A tool-path table or a learned-signal file is named by whoever sets a parameter or publishes a
message.  Reading must not hang the node (a FIFO blocks ``open`` until a writer comes, a
character device never ends), nor read gigabytes, nor leave a path outside the directories
the node was given.  So: ``os.stat`` first (a special file is refused without opening it),
then ``open`` with ``O_NONBLOCK`` and ``fstat`` of the open file (the name may have been
swapped in between), then at most ``max_bytes`` + 1 bytes.
"""
from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Iterable

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
_CHUNK = 1 << 20


class FileRefused(ValueError):
    """The path names something that must not be read: a special file or one too large."""


class NotRegular(FileRefused):
    """A FIFO, a device, a socket or a directory: never opened."""


def kind(mode: int) -> str:
    """What a stat mode is, in words ("a regular file", "a FIFO", ...)."""
    if stat.S_ISREG(mode):
        return "a regular file"
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def require_regular(path: str | os.PathLike, st: os.stat_result) -> None:
    """NotRegular unless ``st`` is a regular file's."""
    if not stat.S_ISREG(st.st_mode):
        raise NotRegular(f"{path}: {kind(st.st_mode)}, not a regular file (not opened)")


def read_regular(path: str | os.PathLike, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``.

    FileNotFoundError if there is none (the caller decides whether that is a fault), FileRefused
    for a special file or one too large (neither is read), OSError from the file system.
    """
    st = os.stat(path)
    require_regular(path, st)
    if st.st_size > max_bytes:
        raise FileRefused(f"{path}: {st.st_size} bytes, more than the {max_bytes} allowed (not read)")
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOCTTY", 0)
    fd = os.open(path, flags)
    try:
        require_regular(path, os.fstat(fd))     # the name now may not be what was stat'ed
        parts: list[bytes] = []
        total = 0
        while total <= max_bytes:
            chunk = os.read(fd, min(_CHUNK, max_bytes + 1 - total))
            if not chunk:
                break
            parts.append(chunk)
            total += len(chunk)
    finally:
        os.close(fd)
    if total > max_bytes:
        raise FileRefused(f"{path}: more than the {max_bytes} bytes allowed (it grew while read)")
    return b"".join(parts)


def inside(path: str | os.PathLike, dirs: Iterable[str | os.PathLike]) -> bool:
    """Is the real path of ``path`` (symbolic links resolved) in one of ``dirs`` (theirs resolved too)?"""
    real = os.path.realpath(path)
    for d in dirs:
        root = os.path.realpath(d)
        try:
            if os.path.commonpath([real, root]) == root:
                return True
        except ValueError:          # different drives (Windows): not inside
            continue
    return False


def directory_problem(path: str | os.PathLike) -> str:
    """Why a file could not be created next to ``path`` ("" when it can): tried, not guessed.

    A probe file is created and removed in the directory (``os.access`` answers for root as if
    every mode bit were set, and knows nothing of a read-only mount or a full disk).
    """
    directory = Path(path).parent
    probe = directory / f".{Path(path).name}.probe-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o600)
    except OSError as exc:
        return f"cannot create a file in {directory}: {exc.strerror or exc}"
    os.close(fd)
    try:
        os.unlink(probe)
    except OSError as exc:
        return f"cannot remove a file in {directory}: {exc.strerror or exc}"
    return ""
