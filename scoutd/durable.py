"""Durable file writes: a file replaced atomically, and a directory entry made to last.

Owns: the one way this project writes a file that must survive a crash or power loss whole or
not at all (temporary file in the same folder, write, flush, fsync, rename over the target,
fsync the folder), used for model bundles, selection sidecars and recovered recordings; and
the one permission mode of the user data files (recordings, sidecars, models, the requests
log): ``USER_DATA_MODE``, 0644 less the process umask, as users expect of their own files.
A deployment that wants them private sets a umask (``scoutd``'s unit has ``UMask=0027``).
Must never: leave a temporary file behind, rename a file whose contents were not fsynced, or
set a mode behind the umask's back (no chmod).
"""

from __future__ import annotations

import os
import secrets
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


#: Mode every user data file is created with; the kernel takes the umask off it.
USER_DATA_MODE = 0o644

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


def _create_temporary(target: Path) -> tuple[int, str]:
    """A new ``.<name>.<random>.tmp`` beside ``target``, created ``USER_DATA_MODE`` so the
    renamed file has it (``tempfile.mkstemp`` would force 0600)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC
    for _ in range(100):
        tmp = str(target.parent / f".{target.name}.{secrets.token_hex(6)}.tmp")
        try:
            return os.open(tmp, flags, USER_DATA_MODE), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {target}")


def atomic_write(target: str | os.PathLike, write: Callable[[BinaryIO], object]) -> Path:
    """Write ``target`` through ``write(stream)`` so that a reader, or a crash at any moment,
    sees either the old file or the whole new one, created ``USER_DATA_MODE`` less the umask
    (a replaced file takes the new mode too). Returns the target path. Temporary files that
    killed writers left behind (older than a minute) are removed on the way."""
    target = Path(target)
    _remove_stale_temporaries(target)
    fd, tmp = _create_temporary(target)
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
