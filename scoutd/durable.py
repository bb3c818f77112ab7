"""Durable file writes: a file replaced atomically, and a directory entry made to last.

Owns: the one way this project writes a file that must survive a crash or power loss whole or
not at all (temporary file in the same folder, write, flush, fsync, rename over the target,
fsync the folder), used for model bundles, selection sidecars and recovered recordings.
Must never: leave a temporary file behind, or rename a file whose contents were not fsynced.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def fsync_directory(directory: str | os.PathLike) -> None:
    """Make a new or renamed directory entry durable (power loss could drop it otherwise)."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


#: A temporary file of ours older than this was left by a writer that was killed.
STALE_TEMPORARY_S = 60.0


def _remove_stale_temporaries(target: Path) -> None:
    now = time.time()  # file ages compare with mtimes, which are wall-clock
    for leftover in target.parent.glob(f".{target.name}.*.tmp"):
        try:
            if now - leftover.stat().st_mtime > STALE_TEMPORARY_S:
                leftover.unlink()
        except OSError:
            pass  # another writer's, or already gone


def atomic_write(target: str | os.PathLike, write: Callable[[BinaryIO], None]) -> Path:
    """Write ``target`` through ``write(stream)`` so that a reader, or a crash at any moment,
    sees either the old file or the whole new one. Returns the target path. Temporary files
    that killed writers left behind (older than a minute) are removed on the way."""
    target = Path(target)
    _remove_stale_temporaries(target)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    fsync_directory(target.parent)
    return target
