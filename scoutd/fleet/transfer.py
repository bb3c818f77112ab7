"""Files in chunks with their sha256: served by a robot, fetched by the workstation, and staged
by a robot receiving a model.

Owns: the chunk size, hashing files (with a cache keyed by size and modification time, so a
robot does not re-read every recording for every catalog query), reading one chunk, and
``PartialFile``: a file being received under a hidden temporary name beside its final one,
resumable after an interruption, hash-checked, fsynced and renamed into place only when whole.
Must never: leave a partial file under its final name, replace a file whose hash it did not
check, or delete anything but its own partial files.
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections.abc import Callable
from pathlib import Path

from scoutd.durable import USER_DATA_MODE, fsync_directory
from scoutd.fleet.errors import TransferError

#: One query's worth of file. Large enough that a recording of tens of MB takes few round trips,
#: small enough that a robot's reply never holds much memory (Zenoh fragments it on the wire).
CHUNK_BYTES = 1 << 20
#: Chunks asked for before the first one is written: keeps the link busy during each round trip.
WINDOW_CHUNKS = 4
_HASH_BLOCK = 1 << 20
PARTIAL_SUFFIX = ".part"


def sha256_file(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        while block := stream.read(_HASH_BLOCK):
            digest.update(block)
    return digest.hexdigest()


class HashCache:
    """sha256 of files, recomputed only when a file's size or modification time changed."""

    def __init__(self) -> None:
        self._known: dict[str, tuple[int, int, str]] = {}
        self._lock = threading.Lock()

    def cached(self, path: Path) -> bool:
        """Whether ``sha256(path)`` would answer without reading the file."""
        try:
            st = path.stat()
        except OSError:
            return False
        with self._lock:
            known = self._known.get(str(path))
        return known is not None and known[:2] == (st.st_size, st.st_mtime_ns)

    def sha256(self, path: Path) -> tuple[int, str]:
        """(size in bytes, sha256 hex) of ``path``."""
        st = path.stat()
        key = str(path)
        with self._lock:
            known = self._known.get(key)
        if known and known[:2] == (st.st_size, st.st_mtime_ns):
            return st.st_size, known[2]
        digest = sha256_file(path)
        with self._lock:
            self._known[key] = (st.st_size, st.st_mtime_ns, digest)
        return st.st_size, digest


def read_chunk(path: Path, offset: int, length: int) -> bytes:
    if offset < 0 or not 0 < length <= CHUNK_BYTES:
        raise TransferError(f"chunk of {length} bytes at {offset} asked for; at most {CHUNK_BYTES} from 0 on")
    with open(path, "rb") as stream:
        stream.seek(offset)
        return stream.read(length)


class PartialFile:
    """A file arriving in order, under ``.<name>.<sha256[:16]>.part`` beside ``final``.

    The partial name carries the expected hash, so an interrupted transfer resumes only into a
    partial of the same content; a partial of another version is removed first.
    """

    def __init__(self, final: Path, size: int, sha256: str) -> None:
        self.final = Path(final)
        self.size = size
        self.sha256 = sha256
        self.path = self.final.parent / f".{self.final.name}.{sha256[:16]}{PARTIAL_SUFFIX}"
        self.final.parent.mkdir(parents=True, exist_ok=True)
        for other in self.final.parent.glob(f".{self.final.name}.*{PARTIAL_SUFFIX}"):
            if other != self.path:
                other.unlink(missing_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_CLOEXEC, USER_DATA_MODE)
        self._stream = os.fdopen(fd, "r+b")
        have = os.fstat(fd).st_size
        if have > size:  # not ours to trust: start over
            self._stream.truncate(0)
            have = 0
        self._stream.seek(have)
        self.offset = have
        # Hashed as it arrives, so completing does not read the whole file again.
        self._digest = hashlib.sha256()
        if have:
            with open(self.path, "rb") as prefix:
                while block := prefix.read(_HASH_BLOCK):
                    self._digest.update(block)
        #: Bytes already there from an interrupted transfer.
        self.resumed_from = have

    def write(self, offset: int, data: bytes) -> None:
        if offset != self.offset:
            raise TransferError(f"{self.final.name}: chunk at {offset}, expected {self.offset}")
        if self.offset + len(data) > self.size:
            raise TransferError(f"{self.final.name}: more bytes than the {self.size} announced")
        self._stream.write(data)
        self._digest.update(data)
        self.offset += len(data)

    def complete(self, check: Callable[[Path], None] | None = None) -> Path:
        """Check length and hash (then ``check(partial_path)``), fsync, rename to ``final``.

        A hash mismatch removes the partial (its bytes cannot be trusted to resume from).

        Raises:
            TransferError: short, or of another hash; whatever ``check`` raises passes through.
        """
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()
        if self.offset != self.size:
            raise TransferError(f"{self.final.name}: {self.offset} of {self.size} bytes arrived; try again")
        digest = self._digest.hexdigest()
        if digest != self.sha256:
            self.path.unlink(missing_ok=True)
            raise TransferError(
                f"{self.final.name}: sha256 {digest[:16]}… does not match the announced "
                f"{self.sha256[:16]}…; the file changed or was damaged in transit, try again"
            )
        if check is not None:
            check(self.path)
        os.replace(self.path, self.final)
        fsync_directory(self.final.parent)
        return self.final

    def abandon(self, *, keep: bool = True) -> None:
        """Stop; keep the partial to resume from (default) or remove it."""
        if not self._stream.closed:
            self._stream.flush()
            os.fsync(self._stream.fileno())
            self._stream.close()
        if not keep:
            self.path.unlink(missing_ok=True)
