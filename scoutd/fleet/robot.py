"""The robot side of the fleet: what one Scout publishes and answers over Zenoh.

Owns: ``FleetNode``. The control loop's side of it only drops snapshots into bounded queues
(``offer_event``, ``offer_request``: oldest dropped and counted when full) or a one-slot latest
value (``offer_live``); a thread of its own publishes them, with status once a second and on
change and live state at 2 Hz; another hashes finished recordings ahead of any pull. Zenoh's
own threads answer the queryables: status, the catalog of recordings, sidecars and models with
sizes and sha256, the requests log, files in chunks, model installs (hash, then ``load_bundle``
and the check against this robot, then an atomic rename into the models folder, never over an
existing file) and the commands the runtime chose to offer. Must never: block, lock or slow the
caller of an ``offer_*`` method beyond a deque append, delete or rewrite a recording, replace a
model file (a running policy keeps the bundle it loaded; a new model is used by the next run),
or raise into Zenoh's threads (every handler answers with an error reply instead).
"""

from __future__ import annotations

import collections
import json
import logging
import re
import secrets
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Self

from firmware_proto.errors import ScoutError
from scoutd.fleet import keys
from scoutd.fleet.config import FleetSettings, open_session
from scoutd.fleet.errors import FleetError
from scoutd.fleet.transfer import CHUNK_BYTES, PARTIAL_SUFFIX, HashCache, PartialFile, read_chunk
from scoutd.learning.bundle import (
    BUNDLE_SUFFIX,
    check_bundle_against_robot,
    load_bundle,
)
from scoutd.learning.errors import BundleError
from scoutd.learning.selection import SIDECAR_SUFFIX
from scoutd.outputs import OutputRefusedError, check_output
from scoutd.runtime.recording import list_recordings, recording_in_progress
from scoutd.runtime.requests import RequestsLog
from scoutd.userdata import DataLayout

log = logging.getLogger("scoutd.fleet")

STATUS_PERIOD_S = 1.0
LIVE_PERIOD_S = 0.5
#: How often the publisher looks at the status for a change worth publishing at once.
STATUS_POLL_S = 0.1
#: Events and requests waiting for the network; beyond this the oldest is dropped and counted.
QUEUE_LENGTH = 256
#: Status fields whose change is published at once (battery and loop counters change each tick).
CHANGE_FIELDS = ("mode", "safety", "model")
#: How often a thread of its own hashes recordings finished since it last looked, so a pull
#: never waits for a robot to read a whole recording before its first chunk (the catalog
#: answers from the cache; measured by bench/fleet_scale.py).
HASH_AHEAD_PERIOD_S = 2.0
#: An install that saw no chunk for this long is dropped (its partial is kept for a retry).
UPLOAD_IDLE_S = 60.0
#: A partial left by a dropped install is kept this long for a retry to resume, then removed.
PARTIAL_KEEP_S = 24 * 3600.0
#: The largest model an install accepts: a 9-6-2 bundle is a few kB, so this bounds what one
#: offer may make the robot write, not any model one would train.
MAX_MODEL_BYTES = 64 << 20
JSON = "application/json"

_SHA256 = re.compile(r"[0-9a-f]{64}")

StatusProvider = Callable[[], Mapping[str, Any]]
Command = Callable[[], str]


def _json(value: Any) -> bytes:
    return json.dumps(value, sort_keys=True, default=str).encode()


