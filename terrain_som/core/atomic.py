"""Durable file writes: atomic replace with fsync of the file and its directory.

A reader (or a process restarted after a crash) sees either the old complete file or
the new complete file, never a torn one.  Damaged files are set aside, never deleted.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def fsync_dir(path: str | os.PathLike) -> None:
    """Flush a directory to disk (os.fsync), so that a rename inside it is durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def temporary_path(path: Path) -> Path:
    """Return a hidden temporary name beside ``path``, unique to this process and thread."""
    return path.with_name(f'.{path.name}.tmp-{os.getpid()}-{threading.get_ident()}')


def write_atomic(path: str | os.PathLike, data: bytes | Callable[[BinaryIO], None]) -> Path:
    """Write ``data`` (bytes, or a function writing to a binary file) to ``path`` atomically.

    The content goes to a temporary file beside ``path``, is fsync'ed, renamed over
    ``path`` and the directory is fsync'ed.  On any error the temporary file is removed
    and ``path`` is left as it was.
    """
    path = Path(path)
    tmp = temporary_path(path)
    try:
        with open(tmp, 'wb') as fh:
            if callable(data):
                data(fh)
            else:
                fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def timestamped_path(directory: str | os.PathLike, stem: str) -> Path:
    """``<directory>/<stem>-<UTC time>[-i]``, a name that does not exist yet."""
    directory = Path(directory)
    stamp = time.strftime('%Y%m%dT%H%M%S', time.gmtime())
    candidate = directory / f'{stem}-{stamp}'
    i = 1
    while candidate.exists():
        candidate = directory / f'{stem}-{stamp}-{i}'
        i += 1
    return candidate


def unique_backup_path(path: str | os.PathLike, tag: str = 'corrupt') -> Path:
    """Where a file is set aside: ``<path>.<tag>-<UTC time>[-i]``, never an existing name."""
    path = Path(path)
    return timestamped_path(path.parent, f'{path.name}.{tag}')


def set_aside(path: str | os.PathLike, tag: str = 'corrupt') -> Path:
    """Rename ``path`` to :func:`unique_backup_path` (durably); return the new name."""
    target = unique_backup_path(path, tag)
    os.replace(path, target)
    fsync_dir(Path(path).parent)
    return target
