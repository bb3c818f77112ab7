"""The client side of the control socket, for ``scoutctl`` and tests.

Owns: connecting to the daemon's socket, one request at a time with a timeout, matching the
answer by id, the event stream of a subscription, and turning every way this can fail into
an error that says what to do. Must never: retry a request on its own (a retried "drive" is
a second command), or speak for the daemon when none is running.

See ``scoutd.service.control_socket`` for the protocol.
"""

from __future__ import annotations

import itertools
import json
import socket
import time
from collections.abc import Iterator
from typing import Any

from scoutd.service.control_socket import DEFAULT_SOCKET_PATH

MAX_LINE_BYTES = 16 * 1024 * 1024


class ControlClientError(RuntimeError):
    """Talking to scoutd failed; the message is one sentence saying what to do."""


class DaemonNotRunningError(ControlClientError):
    """Nothing listens on the socket path."""


class ControlPermissionError(ControlClientError):
    """The socket's file mode or the daemon's credential check refused this user."""


class ControlTimeoutError(ControlClientError, TimeoutError):
    """The daemon did not answer in time."""


class RequestFailedError(ControlClientError):
    """The daemon answered ``ok: false``; ``code`` is its error code (e.g. "seat_taken")."""

    def __init__(self, cmd: str, message: str, code: str | None) -> None:
        super().__init__(message)
        self.cmd = cmd
        self.code = code


class _LineSocket:
    """A connected socket read as JSON lines, with a deadline per read."""

    def __init__(self, path: str, timeout_s: float | None) -> None:
        self.path = path
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        sock.settimeout(timeout_s)
        try:
            sock.connect(path)
        except (FileNotFoundError, ConnectionRefusedError):
            sock.close()
            raise DaemonNotRunningError(
                f"no scoutd on {path}; start it with systemctl start scoutd, or run scoutctl without a daemon"
            ) from None
        except PermissionError:
            sock.close()
            raise ControlPermissionError(
                f"permission denied on {path}: only root, the daemon's user and members "
                "of its group (socket.group in scoutd.toml, default scout) may use it; "
                "sudo usermod -aG scout $USER, then log in again"
            ) from None
        except TimeoutError:
            sock.close()
            raise ControlTimeoutError(
                f"scoutd on {path} did not accept the connection in time; check it with: systemctl status scoutd"
            ) from None
        except OSError as exc:
            sock.close()
            raise ControlClientError(f"cannot connect to scoutd on {path}: {exc.strerror}") from exc
        self.sock = sock
        self._buf = bytearray()

    def send(self, message: dict) -> None:
        data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode("utf-8") + b"\n"
        try:
            self.sock.sendall(data)
        except TimeoutError:
            raise ControlTimeoutError(
                f"scoutd on {self.path} is not reading requests; check it with: systemctl status scoutd"
            ) from None
        except OSError as exc:
            raise ControlClientError(
                f"scoutd on {self.path} closed the connection ({exc.strerror}); check it with: journalctl -u scoutd"
            ) from exc

    def read(self, deadline_s: float | None) -> dict | None:
        """The next message, None when the daemon closed the connection."""
        while True:
            end = self._buf.find(b"\n")
            if end >= 0:
                line = bytes(self._buf[:end])
                del self._buf[: end + 1]
                if not line.strip():
                    continue
                try:
                    message = json.loads(line)
                except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                    raise ControlClientError(
                        f"scoutd on {self.path} sent a line that is not JSON ({exc}); "
                        "is the daemon the same version as scoutctl?"
                    ) from None
                if not isinstance(message, dict):
                    raise ControlClientError(f"scoutd on {self.path} sent {message!r}, not a JSON object")
                return message
            if len(self._buf) > MAX_LINE_BYTES:
                raise ControlClientError(f"scoutd on {self.path} sent a line longer than {MAX_LINE_BYTES} bytes")
            if deadline_s is not None:
                remaining = deadline_s - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError
                self.sock.settimeout(remaining)
            else:
                self.sock.settimeout(None)
            try:
                chunk = self.sock.recv(65536)
            except ConnectionResetError:
                chunk = b""
            if not chunk:
                return None
            self._buf += chunk

    def pending_refusal(self) -> dict | None:
        """An id-less error line already sent by the daemon, if there is one."""
        try:
            message = self.read(time.monotonic() + 1.0)
        except (OSError, ControlClientError):
            return None
        if message is not None and message.get("id") is None and message.get("ok") is False:
            return message
        return None

    def close(self) -> None:
        self.sock.close()


def _deadline(timeout_s: float | None) -> float | None:
    return None if timeout_s is None else time.monotonic() + timeout_s