class FleetNode:
    """One robot in the fleet.

    ``status_provider()`` is called on the fleet's thread and must return, cheaply and
    thread-safely (e.g. from the latest immutable snapshot), a mapping with the robot's
    ``mode``, ``safety``, ``battery_v``, ``loop`` health and ``model_path`` (the bundle the
    running policy loaded, or None). ``commands`` maps a command name (e.g. "stop") to a
    callable run on a Zenoh thread that returns a one-line result; nothing else can be started
    or stopped over the fleet.
    """

    def __init__(
        self,
        settings: FleetSettings,
        state_dir: str | Path,
        status_provider: StatusProvider,
        *,
        commands: Mapping[str, Command] | None = None,
        queue_length: int = QUEUE_LENGTH,
    ) -> None:
        self.settings = settings
        self.robot = settings.robot_id
        self.layout = DataLayout(Path(state_dir))
        self._status_provider = status_provider
        self._commands = dict(commands or {})
        self._queue: collections.deque[tuple[str, dict]] = collections.deque(maxlen=queue_length)
        self._latest_live: dict | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        #: sha256 of served files, filled ahead of any catalog query (``_hash_ahead``).
        self.hashes = HashCache()
        self._uploads: dict[str, tuple[PartialFile, float]] = {}
        self._uploads_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._hasher: threading.Thread | None = None
        self._session: Any = None
        self._declared: list[Any] = []
        self.dropped = 0
        self.published = 0
        #: Publications per leaf (status, event, request, live).
        self.published_by_leaf: collections.Counter[str] = collections.Counter()
        #: An exception that stopped the publisher thread (kept for the supervisor, style rule 8).
        self.error: BaseException | None = None
        self._last_status: dict | None = None

    # -- the loop's side: never blocks ------------------------------------------------------
    def _offer(self, leaf: str, payload: dict) -> None:
        if len(self._queue) == self._queue.maxlen:
            self.dropped += 1
        self._queue.append((leaf, payload))
        self._wake.set()

    def offer_event(self, kind: str, detail: Mapping[str, Any] | None = None) -> None:
        """A safety event or a monitor alert, published as soon as the fleet thread runs."""
        self._offer(keys.EVENT, {"kind": kind, "unix_s": time.time(), "detail": dict(detail or {})})

    def offer_request(self, record: Mapping[str, Any]) -> None:
        """A demonstration request just appended to the requests log."""
        self._offer(keys.REQUEST, dict(record))

    def offer_live(self, snapshot: Mapping[str, Any]) -> None:
        """The latest state; the fleet publishes the newest one every 0.5 s, older ones are skipped."""
        self._latest_live = dict(snapshot)

    # -- lifetime -----------------------------------------------------------------------------
    def start(self) -> Self:
        """Open the Zenoh session (ports open here), declare everything, start publishing.

        Raises:
            FleetError: the session could not be opened (one sentence naming the endpoints).
        """
        if self._session is not None:
            return self
        self._session = session = open_session(self.settings, robot=True)
        try:
            robot = self.robot
            self._publishers = {
                leaf: session.declare_publisher(keys.robot_key(robot, leaf), encoding=JSON)
                for leaf in (keys.STATUS, keys.EVENT, keys.REQUEST, keys.LIVE)
            }
            answers = {
                keys.robot_key(robot, keys.STATUS): self._answer_status,
                keys.robot_key(robot, keys.CATALOG): self._answer_catalog,
                keys.robot_key(robot, keys.REQUESTS): self._answer_requests,
                keys.robot_key(robot, f"{keys.FILE}/*/*"): self._answer_file,
                keys.robot_key(robot, keys.INSTALL): self._answer_install,
                keys.robot_key(robot, f"{keys.COMMAND}/*"): self._answer_command,
            }
            self._declared = [
                session.declare_queryable(key, self._guarded(handler), complete=True)
                for key, handler in answers.items()
            ]
        except BaseException:
            session.close()
            self._session = None
            raise
        self._thread = threading.Thread(target=self._publish_forever, name=f"fleet-{robot}", daemon=True)
        self._thread.start()
        self._hasher = threading.Thread(target=self._hash_ahead, name=f"fleet-{robot}-hash", daemon=True)
        self._hasher.start()
        return self

    def close(self) -> None:
        """Publish what is queued, then leave the fleet. Idempotent."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._hasher is not None:
            self._hasher.join(timeout=5.0)
            self._hasher = None
        session, self._session = self._session, None
        if session is not None:
            for declared in self._declared:
                declared.undeclare()
            for publisher in self._publishers.values():
                publisher.undeclare()
            session.close()
        with self._uploads_lock:
            for partial, _ in self._uploads.values():
                partial.abandon()
            self._uploads.clear()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.close()

    # -- the publisher thread -----------------------------------------------------------------
    def _publish_forever(self) -> None:
        next_status = next_live = time.monotonic()
        try:
            while True:
                self._wake.wait(STATUS_POLL_S)
                self._wake.clear()
                while self._queue:
                    leaf, payload = self._queue.popleft()
                    self._put(leaf, {"robot": self.robot, **payload})
                if self._stop.is_set():
                    return
                now = time.monotonic()
                status = self.status()
                if now >= next_status or self._changed(status):
                    self._put(keys.STATUS, status)
                    self._last_status = status
                    next_status = now + STATUS_PERIOD_S
                live = self._latest_live
                if live is not None and now >= next_live:
                    self._latest_live = None
                    self._put(keys.LIVE, {"robot": self.robot, **live})
                    next_live = now + LIVE_PERIOD_S
        except BaseException as exc:  # noqa: BLE001 - kept for the supervisor (style rule 8), never silent
            self.error = exc
            log.error("fleet publisher stopped: %s", exc)

    def _hash_ahead(self) -> None:
        """Hash what the catalog will list, off the publisher's thread (a long recording takes
        a while to read and must not hold back an alert)."""
        while not self._stop.is_set():
            try:
                self.catalog()
            except (OSError, ScoutError) as exc:  # a file gone mid-scan: the next pass sees the rest
                log.warning("fleet: cannot hash the recordings ahead (%s); the catalog will when asked", exc)
            self._stop.wait(HASH_AHEAD_PERIOD_S)

    def _put(self, leaf: str, payload: dict) -> None:
        self._publishers[leaf].put(_json(payload))
        self.published += 1
        self.published_by_leaf[leaf] += 1

    def _changed(self, status: dict) -> bool:
        last = self._last_status
        return last is None or any(status.get(k) != last.get(k) for k in CHANGE_FIELDS)

    def status(self) -> dict:
        """What ``superscout/<robot>/status`` carries now."""
        provided = dict(self._status_provider())
        model_path = provided.pop("model_path", None)
        model = None
        if model_path:
            path = Path(model_path)
            try:
                size, digest = self.hashes.sha256(path)
                model = {"name": path.name, "sha256": digest, "size": size}
            except OSError:
                model = {"name": path.name, "sha256": None, "size": None}
        return {
            "robot": self.robot,
            "unix_s": time.time(),
            **provided,
            "model": model,
            "fleet": {"dropped": self.dropped, "queued": len(self._queue), "published": self.published},
        }

    # -- queryables ---------------------------------------------------------------------------
    def _guarded(self, handler: Callable[[Any], None]) -> Callable[[Any], None]:
        def answer(query) -> None:
            try:
                handler(query)
            except FleetError as exc:
                query.reply_err(_json({"error": str(exc)}), encoding=JSON)
            except Exception as exc:  # noqa: BLE001 - a robot must answer, never crash Zenoh's thread
                log.warning("fleet query %s failed: %s", query.key_expr, exc)
                query.reply_err(_json({"error": f"{type(exc).__name__}: {exc}"}), encoding=JSON)

        return answer

    def _answer_status(self, query) -> None:
        query.reply(keys.robot_key(self.robot, keys.STATUS), _json(self.status()), encoding=JSON)

    def _answer_requests(self, query) -> None:
        read = RequestsLog(self.layout.requests).read()
        note = read.unreadable_note(self.layout.requests)
        if note:
            log.warning("fleet requests: %s", note)
        answer = {"robot": self.robot, "requests": read.entries, "unreadable_lines": len(read.unreadable_lines)}
        query.reply(keys.robot_key(self.robot, keys.REQUESTS), _json(answer), encoding=JSON)

    def catalog(self) -> dict:
        """Finished recordings (with their sidecars) and models, each with size and sha256."""
        out: dict[str, Any] = {"robot": self.robot, "recordings": [], "models": []}
        for folder in ("demos", "interventions"):
            directory = getattr(self.layout, folder)
            if not directory.is_dir():
                continue
            for path in list_recordings(directory):
                if recording_in_progress(path):
                    continue  # served once its recorder closed it
                entry = self._entry(folder, path)
                sidecar = path.with_name(path.name + SIDECAR_SUFFIX)
                entry["sidecar"] = self._entry(folder, sidecar) if sidecar.is_file() else None
                out["recordings"].append(entry)
        if self.layout.models.is_dir():
            for path in sorted(self.layout.models.glob(f"*{BUNDLE_SUFFIX}")):
                if not path.name.startswith("."):
                    out["models"].append(self._entry("models", path))
        return out

    def _entry(self, folder: str, path: Path) -> dict:
        size, digest = self.hashes.sha256(path)
        return {"folder": folder, "name": path.name, "size": size, "sha256": digest}

    def _answer_catalog(self, query) -> None:
        query.reply(keys.robot_key(self.robot, keys.CATALOG), _json(self.catalog()), encoding=JSON)

    def _answer_file(self, query) -> None:
        parts = str(query.key_expr).split("/")
        folder, name = parts[-2], keys.check_file_name(parts[-1])
        if folder not in keys.FILE_KINDS:
            raise FleetError(f"no folder {folder!r} is served; one of {', '.join(keys.FILE_KINDS)}")
        path = getattr(self.layout, folder) / name
        if not path.is_file():
            raise FleetError(f"{self.robot} has no {folder}/{name}")
        if folder != "models" and path.suffix == ".mcap" and recording_in_progress(path):
            raise FleetError(f"{self.robot}: {name} is still being recorded; pull it when it is finished")
        params = query.parameters
        offset = _count(params, "offset", 0)
        length = _count(params, "length", CHUNK_BYTES)
        query.reply(keys.file_key(self.robot, folder, name), read_chunk(path, offset, length))

    def _answer_command(self, query) -> None:
        name = str(query.key_expr).rsplit("/", 1)[-1]
        command = self._commands.get(name)
        if command is None:
            offered = ", ".join(sorted(self._commands)) or "none"
            raise FleetError(f"{self.robot} offers no command {name!r} over the fleet (offered: {offered})")
        log.info("fleet command %s", name)
        query.reply(
            keys.command_key(self.robot, name),
            _json({"robot": self.robot, "command": name, "result": command()}),
            encoding=JSON,
        )

    # -- model install ------------------------------------------------------------------------
    def _answer_install(self, query) -> None:
        params = query.parameters
        step = params.get("step")
        if step == "begin":
            try:
                offer = json.loads(query.payload.to_bytes()) if query.payload else {}
            except (ValueError, RecursionError):
                offer = None
            reply = self._install_begin(offer)
        elif step == "chunk":
            reply = self._install_chunk(
                params.get("upload") or "",
                _count(params, "offset", 0),
                query.payload.to_bytes() if query.payload else b"",
            )
        elif step == "commit":
            reply = self._install_commit(params.get("upload") or "")
        else:
            raise FleetError(f"model install step {step!r}: one of begin, chunk, commit")
        query.reply(keys.robot_key(self.robot, keys.INSTALL), _json({"robot": self.robot, **reply}), encoding=JSON)

    def _install_begin(self, offer: Any) -> dict:
        begins = "an install begins with a JSON object of the model's name, size (bytes) and sha256 (64 hex digits)"
        if not isinstance(offer, Mapping):
            return {"result": "refused", "reason": begins}
        name, size, digest = offer.get("name"), offer.get("size"), offer.get("sha256")
        if (
            not isinstance(name, str)
            or not isinstance(size, int)
            or isinstance(size, bool)
            or not isinstance(digest, str)
            or not _SHA256.fullmatch(digest)
        ):
            return {"result": "refused", "reason": begins}
        if not 0 < size <= MAX_MODEL_BYTES:
            return {
                "result": "refused",
                "reason": f"{name}: {size} bytes; a model bundle is 1 byte to {MAX_MODEL_BYTES >> 20} MiB",
            }
        if not name.endswith(BUNDLE_SUFFIX):
            return {"result": "refused", "reason": f"{name}: a model bundle's name ends in {BUNDLE_SUFFIX}"}
        keys.check_file_name(name)
        final = self.layout.models / name
        if final.exists():
            _, have = self.hashes.sha256(final)
            if have == digest:
                return {"result": "installed", "reason": f"{name} is already installed with this sha256"}
            return {
                "result": "refused",
                "reason": f"a different model named {name} is already installed "
                "(it is never replaced: a running policy may use it); push it under another name",
            }
        self._drop_idle_uploads(also=final)
        self._remove_old_partials()
        partial = PartialFile(final, size, digest)
        upload = secrets.token_hex(8)
        with self._uploads_lock:
            self._uploads[upload] = (partial, time.monotonic())
        return {"result": "ready", "upload": upload, "offset": partial.offset}

    def _upload(self, upload: str) -> PartialFile:
        with self._uploads_lock:
            entry = self._uploads.get(upload)
            if entry is None:
                raise FleetError(f"{self.robot}: no model install {upload!r} in progress; begin again")
            self._uploads[upload] = (entry[0], time.monotonic())
        return entry[0]

    def _install_chunk(self, upload: str, offset: int, data: bytes) -> dict:
        partial = self._upload(upload)
        partial.write(offset, data)
        return {"result": "ready", "offset": partial.offset}

    def _install_commit(self, upload: str) -> dict:
        partial = self._upload(upload)
        with self._uploads_lock:
            self._uploads.pop(upload, None)
        name = partial.final.name

        def check(staged: Path) -> None:
            bundle = load_bundle(staged)
            check_bundle_against_robot(bundle, name)
            check_output(partial.final, "model")  # never over a file that appeared meanwhile

        try:
            partial.complete(check)
        except Exception as exc:  # noqa: BLE001 - whatever refuses it, no partial stays behind
            partial.abandon(keep=False)
            known = isinstance(exc, (BundleError, OutputRefusedError, FleetError))
            reason = (str(exc) if known else f"{name}: {type(exc).__name__}: {exc}").replace(str(partial.path), name)
            log.warning("model install refused: %s", reason)
            return {"result": "refused", "reason": reason}
        log.info("model %s installed (sha256 %s)", name, partial.sha256)
        return {
            "result": "installed",
            "reason": f"{name} stored in {self.layout.models}; used by the next run (scoutctl run --model {name})",
            "sha256": partial.sha256,
        }

    def _remove_old_partials(self) -> None:
        """Partials no install has touched for ``PARTIAL_KEEP_S``: no retry is coming for them."""
        with self._uploads_lock:
            active = {partial.path for partial, _ in self._uploads.values()}
        cutoff = time.time() - PARTIAL_KEEP_S
        for path in self.layout.models.glob(f".*{PARTIAL_SUFFIX}"):
            try:
                if path not in active and path.stat().st_mtime < cutoff:
                    path.unlink()
                    log.info("removed %s: a model install left it more than a day ago", path.name)
            except OSError:
                pass  # gone meanwhile, or not ours to remove: the next install looks again

    def _drop_idle_uploads(self, also: Path | None = None) -> None:
        """Close installs idle too long, and any earlier one of ``also`` (a retry resumes from
        what that one wrote)."""
        now = time.monotonic()
        with self._uploads_lock:
            for upload, (partial, seen) in list(self._uploads.items()):
                if now - seen > UPLOAD_IDLE_S or partial.final == also:
                    partial.abandon()
                    del self._uploads[upload]


def _count(params: Mapping[str, str], name: str, default: int) -> int:
    """A query parameter that counts bytes: a whole number, 0 or more."""
    text = params.get(name)
    if not text:
        return default
    if not str(text).isdigit():
        raise FleetError(f"{name} must be a whole number of bytes, 0 or more, got {text!r}")
    return int(text)
