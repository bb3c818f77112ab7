"""The daemon's control socket: JSON lines over a Unix stream socket, for ``scoutctl``.

Owns: creating the socket file safely (mode 0660 from birth, group-owned, in a directory
nobody else can write, never in the abstract namespace), telling a live daemon from a stale
socket file, checking every peer's credentials before reading a byte from it, parsing and
answering requests, the event stream for subscribers, and the "driver's seat" lease.
Must never: run a command for a peer it has not authorised, let a slow client or a long
command delay "stop", block the caller of ``publish`` (the control loop), or decide what a
command does (the handlers given by the daemon do).

Protocol, one JSON object per line each way:

    request   {"id": 7, "cmd": "status", "args": {}}          ("id" and "args" optional)
    response  {"id": 7, "ok": true, "result": {...}}
              {"id": 7, "ok": false, "error": "one sentence", "code": "unknown_command"}
    event     {"event": "tick", ...}                           (after {"cmd": "subscribe"})

Built in: ``ping`` (who the daemon and the peer are), ``subscribe`` (this connection also
receives every published event), ``seat`` with ``{"action": "acquire"|"release"|"status"}``
(one client at a time may hold it; commands listed in ``seat_commands`` need it; it is
released when its holder disconnects). A driver that is not a socket client (the live view's
browser teleop) takes the same seat with ``take_seat_for`` and leaves it with
``leave_seat_for``, so two people never drive at once. ``stop`` must be given by the daemon.

How "stop" is always first: requests are parsed on the I/O thread, but only ``stop`` and the
built-ins run there; every other handler runs on a worker pool, so a long command (training,
a file export) never holds up the thread that reads the next line. When one read brings
several lines, the stops among them are handled before the rest. The stop handler therefore
must be quick and must not block (set a flag, latch the safety stop, return).

Who may connect: root, the daemon's own user, and members of the configured group. The file
mode keeps others from connecting at all; the peer-credential check (SO_PEERCRED, groups from
SO_PEERGROUPS or /proc/<pid>/status) refuses anyone who gets through anyway, e.g. with a
looser mode set by hand. A refused peer gets one error line and is disconnected.
"""

from __future__ import annotations

import errno
import functools
import grp
import itertools
import json
import logging
import os
import selectors
import socket
import stat
import struct
import threading
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from scoutd.service.logfmt import kv

log = logging.getLogger("scoutd.control")

DEFAULT_SOCKET_PATH = "/run/scoutd/control.sock"
BUILTIN_COMMANDS = frozenset({"ping", "subscribe", "seat"})

#: Linux >= 4.13 reports the peer's supplementary groups as of connect(); Python names it
#: only on some builds.
SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)
_UCRED = struct.Struct("3i")  # struct ucred: pid, uid, gid

# umask is process-wide; this lock keeps two servers in one process from interleaving.
_UMASK_LOCK = threading.Lock()
#: bind() creates the file 0777 & ~umask: with 0o117 it is 0660 from the first instant.
_BIND_UMASK = 0o117

Handler = Callable[[dict, "PeerInfo"], Any]


class ControlSocketError(RuntimeError):
    """The control socket cannot be set up; the message says why and what to do."""


@dataclass(frozen=True)
class PeerInfo:
    """Who is on the other end of one connection, as the kernel reported at connect()."""

    client_id: int
    pid: int
    uid: int
    gid: int
    groups: frozenset[int]

    def describe(self) -> str:
        return f"client {self.client_id} (uid {self.uid}, pid {self.pid})"


# -- credentials -----------------------------------------------------------------------------
def peer_credentials(sock: socket.socket) -> tuple[int, int, int]:
    """(pid, uid, gid) of the process that connected ``sock``."""
    raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size)
    return _UCRED.unpack(raw)


def groups_from_proc_status(text: str) -> frozenset[int] | None:
    """The supplementary groups in the text of a /proc/<pid>/status file, or None."""
    for line in text.splitlines():
        if line.startswith("Groups:"):
            try:
                return frozenset(int(g) for g in line.split(":", 1)[1].split())
            except ValueError:
                return None
    return None