def _failure(cmd: str, message: dict) -> ControlClientError:
    text = str(message.get("error", "the daemon refused the request without saying why"))
    code = message.get("code")
    if code == "permission_denied":
        return ControlPermissionError(text)
    return RequestFailedError(cmd, text, code if isinstance(code, str) else None)


class ControlClient:
    """One connection to scoutd; ``request`` sends a command and returns its result.

    Connects on first use. Raises DaemonNotRunningError when nothing listens,
    ControlPermissionError when refused, ControlTimeoutError after ``timeout_s`` without an
    answer, RequestFailedError when the daemon answers with an error.
    """

    def __init__(self, path: str = DEFAULT_SOCKET_PATH, *, timeout_s: float | None = 5.0) -> None:
        self.path = path
        self.timeout_s = timeout_s
        self._conn: _LineSocket | None = None
        self._ids = itertools.count(1)

    def connect(self) -> ControlClient:
        self._connection()
        return self

    def _connection(self) -> _LineSocket:
        if self._conn is None:
            self._conn = _LineSocket(self.path, self.timeout_s)
        return self._conn

    def request(self, cmd: str, /, **args: Any) -> Any:
        """``client.request("seat", action="acquire")`` -> the result."""
        return self.call(cmd, args)

    def call(self, cmd: str, args: dict | None = None, *, timeout_s: float | None = None) -> Any:
        """Send ``cmd`` with ``args`` and wait for its answer (``timeout_s`` overrides the default)."""
        conn = self._connection()
        request_id = next(self._ids)
        message = {"id": request_id, "cmd": cmd}
        if args:
            message["args"] = args
        try:
            conn.send(message)
        except ControlClientError as exc:
            # A daemon that turns us away writes one line and closes, perhaps before our
            # request went out: that line says why, the broken pipe does not.
            refusal = conn.pending_refusal() if isinstance(exc.__cause__, OSError) else None
            self.close()
            if refusal is not None:
                raise _failure(cmd, refusal) from None
            raise
        deadline = _deadline(self.timeout_s if timeout_s is None else timeout_s)
        while True:
            try:
                answer = conn.read(deadline)
            except TimeoutError:
                raise ControlTimeoutError(
                    f"scoutd on {self.path} did not answer {cmd!r} in time; check it with: systemctl status scoutd"
                ) from None
            if answer is None:
                self.close()
                raise ControlClientError(
                    f"scoutd on {self.path} closed the connection before answering {cmd!r}; "
                    "check it with: journalctl -u scoutd"
                )
            if "event" in answer:
                continue  # this connection was subscribed by hand; events are read through subscribe()
            if answer.get("id") == request_id:
                if answer.get("ok") is True:
                    return answer.get("result")
                raise _failure(cmd, answer)
            if answer.get("id") is None and answer.get("ok") is False:
                self.close()  # an answer to no request: the daemon is turning us away
                raise _failure(cmd, answer)
            # an answer to an earlier request that timed out: not ours to return

    def subscribe(self, *, timeout_s: float | None = None) -> EventStream:
        """A new connection that receives every event the daemon publishes.

        ``timeout_s`` bounds the wait for each event (None: wait as long as it takes).
        """
        return EventStream(self.path, connect_timeout_s=self.timeout_s, idle_timeout_s=timeout_s)

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> ControlClient:
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.close()


class EventStream:
    """Iterate over published events (dicts with an "event" key) until the daemon closes.

    Raises ControlTimeoutError when ``idle_timeout_s`` passes without an event.
    """

    def __init__(
        self, path: str, *, connect_timeout_s: float | None = 5.0, idle_timeout_s: float | None = None
    ) -> None:
        self.path = path
        self.idle_timeout_s = idle_timeout_s
        conn = _LineSocket(path, connect_timeout_s)
        self._conn: _LineSocket | None = conn
        try:
            conn.send({"id": 1, "cmd": "subscribe"})
            answer = conn.read(_deadline(connect_timeout_s))
        except TimeoutError:
            self.close()
            raise ControlTimeoutError(f"scoutd on {path} did not confirm the subscription in time") from None
        except ControlClientError:
            self.close()
            raise
        if answer is None:
            self.close()
            raise ControlClientError(f"scoutd on {path} closed the connection; check it with: journalctl -u scoutd")
        if answer.get("ok") is not True:
            self.close()
            raise _failure("subscribe", answer)

    def __iter__(self) -> Iterator[dict]:
        return self

    def __next__(self) -> dict:
        if self._conn is None:
            raise StopIteration
        while True:
            try:
                message = self._conn.read(_deadline(self.idle_timeout_s))
            except TimeoutError:
                raise ControlTimeoutError(
                    f"no event from scoutd on {self.path} within {self.idle_timeout_s:g} s"
                ) from None
            if message is None:
                self.close()
                raise StopIteration
            if "event" in message:
                return message

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> EventStream:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
