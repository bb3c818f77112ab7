"""Requests for new demonstrations, raised when the on-line monitor alerts.

Owns: the requests log (JSON lines, appended and fsynced, never rewritten), what a request
holds (time, pose, the sensor history that triggered it, which model was running), and which
requests are still open: a request is closed by a later "closed" line naming it, written when
an intervention episode for it has been recorded. A line torn by a crash mid-append is left as
it is: the next append starts on a new line after it, and the reader counts it as unreadable.
Must never: decide to stop the robot (the runtime does), lose a request once ``append``
returned, glue a record onto a torn line, or skip an unreadable line without counting it.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from scoutd.durable import USER_DATA_MODE


@dataclass(frozen=True)
class RequestsRead:
    """What the log holds: its requests, and the line numbers (from 1) of the lines that are
    not a record of ours (torn by a crash mid-append, or written by something else)."""

    entries: list[dict]
    unreadable_lines: tuple[int, ...] = field(default=())

    def unreadable_note(self, path: str | os.PathLike) -> str | None:
        """One line for a person about the skipped lines; None when every line was read."""
        if not self.unreadable_lines:
            return None
        count = len(self.unreadable_lines)
        shown = ", ".join(str(n) for n in self.unreadable_lines[:5]) + (", ..." if count > 5 else "")
        return (
            f"{path}: skipped {count} unreadable line{'s' if count > 1 else ''} (line{'s' if count > 1 else ''} "
            f"{shown}: torn by a crash mid-append, or not a request record), left in place; "
            "every other line was read"
        )


def _record(line: bytes) -> dict | None:
    """The record on one line of the log, or None when the line is not one of ours."""
    try:
        record = json.loads(line)
    except ValueError:  # JSONDecodeError, and bytes that are not UTF-8
        return None
    if not isinstance(record, dict) or record.get("type") not in ("request", "closed"):
        return None
    if not isinstance(record.get("id"), str):
        return None
    return record


class RequestsLog:
    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)

    def _append(self, record: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = (json.dumps(record, sort_keys=True) + "\n").encode()
        fd = os.open(self.path, os.O_RDWR | os.O_APPEND | os.O_CREAT, USER_DATA_MODE)
        try:
            size = os.fstat(fd).st_size
            if size and os.pread(fd, 1, size - 1) != b"\n":
                line = b"\n" + line  # a torn last line: ours starts after it, never glued on
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)

    def open_request(
        self,
        *,
        kind: str,
        host_monotonic_s: float,
        pose: list[float] | None,
        sensor_history: list[list[float]],
        model: str,
        detail: dict | None = None,
    ) -> str:
        """Append a new open request; returns its id."""
        request_id = uuid.uuid4().hex[:12]
        self._append(
            {
                "type": "request",
                "id": request_id,
                "kind": kind,
                "unix_s": time.time(),
                "host_monotonic_s": host_monotonic_s,
                "pose": pose,
                "model": model,
                "sensor_history": sensor_history,
                "detail": detail or {},
            }
        )
        return request_id

    def close_request(self, request_id: str, *, recording: str, episode: int) -> None:
        self._append(
            {"type": "closed", "id": request_id, "unix_s": time.time(), "recording": recording, "episode": episode}
        )

    def read(self, *, open_only: bool = False) -> RequestsRead:
        """Every request with ``status`` "open" or "closed" (only the open ones with
        ``open_only``), and which lines could not be read (``RequestsRead.unreadable_lines``)."""
        if not self.path.exists():
            return RequestsRead([])
        requests: dict[str, dict] = {}
        unreadable = []
        for number, line in enumerate(self.path.read_bytes().split(b"\n"), start=1):
            if not line.strip():
                continue
            record = _record(line)
            if record is None:
                unreadable.append(number)
            elif record["type"] == "request":
                requests[record["id"]] = {**record, "status": "open"}
            elif record["id"] in requests:
                requests[record["id"]].update(status="closed", closed_by=record)
        entries = [r for r in requests.values() if r["status"] == "open" or not open_only]
        return RequestsRead(entries, tuple(unreadable))

    def entries(self) -> list[dict]:
        """Every request with ``status`` "open" or "closed"; unreadable lines are left out
        (``read`` says which)."""
        return self.read().entries

    def open_requests(self) -> list[dict]:
        return self.read(open_only=True).entries
