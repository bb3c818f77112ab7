"""The workstation side of the fleet: one view of every robot, their files, and model pushes.

Owns: ``FleetClient``: ``status()`` (one row per robot heard, stale ones marked with the time
since they were last heard), ``watch()`` (events and requests from every robot as they come),
``requests()`` (open requests across the fleet), ``pull()`` (every new finished recording and
its sidecar into ``DIR/<robot>/``: resumable, hash-checked, idempotent, atomic) and ``push()``
(a model to some or all robots, with each robot's verdict). Front ends only print what these
return. Must never: delete or rewrite anything on a robot, leave a partial file under its final
name, or print.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

from scoutd.fleet import keys
from scoutd.fleet.config import FleetSettings, open_session
from scoutd.fleet.errors import FleetError, TransferError
from scoutd.fleet.transfer import CHUNK_BYTES, WINDOW_CHUNKS, PartialFile, sha256_file

log = logging.getLogger("scoutd.fleet")

#: A robot unheard for longer than this is shown as stale (its status comes once a second).
STALE_AFTER_S = 3.0
QUERY_TIMEOUT_S = 2.0
#: Robots pulled at the same time (each with up to WINDOW_CHUNKS chunks on their way): one
#: robot's link and disk are used while another's chunk is on its way; 8 measured better than 4,
#: 16 gained nothing more (bench/fleet_scale.py).
PARALLEL_ROBOTS = 8
#: Why a robot may leave an install or a command unanswered: it is away, or its access control
#: (fleet.operators) dropped the query.
NOT_ANSWERING = "not in the fleet, or this workstation is not one of its fleet.operators"
#: A file chunk may take longer than a small query on a loaded link.
CHUNK_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class RobotRow:
    """One line of ``fleet status``."""

    robot: str
    age_s: float
    stale: bool
    status: dict


@dataclass
class RobotPull:
    robot: str
    fetched: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    resumed: list[str] = field(default_factory=list)
    #: (file, why) for files left for the next pull (a robot gone, a hash mismatch, a local clash).
    failed: list[tuple[str, str]] = field(default_factory=list)
    bytes_fetched: int = 0


@dataclass
class PullReport:
    directory: Path
    robots: dict[str, RobotPull] = field(default_factory=dict)

    @property
    def fetched(self) -> int:
        return sum(len(r.fetched) for r in self.robots.values())

    @property
    def failed(self) -> int:
        return sum(len(r.failed) for r in self.robots.values())

    @property
    def bytes_fetched(self) -> int:
        return sum(r.bytes_fetched for r in self.robots.values())


@dataclass(frozen=True)
class PushResult:
    robot: str
    installed: bool
    reason: str


def _decode(payload) -> Any:
    return json.loads(payload.to_bytes())


class FleetClient:
    """The workstation's session in the fleet (``settings.robot_id`` names the workstation)."""

    def __init__(
        self,
        settings: FleetSettings,
        *,
        stale_after_s: float = STALE_AFTER_S,
        query_timeout_s: float = QUERY_TIMEOUT_S,
        chunk_bytes: int = CHUNK_BYTES,
        seen_path: str | Path | None = None,
    ) -> None:
        if not 0 < chunk_bytes <= CHUNK_BYTES:
            raise ValueError(f"chunk_bytes must be 1..{CHUNK_BYTES}")
        self.settings = settings
        self.chunk_bytes = chunk_bytes
        self.stale_after_s = stale_after_s
        self.query_timeout_s = query_timeout_s
        self._heard: dict[str, tuple[float, dict]] = {}
        #: Robots this session itself heard (the others are remembered from earlier clients).
        self._heard_now: set[str] = set()
        self._heard_lock = threading.Lock()
        #: Where robots heard by earlier clients are remembered (``fleet status`` across runs).
        self.seen_path = Path(seen_path) if seen_path is not None else None
        self._remember_seen()
        self._watchers: list[Callable[[str, dict], None]] = []
        self._session: Any = open_session(settings)
        self._subscribers = [
            self._session.declare_subscriber(keys.robot_key(keys.ALL_ROBOTS, keys.STATUS), self._on_status),
            self._session.declare_subscriber(keys.robot_key(keys.ALL_ROBOTS, keys.EVENT), self._on_event),
            self._session.declare_subscriber(keys.robot_key(keys.ALL_ROBOTS, keys.REQUEST), self._on_event),
        ]

    def close(self) -> None:
        """Leave the fleet. Idempotent."""
        session, self._session = self._session, None
        if session is not None:
            for subscriber in self._subscribers:
                subscriber.undeclare()
            session.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def peer_count(self) -> int:
        """Peers this session has a link with (a peer that failed authentication has none)."""
        return len(self._session_or_fail().info.peers_zid())

    # -- listening ----------------------------------------------------------------------------
    def _heard_from(self, robot: str, status: dict) -> None:
        with self._heard_lock:
            self._heard[robot] = (time.monotonic(), status)
            self._heard_now.add(robot)

    def _on_status(self, sample) -> None:
        try:
            self._heard_from(keys.robot_of(sample.key_expr), _decode(sample.payload))
        except (ValueError, FleetError) as exc:
            log.warning("unreadable status on %s: %s", sample.key_expr, exc)

    def _on_event(self, sample) -> None:
        try:
            robot, payload = keys.robot_of(sample.key_expr), _decode(sample.payload)
        except (ValueError, FleetError) as exc:
            log.warning("unreadable event on %s: %s", sample.key_expr, exc)
            return
        kind = str(sample.key_expr).rsplit("/", 1)[-1]
        for callback in list(self._watchers):
            try:
                callback(robot, {"channel": kind, **payload})
            except Exception as exc:  # noqa: BLE001 - one broken watcher must not silence the others
                log.error("fleet watcher failed: %s", exc)

    def watch(self, callback: Callable[[str, dict], None]) -> Callable[[], None]:
        """Call ``callback(robot, event)`` for every event and request from any robot (on a Zenoh
        thread); ``event["channel"]`` is "event" or "request". Returns a function that stops it."""
        self._watchers.append(callback)
        return lambda: self._watchers.remove(callback) if callback in self._watchers else None

    # -- queries ------------------------------------------------------------------------------
    def _session_or_fail(self):
        if self._session is None:
            raise FleetError("the fleet client is closed")
        return self._session

    def _gather(
        self,
        leaf: str,
        robot: str = keys.ALL_ROBOTS,
        *,
        payload: bytes | None = None,
        parameters: str = "",
        timeout_s: float | None = None,
    ) -> list[tuple[str, Any]]:
        """(robot, JSON reply) from every robot answering ``superscout/<robot>/<leaf>``;
        error replies come back as ``{"error": ...}``."""
        selector = keys.robot_key(robot, leaf) + (f"?{parameters}" if parameters else "")
        replies = self._session_or_fail().get(selector, payload=payload, timeout=timeout_s or self.query_timeout_s)
        out = []
        for reply in replies:
            if reply.ok is not None:
                out.append((keys.robot_of(reply.ok.key_expr), _decode(reply.ok.payload)))
            else:
                error = _decode(reply.err.payload)
                out.append((robot if robot != keys.ALL_ROBOTS else "?", error))
        return out

    def status(self) -> list[RobotRow]:
        """One row per robot heard (by this client, or remembered in ``seen_path``), answering now or
        not, by name; one this client has not heard itself is stale."""
        for robot, status in self._gather(keys.STATUS):
            if "error" not in status:
                self._heard_from(robot, status)
        self._save_seen()
        now = time.monotonic()
        with self._heard_lock:
            heard, heard_now = dict(self._heard), set(self._heard_now)
        # A robot only remembered from an earlier client is stale until this session hears it.
        return [
            RobotRow(robot, round(now - seen, 3), now - seen > self.stale_after_s or robot not in heard_now, status)
            for robot, (seen, status) in sorted(heard.items())
        ]

    def _remember_seen(self) -> None:
        """Robots heard by an earlier client, with their last status, as if heard then."""
        if self.seen_path is None or not self.seen_path.is_file():
            return
        try:
            seen = json.loads(self.seen_path.read_text())
        except (OSError, ValueError) as exc:
            log.warning("%s: cannot read the robots heard before (%s); starting afresh", self.seen_path, exc)
            return
        now_mono, now_unix = time.monotonic(), time.time()
        for robot, status in seen.items():
            if isinstance(status, dict) and isinstance(status.get("unix_s"), (int, float)):
                self._heard[robot] = (now_mono - max(0.0, now_unix - status["unix_s"]), status)

    def _save_seen(self) -> None:
        if self.seen_path is None:
            return
        with self._heard_lock:
            seen = {robot: status for robot, (_, status) in self._heard.items()}
        self.seen_path.parent.mkdir(parents=True, exist_ok=True)
        staged = self.seen_path.with_name(f".{self.seen_path.name}.tmp")
        staged.write_text(json.dumps(seen, sort_keys=True, default=str))
        staged.replace(self.seen_path)

    def wait_for_robots(self, timeout_s: float, *, settle_s: float = 1.5) -> list[RobotRow]:
        """``status()`` once the robots have had time to link to this new session: every robot
        heard before answers again and every linked peer has answered, after at least
        ``settle_s`` (robots retry a lost link every second at most), or at ``timeout_s``."""
        start = time.monotonic()
        with self._heard_lock:
            known = set(self._heard)
        while True:
            rows = self.status()
            with self._heard_lock:
                fresh = {r.robot for r in rows if not r.stale}
            waited = time.monotonic() - start
            if waited >= timeout_s:
                return rows
            if known <= fresh and (waited >= settle_s or known) and len(fresh) >= self.peer_count():
                return rows
            time.sleep(0.1)

    def requests(self) -> list[dict]:
        """Open demonstration requests from every robot answering, oldest first, each with its robot."""
        found = []
        for robot, answer in self._gather(keys.REQUESTS):
            for entry in answer.get("requests", []):
                if entry.get("status") == "open":
                    found.append({"robot": robot, **entry})
        return sorted(found, key=lambda r: r.get("unix_s", 0.0))

    def catalogs(self, robots: Iterable[str] | None = None) -> dict[str, dict]:
        """robot -> its catalog, for every robot answering (or those named)."""
        wanted = set(robots) if robots is not None else None
        out = {}
        for robot, catalog in self._gather(keys.CATALOG):
            if "error" not in catalog and (wanted is None or robot in wanted):
                out[robot] = catalog
        return out

    def command(self, robot: str, name: str) -> dict:
        """Run a command the robot offers (e.g. "stop"); its reply, or ``{"error": ...}``."""
        keys.command_key(robot, name)  # checks both names
        answers = self._gather(f"{keys.COMMAND}/{name}", robot)
        if not answers:
            return {"error": f"{robot} did not answer ({NOT_ANSWERING})"}
        return answers[0][1]

    # -- pull ---------------------------------------------------------------------------------
    def pull(
        self,
        directory: str | Path,
        *,
        robots: Iterable[str] | None = None,
        progress: Callable[[str, str, int, int], None] | None = None,
    ) -> PullReport:
        """Fetch every finished recording and its sidecar not yet in ``directory/<robot>/``.

        A file already there with the same sha256 is skipped; an interrupted file resumes from
        its partial; a sidecar that changed on the robot (re-run selection) replaces the local
        copy; a recording of the same name but other content is never replaced (reported as
        failed). ``progress(robot, name, bytes_done, size)`` is called per chunk.
        """
        directory = Path(directory)
        report = PullReport(directory)
        catalogs = sorted(self.catalogs(robots).items())
        for robot, _ in catalogs:
            report.robots[robot] = RobotPull(keys.check_robot_id(robot))

        def pull_robot(robot: str, catalog: dict) -> None:
            for recording in catalog.get("recordings", []):
                entries = [recording] + ([recording["sidecar"]] if recording.get("sidecar") else [])
                for entry in entries:
                    self._pull_one(robot, entry, directory / robot, report.robots[robot], progress)

        # Robots are pulled side by side: each one's link and disk are used while another's
        # chunk is on its way. An interruption in one stops the pull and is raised here.
        with ThreadPoolExecutor(max_workers=PARALLEL_ROBOTS, thread_name_prefix="fleet-pull") as pool:
            for done in [pool.submit(pull_robot, robot, catalog) for robot, catalog in catalogs]:
                done.result()
        return report

    def _pull_one(self, robot: str, entry: dict, folder: Path, result: RobotPull, progress) -> None:
        name = keys.check_file_name(entry["name"])
        final = folder / name
        if final.exists():
            if sha256_file(final) == entry["sha256"]:
                result.skipped.append(name)
                return
            if name.endswith(".mcap"):
                why = f"{final} exists with other content; it is never replaced, move it away to fetch the robot's copy"
                result.failed.append((name, why))
                return
        try:
            partial = PartialFile(final, entry["size"], entry["sha256"])
        except OSError as exc:
            result.failed.append((name, f"cannot write {final}: {exc.strerror or exc}"))
            return
        if partial.resumed_from:
            result.resumed.append(name)
        try:
            self._fetch_into(robot, entry["folder"], name, partial, progress)
            partial.complete()
        except (FleetError, OSError) as exc:
            partial.abandon()
            result.failed.append((name, str(exc)))
            return
        except BaseException:  # interrupted (Ctrl-C): keep what arrived for the next pull
            partial.abandon()
            raise
        result.fetched.append(name)
        result.bytes_fetched += entry["size"] - partial.resumed_from

    def _fetch_into(self, robot: str, folder: str, name: str, partial: PartialFile, progress) -> None:
        session = self._session_or_fail()
        key = keys.file_key(robot, folder, name)
        chunk = self.chunk_bytes
        offsets = list(range(partial.offset, partial.size, chunk))
        pending: list[tuple[int, Any]] = []
        while offsets or pending:
            while offsets and len(pending) < WINDOW_CHUNKS:
                offset = offsets.pop(0)
                length = min(chunk, partial.size - offset)
                pending.append((offset, session.get(f"{key}?offset={offset};length={length}", timeout=CHUNK_TIMEOUT_S)))
            offset, replies = pending.pop(0)
            data = None
            for reply in replies:
                if reply.ok is not None and data is None:
                    data = reply.ok.payload.to_bytes()
                elif reply.err is not None and data is None:
                    raise TransferError(f"{robot}: {_decode(reply.err.payload).get('error')}")
            if data is None:
                raise TransferError(f"{robot} stopped answering during {name} (at byte {offset}); pull again to resume")
            partial.write(offset, data)
            if progress is not None:
                progress(robot, name, partial.offset, partial.size)

    # -- push ---------------------------------------------------------------------------------
    def push(self, model: str | Path, robots: Sequence[str] | None = None) -> list[PushResult]:
        """Install the bundle ``model`` on ``robots`` (None: every robot answering now).

        Each robot checks the hash, loads the bundle and checks it against itself before storing
        it; the result says installed or refused, and why.
        """
        path = Path(model)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise FleetError(f"{path}: cannot read the model ({exc.strerror or exc}); check the path") from None
        digest = hashlib.sha256(data).hexdigest()
        targets = list(robots) if robots is not None else sorted(self.catalogs())
        if not targets:
            raise FleetError("no robot answered; check `fleet status` and the [fleet] endpoints")
        return [self.install(robot, path.name, data, digest) for robot in targets]

    def install(
        self,
        robot: str,
        name: str,
        data: bytes,
        sha256: str,
        *,
        progress: Callable[[str, int, int], None] | None = None,
    ) -> PushResult:
        """Send ``data`` as model ``name`` announced with ``sha256`` to one robot (resuming an
        interrupted install of the same content); ``progress(robot, bytes_sent, size)`` per chunk."""

        def step(parameters: str, payload: bytes | None = None, timeout_s: float = CHUNK_TIMEOUT_S) -> dict:
            answers = self._gather(keys.INSTALL, robot, payload=payload, parameters=parameters, timeout_s=timeout_s)
            if not answers:
                raise FleetError(f"{robot} did not answer ({NOT_ANSWERING})")
            answer = answers[0][1]
            if "error" in answer:
                raise FleetError(answer["error"])
            return answer

        try:
            # The offer is small: a robot that does not answer it soon is away or refuses this
            # workstation (its access control drops the query unanswered).
            offer = json.dumps({"name": name, "size": len(data), "sha256": sha256}).encode()
            answer = step("step=begin", offer, self.query_timeout_s)
            if answer["result"] != "ready":
                return PushResult(robot, answer["result"] == "installed", answer["reason"])
            upload, offset = answer["upload"], answer["offset"]
            while offset < len(data):
                answer = step(f"step=chunk;upload={upload};offset={offset}", data[offset : offset + self.chunk_bytes])
                offset = answer["offset"]
                if progress is not None:
                    progress(robot, offset, len(data))
            answer = step(f"step=commit;upload={upload}")
        except FleetError as exc:
            return PushResult(robot, False, str(exc))
        return PushResult(robot, answer["result"] == "installed", answer["reason"])
