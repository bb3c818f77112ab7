"""Reading recorded sessions: torn files, their recovery, conversion to DemoArrays, CSV, summaries.

Owns: ``open_recording`` (every complete record of a session file; a file that a crash or power
loss left without its footer is read up to its last intact record, in memory),
``recover_recording`` (the one place a complete copy of a torn file is written) and
``recovered_copy_of`` (whether a file is such a copy of a given one),
``load_demo_arrays`` (recordings as the learning pipeline sees them), ``summarize`` and
``list_recordings`` (for ``scoutctl demos``), and the CSV interchange (``export_csv``,
``import_csv``: imported data becomes an MCAP session, so it meets the filter and the trainer
exactly as recorded data does).

``export_foxglove`` writes a copy that Foxglove draws (the standard channels added).

Must never: write anything while reading (only ``recover_recording``, or a reader called with
``recover=True`` — ``scoutctl demos recover`` and training — writes the copy
``<stem>.recovered.mcap`` beside the original), modify or delete an original recording, write
a recovered copy of a file that a live recorder still holds or over a file that is not an
earlier recovered copy of the same original, replace a recorded session on import or export
(only what that verb wrote before, and then the replaced file's stale selection sidecar goes
with it), or read ``/label`` into anything
but ``DemoArrays.label`` (the filter must not see it).
"""

from __future__ import annotations

import csv
import errno
import fcntl
import io
import json
import math
import os
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, BinaryIO, cast

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, DataEnd, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from firmware_proto.state import ScoutState
from firmware_proto.units import METRES_PER_TENTH_INCH, RADIANS_PER_TENTH_DEGREE, S16_MAX, SONAR_MAX_IN
from scoutd.durable import atomic_write
from scoutd.learning.dataset import SONAR_COUNT, DemoArrays
from scoutd.live.channels import CHANNELS as STANDARD_CHANNELS
from scoutd.live.channels import RECORDING_TRAIL_EVERY_STEPS, StandardChannels, StepEvent, world_scene_from_meta
from scoutd.outputs import (
    FOXGLOVE_MARK,
    ORIGIN_NAMES,
    RECOVERED_MARK,
    OutputRefusedError,
    check_output,
    check_output_parent,
    is_kind,
    recording_origin,
)
from scoutd.runtime.recorder import (
    EPISODE_TOPIC,
    EVENT_TOPIC,
    LABEL_TOPIC,
    SESSION_TOPIC,
    STEP_TOPIC,
    Recorder,
    RecordingError,
)

RECOVERED_SUFFIX = ".recovered.mcap"
# Anything that can go wrong while parsing bytes a crash or power loss left behind.
_TEAR_ERRORS = (McapError, EOFError, struct.error, ValueError)


@dataclass
class Episode:
    """One episode as found in a file. ``status``: "complete", "interrupted" (ended, but cut
    short: Ctrl-C, or the session closed under it), "open" (no end marker: the session crashed
    or is still recording) or "discarded"."""

    episode: int
    tags: tuple[str, ...] = ()
    status: str = "open"
    stats: dict = field(default_factory=dict)
    steps: list[dict] = field(default_factory=list)
    labels: dict[int, bool] = field(default_factory=dict)
    events: list[dict] = field(default_factory=list)

    @property
    def usable(self) -> bool:
        return self.status != "discarded"

    @property
    def cut_short(self) -> bool:
        """Interrupted, or without an end marker: its steps are valid, its course unfinished."""
        return self.status in ("interrupted", "open")


@dataclass
class Recording:
    """Everything readable in one session file.

    ``torn`` is True when the file ends without its footer and no live recorder holds it (a
    crash or power loss cut it); what was read is its intact prefix. ``recovered_path`` names
    the complete copy when one was written (``recover=True``); ``recovery_note`` says why one
    could not be. ``torn_at`` is the byte offset of the first lost byte, None for a complete
    file.
    """

    path: Path
    session: dict
    episodes: dict[int, Episode]
    events: list[dict]
    message_count: int
    torn: bool = False
    recovered_path: Path | None = None
    recovery_note: str = ""
    live: bool = False
    torn_at: int | None = None

    @property
    def meta(self) -> dict:
        return self.session.get("meta", {})

    @property
    def started_host_monotonic_s(self) -> float:
        return float(self.session.get("started_host_monotonic_s", 0.0))

    def usable_episodes(self) -> list[Episode]:
        return [episode for episode in self.episodes.values() if episode.usable]


# -- reading and recovery -----------------------------------------------------------------


def _open_for_reading(path: Path) -> BinaryIO:
    """``path`` opened for reading; an OS error becomes the ``RecordingError`` the user sees."""
    try:
        return open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open recording: {exc}") from exc


