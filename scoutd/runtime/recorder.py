"""Crash-safe recording of demonstrations: one MCAP file per session, episodes inside.

Owns: the ``Recorder`` (the writer side of the recording format), the channel names and their
JSON schemas, ``RecordingError``, and the robot id a recording names by default. The file is
written without chunking, every record is handed to the OS as soon as it is built (so
``kill -9`` loses at most the record being written) and fsynced at least once per
``fsync_interval_s``, at every episode end and on close (so power loss loses at most that
interval). Any write or fsync error is fatal for the file: it is reported once as
``RecordingError`` and every later write is refused, because after a failed fsync the kernel
may have dropped the pages and a retry would report success falsely.

Time: every record carries the host's monotonic time as a field (``host_monotonic_s``), which
is what readers order by and measure durations with. MCAP ``log_time`` and ``publish_time``
are Unix time in nanoseconds, as MCAP tools expect: the session's start on the wall clock
plus the monotonic time elapsed since, so a wall clock stepped during a session neither
reorders the file nor moves its records in a viewer. Files before this rule carry monotonic
``log_time``; no reader looks at ``log_time``, so they read the same.

Standard channels: beside today's channels, which stay the source of truth for our readers,
a new recording carries the Foxglove channels of ``scoutd.live.channels`` (sonar scan, frames,
path, wheels, bumper, log, and in simulation the world), so Foxglove draws it unaided. They are
derived from the same step and event records, never read back by our readers.

Must never: overwrite an existing file, rewrite or delete a record once written (a discarded
episode is only marked), retry a failed write, or read the robot.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO, cast

from mcap.writer import CompressionType, IndexType, Writer

from firmware_proto.errors import ScoutError
from firmware_proto.state import ScoutState
from scoutd.durable import USER_DATA_MODE, fsync_directory
from scoutd.live.channels import CHANNELS as STANDARD_CHANNELS
from scoutd.live.channels import RECORDING_TRAIL_EVERY_STEPS, StandardChannels, StepEvent, world_scene_from_meta

FORMAT_VERSION = 1
PROFILE = "superscout"

SESSION_TOPIC = "/session"
STEP_TOPIC = "/step"
LABEL_TOPIC = "/label"
EVENT_TOPIC = "/event"
EPISODE_TOPIC = "/episode"

COMMAND_SOURCES = ("human", "policy", "safety")
EPISODE_PHASES = ("start", "end", "discarded")
#: How an episode ended, in its "end" marker. "interrupted": cut short (Ctrl-C, an operator's
#: stop, SIGTERM, the session closed under it); its steps are valid but it did not run its
#: course. Files written before the field existed have no status: their ended episodes read as
#: "complete".
EPISODE_END_STATUSES = ("complete", "interrupted")

_EPISODE_ID = {"type": ["integer", "null"]}

#: One JSON schema per channel, stored in the file so other tools can read it unaided.
CHANNEL_SCHEMAS: dict[str, dict] = {
    SESSION_TOPIC: {
        "title": "superscout.Session",
        "type": "object",
        "required": ["format_version", "started_host_monotonic_s", "started_unix_s", "meta"],
        "properties": {
            "format_version": {"type": "integer"},
            "started_host_monotonic_s": {"type": "number"},
            "started_unix_s": {"type": "number"},
            "meta": {
                "type": "object",
                "description": "robot, firmware, sonar order and rate, "
                "loop rate, software version, configuration, world and task names",
            },
        },
    },
    STEP_TOPIC: {
        "title": "superscout.Step",
        "type": "object",
        "required": [
            "episode",
            "step",
            "controller_time_ms",
            "host_monotonic_s",
            "state",
            "cmd",
            "source",
            "joystick",
            "true_pose",
        ],
        "properties": {
            "episode": {"type": "integer"},
            "step": {"type": "integer"},
            "controller_time_ms": {"type": "integer"},
            "host_monotonic_s": {"type": "number"},
            "state": {
                "type": "object",
                "description": "the Scout state; wheel speeds 0.1 in/s, positions 0.1 in, "
                "headings 0.1 degree, sonar whole inches",
                "required": ["sonar_ranges_in"],
                "properties": {
                    "sonar_ranges_in": {"type": "array", "items": {"type": "number"}, "minItems": 16, "maxItems": 16},
                },
            },
            "cmd": {
                "type": "object",
                "description": "wheel command as sent, 0.1 in/s",
                "required": ["right", "left"],
                "properties": {"right": {"type": "number"}, "left": {"type": "number"}},
            },
            "source": {"enum": list(COMMAND_SOURCES)},
            "joystick": {"type": ["object", "null"]},
            "true_pose": {
                "description": "[x m, y m, heading rad] from the simulator, else null",
                "type": ["array", "null"],
                "items": {"type": "number"},
                "minItems": 3,
                "maxItems": 3,
            },
        },
    },
    LABEL_TOPIC: {
        "title": "superscout.Label",
        "description": "ground truth from a scripted demonstrator; never read by the filter",
        "type": "object",
        "required": ["episode", "step", "repositioning"],
        "properties": {
            "episode": {"type": "integer"},
            "step": {"type": "integer"},
            "repositioning": {"type": "boolean"},
            "host_monotonic_s": {"type": "number"},
        },
    },
    EVENT_TOPIC: {
        "title": "superscout.Event",
        "type": "object",
        "required": ["episode", "host_monotonic_s", "kind", "detail"],
        "properties": {
            "episode": _EPISODE_ID,
            "host_monotonic_s": {"type": "number"},
            "kind": {"type": "string"},
            "detail": {"type": "object"},
        },
    },
    EPISODE_TOPIC: {
        "title": "superscout.Episode",
        "type": "object",
        "required": ["episode", "phase", "tags", "stats"],
        "properties": {
            "episode": {"type": "integer"},
            "phase": {"enum": list(EPISODE_PHASES)},
            "status": {
                "enum": list(EPISODE_END_STATUSES),
                "description": "end markers only; absent in older files: complete",
            },
            "tags": {"type": "array", "items": {"type": "string"}},
            "host_monotonic_s": {"type": "number"},
            "stats": {
                "type": "object",
                "properties": {
                    "loop_rate_hz": {"type": ["number", "null"]},
                    "late_ticks": {"type": ["integer", "null"]},
                    "steps": {"type": "integer"},
                    "duration_s": {"type": "number"},
                    "safety_events": {"type": "integer"},
                },
            },
        },
    },
}

_STEP_REQUIRED = ("state", "cmd", "source")


def default_robot_id() -> str:
    """The robot's id when ``fleet.robot_id`` does not name it: the host name up to its first
    dot (``scout-2.lab.example`` is ``scout-2``). Recordings carry it (``meta.robot.id``), the
    fleet publishes under it, and ``scoutctl train`` counts steps by it."""
    return socket.gethostname().split(".")[0]


class RecordingError(ScoutError):
    """A recording cannot be written or read: the file, what went wrong, what to do."""


class Recorder:
    """Writes one session to ``path``; see the module docstring for the durability promise.

    ``clock`` must be monotonic (seconds); it timestamps the session, events, labels and
    markers and paces the periodic fsync; ``log_time`` is that time moved onto the Unix epoch
    (see the module docstring). ``standard_channels`` False writes only today's channels (a
    file as older versions wrote it). Raises ``RecordingError`` if ``path`` exists, its
    directory is missing, or the file cannot be created.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        session_meta: dict,
        *,
        fsync_interval_s: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        standard_channels: bool = True,
    ) -> None:
        if not fsync_interval_s > 0:
            raise ValueError(f"fsync_interval_s must be > 0 seconds, got {fsync_interval_s!r}")
        self.path = Path(path)
        self._clock = clock
        self._fsync_interval_s = float(fsync_interval_s)
        self._failed: BaseException | None = None
        self._closed = False
        self._episode: int | None = None
        self._episode_tags: tuple[str, ...] = ()
        self._next_episode = 0
        self._episode_steps = 0
        self._episode_first_s: float | None = None
        self._episode_last_s: float | None = None
        self._episode_safety_events = 0
        self._sequence: dict[int, int] = {}
        self._standard = StandardChannels(trail_every=RECORDING_TRAIL_EVERY_STEPS) if standard_channels else None
        started_unix_ns = time.time_ns()
        started_s = float(clock())
        session = {
            "format_version": FORMAT_VERSION,
            "started_host_monotonic_s": started_s,
            "started_unix_s": started_unix_ns / 1e9,
            "meta": session_meta,
        }
        self._started_host_monotonic_s = started_s
        self._started_unix_ns = started_unix_ns
        session_bytes = _encode(session, "session_meta")

        if not self.path.parent.is_dir():
            raise RecordingError(f"{self.path}: directory {self.path.parent} does not exist; create it first")
        try:
            self._file = _DirectFile(self.path)
        except FileExistsError:
            raise RecordingError(
                f"{self.path}: file already exists; recordings are never overwritten, choose a new session name"
            ) from None
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create recording: {exc}") from exc
        try:
            # Readers see the lock and know the file is still being written, not torn.
            fcntl.flock(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            self._writer = Writer(
                # mcap's Writer calls only write, tell and flush, which _DirectFile has; it is no
                # io class on purpose, since the Writer would put a BufferedWriter around one.
                cast(IO[bytes], self._file),
                use_chunking=False,
                compression=CompressionType.NONE,
                index_types=IndexType.ATTACHMENT | IndexType.METADATA,
            )
            self._writer.start(profile=PROFILE)
            self._channels = {}
            for topic, schema in CHANNEL_SCHEMAS.items():
                schema_id = self._writer.register_schema(
                    name=schema["title"],
                    encoding="jsonschema",
                    data=json.dumps(schema, sort_keys=True).encode(),
                )
                self._channels[topic] = self._writer.register_channel(
                    topic=topic, message_encoding="json", schema_id=schema_id
                )
            if self._standard is not None:
                for topic, spec in STANDARD_CHANNELS.items():
                    schema_id = self._writer.register_schema(
                        name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data
                    )
                    self._channels[topic] = self._writer.register_channel(
                        topic=topic, message_encoding=spec.message_encoding, schema_id=schema_id
                    )
            self._writer.add_metadata("session", {"json": session_bytes.decode()})
            self._write(SESSION_TOPIC, session_bytes, started_s)
            scene = world_scene_from_meta(session_meta) if self._standard is not None else None
            if self._standard is not None and scene is not None:
                self._write_standard([self._standard.scene(self._unix_time_ns(started_s), scene)], started_s)
            self._sync()
            fsync_directory(self.path.parent)  # the new entry must last too
        except RecordingError:
            self._file.close(quiet=True)
            raise
        except OSError as exc:
            self._file.close(quiet=True)
            raise RecordingError(f"{self.path}: cannot start recording: {exc}") from exc
        self._last_sync_s = float(clock())

    # -- episodes -------------------------------------------------------------------------

    @property
    def episode(self) -> int | None:
        """Id of the open episode, or None between episodes."""
        return self._episode

    def begin_episode(self, tags: Iterable[str] = ()) -> int:
        """Open a new episode and return its id (0, 1, ... within the session)."""
        self._check_writable()
        if self._episode is not None:
            raise RecordingError(f"{self.path}: episode {self._episode} is still open; end or discard it first")
        tags = tuple(str(tag) for tag in tags)
        episode = self._next_episode
        self._write_marker(episode, "start", tags, {})
        self._next_episode += 1
        self._episode = episode
        self._episode_tags = tags
        self._episode_steps = 0
        self._episode_first_s = self._episode_last_s = None
        self._episode_safety_events = 0
        return episode

    def end_episode(self, stats: dict | None = None, *, status: str = "complete") -> dict:
        """Close the open episode, fsync, and return the stats written.

        ``stats`` from the control loop (``loop_rate_hz``, ``late_ticks``) are merged over the
        figures the recorder knows itself (``steps``, ``duration_s``, ``safety_events``).
        ``status`` is "complete" or "interrupted" (see ``EPISODE_END_STATUSES``).
        """
        if status not in EPISODE_END_STATUSES:
            raise ValueError(f"episode end status must be one of {EPISODE_END_STATUSES}, got {status!r}")
        self._check_writable()
        episode = self._require_open("end")
        merged = self._own_stats() | dict(stats or {})
        self._write_marker(episode, "end", self._episode_tags, merged, status=status)
        self._episode = None
        self._sync()
        return merged

    def discard_episode(self, episode: int | None = None) -> None:
        """Mark an episode discarded (default: the open one, which this also closes).

        Readers skip discarded episodes; their messages stay in the file untouched.
        """
        self._check_writable()
        if episode is None:
            episode = self._require_open("discard")
        elif not 0 <= episode < self._next_episode:
            raise RecordingError(
                f"{self.path}: no episode {episode} in this session (episodes so far: 0..{self._next_episode - 1})"
            )
        closing = episode == self._episode
        stats = self._own_stats() if closing else {}
        self._write_marker(episode, "discarded", self._episode_tags if closing else (), stats)
        if closing:
            self._episode = None
        self._sync()

    # -- per-tick data --------------------------------------------------------------------

    def write_step(self, step: dict) -> None:
        """Record one control tick of the open episode.

        ``step`` needs ``state``, ``cmd`` ({"right", "left"} in 0.1 in/s) and ``source``;
        ``episode`` and ``step`` are filled in (and checked if given), ``host_monotonic_s``
        defaults to the clock, ``controller_time_ms`` to the state's, ``joystick`` and
        ``true_pose`` to None. The dict passed in is not modified.
        """
        self._check_writable()
        episode = self._require_open("write a step to")
        for key in _STEP_REQUIRED:
            if key not in step:
                raise ValueError(f"step is missing {key!r}; needs {', '.join(_STEP_REQUIRED)}")
        if step["source"] not in COMMAND_SOURCES:
            raise ValueError(f"step source must be one of {COMMAND_SOURCES}, got {step['source']!r}")
        index = self._episode_steps
        if step.get("episode", episode) != episode or step.get("step", index) != index:
            raise ValueError(
                f"step says episode {step.get('episode')} step {step.get('step')}, "
                f"but the recorder is at episode {episode} step {index}"
            )
        host_s = step.get("host_monotonic_s")
        if host_s is None:
            host_s = float(self._clock())
        record = {
            "episode": episode,
            "step": index,
            "controller_time_ms": step.get("controller_time_ms", step["state"].get("controller_time_ms", 0)),
            "host_monotonic_s": host_s,
            "state": step["state"],
            "cmd": step["cmd"],
            "source": step["source"],
            "joystick": step.get("joystick"),
            "true_pose": step.get("true_pose"),
        }
        self._write(STEP_TOPIC, _encode(record, "step"), host_s)
        if self._standard is not None:
            self._write_standard(
                self._standard.step(
                    self._unix_time_ns(host_s),
                    ScoutState.from_dict(step["state"]),
                    command=(record["cmd"]["right"], record["cmd"]["left"]),
                    source=record["source"],
                    true_pose=record["true_pose"],
                ),
                host_s,
            )
        self._episode_steps += 1
        if self._episode_first_s is None:
            self._episode_first_s = host_s
        self._episode_last_s = host_s
        self._maybe_sync()

    def write_label(self, step: int, repositioning: bool) -> None:
        """Record the ground-truth label of a step of the open episode (simulation only)."""
        self._check_writable()
        episode = self._require_open("label a step of")
        host_s = float(self._clock())
        record = {
            "episode": episode,
            "step": int(step),
            "repositioning": bool(repositioning),
            "host_monotonic_s": host_s,
        }
        self._write(LABEL_TOPIC, _encode(record, "label"), host_s)
        self._maybe_sync()

    def write_event(
        self,
        kind: str,
        detail: dict | None = None,
        *,
        host_monotonic_s: float | None = None,
        safety: bool | None = None,
    ) -> None:
        """Record a safety or runtime event (inside or between episodes).

        ``safety`` says whether it counts in the episode's ``safety_events``; by default any
        kind starting with "safety" does.
        """
        self._check_writable()
        host_s = float(self._clock()) if host_monotonic_s is None else host_monotonic_s
        kind, detail = str(kind), dict(detail or {})
        record = {"episode": self._episode, "host_monotonic_s": host_s, "kind": kind, "detail": detail}
        self._write(EVENT_TOPIC, _encode(record, "event"), host_s)
        if self._standard is not None:
            self._write_standard(
                self._standard.log_messages(self._unix_time_ns(host_s), [StepEvent(kind, detail)]),
                host_s,
            )
        if safety is None:
            safety = kind.startswith("safety")
        if safety and self._episode is not None:
            self._episode_safety_events += 1
        self._maybe_sync()

    # -- lifetime -------------------------------------------------------------------------

    def close(self) -> None:
        """End an open episode (as "interrupted": it did not reach its end), write the summary
        and footer, fsync, close. Idempotent.

        After a write error the file is closed without a footer (it will be recovered on the
        next open) and nothing is raised again.
        """
        if self._closed:
            return
        self._closed = True
        if self._failed is not None:
            self._file.close(quiet=True)
            return
        try:
            if self._episode is not None:
                stats = self._own_stats() | {"ended_by_close": True}
                self._write_marker(self._episode, "end", self._episode_tags, stats, status="interrupted")
                self._episode = None
            self._writer.finish()
            os.fsync(self._file.fileno())
            self._file.close()
        except (OSError, ValueError) as exc:
            self._failed = exc
            self._file.close(quiet=True)
            raise RecordingError(
                f"{self.path}: closing the recording failed ({exc}); the file will be recovered when opened"
            ) from exc

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    # -- internals ------------------------------------------------------------------------

    def _own_stats(self) -> dict:
        duration = 0.0
        if self._episode_first_s is not None and self._episode_last_s is not None:
            duration = self._episode_last_s - self._episode_first_s
        return {"steps": self._episode_steps, "duration_s": duration, "safety_events": self._episode_safety_events}

    def _write_marker(
        self, episode: int, phase: str, tags: tuple[str, ...], stats: dict, status: str | None = None
    ) -> None:
        host_s = float(self._clock())
        record = {"episode": episode, "phase": phase, "tags": list(tags), "stats": stats, "host_monotonic_s": host_s}
        if status is not None:
            record["status"] = status
        self._write(EPISODE_TOPIC, _encode(record, "episode stats"), host_s)

    def _require_open(self, action: str) -> int:
        if self._episode is None:
            raise RecordingError(f"{self.path}: no open episode to {action}; call begin_episode()")
        return self._episode

    def _check_writable(self) -> None:
        if self._failed is not None:
            raise RecordingError(
                f"{self.path}: recording stopped after an earlier write error "
                f"({self._failed}); start a new session file"
            )
        if self._closed:
            raise RecordingError(f"{self.path}: recording is closed")

    def _write(self, topic: str, data: bytes, host_s: float) -> None:
        channel = self._channels[topic]
        sequence = self._sequence.get(channel, 0)
        self._sequence[channel] = sequence + 1
        log_time_ns = self._unix_time_ns(host_s)
        try:
            self._writer.add_message(
                channel, log_time=log_time_ns, data=data, publish_time=log_time_ns, sequence=sequence
            )
        except (OSError, ValueError) as exc:
            self._fail(exc, "writing")

    def _write_standard(self, messages, host_s: float) -> None:
        for message in messages:
            self._write(message.topic, message.data, host_s)

    def _unix_time_ns(self, host_s: float) -> int:
        """``host_s`` on the session's monotonic clock as Unix nanoseconds (never negative)."""
        elapsed_ns = round((host_s - self._started_host_monotonic_s) * 1e9)
        return max(0, self._started_unix_ns + elapsed_ns)

    def _maybe_sync(self) -> None:
        if self._clock() - self._last_sync_s >= self._fsync_interval_s:
            self._sync()

    def _sync(self) -> None:
        try:
            self._writer.flush()
            os.fsync(self._file.fileno())
        except (OSError, ValueError) as exc:
            self._fail(exc, "fsync of")
        self._last_sync_s = float(self._clock())

    def _fail(self, exc: BaseException, action: str):
        self._failed = exc
        raise RecordingError(
            f"{self.path}: {action} the recording failed ({exc}); the file is kept as it is "
            "and will be recovered when opened; no further writes are accepted"
        ) from exc


def _encode(record: dict, what: str) -> bytes:
    try:
        return json.dumps(record, separators=(",", ":"), allow_nan=False).encode()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} cannot be recorded as JSON: {exc}") from exc


class _DirectFile:
    """The output stream handed to ``mcap.Writer``: every ``write`` goes straight to the OS.

    The writer builds each record in memory and writes it with one call, so with no user-space
    buffer in between, a killed process leaves nothing unwritten but the record in flight,
    and after an error there is no buffered remainder that a later close could slip out.
    """

    def __init__(self, path: Path) -> None:
        # O_EXCL: never overwrite; a session name is used once.
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, USER_DATA_MODE)
        self._position = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
            self._position += written
        return len(data)

    def tell(self) -> int:
        return self._position

    def flush(self) -> None:
        """Nothing is buffered here; durability is ``os.fsync(fileno())``."""

    def fileno(self) -> int:
        if self._fd < 0:
            raise ValueError("recording file is closed")
        return self._fd

    def close(self, *, quiet: bool = False) -> None:
        if self._fd < 0:
            return
        fd, self._fd = self._fd, -1
        try:
            os.close(fd)
        except OSError:
            if not quiet:
                raise
