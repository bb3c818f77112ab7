"""Where a verb may write: the one check made before any output file is created or replaced.

Owns: telling by its content what an existing file is (a model bundle, a selection sidecar, a
recording, a figure, a CSV export, a requests log, an experiment report of ours), what made a
recording (``recording_origin``: a recorder's session, ``demos import``, a Foxglove export or
a recovered copy, from the marks those writers leave in it) and
``check_output``, which refuses to write over one of the verb's inputs, over a file that is
not of the kind being written (a "foreign" file: a recording where a model goes, a document
where a figure goes), or, unless the user passed ``--force``, over an existing output of the
same kind. Derived kinds (sidecars, figures) are regenerated from their source, so replacing
one of ours is expected and needs no ``--force``; a verb that writes a recording replaces only
one it made itself (an imported recording, a Foxglove export, a recovered copy), never a
recorded session, not even with ``--force``.

Must never: write, delete or create anything, or import torch (the model check reads the header or the zip
archive torch writes, so that ``scoutctl demos plot`` stays quick).
"""

from __future__ import annotations

import json
import os
import struct
import zipfile
from collections.abc import Iterable
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Header, Message, Metadata
from mcap.stream_reader import StreamReader

from firmware_proto.errors import ScoutError

# The content marks, each the first thing a reader of that kind checks.
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: ``scoutd.learning.bundle.BUNDLE_FORMAT``: in a safetensors bundle's JSON header, and stored as
#: a pickled string inside the zip of an old torch bundle.
_BUNDLE_MARK = b"superscout-policy-bundle"
#: A safetensors header longer than this is not one of our bundles (ours are a few kB).
_MAX_BUNDLE_HEADER = 1 << 20
#: ``scoutd.learning.selection.SIDECAR_FORMAT``.
_SIDECAR_FORMAT = "superscout-selection"
#: The first columns of ``scoutd.runtime.recording.export_csv``.
_CSV_HEADER_START = "episode,t,sonar_0,"
#: Keys every ``scoutctl experiment`` report.json holds.
_REPORT_KEYS = ("plan", "table1", "table2", "targets")
#: Keys every ``scoutctl experiment --sweep`` sweep.json holds.
_SWEEP_KEYS = ("sweep", "rows", "goals")

#: What ``scoutd.runtime.recording`` appends to the MCAP header's library of a file it writes
#: from another ("<library>; <mark>"): the last mark says what made the file.
RECOVERED_MARK = "recovered by superscout"
FOXGLOVE_MARK = "exported for Foxglove by superscout"
#: ``meta.source`` of the session a ``demos import`` recording holds.
_IMPORTED_SOURCE = "csv"
#: The session is among a recording's first records; a file without one in this many is no import.
_SESSION_WITHIN_RECORDS = 1000

#: kind -> what the user is told the file is not.
KIND_NAMES = {
    "model": "a model bundle of ours",
    "sidecar": "a selection sidecar of ours",
    "recording": "a recording (MCAP)",
    "imported": "a recording `scoutctl demos import` wrote",
    "foxglove": "a Foxglove export `scoutctl demos export --foxglove` wrote",
    "recovered": "a recovered copy `scoutctl demos recover` (or train) wrote",
    "figure": "a PNG figure",
    "csv": "a CSV export of ours",
    "requests": "a requests log of ours",
    "report": "an experiment report of ours",
    "sweep": "a demonstrator-sweep report of ours",
}
#: ``recording_origin`` -> what the user is told a recording is. The kinds among its keys are
#: recordings a verb replaces only when it made them itself.
ORIGIN_NAMES = {
    "recorded": "a recorded session",
    "imported": "an imported recording",
    "foxglove": "a Foxglove export",
    "recovered": "a recovered copy",
}
#: Kinds that are rebuilt from their source whenever asked: replacing one needs no --force.
DERIVED_KINDS = frozenset({"sidecar", "figure"})


class OutputRefusedError(ScoutError):
    """A verb would have destroyed a file: the message names it and says what to do."""


def _head(path: Path, size: int) -> bytes:
    with open(path, "rb") as stream:
        return stream.read(size)