def open_recording(path: str | os.PathLike, *, recover: bool = False) -> Recording:
    """Read a session file; a torn one up to its last intact record, writing nothing, unless
    ``recover``: then a complete copy is written beside it (see ``recover_recording``).

    Raises ``RecordingError`` if the file is missing, is not MCAP, or ends inside its header;
    with ``recover``, ``OutputRefusedError`` if a torn file's copy would replace a file that is
    not an earlier recovered copy of it (a copy that cannot be written for another reason is
    ``recovery_note``).
    """
    path = Path(path)
    with _open_for_reading(path) as stream:
        live = _held_by_recorder(stream)
        scan = _scan(path, stream)
    recording = _assemble(path, scan)
    recording.live = live
    if scan.torn_at is not None and not live:
        recording.torn = True
        if recover:
            target = recovered_path_for(path)
            _check_recovered_target(target, path, scan)
            try:
                _write_recovered_copy(scan, target)
                recording.recovered_path = target
            except (OSError, RecordingError) as exc:
                recording.recovery_note = f"recovered copy not written to {target}: {exc}"
    return recording


def _message_keys(scan: _Scan) -> list[tuple]:
    """What a copy of ``scan`` must repeat, message by message (channel ids may differ)."""
    return [
        (scan.channels[m.channel_id].topic, m.log_time, m.publish_time, m.sequence, m.data) for m, _ in scan.messages
    ]


def _holds_part_of(copy: Path, source: _Scan) -> bool:
    """Whether the recording ``copy`` is a recovered copy of ``source``: marked as one, and its
    messages the first of ``source``'s (all of them, or those of an earlier, shorter cut)."""
    if not is_kind(copy, "recovered"):
        return False
    try:
        with _open_for_reading(copy) as stream:
            copied = _message_keys(_scan(copy, stream))
    except (OSError, RecordingError):
        return False
    return copied == _message_keys(source)[: len(copied)]


def _check_recovered_target(target: Path, source: Path, scan: _Scan) -> None:
    """Refuse to write the recovered copy of ``source`` over anything but an earlier recovered
    copy of the same file (rewriting that one loses nothing)."""
    if target.is_dir():
        raise OutputRefusedError(
            f"{target} is a folder where the recovered copy of {source} goes; move it away, then run again"
        )
    if (target.exists() or target.is_symlink()) and not _holds_part_of(target, scan):
        origin = recording_origin(target)
        said = f" (it is {ORIGIN_NAMES[origin]}{' of other data' if origin == 'recovered' else ''})" if origin else ""
        raise OutputRefusedError(
            f"{target} exists and is not a recovered copy of {source}{said}; refusing to replace it: "
            "move or rename it, then run again"
        )


def recovered_copy_of(copy: str | os.PathLike, source: str | os.PathLike) -> bool:
    """Whether ``copy`` is a recovered copy of the recording ``source`` (what recovering
    ``source`` wrote, now or from an earlier, shorter cut of it): both are then one recording."""
    try:
        with _open_for_reading(Path(source)) as stream:
            scan = _scan(Path(source), stream)
    except (OSError, RecordingError):
        return False
    return _holds_part_of(Path(copy), scan)


def recovered_path_for(path: str | os.PathLike) -> Path:
    """Where the recovered copy of ``path`` goes: ``<stem>.recovered.mcap`` beside it
    (``x.mcap``: ``x.recovered.mcap``)."""
    path = Path(path)
    return path.with_name(path.name.removesuffix(".mcap") + RECOVERED_SUFFIX)


def recover_recording(path: str | os.PathLike) -> Recording:
    """Write the intact prefix of a torn recording as a complete copy beside it; the original
    is kept as it is. The copy is rewritten from the original on every call; a file in its
    place that is not an earlier recovered copy of the same original is never replaced.

    Raises ``RecordingError`` if the file cannot be read, is complete, is still being
    recorded, or the copy cannot be written (the message says where and why);
    ``OutputRefusedError`` if the copy's place holds another file.
    """
    recording = open_recording(path, recover=True)
    if recording.live:
        raise RecordingError(f"{path}: still being recorded; recover it after the recorder has stopped")
    if not recording.torn:
        raise RecordingError(f"{path}: not torn (it ends with its footer); there is nothing to recover")
    if recording.recovered_path is None:
        raise RecordingError(f"{path}: {recording.recovery_note}")
    return recording


@dataclass
class _Scan:
    header: Header
    schemas: list[Schema] = field(default_factory=list)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    #: Each message with its decoded JSON value (any JSON type), None on a non-JSON channel.
    messages: list[tuple[Message, object]] = field(default_factory=list)
    torn_at: int | None = None


class _CountingReader:
    """Tracks how many bytes the MCAP reader consumed, i.e. where the last good record ended."""

    def __init__(self, stream) -> None:
        self._stream = stream
        self.offset = 0

    def read(self, size: int = -1) -> bytes:
        data = self._stream.read(size)
        self.offset += len(data)
        return data


