"""Requests for new demonstrations, raised when the on-line monitor alerts.

Owns: the requests log (JSON lines, appended and fsynced, never rewritten), what a request
holds (time, pose, the sensor history that triggered it, which model was running), and which
requests are still open: a request is closed by a later "closed" line naming it, written when
an intervention episode for it has been recorded. Must never: decide to stop the robot (the
runtime does) or lose a request once ``append`` returned.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path

from scoutd.durable import USER_DATA_MODE


class RequestsLog:
    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)

    def _append(self, record: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = (json.dumps(record, sort_keys=True) + "\n").encode()
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, USER_DATA_MODE)
        try:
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

    def entries(self) -> list[dict]:
        """Every request with ``status`` "open" or "closed". A torn last line is ignored."""
        if not self.path.exists():
            return []
        requests: dict[str, dict] = {}
        for line in self.path.read_text().splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line torn by a crash mid-append
            if record.get("type") == "request":
                requests[record["id"]] = {**record, "status": "open"}
            elif record.get("type") == "closed" and record.get("id") in requests:
                requests[record["id"]].update(status="closed", closed_by=record)
        return list(requests.values())

    def open_requests(self) -> list[dict]:
        return [r for r in self.entries() if r["status"] == "open"]