def _is_model(path: Path) -> bool:
    try:
        head = _head(path, 8)
        header_len = int.from_bytes(head, "little") if len(head) == 8 else 0
        if 0 < header_len <= _MAX_BUNDLE_HEADER and not head.startswith(b"PK"):
            # safetensors: an 8-byte little-endian length, then the JSON header with our metadata
            return _BUNDLE_MARK in _head(path, 8 + header_len)[8:]
        with zipfile.ZipFile(path) as archive:
            pickles = [name for name in archive.namelist() if name.endswith("/data.pkl") or name == "data.pkl"]
            return any(_BUNDLE_MARK in archive.read(name) for name in pickles)
    except (zipfile.BadZipFile, OSError, KeyError, ValueError):
        return False


def _is_sidecar(path: Path) -> bool:
    try:
        data = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("format") == _SIDECAR_FORMAT


def _is_csv(path: Path) -> bool:
    try:
        first = _head(path, 256).decode("utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return False
    return bool(first) and first[0].replace(" ", "").startswith(_CSV_HEADER_START)


def _is_requests(path: Path) -> bool:
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        return True  # an empty log is a log nobody has appended to yet
    try:
        first = json.loads(lines[0])
    except ValueError:
        return False
    return isinstance(first, dict) and first.get("type") in ("request", "closed")


def _has_keys(path: Path, keys: tuple[str, ...]) -> bool:
    try:
        data = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and all(key in data for key in keys)


def _session_source(records) -> object:
    """``meta.source`` of the session among ``records`` (after the header); None if none is found."""
    session_channels = set()
    for _, record in zip(range(_SESSION_WITHIN_RECORDS), records, strict=False):
        text: str | bytes | None = None
        if isinstance(record, Metadata) and record.name == "session":
            text = record.metadata.get("json")
        elif isinstance(record, Channel) and record.topic == "/session":
            session_channels.add(record.id)
        elif isinstance(record, Message) and record.channel_id in session_channels:
            text = record.data
        if text is not None:
            session = json.loads(text)
            meta = session.get("meta") if isinstance(session, dict) else None
            return meta.get("source") if isinstance(meta, dict) else None
    return None


def recording_origin(path: str | os.PathLike) -> str | None:
    """What made the recording at ``path``, by its content: "recovered" (a complete copy of a
    torn file), "foxglove" (a Foxglove export), "imported" (``demos import``), "recorded" (a
    recorder's own session: a demonstration, a run, interventions; also any other MCAP file);
    None for a file that is not MCAP or cannot be read."""
    path = Path(path)
    try:
        if _head(path, len(_MCAP_MAGIC)) != _MCAP_MAGIC:
            return None
        with open(path, "rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            records = StreamReader(stream, record_size_limit=max(size, 1)).records
            header = next(records)
            if not isinstance(header, Header):
                return None
            mark = header.library.rpartition(";")[2].strip()
            if mark == RECOVERED_MARK:
                return "recovered"
            if mark == FOXGLOVE_MARK:
                return "foxglove"
            try:
                source = _session_source(records)
            except (McapError, EOFError, struct.error, ValueError):
                source = None  # torn or damaged before its session: not one import wrote whole
            return "imported" if source == _IMPORTED_SOURCE else "recorded"
    except (OSError, McapError, EOFError, struct.error, ValueError, StopIteration):
        return None


_DETECTORS = {
    "model": _is_model,
    "sidecar": _is_sidecar,
    "recording": lambda path: _head(path, len(_MCAP_MAGIC)) == _MCAP_MAGIC,
    "imported": lambda path: recording_origin(path) == "imported",
    "foxglove": lambda path: recording_origin(path) == "foxglove",
    "recovered": lambda path: recording_origin(path) == "recovered",
    "figure": lambda path: _head(path, len(_PNG_MAGIC)) == _PNG_MAGIC,
    "csv": _is_csv,
    "requests": _is_requests,
    "report": lambda path: _has_keys(path, _REPORT_KEYS),
    "sweep": lambda path: _has_keys(path, _SWEEP_KEYS),
}


def is_kind(path: str | os.PathLike, kind: str) -> bool:
    """Whether the existing file at ``path`` is of ``kind`` (one of ``KIND_NAMES``), by content."""
    path = Path(path)
    try:
        return path.is_file() and _DETECTORS[kind](path)
    except OSError:
        return False


def same_file(a: Path, b: Path) -> bool:
    """The same file by path or by inode (a link, another spelling); False when either cannot be read."""
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def check_output(
    target: str | os.PathLike,
    kind: str,
    *,
    inputs: Iterable[str | os.PathLike] = (),
    force: bool = False,
    replaceable: bool | None = None,
) -> Path:
    """Refuse, before any work, to write ``target`` when that would destroy something.

    Refused: ``target`` is one of ``inputs``; it is a folder; it exists and is not of ``kind``
    (never allowed, not even with ``force``); it exists, is of ``kind``, and ``kind`` is not
    replaceable (default: only ``DERIVED_KINDS`` are) and ``force`` is false. Returns ``target``
    as a Path.

    Raises:
        OutputRefusedError: one sentence naming the file, why, and what to do.
    """
    if kind not in KIND_NAMES:
        raise ValueError(f"unknown output kind {kind!r}; one of {', '.join(KIND_NAMES)}")
    target = Path(target)
    for source in inputs:
        if same_file(target, Path(source)):
            raise OutputRefusedError(
                f"{target} is also an input of this command; refusing to write over it, give the output another name"
            )
    if target.is_dir():
        raise OutputRefusedError(f"{target} is a folder; give a file name for {KIND_NAMES[kind]}")
    if not target.exists() and not target.is_symlink():
        return target
    if not is_kind(target, kind):
        origin = recording_origin(target) if kind in ORIGIN_NAMES else None
        said = f" (it is {ORIGIN_NAMES[origin]}, which --force never replaces)" if origin else ""
        raise OutputRefusedError(
            f"{target} exists and is not {KIND_NAMES[kind]}{said}; refusing to replace it, give the output another name"
        )
    if replaceable is None:
        replaceable = kind in DERIVED_KINDS
    if not (replaceable or force):
        raise OutputRefusedError(f"{target} already exists; pass --force to replace it, or give another name")
    return target


def _nearest_existing(path: Path) -> Path:
    """The path itself or its nearest ancestor that this user can see (os.path.exists: a folder
    they may not traverse reads as absent, never raises)."""
    for candidate in (path, *path.parents):
        if os.path.exists(candidate):
            return candidate
    return Path("/")


def check_output_folder(folder: str | os.PathLike, option: str) -> Path:
    """Refuse, before any work, a folder output (``option``, e.g. ``--out``) that cannot be
    made or written: a file is in its place, or the nearest folder that exists is not writable.
    Never creates it (a check before the robot moves; ``scoutd.jobs.common.writable_folder``
    makes and tries a folder just before a job writes into it). Returns ``folder`` as a Path.

    Raises:
        OutputRefusedError: one sentence naming the path, why, and what to do.
    """
    folder = Path(folder)
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise OutputRefusedError(f"{option} {folder}: is a file, not a folder; name a folder (it is made if needed)")
    base = _nearest_existing(folder)
    if not os.path.isdir(base):
        raise OutputRefusedError(f"{option} {folder}: {base} is a file, not a folder; name a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        raise OutputRefusedError(f"{option} {folder}: {base} is not writable by you; name a folder you may write")
    return folder


def check_output_parent(target: str | os.PathLike, option: str) -> Path:
    """Refuse, before any work, a file output whose folder does not exist or is not writable
    (the verb writes the file, not its folder). Returns ``target`` as a Path.

    Raises:
        OutputRefusedError: one sentence naming the folder, why, and what to do.
    """
    target = Path(target)
    parent = target.parent
    if not os.path.isdir(parent):
        base = _nearest_existing(parent)
        if os.path.isdir(base) and not os.access(base, os.X_OK):
            raise OutputRefusedError(f"{option} {target}: the folder {base} may not be entered by you; write elsewhere")
        raise OutputRefusedError(f"{option} {target}: the folder {parent} does not exist; create it first")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputRefusedError(f"{option} {target}: the folder {parent} is not writable by you; write elsewhere")
    return target