def _held_by_recorder(stream) -> bool:
    try:
        fcntl.flock(stream.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError as exc:
        # Any other errno is a filesystem without flock: nothing can be known, treat as finished.
        return exc.errno in (errno.EAGAIN, errno.EACCES)
    fcntl.flock(stream.fileno(), fcntl.LOCK_UN)
    return False


def recording_in_progress(path: str | os.PathLike) -> bool:
    """True while a recorder holds ``path`` open (its session is not finished yet)."""
    try:
        with open(path, "rb") as stream:
            return _held_by_recorder(stream)
    except OSError:
        return False


def _scan(path: Path, stream) -> _Scan:
    size = os.fstat(stream.fileno()).st_size
    counting = _CountingReader(stream)
    # A length beyond the file is a torn or garbled length field, not a huge record.
    # StreamReader calls only read(); _CountingReader is no io class, so it is not buffered ahead.
    records = StreamReader(cast(IO[bytes], counting), record_size_limit=size).records
    try:
        header = next(records)
    except _TEAR_ERRORS + (StopIteration,) as exc:
        raise RecordingError(
            f"{path}: not a readable MCAP recording ({size} bytes; it ends or breaks before "
            f"the end of its header: {str(exc) or type(exc).__name__})"
        ) from exc
    if not isinstance(header, Header):
        raise RecordingError(f"{path}: not an MCAP recording (first record is not a header)")
    scan = _Scan(header=header)
    good_end = counting.offset
    in_data = True
    while True:
        try:
            record = next(records)
        except StopIteration:
            return scan
        except _TEAR_ERRORS:
            scan.torn_at = good_end
            return scan
        if in_data and not _take(scan, record):
            # A complete-looking record that does not decode is damage: stop trusting here.
            scan.torn_at = good_end
            return scan
        if isinstance(record, DataEnd):
            in_data = False  # the summary section only repeats what was read
        good_end = counting.offset


def _take(scan: _Scan, record) -> bool:
    if isinstance(record, Schema):
        scan.schemas.append(record)
    elif isinstance(record, Channel):
        scan.channels[record.id] = record
    elif isinstance(record, Metadata):
        scan.metadata.append(record)
    elif isinstance(record, Attachment):
        scan.attachments.append(record)
    elif isinstance(record, Message):
        channel = scan.channels.get(record.channel_id)
        if channel is None:
            return False
        decoded = None
        if channel.message_encoding == "json":
            try:
                decoded = json.loads(record.data)
            except ValueError:
                return False
        scan.messages.append((record, decoded))
    return True


def _copy_scan(
    stream, scan: _Scan, library_note: str, extra_channels: dict | None = None
) -> tuple[Writer, dict[str, int]]:
    """Start an unchunked MCAP on ``stream`` holding every schema, channel, metadata record,
    attachment and message of ``scan``, plus the channels of ``extra_channels`` (topic ->
    spec with schema_name, schema_encoding, schema_data and message_encoding). Returns the
    writer, not finished, and the extra channels' ids, so the caller can add messages."""
    writer = Writer(
        stream,
        use_chunking=False,
        compression=CompressionType.NONE,
        index_types=IndexType.ATTACHMENT | IndexType.METADATA,
    )
    writer.start(profile=scan.header.profile, library=f"{scan.header.library}; {library_note}")
    schema_ids = {0: 0}
    for schema in scan.schemas:
        schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
    channel_ids = {}
    for channel in scan.channels.values():
        channel_ids[channel.id] = writer.register_channel(
            channel.topic, channel.message_encoding, schema_ids.get(channel.schema_id, 0), dict(channel.metadata)
        )
    extra_ids = {}
    for topic, spec in (extra_channels or {}).items():
        schema_id = writer.register_schema(spec.schema_name, spec.schema_encoding, spec.schema_data)
        extra_ids[topic] = writer.register_channel(topic, spec.message_encoding, schema_id)
    for metadata in scan.metadata:
        writer.add_metadata(metadata.name, dict(metadata.metadata))
    for attachment in scan.attachments:
        writer.add_attachment(
            attachment.create_time, attachment.log_time, attachment.name, attachment.media_type, attachment.data
        )
    for message, _ in scan.messages:
        writer.add_message(
            channel_ids[message.channel_id], message.log_time, message.data, message.publish_time, message.sequence
        )
    return writer, extra_ids


def _write_recovered_copy(scan: _Scan, target: Path) -> None:
    def write(stream) -> None:
        writer, _ = _copy_scan(stream, scan, RECOVERED_MARK)
        writer.finish()

    atomic_write(target, write)


def _assemble(path: Path, scan: _Scan) -> Recording:
    session: dict = {}
    episodes: dict[int, Episode] = {}
    events: list[dict] = []

    def episode_of(number: int) -> Episode:
        if number not in episodes:
            episodes[number] = Episode(episode=number)
        return episodes[number]

    for message, value in scan.messages:
        topic = scan.channels[message.channel_id].topic
        if not isinstance(value, dict):
            continue
        if topic == SESSION_TOPIC:
            session = value
        elif topic == STEP_TOPIC:
            episode_of(value["episode"]).steps.append(value)
        elif topic == LABEL_TOPIC:
            episode_of(value["episode"]).labels[int(value["step"])] = bool(value["repositioning"])
        elif topic == EVENT_TOPIC:
            events.append(value)
            if value.get("episode") is not None:
                episode_of(value["episode"]).events.append(value)
        elif topic == EPISODE_TOPIC:
            episode = episode_of(value["episode"])
            phase = value.get("phase")
            if value.get("tags"):
                episode.tags = tuple(value["tags"])
            if phase == "end" and episode.status != "discarded":
                episode.status = value.get("status") or "complete"  # older files: no field
            elif phase == "discarded":
                episode.status = "discarded"
            if value.get("stats"):
                episode.stats = dict(value["stats"])
    for episode in episodes.values():
        episode.steps.sort(key=lambda step: step["step"])
    if not session:
        # Session written via the metadata record only (or the message was lost).
        for metadata in scan.metadata:
            if metadata.name == "session" and "json" in metadata.metadata:
                session = json.loads(metadata.metadata["json"])
    return Recording(
        path=path,
        session=session,
        episodes=dict(sorted(episodes.items())),
        events=events,
        message_count=len(scan.messages),
        torn_at=scan.torn_at,
    )


# -- conversion ---------------------------------------------------------------------------


def recording_robot_id(meta: object) -> str | None:
    """The id of the robot a recording was made on (``meta.robot.id``); None in a recording
    made before recordings named their robot."""
    robot = meta.get("robot") if isinstance(meta, dict) else None
    robot_id = robot.get("id") if isinstance(robot, dict) else None
    return robot_id if isinstance(robot_id, str) and robot_id else None


def load_demo_arrays(
    paths: str | os.PathLike | Iterable[str | os.PathLike],
    *,
    include_tags: Iterable[str] | None = None,
    exclude_cut_short: bool = False,
    recover: bool = False,
) -> DemoArrays:
    """Turn recordings into one ``DemoArrays``; discarded and empty episodes are skipped.

    An interrupted episode (or one a crash left without an end marker) is kept: its steps are
    valid. ``exclude_cut_short`` drops those. A torn file is read up to its last intact
    record; with ``recover`` its complete copy is also written beside it (``meta
    ["recovered_files"]`` lists ``(original, copy or None, note)``, ``meta["torn_files"]`` the
    torn originals).

    Episode ids are renumbered 0.. in file order so they stay unique across files
    (``meta["episodes"]`` maps them back). ``label`` comes from "/label" (None if no step has
    one; steps without one are False and counted in ``meta["unlabelled_steps"]``). ``pose`` is
    the true pose when every step has one, else odometry, else None (``meta["pose_source"]``);
    ``meta["tasks"]`` holds the task recorded in each file (None where none was), ``meta
    ["robots"]`` the robot id of each file (``recording_robot_id``) and ``meta["file_steps"]``
    how many of the rows came from each file, in order;
    odometry is also in ``meta["odometry_pose"]`` when available. With ``include_tags``, only
    episodes carrying at least one of those tags are kept.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    wanted = None if include_tags is None else set(include_tags)
    rows: list[tuple[Recording, Episode, dict, bool | None]] = []
    episodes_meta = []
    recovered = []
    torn = []
    cut_short = 0
    tasks = []
    robots = []
    file_steps = []
    for path in paths:
        recording = open_recording(path, recover=recover)
        tasks.append(recording.meta.get("task") if isinstance(recording.meta, dict) else None)
        robots.append(recording_robot_id(recording.meta))
        rows_before = len(rows)
        if recording.torn:
            torn.append(str(path))
            if recover:
                copy = str(recording.recovered_path) if recording.recovered_path else None
                recovered.append((str(path), copy, recording.recovery_note))
        for episode in recording.usable_episodes():
            if not episode.steps:
                continue
            if wanted is not None and not wanted.intersection(episode.tags):
                continue
            if exclude_cut_short and episode.cut_short:
                cut_short += 1
                continue
            episodes_meta.append(
                {"file": str(path), "episode": episode.episode, "tags": list(episode.tags), "status": episode.status}
            )
            for step in episode.steps:
                rows.append((recording, episode, step, episode.labels.get(step["step"])))
        file_steps.append(len(rows) - rows_before)
    if not rows:
        tags = f" with tags {sorted(wanted)}" if wanted is not None else ""
        excluded = f", {cut_short} interrupted episode(s) excluded" if cut_short else ""
        raise RecordingError(
            f"no usable steps{tags} in {', '.join(map(str, paths)) or 'no files'}{excluded}; "
            "check the paths and tags (discarded episodes are skipped)"
        )

    count = len(rows)
    sonar = np.empty((count, SONAR_COUNT))
    cmd = np.empty((count, 2))
    episode_ids = np.empty(count, dtype=np.int64)
    t = np.empty(count)
    label = np.zeros(count, dtype=bool)
    labelled = 0
    true_pose = np.full((count, 3), np.nan)
    odometry = np.full((count, 3), np.nan)
    episode_number, previous = -1, None
    for i, (recording, episode, step, step_label) in enumerate(rows):
        if (id(recording), episode.episode) != previous:
            episode_number += 1
            previous = (id(recording), episode.episode)
        where = f"{recording.path}: episode {episode.episode} step {step['step']}"
        state = step["state"]
        ranges = state.get("sonar_ranges_in")
        if not isinstance(ranges, list) or len(ranges) != SONAR_COUNT:
            raise RecordingError(f"{where}: state.sonar_ranges_in must hold {SONAR_COUNT} ranges")
        sonar[i] = ranges
        cmd[i] = (step["cmd"]["right"], step["cmd"]["left"])
        episode_ids[i] = episode_number
        t[i] = step["host_monotonic_s"] - recording.started_host_monotonic_s
        if step_label is not None:
            label[i] = step_label
            labelled += 1
        if step.get("true_pose") is not None:
            true_pose[i] = step["true_pose"]
        odometry[i] = _odometry_pose(state)

    meta = {
        "files": [str(p) for p in paths],
        "tasks": tasks,
        "robots": robots,
        "file_steps": file_steps,
        "episodes": episodes_meta,
        "torn_files": torn,
        "recovered_files": recovered,
        "excluded_cut_short_episodes": cut_short,
        "unlabelled_steps": count - labelled if labelled else 0,
    }
    have_odometry = not np.isnan(odometry).any()
    if have_odometry:
        meta["odometry_pose"] = odometry
    if not np.isnan(true_pose).any():
        pose, meta["pose_source"] = true_pose, "true"
    elif have_odometry:
        pose, meta["pose_source"] = odometry, "odometry"
    else:
        pose, meta["pose_source"] = None, None
    return DemoArrays(
        sonar_in=sonar,
        cmd=cmd,
        episode=episode_ids,
        t=t,
        label=label if labelled else None,
        pose=pose,
        source=", ".join(str(p) for p in paths),
        meta=meta,
    )


def _odometry_pose(state: dict) -> tuple[float, float, float]:
    try:
        return (
            state["x_tenth_in"] * METRES_PER_TENTH_INCH,
            state["y_tenth_in"] * METRES_PER_TENTH_INCH,
            state["heading_tenth_deg"] * RADIANS_PER_TENTH_DEGREE,
        )
    except (KeyError, TypeError):
        return (math.nan, math.nan, math.nan)


# -- summaries ----------------------------------------------------------------------------


def _ours(recording, path: str | os.PathLike):
    """``recording``, unless it is an MCAP file some other program wrote: no session record and
    no episode (one of ours holds its session from its first write; a torn one is ours too)."""
    if not recording.meta and not recording.episodes and not recording.torn:
        raise RecordingError(
            f"{path}: an MCAP file, but not a recording superscout wrote (it holds no session); "
            "record one with `scoutctl demo`, or make one from a CSV with `scoutctl demos import`"
        )
    return recording


def summarize(path: str | os.PathLike) -> dict:
    """What ``scoutctl demos show`` prints: per episode and totals, JSON-able. Writes nothing:
    a torn file is summarised from its intact prefix."""
    recording = _ours(open_recording(path), path)
    episodes = []
    for episode in recording.episodes.values():
        times = [step["host_monotonic_s"] for step in episode.steps]
        duration = times[-1] - times[0] if len(times) > 1 else 0.0
        episodes.append(
            {
                "episode": episode.episode,
                "status": episode.status,
                "tags": list(episode.tags),
                "steps": len(episode.steps),
                "duration_s": duration,
                "achieved_rate_hz": (len(times) - 1) / duration if duration > 0 else None,
                "loop_rate_hz": episode.stats.get("loop_rate_hz"),
                "late_ticks": episode.stats.get("late_ticks"),
                "safety_events": episode.stats.get("safety_events"),
                "events": len(episode.events),
                "labelled_steps": len(episode.labels),
            }
        )
    usable = [e for e in episodes if e["status"] != "discarded"]
    copy = recovered_path_for(recording.path)
    kinds: dict[str, int] = {}
    for event in recording.events:
        kinds[event["kind"]] = kinds.get(event["kind"], 0) + 1
    return {
        "path": str(recording.path),
        "torn": recording.torn,
        # a copy an earlier `scoutctl demos recover` (or training) left, if any; a file that
        # only has its name is not one
        "recovered_path": str(copy) if recording.torn and recovered_copy_of(copy, recording.path) else None,
        "live": recording.live,
        "torn_at_byte": recording.torn_at,
        "session": recording.meta,
        "episodes": episodes,
        "totals": {
            "episodes": len(episodes),
            "usable_episodes": len(usable),
            "discarded_episodes": len(episodes) - len(usable),
            "interrupted_episodes": sum(e["status"] == "interrupted" for e in episodes),
            "steps": sum(e["steps"] for e in usable),
            "duration_s": sum(e["duration_s"] for e in usable),
            "events": len(recording.events),
        },
        "events_by_kind": kinds,
    }


def list_recordings(directory: str | os.PathLike) -> list[Path]:
    """Session files in ``directory``, oldest name first; recovered copies are not listed
    (they repeat their original)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise RecordingError(f"{directory}: not a directory of recordings")
    return sorted(
        p for p in directory.glob("*.mcap") if not p.name.endswith(RECOVERED_SUFFIX) and not p.name.startswith(".")
    )


# -- CSV ----------------------------------------------------------------------------------

SONAR_COLUMNS = tuple(f"sonar_{i}" for i in range(SONAR_COUNT))
REQUIRED_COLUMNS = ("episode", "t", *SONAR_COLUMNS, "cmd_right", "cmd_left")
OPTIONAL_COLUMNS = ("x", "y", "heading", "bumper", "label")


class CsvFormatError(RecordingError, ValueError):
    """A CSV file that cannot be imported; the message names the file, line and column."""


def export_csv(path: str | os.PathLike, out_csv: str | os.PathLike, *, force: bool = False) -> int:
    """Write the usable steps of a recording as CSV; returns the number of rows.

    x, y (m) and heading (rad) are odometry; they, bumper and label are written only when
    every step has them. A torn recording is exported from its intact prefix, writing nothing
    beside it. ``out_csv`` is checked with ``scoutd.outputs.check_output`` (an existing CSV
    export is replaced, atomically, only with ``force``).
    """
    check_output(out_csv, "csv", inputs=[path], force=force)
    check_output_parent(out_csv, "--csv")
    recording = _ours(open_recording(path), path)
    steps = [(episode, step) for episode in recording.usable_episodes() for step in episode.steps]
    columns = list(REQUIRED_COLUMNS)
    if steps and all(not math.isnan(_odometry_pose(s["state"])[0]) for _, s in steps):
        columns += ["x", "y", "heading"]
    if steps and all(isinstance(s["state"].get("bumper"), int) for _, s in steps):
        columns.append("bumper")
    if steps and all(s["step"] in e.labels for e, s in steps):
        columns.append("label")
    start = recording.started_host_monotonic_s
    text = io.StringIO(newline="")
    writer = csv.writer(text)
    writer.writerow(columns)
    for episode, step in steps:
        state = step["state"]
        row = [
            episode.episode,
            repr(step["host_monotonic_s"] - start),
            *state["sonar_ranges_in"],
            step["cmd"]["right"],
            step["cmd"]["left"],
        ]
        if "x" in columns:
            row += [repr(v) for v in _odometry_pose(state)]
        if "bumper" in columns:
            row.append(state["bumper"])
        if "label" in columns:
            row.append(int(episode.labels[step["step"]]))
        writer.writerow(row)
    payload = text.getvalue().encode()
    if force:
        atomic_write(out_csv, lambda stream: stream.write(payload))
    else:
        try:
            with open(out_csv, "xb") as out:  # a file that appeared since the check stays
                out.write(payload)
        except FileExistsError:
            raise RecordingError(f"{out_csv}: already exists; pass --force to replace it") from None
    return len(steps)


def import_csv(
    csv_path: str | os.PathLike, out_mcap: str | os.PathLike, *, session_meta: dict | None = None, force: bool = False
) -> Path:
    """Turn a CSV of demonstration steps into an MCAP session at ``out_mcap``.

    Rows of one episode must be contiguous and ``t`` must not decrease within an episode.
    Raises ``CsvFormatError`` (naming file, line, column) for missing columns, non-numeric or
    non-finite values; ``OutputRefusedError`` if ``out_mcap`` is the CSV itself, is not a
    recording an import wrote (a recorded session is never replaced), or is one and ``force``
    is false (with ``force`` it is replaced whole, by a rename, once the new recording is
    complete). A selection sidecar of ours beside ``out_mcap`` describes other data: it is
    removed before the new recording takes the name.
    """
    csv_path = Path(csv_path)
    out_mcap = Path(out_mcap)
    check_output(out_mcap, "imported", inputs=[csv_path], force=force)
    episodes = _read_csv(csv_path)
    if force and out_mcap.exists():
        # Recorders never overwrite: record beside it, then replace it in one rename.
        fresh = out_mcap.with_name(f".{out_mcap.name}.{os.getpid()}.importing")
        try:
            _record_csv(csv_path, episodes, fresh, session_meta)
            _remove_stale_sidecar(out_mcap)
            os.replace(fresh, out_mcap)
        finally:
            if fresh.exists():
                fresh.unlink()
        return out_mcap
    _remove_stale_sidecar(out_mcap)
    _record_csv(csv_path, episodes, out_mcap, session_meta)
    return out_mcap


def _remove_stale_sidecar(recording: Path) -> None:
    """Remove the selection sidecar of ours beside ``recording``, which is about to be
    (re)written: the sidecar was computed from other data (a file of another kind is left)."""
    from scoutd.learning.selection import sidecar_path

    sidecar = sidecar_path(recording)
    if is_kind(sidecar, "sidecar"):
        sidecar.unlink(missing_ok=True)


def _record_csv(
    csv_path: Path, episodes: list[tuple[int, list[dict]]], out_mcap: Path, session_meta: dict | None
) -> None:
    meta = {"source": "csv", "csv_file": csv_path.name} | dict(session_meta or {})
    # Session time 0 on the recorder's clock makes the CSV's t the step's session time.
    with Recorder(out_mcap, meta, clock=lambda: 0.0) as recorder:
        for csv_episode, rows in episodes:
            recorder.begin_episode(tags=("csv", f"csv_episode={csv_episode}"))
            for step, row in enumerate(rows):
                state = {"sonar_ranges_in": row["sonar"], "controller_time_ms": int(round(row["t"] * 1000))}
                if "x" in row:
                    state["x_tenth_in"] = round(row["x"] / METRES_PER_TENTH_INCH)
                    state["y_tenth_in"] = round(row["y"] / METRES_PER_TENTH_INCH)
                    state["heading_tenth_deg"] = round(row["heading"] / RADIANS_PER_TENTH_DEGREE)
                if "bumper" in row:
                    state["bumper"] = row["bumper"]
                recorder.write_step(
                    {"state": state, "cmd": row["cmd"], "source": "human", "host_monotonic_s": row["t"]}
                )
                if "label" in row:
                    recorder.write_label(step, row["label"])
            recorder.end_episode({"loop_rate_hz": None, "late_ticks": None})


#: What a CSV value must be, as its error says: the ranges the robot can report and be sent.
_SONAR_RANGE = f"a range in inches from 0 to {SONAR_MAX_IN} (what a sonar reports; {SONAR_MAX_IN} = no echo)"
_WHEEL_SPEED = f"a wheel speed in 0.1 in/s from -{S16_MAX} to {S16_MAX} (what the protocol carries)"


@dataclass(frozen=True)
class _CsvLine:
    """One data line of a demonstration CSV, read a column at a time; a bad value is a
    ``CsvFormatError`` naming the file, line and column."""

    csv_path: Path
    line: int
    values: list[str]
    index: dict[str, int]

    def number(self, name: str, what: str = "a finite number") -> float:
        text = self.values[self.index[name]].strip()
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not math.isfinite(value):
            raise CsvFormatError(f"{self.csv_path}: line {self.line}, column {name}: expected {what}, got {text!r}")
        return value

    def within(self, name: str, low: float, high: float, what: str) -> float:
        """A finite number in ``low..high``; ``what`` says the range and why it is the range."""
        value = self.number(name, what)
        if not low <= value <= high:
            raise CsvFormatError(
                f"{self.csv_path}: line {self.line}, column {name}: expected {what}, "
                f"got {self.values[self.index[name]].strip()!r}"
            )
        return value

    def integer(self, name: str) -> int:
        value = self.number(name, "an integer")
        if value != int(value):
            raise CsvFormatError(
                f"{self.csv_path}: line {self.line}, column {name}: expected an "
                f"integer, got {self.values[self.index[name]].strip()!r}"
            )
        return int(value)


def _read_csv(csv_path: Path) -> list[tuple[int, list[dict]]]:
    try:
        data = csv_path.read_bytes()
    except OSError as exc:
        raise CsvFormatError(f"{csv_path}: cannot read CSV: {exc.strerror or exc}") from exc
    not_text = (
        f"{csv_path}: not a CSV text file (it holds binary data); give a CSV in the format of the "
        "README, such as `scoutctl demos export` writes, or check the file name"
    )
    try:
        text = data.decode("utf-8-sig")  # a spreadsheet's byte-order mark is not part of the header
    except UnicodeDecodeError as exc:
        raise CsvFormatError(not_text) from exc
    if "\0" in text:
        raise CsvFormatError(not_text)
    with io.StringIO(text, newline="") as stream:
        reader = csv.reader(stream)
        header = next(reader, None)
        if header is None:
            raise CsvFormatError(f"{csv_path}: empty file; expected a header line with {', '.join(REQUIRED_COLUMNS)}")
        header = [name.strip() for name in header]
        missing = [name for name in REQUIRED_COLUMNS if name not in header]
        if missing:
            raise CsvFormatError(
                f"{csv_path}: line 1 (header): missing column(s) "
                f"{', '.join(missing)}; required: {', '.join(REQUIRED_COLUMNS)}"
            )
        unknown = [n for n in header if n not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
        duplicated = sorted({n for n in header if header.count(n) > 1})
        if unknown or duplicated:
            problem = (
                f"unknown column(s) {', '.join(unknown)}"
                if unknown
                else f"duplicated column(s) {', '.join(duplicated)}"
            )
            raise CsvFormatError(
                f"{csv_path}: line 1 (header): {problem}; allowed: {', '.join(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)}"
            )
        pose_columns = [n for n in ("x", "y", "heading") if n in header]
        if pose_columns and len(pose_columns) != 3:
            raise CsvFormatError(
                f"{csv_path}: line 1 (header): x, y and heading go together; found only {', '.join(pose_columns)}"
            )
        index = {name: header.index(name) for name in header}
        episodes: list[tuple[int, list[dict]]] = []
        seen: set[int] = set()
        for values in reader:
            line = reader.line_num
            if not values or all(not v.strip() for v in values):
                continue
            if len(values) != len(header):
                raise CsvFormatError(f"{csv_path}: line {line}: {len(values)} fields, the header has {len(header)}")

            csv_line = _CsvLine(csv_path, line, values, index)
            number, integer, within = csv_line.number, csv_line.integer, csv_line.within
            sonar = [_compact(within(n, 0, SONAR_MAX_IN, _SONAR_RANGE)) for n in SONAR_COLUMNS]
            row = {
                "t": number("t", "seconds (a finite number)"),
                "sonar": sonar,
                "cmd": {
                    "right": _compact(within("cmd_right", -S16_MAX, S16_MAX, _WHEEL_SPEED)),
                    "left": _compact(within("cmd_left", -S16_MAX, S16_MAX, _WHEEL_SPEED)),
                },
            }
            if pose_columns:
                row.update(x=number("x", "metres"), y=number("y", "metres"), heading=number("heading", "radians"))
            if "bumper" in index:
                row["bumper"] = integer("bumper")
            if "label" in index:
                text = values[index["label"]].strip().lower()
                if text not in ("0", "1", "true", "false"):
                    raise CsvFormatError(
                        f"{csv_path}: line {line}, column label: expected 0, 1, "
                        f"true or false, got {values[index['label']]!r}"
                    )
                row["label"] = text in ("1", "true")
            episode = integer("episode")
            if not episodes or episodes[-1][0] != episode:
                if episode in seen:
                    raise CsvFormatError(
                        f"{csv_path}: line {line}, column episode: episode "
                        f"{episode} appeared earlier; rows of an episode must "
                        "be contiguous"
                    )
                seen.add(episode)
                episodes.append((episode, []))
            rows = episodes[-1][1]
            if rows and row["t"] < rows[-1]["t"]:
                raise CsvFormatError(
                    f"{csv_path}: line {line}, column t: {row['t']!r} is earlier "
                    f"than the previous step ({rows[-1]['t']!r}); t must not "
                    "decrease within an episode"
                )
            rows.append(row)
    if not episodes:
        raise CsvFormatError(f"{csv_path}: header only, no data rows")
    return episodes


def _compact(value: float) -> int | float:
    """Whole numbers stay ints, as the robot reports them."""
    return int(value) if value == int(value) else value


# -- Foxglove -------------------------------------------------------------------------------


def export_foxglove(path: str | os.PathLike, out_mcap: str | os.PathLike, *, force: bool = False) -> int:
    """Write a copy of a recording that Foxglove draws: every record of the original as it
    is, plus the standard channels (``scoutd.live.channels``) rebuilt from its steps and events
    where the original has none (a file older than them). Returns the number of standard
    messages added (0 for a file that already had them).

    A torn recording is exported from its intact prefix, writing nothing beside it.
    ``out_mcap`` is checked with ``scoutd.outputs.check_output``: an earlier Foxglove export
    is replaced, atomically, only with ``force`` (its stale selection sidecar, if any, removed);
    any other recording never. Raises ``RecordingError`` for an unreadable input.
    """
    path = Path(path)
    out_mcap = Path(out_mcap)
    check_output(out_mcap, "foxglove", inputs=[path], force=force)
    check_output_parent(out_mcap, "--foxglove")
    with _open_for_reading(path) as stream:
        scan = _scan(path, stream)
    recording = _assemble(path, scan)
    has_standard = any(channel.topic in STANDARD_CHANNELS for channel in scan.channels.values())
    started_s = recording.started_host_monotonic_s
    session_ns = [m.log_time for m, value in scan.messages if scan.channels[m.channel_id].topic == SESSION_TOPIC]
    # log_time of the session record: Unix ns in current files, monotonic ns in older ones;
    # either way the standard messages line up with the original records.
    start_ns = session_ns[0] if session_ns else round(started_s * 1e9)

    def time_ns(host_s: float) -> int:
        return max(0, start_ns + round((host_s - started_s) * 1e9))

    added: list[tuple[int, str, bytes]] = []
    if not has_standard:
        mapper = StandardChannels(trail_every=RECORDING_TRAIL_EVERY_STEPS)
        scene = world_scene_from_meta(recording.meta)
        if scene is not None:
            message = mapper.scene(time_ns(started_s), scene)
            added.append((message.log_time_ns, message.topic, message.data))
        for episode in recording.episodes.values():
            for step in episode.steps:
                host_s = float(step["host_monotonic_s"])
                for message in mapper.step(
                    time_ns(host_s),
                    ScoutState.from_dict(step["state"]),
                    command=(step["cmd"]["right"], step["cmd"]["left"]),
                    source=str(step.get("source", "human")),
                    true_pose=step.get("true_pose"),
                ):
                    added.append((message.log_time_ns, message.topic, message.data))
        for event in recording.events:
            host_s = float(event.get("host_monotonic_s", started_s))
            for message in mapper.log_messages(
                time_ns(host_s), [StepEvent(str(event.get("kind")), dict(event.get("detail") or {}))]
            ):
                added.append((message.log_time_ns, message.topic, message.data))

    def write(out) -> None:
        writer, standard_ids = _copy_scan(out, scan, FOXGLOVE_MARK, STANDARD_CHANNELS if added else None)
        sequence: dict[str, int] = {}
        for log_time, topic, data in added:
            sequence[topic] = sequence.get(topic, -1) + 1
            writer.add_message(standard_ids[topic], log_time, data, log_time, sequence[topic])
        writer.finish()

    if force:
        _remove_stale_sidecar(out_mcap)
        atomic_write(out_mcap, write)
    else:
        try:
            with open(out_mcap, "xb") as out:  # a file that appeared since the check stays
                _remove_stale_sidecar(out_mcap)
                write(out)
        except FileExistsError:
            raise RecordingError(f"{out_mcap}: already exists; pass --force to replace it") from None
    return len(added)