def _groups_from_socket(sock: socket.socket) -> frozenset[int] | None:
    for room in (256, 65536):  # NGROUPS_MAX is 65536; most users have a handful
        try:
            raw = sock.getsockopt(socket.SOL_SOCKET, SO_PEERGROUPS, 4 * room)
        except OSError as exc:
            if exc.errno == errno.ERANGE:
                continue
            return None
        return frozenset(struct.unpack(f"{len(raw) // 4}I", raw[: len(raw) // 4 * 4]))
    return None


def _groups_from_proc(pid: int) -> frozenset[int] | None:
    try:
        with open(f"/proc/{pid}/status", encoding="ascii", errors="replace") as f:
            return groups_from_proc_status(f.read())
    except OSError:
        return None


def peer_groups(sock: socket.socket, pid: int, gid: int) -> frozenset[int]:
    """The peer's primary and supplementary groups.

    SO_PEERGROUPS first: it is the peer's groups at connect(), immune to the pid having
    exited and been reused, and it works under ProtectProc=invisible. /proc/<pid>/status is
    the fall-back for kernels without it. If neither answers, only the primary gid counts.
    """
    groups = _groups_from_socket(sock)
    if groups is None:
        groups = _groups_from_proc(pid)
    return frozenset(groups or ()) | {gid}


def peer_allowed(uid: int, groups: Iterable[int], *, daemon_uid: int, allowed_gid: int | None) -> bool:
    """The access rule: root, the daemon's own user, or a member of the allowed group."""
    if uid == 0 or uid == daemon_uid:
        return True
    return allowed_gid is not None and allowed_gid in set(groups)


def refusal_message(uid: int, group: str | None) -> str:
    if group:
        return (
            f"permission denied: uid {uid} is not root, not the daemon's user and not in group "
            f"'{group}'; ask an administrator to run: sudo usermod -aG {group} USER (then log in again)"
        )
    return (
        f"permission denied: uid {uid} is neither root nor the daemon's user, and no group is "
        "allowed (socket.group names no existing group)"
    )


def check_socket_directory(directory: str) -> None:
    """Refuse a directory that is missing, not a directory, or writable by everyone.

    In a world-writable directory (even /tmp with its sticky bit) another user could have
    planted the path first or race us to it; the daemon's own RuntimeDirectory is safe.
    """
    try:
        st = os.stat(directory)
    except FileNotFoundError:
        raise ControlSocketError(
            f"the control socket's directory {directory} does not exist; create it "
            "(systemd does with RuntimeDirectory=scoutd) or set socket.path"
        ) from None
    except OSError as exc:
        raise ControlSocketError(f"cannot inspect the control socket's directory {directory}: {exc.strerror}") from exc
    if not stat.S_ISDIR(st.st_mode):
        raise ControlSocketError(f"{directory} is not a directory; set socket.path to a file in a directory")
    if st.st_mode & stat.S_IWOTH:
        raise ControlSocketError(
            f"refusing to create the control socket in {directory}: it is writable by every "
            "user; use a private directory such as /run/scoutd (RuntimeDirectory=scoutd)"
        )


def _probe(path: str) -> str:
    """'live', 'stale' or 'absent' for whatever is at ``path``; raises for a non-socket."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return "absent"
    if not stat.S_ISSOCK(st.st_mode):
        raise ControlSocketError(
            f"{path} exists and is not a socket; refusing to replace it (move it away or set socket.path)"
        )
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    probe.settimeout(1.0)
    try:
        probe.connect(path)
    except ConnectionRefusedError:
        return "stale"  # a file left by a daemon that died: nobody accepts on it
    except FileNotFoundError:
        return "absent"
    except OSError as exc:
        raise ControlSocketError(
            f"cannot tell whether another scoutd is listening on {path}: {exc.strerror}; "
            "check it with: ss -xlp | grep control.sock"
        ) from exc
    finally:
        probe.close()
    return "live"


# -- connections -----------------------------------------------------------------------------
class _Conn:
    """One accepted peer. Touched by the I/O thread; ``outbuf`` also by workers under the lock."""

    def __init__(self, sock: socket.socket, peer: PeerInfo) -> None:
        self.sock = sock
        self.peer = peer
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.discarding = False  # inside an over-long line: drop bytes up to its newline
        self.subscribed = False
        self.in_flight = 0
        self.closed = False
        #: Admitted over ``max_clients``: may only stop (and ping), so that stop is always served.
        self.stop_only = False
        self.close_when_sent = False  # a refusal is queued: close once it is on the wire
        self.overflowed = False  # fell too far behind: drop it on the I/O thread
        self.mask = selectors.EVENT_READ


@dataclass(frozen=True)
class _Request:
    id: Any
    cmd: str
    args: dict


@dataclass(frozen=True)
class _Serving:
    """What start() opens and the I/O thread serves with: all of it exists from start() on."""

    listener: socket.socket
    selector: selectors.BaseSelector
    wake_r: socket.socket
    wake_w: socket.socket
    executor: ThreadPoolExecutor


class ControlServer:
    """Serve ``handlers`` on the Unix socket at ``path`` from a background thread.

    ``handlers`` maps a command name to ``handler(args, peer) -> result`` (JSON-able); it
    must contain "stop". An exception from a handler becomes an error response
    ("<cmd> failed: ...") and is logged. ``seat_commands`` need the driver's seat;
    ``on_seat_change(holder_or_None, reason)`` is told, on the I/O thread, whenever the seat
    changes hands (the daemon stops the robot when its driver leaves).

    Past ``max_clients`` a client is still admitted, to ``stop`` (and ``ping``) only: any
    other request is answered ``busy`` and the connection closed; ``stop_only_clients`` such
    places are kept, the oldest given up for a newcomer. Whatever goes wrong while serving one
    client drops that client only. ``failure`` holds what stopped the I/O thread, if anything.

    ``start()`` raises ControlSocketError when the socket cannot be made safely or another
    daemon answers on ``path``. ``close()`` is idempotent and removes the socket file (if it
    is still the one we made).
    """

    def __init__(
        self,
        path: str = DEFAULT_SOCKET_PATH,
        handlers: Mapping[str, Handler] | None = None,
        *,
        group: str | None = "scout",
        mode: int = 0o660,
        seat_commands: Iterable[str] = (),
        on_seat_change: Callable[[PeerInfo | None, str], None] | None = None,
        daemon_uid: int | None = None,
        workers: int = 2,
        max_clients: int = 32,
        max_line_bytes: int = 64 * 1024,
        max_pending_out_bytes: int = 1024 * 1024,
        max_in_flight: int = 8,
        stop_only_clients: int = 8,
    ) -> None:
        handlers = dict(handlers or {})
        if "stop" not in handlers:
            raise ValueError("handlers must include 'stop': every authorised client may always stop the robot")
        clash = BUILTIN_COMMANDS & set(handlers)
        if clash:
            raise ValueError(f"handlers may not replace the built-in commands {sorted(clash)}")
        if not os.path.isabs(path) or path.startswith("@"):
            raise ControlSocketError(
                f"control socket path {path!r} must be an absolute file path "
                "(abstract-namespace sockets are never used)"
            )
        if mode & 0o007:
            raise ControlSocketError(f"control socket mode {mode:#o} would let every user connect; use 0o660")
        self.path = path
        self.handlers = handlers
        self.group = group or None
        self.mode = mode
        self.seat_commands = frozenset(seat_commands)
        self.on_seat_change = on_seat_change
        self.daemon_uid = os.geteuid() if daemon_uid is None else daemon_uid
        self.allowed_gid = self._group_gid(self.group)
        self.max_clients = max_clients
        self.max_line_bytes = max_line_bytes
        self.max_pending_out_bytes = max_pending_out_bytes
        self.max_in_flight = max_in_flight
        self.stop_only_clients = stop_only_clients
        self._workers = workers
        self._inode: tuple[int, int] | None = None
        self._serving: _Serving | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._conns: dict[int, _Conn] = {}
        self._dirty: set[int] = set()
        self._seat: _Conn | None = None
        #: The seat's holder when it is not a socket client ("Foxglove viewer 3"), else None.
        self._outside_seat: str | None = None
        self._ids = itertools.count(1)
        self._stopping = threading.Event()
        self._closed = False
        #: The exception that stopped the I/O thread, for the supervisor (None while healthy).
        self.failure: BaseException | None = None
        self.refused = 0
        self.requests = 0
        self.bad_requests = 0

    @staticmethod
    def _group_gid(group: str | None) -> int | None:
        if not group:
            return None
        try:
            return grp.getgrnam(group).gr_gid
        except KeyError:
            log.warning(
                kv(
                    event="control_group_missing",
                    group=group,
                    consequence="only root and the daemon's user may connect",
                    hint=f"create it: groupadd --system {group}",
                )
            )
            return None

    # -- lifecycle -----------------------------------------------------------------------
    def start(self) -> ControlServer:
        """Create the socket and start serving. Raises ControlSocketError."""
        if self._thread is not None or self._closed:
            raise ControlSocketError("this control server was already started; make a new one")
        check_socket_directory(os.path.dirname(self.path) or "/")
        state = _probe(self.path)
        if state == "live":
            raise ControlSocketError(
                f"another scoutd is already listening on {self.path}; stop it first "
                "(systemctl stop scoutd) or give this one another socket.path"
            )
        if state == "stale":
            log.info(kv(event="control_stale_socket_removed", path=self.path))
            os.unlink(self.path)
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        bound = False
        try:
            with _UMASK_LOCK:
                previous = os.umask(_BIND_UMASK)
                try:
                    listener.bind(self.path)
                    bound = True
                finally:
                    os.umask(previous)
            os.chmod(self.path, self.mode)
            if self.allowed_gid is not None:
                try:
                    os.chown(self.path, -1, self.allowed_gid)
                except OSError as exc:
                    log.warning(
                        kv(
                            event="control_chown_failed",
                            path=self.path,
                            group=self.group,
                            error=exc.strerror,
                            hint=f"add the daemon's user to group {self.group} (SupplementaryGroups=); under a "
                            "system call filter, allow @chown (systemd/scoutd.service does)",
                        )
                    )
            st = os.stat(self.path)
            self._inode = (st.st_dev, st.st_ino)
            listener.listen(16)
            listener.setblocking(False)
        except OSError as exc:
            listener.close()
            if bound:
                try:
                    os.unlink(self.path)  # ours, half set up: leave no file for a client to find
                except OSError:
                    pass
            if exc.errno == errno.EADDRINUSE:
                raise ControlSocketError(
                    f"{self.path} appeared while this scoutd was starting: another scoutd is starting too; run only one"
                ) from exc
            raise ControlSocketError(f"cannot create the control socket {self.path}: {exc.strerror}") from exc
        selector = selectors.DefaultSelector()
        wake_r, wake_w = socket.socketpair()
        wake_r.setblocking(False)
        wake_w.setblocking(False)
        selector.register(listener, selectors.EVENT_READ, "listener")
        selector.register(wake_r, selectors.EVENT_READ, "wake")
        executor = ThreadPoolExecutor(max_workers=self._workers, thread_name_prefix="scoutd-control-worker")
        self._serving = _Serving(listener, selector, wake_r, wake_w, executor)
        self._thread = threading.Thread(target=self._serve, name="scoutd-control", daemon=True)
        self._thread.start()
        log.info(kv(event="control_listening", path=self.path, mode=f"{self.mode:#o}", group=self.group or ""))
        return self

    def close(self) -> None:
        """Stop serving, disconnect everyone, remove the socket file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stopping.set()
        self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()  # from a handler on the I/O thread (stop), the loop ends by itself
        if self._serving is not None:
            self._serving.executor.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> ControlServer:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- what the daemon calls -----------------------------------------------------------
    def publish(self, event: str, **fields: Any) -> int:
        """Queue ``{"event": event, **fields}`` for every subscriber; never blocks.

        Returns how many subscribers it was queued for. Raises TypeError for fields that are
        not JSON-able and ValueError for NaN or infinity (strict JSON has neither): a
        programming error, raised where it was made rather than sent to every client.
        """
        line = _encode({"event": event, **fields})
        count = 0
        with self._lock:
            for conn in self._conns.values():
                if conn.subscribed and not conn.closed:
                    self._queue_locked(conn, line)
                    count += 1
        if count:
            self._wake()
        return count

    @property
    def seat_holder(self) -> PeerInfo | None:
        with self._lock:
            return None if self._seat is None else self._seat.peer

    def take_seat_for(self, holder: str) -> str | None:
        """Give the driver's seat to ``holder``, a driver outside the socket, when it is free (or
        already theirs). Returns None when ``holder`` has it, else who holds it (as people read it)."""
        with self._lock:
            if self._seat is not None:
                return self._seat.peer.describe()
            if self._outside_seat not in (None, holder):
                return self._outside_seat
            acquired = self._outside_seat is None
            self._outside_seat = holder
        if acquired:
            log.info(kv(event="control_seat", holder=holder, reason="acquired"))
            self.publish("seat", holder=holder, reason="acquired")
        return None

    def leave_seat_for(self, holder: str) -> None:
        """``holder`` (outside the socket) left the seat; nothing happens if it did not hold it."""
        with self._lock:
            if self._outside_seat != holder:
                return
            self._outside_seat = None
        self._seat_changed(None, f"released by {holder}")

    @property
    def outside_seat_holder(self) -> str | None:
        """The seat's holder when it is a driver outside the socket, else None."""
        with self._lock:
            return self._outside_seat

    def holds_seat(self, peer: PeerInfo) -> bool:
        """For handlers that must re-check the seat while they run."""
        with self._lock:
            return self._seat is not None and self._seat.peer.client_id == peer.client_id

    @property
    def running(self) -> bool:
        """True while the I/O thread serves; False before start, after close or a crash."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def client_count(self) -> int:
        with self._lock:
            return len(self._conns)

    # -- the I/O thread --------------------------------------------------------------------
    @property
    def _io(self) -> _Serving:
        """The open socket, selector and workers; only the running server has them."""
        if self._serving is None:
            raise ControlSocketError("the control server is not started; call start() first")
        return self._serving

    def _serve(self) -> None:
        selector = self._io.selector
        try:
            while not self._stopping.is_set():
                for key, mask in selector.select():
                    if key.data == "listener":
                        self._accept_all()
                    elif key.data == "wake":
                        self._drain_wake()
                    else:
                        self._serve_conn(key.data, mask)
                self._flush_dirty()
        except Exception as exc:
            self.failure = exc
            log.exception(kv(event="control_server_crashed", error=f"{type(exc).__name__}: {exc}"))
        finally:
            self._teardown()

    def _serve_conn(self, conn: _Conn, mask: int) -> None:
        """One client's turn: whatever goes wrong with it drops that client, never the server
        (a ``stop`` from the others must still be heard)."""
        try:
            if mask & selectors.EVENT_READ and not conn.closed:
                self._read(conn)
            if mask & selectors.EVENT_WRITE and not conn.closed:
                self._flush(conn)
        except Exception as exc:
            log.exception(kv(event="control_client_failed", client=conn.peer.client_id, error=f"{type(exc).__name__}"))
            self._drop(conn, f"{type(exc).__name__} while serving it")

    def _teardown(self) -> None:
        for conn in list(self._conns.values()):
            self._drop(conn, "server closing")
        io = self._io
        for s in (io.listener, io.wake_r, io.wake_w):
            try:
                io.selector.unregister(s)
            except (KeyError, ValueError):
                pass
            s.close()
        io.selector.close()
        try:
            st = os.stat(self.path)
            if (st.st_dev, st.st_ino) == self._inode:  # never remove a successor's socket
                os.unlink(self.path)
        except FileNotFoundError:
            pass
        log.info(kv(event="control_closed", path=self.path))

    def _wake(self) -> None:
        try:
            if self._serving is not None:
                self._serving.wake_w.send(b"\0")
        except (BlockingIOError, OSError):
            pass  # a wake-up is already pending, or we are closing

    def _drain_wake(self) -> None:
        try:
            while self._io.wake_r.recv(4096):
                pass
        except BlockingIOError:
            pass

    def _accept_all(self) -> None:
        while True:
            try:
                sock, _ = self._io.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # EMFILE and friends: keep serving the others
                log.error(kv(event="control_accept_failed", error=exc.strerror))
                return
            self._admit(sock)

    def _admit(self, sock: socket.socket) -> None:
        try:
            pid, uid, gid = peer_credentials(sock)
            groups = peer_groups(sock, pid, gid)
        except OSError as exc:
            log.warning(kv(event="control_credentials_unreadable", error=exc.strerror))
            sock.close()
            return
        peer = PeerInfo(next(self._ids), pid, uid, gid, groups)
        if not peer_allowed(uid, groups, daemon_uid=self.daemon_uid, allowed_gid=self.allowed_gid):
            self.refused += 1
            log.warning(kv(event="control_refused", pid=pid, uid=uid, gid=gid, group=self.group or ""))
            self._send_and_close(sock, _error_line(None, refusal_message(uid, self.group), "permission_denied"))
            return
        stop_only = len(self._conns) >= self.max_clients
        if stop_only:
            # Over the limit a client is still admitted, to stop the robot and nothing else
            # (README: stop is always allowed); the oldest such client makes room when they fill.
            log.warning(kv(event="control_too_many_clients", pid=pid, uid=uid, limit=self.max_clients))
            extra = [c for c in self._conns.values() if c.stop_only]
            if len(extra) >= self.stop_only_clients:
                self._drop(extra[0], "its stop-only place was needed")
        sock.setblocking(False)
        conn = _Conn(sock, peer)
        conn.stop_only = stop_only
        with self._lock:
            self._conns[peer.client_id] = conn
        self._io.selector.register(sock, selectors.EVENT_READ, conn)
        log.info(kv(event="control_connected", client=peer.client_id, pid=pid, uid=uid))

    @staticmethod
    def _send_and_close(sock: socket.socket, line: bytes) -> None:
        try:
            sock.setblocking(False)
            sock.send(line)  # a fresh socket's buffer takes one line; if not, the close says enough
            # Closing with unread input makes the kernel reset the peer, which could then miss
            # the line; read (and ignore) what it already sent. Bounded: this is the I/O thread.
            for _ in range(16):
                if not sock.recv(4096):
                    break
        except OSError:
            pass
        sock.close()

    def _read(self, conn: _Conn) -> None:
        try:
            data = conn.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(conn, exc.strerror or "read error")
            return
        if not data:
            self._drop(conn, "client closed")
            return
        lines = self._split_lines(conn, data)
        requests: list[_Request | bytes] = [self._parse(line) for line in lines]
        # stop first: a stop that arrived in the same read as other requests never waits for them
        for item in requests:
            if isinstance(item, _Request) and item.cmd == "stop":
                self._dispatch(conn, item)
        for item in requests:
            if isinstance(item, bytes):
                self._queue(conn, item)
            elif item.cmd != "stop":
                self._dispatch(conn, item)

    def _split_lines(self, conn: _Conn, data: bytes) -> list[bytes]:
        conn.inbuf += data
        lines = []
        while True:
            end = conn.inbuf.find(b"\n")
            if end < 0:
                break
            line = bytes(conn.inbuf[:end])
            del conn.inbuf[: end + 1]
            if conn.discarding:
                conn.discarding = False  # the tail of an over-long line
                continue
            if line.strip():
                lines.append(line)
        if len(conn.inbuf) > self.max_line_bytes:
            conn.inbuf.clear()
            if not conn.discarding:
                conn.discarding = True
                self.bad_requests += 1
                self._queue(
                    conn,
                    _error_line(
                        None,
                        f"request longer than {self.max_line_bytes} bytes; send one JSON object per line",
                        "bad_request",
                    ),
                )
        return lines

    def _parse(self, line: bytes) -> _Request | bytes:
        """A request, or the error line to answer with."""
        try:
            message = json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            self.bad_requests += 1
            return _error_line(
                None,
                f'malformed JSON ({exc}); send one JSON object per line, e.g. {{"id": 1, "cmd": "ping"}}',
                "bad_request",
            )
        except RecursionError:
            self.bad_requests += 1
            return _error_line(
                None, "JSON nested too deeply; a request is a flat object of id, cmd and args", "bad_request"
            )
        if not isinstance(message, dict):
            self.bad_requests += 1
            return _error_line(None, 'a request must be a JSON object, e.g. {"id": 1, "cmd": "ping"}', "bad_request")
        request_id = message.get("id")
        if request_id is not None and (isinstance(request_id, bool) or not isinstance(request_id, (int, str))):
            self.bad_requests += 1
            return _error_line(None, f"id must be a string or an integer, got {request_id!r}", "bad_request")
        unknown = sorted(set(message) - {"id", "cmd", "args"})
        cmd = message.get("cmd")
        args = message.get("args", {})
        if unknown:
            problem = f"unknown field(s) {', '.join(unknown)}; a request has id, cmd and args"
        elif not isinstance(cmd, str) or not cmd:
            problem = 'cmd must be a command name, e.g. "status"'
        elif not isinstance(args, dict):
            problem = "args must be a JSON object"
        else:
            return _Request(request_id, cmd, args)
        self.bad_requests += 1
        return _error_line(request_id, problem, "bad_request")

    def _dispatch(self, conn: _Conn, request: _Request) -> None:
        self.requests += 1
        cmd = request.cmd
        if cmd == "stop":
            self._run_inline(conn, request, self.handlers["stop"])
        elif cmd == "ping":
            self._respond(conn, request.id, self._ping(conn))
        elif conn.stop_only:
            conn.close_when_sent = True
            self._queue(
                conn,
                _error_line(
                    request.id,
                    f"scoutd already serves {self.max_clients} clients; close one and try again "
                    "(stop is served even so)",
                    "busy",
                ),
            )
        elif cmd == "subscribe":
            conn.subscribed = True
            self._respond(conn, request.id, {"subscribed": True})
        elif cmd == "seat":
            self._seat_command(conn, request)
        elif cmd not in self.handlers:
            known = ", ".join(sorted(self.handlers.keys() | BUILTIN_COMMANDS))
            self._queue(conn, _error_line(request.id, f"unknown command {cmd!r}; known: {known}", "unknown_command"))
        elif cmd in self.seat_commands and not self.holds_seat(conn.peer):
            self._queue(
                conn,
                _error_line(
                    request.id,
                    f'{cmd} needs the driver\'s seat: send seat with {{"action": "acquire"}} first' + self._seat_note(),
                    "seat_required",
                ),
            )
        elif conn.in_flight >= self.max_in_flight:
            self._queue(
                conn,
                _error_line(
                    request.id,
                    f"{self.max_in_flight} requests already running for this client; wait for their answers",
                    "busy",
                ),
            )
        else:
            with self._lock:
                conn.in_flight += 1
            future = self._io.executor.submit(self.handlers[cmd], request.args, conn.peer)
            future.add_done_callback(functools.partial(self._finished, conn, request))

    def _run_inline(self, conn: _Conn, request: _Request, handler: Handler) -> None:
        try:
            result = handler(request.args, conn.peer)
        except Exception as exc:
            self._handler_failed(conn, request, exc)
            return
        log.info(kv(event="control_stop", client=conn.peer.client_id, pid=conn.peer.pid, uid=conn.peer.uid))
        self._respond(conn, request.id, result)

    def _finished(self, conn: _Conn, request: _Request, future: Future) -> None:
        """Runs on a worker thread: hand the answer to the I/O thread."""
        with self._lock:
            conn.in_flight -= 1
        if future.cancelled() or conn.closed:
            return
        exc = future.exception()
        if exc is not None:
            self._handler_failed(conn, request, exc)
        else:
            self._respond(conn, request.id, future.result())

    def _handler_failed(self, conn: _Conn, request: _Request, exc: BaseException) -> None:
        log.error(
            kv(
                event="control_command_failed",
                cmd=request.cmd,
                client=conn.peer.client_id,
                error=f"{type(exc).__name__}: {exc}",
            )
        )
        self._queue(conn, _error_line(request.id, f"{request.cmd} failed: {exc}", "failed"))

    def _respond(self, conn: _Conn, request_id: Any, result: Any) -> None:
        try:
            line = _encode({"id": request_id, "ok": True, "result": result})
        except (TypeError, ValueError) as exc:
            log.error(kv(event="control_result_not_json", error=str(exc)))
            line = _error_line(request_id, f"the daemon produced an answer it cannot send ({exc})", "failed")
        self._queue(conn, line)

    def _ping(self, conn: _Conn) -> dict:
        holder = self.seat_holder
        return {
            "daemon_pid": os.getpid(),
            "client_id": conn.peer.client_id,
            "uid": conn.peer.uid,
            "seat_holder": None if holder is None else holder.client_id,
        }

    # -- the driver's seat ---------------------------------------------------------------------
    def _seat_note(self) -> str:
        holder = self.seat_holder
        outside = self.outside_seat_holder
        if holder is None and outside is None:
            return ""
        return f" (it is held by {holder.describe() if holder is not None else outside})"

    def _seat_command(self, conn: _Conn, request: _Request) -> None:
        action = request.args.get("action", "status")
        mine = self.holds_seat(conn.peer)
        if action == "status":
            holder = self.seat_holder
            outside = self.outside_seat_holder
            self._respond(
                conn,
                request.id,
                {
                    "held": holder is not None or outside is not None,
                    "mine": mine,
                    "holder": outside if holder is None else holder.client_id,
                },
            )
        elif action == "acquire":
            with self._lock:
                taken = (self._seat is not None and self._seat is not conn) or self._outside_seat is not None
                if not taken:
                    self._seat = conn
            if taken:
                self._queue(
                    conn,
                    _error_line(
                        request.id,
                        "the driver's seat is taken"
                        + self._seat_note()
                        + "; it is freed when that client releases it or disconnects",
                        "seat_taken",
                    ),
                )
                return
            self._respond(conn, request.id, {"held": True, "mine": True, "holder": conn.peer.client_id})
            if not mine:
                self._seat_changed(conn.peer, "acquired")
        elif action == "release":
            if not mine:
                self._queue(conn, _error_line(request.id, "you do not hold the driver's seat", "seat_required"))
                return
            with self._lock:
                self._seat = None
            self._respond(conn, request.id, {"held": False, "mine": False, "holder": None})
            self._seat_changed(None, f"released by client {conn.peer.client_id}")
        else:
            self._queue(
                conn,
                _error_line(
                    request.id, f"seat action must be acquire, release or status, got {action!r}", "bad_request"
                ),
            )

    def _seat_changed(self, holder: PeerInfo | None, reason: str) -> None:
        log.info(kv(event="control_seat", holder=holder.client_id if holder else "none", reason=reason))
        self.publish("seat", holder=None if holder is None else holder.client_id, reason=reason)
        if self.on_seat_change is not None:
            try:
                self.on_seat_change(holder, reason)
            except Exception as exc:
                log.error(kv(event="control_seat_callback_failed", error=f"{type(exc).__name__}: {exc}"))

    # -- output ------------------------------------------------------------------------------------
    def _queue(self, conn: _Conn, line: bytes) -> None:
        with self._lock:
            self._queue_locked(conn, line)
        if threading.current_thread() is not self._thread:
            self._wake()

    def _queue_locked(self, conn: _Conn, line: bytes) -> None:
        if conn.closed or conn.overflowed:
            return
        conn.outbuf += line
        self._dirty.add(conn.peer.client_id)
        if len(conn.outbuf) > self.max_pending_out_bytes:
            # a subscriber that stopped reading must not grow the daemon without bound
            conn.outbuf.clear()
            conn.overflowed = True

    def _flush_dirty(self) -> None:
        with self._lock:
            dirty, self._dirty = self._dirty, set()
        for client_id in dirty:
            conn = self._conns.get(client_id)
            if conn is not None and not conn.closed:
                self._flush(conn)

    def _flush(self, conn: _Conn) -> None:
        error: str | None = None
        with self._lock:
            overflowed = conn.overflowed
            if not overflowed and conn.outbuf:
                try:
                    sent = conn.sock.send(conn.outbuf)
                except (BlockingIOError, InterruptedError):
                    sent = 0
                except OSError as exc:
                    sent = 0
                    error = exc.strerror or "write error"
                del conn.outbuf[:sent]
            pending = bool(conn.outbuf)
        if overflowed:
            log.warning(kv(event="control_client_dropped", client=conn.peer.client_id, reason="not reading its events"))
            self._drop(conn, "not reading")
            return
        if error is not None:
            self._drop(conn, error)
            return
        if conn.close_when_sent and not pending:
            self._drop(conn, "refused")
            return
        want = selectors.EVENT_READ | (selectors.EVENT_WRITE if pending else 0)
        if want != conn.mask:
            conn.mask = want
            self._io.selector.modify(conn.sock, want, conn)

    def _drop(self, conn: _Conn, reason: str) -> None:
        if conn.closed:
            return
        with self._lock:
            conn.closed = True
            self._conns.pop(conn.peer.client_id, None)
            had_seat = self._seat is conn
            if had_seat:
                self._seat = None
        try:
            self._io.selector.unregister(conn.sock)
        except (KeyError, ValueError):
            pass
        conn.sock.close()
        log.info(kv(event="control_disconnected", client=conn.peer.client_id, reason=reason))
        if had_seat:
            self._seat_changed(None, f"client {conn.peer.client_id} disconnected")


def _encode(message: Mapping[str, Any]) -> bytes:
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode("utf-8") + b"\n"


def _error_line(request_id: Any, message: str, code: str) -> bytes:
    return _encode({"id": request_id, "ok": False, "error": message, "code": code})
