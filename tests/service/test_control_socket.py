"""The control socket: protocol, events, the driver's seat, who may connect, socket files.

Every wait here is on something the server sends (an answer, an event, EOF), bounded by a
client timeout so a bug fails the test instead of hanging it; nothing asserts on timing.
"""

from __future__ import annotations

import grp
import io
import json
import logging
import os
import socket
import stat
import sys
import tempfile
import threading

import pytest

from scoutd.service import control_socket as cs
from scoutd.service.control_client import (
    ControlClient,
    ControlPermissionError,
    DaemonNotRunningError,
    RequestFailedError,
)
from scoutd.service.control_socket import (
    ControlServer,
    ControlSocketError,
    PeerInfo,
    groups_from_proc_status,
    peer_allowed,
)
from scoutd.service.logfmt import KeyValueFormatter, kv, quote, setup_logging, stream_is_journal
from support import NOBODY, run_as_nobody

OWN_GROUP = grp.getgrgid(os.getegid()).gr_name


class Daemon:
    """Handlers that record what they were asked, as the real daemon's would act."""

    def __init__(self):
        self.calls: list[tuple[str, int]] = []
        self.stops = 0
        self.release_long = threading.Event()
        self.long_started = threading.Event()
        self.seat_changes: list[tuple[int | None, str]] = []

    def handlers(self):
        return {
            "stop": self.stop,
            "status": lambda args, peer: {"rate_hz": 10.0, "asked_by": peer.uid},
            "echo": lambda args, peer: args,
            "drive": self.drive,
            "long": self.long,
            "boom": self.boom,
            "unsendable": lambda args, peer: {"value": object()},
        }

    def stop(self, args, peer: PeerInfo):
        self.calls.append(("stop", peer.client_id))
        self.stops += 1
        return {"stopped": True}

    def drive(self, args, peer):
        self.calls.append(("drive", peer.client_id))
        return {"accepted": args}

    def long(self, args, peer):
        self.calls.append(("long", peer.client_id))
        self.long_started.set()
        self.release_long.wait(10)
        return {"done": True}

    def boom(self, args, peer):
        raise RuntimeError("the recorder is gone")

    def on_seat_change(self, holder, reason):
        self.seat_changes.append((None if holder is None else holder.client_id, reason))


@pytest.fixture
def daemon():
    return Daemon()


@pytest.fixture
def server(tmp_path, daemon):
    srv = ControlServer(
        str(tmp_path / "control.sock"),
        daemon.handlers(),
        group=OWN_GROUP,
        seat_commands={"drive"},
        on_seat_change=daemon.on_seat_change,
        workers=1,
    )
    srv.start()
    yield srv
    daemon.release_long.set()
    srv.close()


def client(server, timeout_s=5.0) -> ControlClient:
    return ControlClient(server.path, timeout_s=timeout_s)


class Raw:
    """A bare connection for sending bytes the client would never produce."""

    def __init__(self, path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(5)
        self.sock.connect(path)
        self.file = self.sock.makefile("rb")

    def send(self, data: bytes):
        self.sock.sendall(data)

    def line(self) -> dict:
        return json.loads(self.file.readline())

    def close(self):
        self.file.close()
        self.sock.close()


# -- request and response ---------------------------------------------------------------------
def test_request_response(server):
    with client(server) as c:
        assert c.request("status") == {"rate_hz": 10.0, "asked_by": os.geteuid()}
        assert c.request("echo", speed=3, name="x") == {"speed": 3, "name": "x"}
        assert c.call("echo", {"a": [1, 2]}) == {"a": [1, 2]}


def test_ping_reports_both_ends(server):
    with client(server) as c:
        info = c.request("ping")
    assert info["daemon_pid"] == os.getpid()
    assert info["uid"] == os.geteuid()
    assert info["seat_holder"] is None


def test_raw_protocol_lines(server):
    raw = Raw(server.path)
    raw.send(b'{"id": "a", "cmd": "echo", "args": {"k": 1}}\n')
    assert raw.line() == {"id": "a", "ok": True, "result": {"k": 1}}
    raw.send(b'{"cmd": "status"}\n')
    assert raw.line() == {"id": None, "ok": True, "result": {"rate_hz": 10.0, "asked_by": os.geteuid()}}
    raw.close()


def test_unknown_command_lists_the_known_ones(server):
    with client(server) as c, pytest.raises(RequestFailedError) as info:
        c.request("fly")
    assert info.value.code == "unknown_command"
    assert "'fly'" in str(info.value) and "status" in str(info.value) and "seat" in str(info.value)


def test_handler_exception_becomes_an_error_and_the_connection_survives(server):
    with client(server) as c:
        with pytest.raises(RequestFailedError, match="boom failed: the recorder is gone") as info:
            c.request("boom")
        assert info.value.code == "failed"
        with pytest.raises(RequestFailedError, match="cannot send"):
            c.request("unsendable")
        assert c.request("echo", ok=1) == {"ok": 1}


def test_malformed_json_gets_an_error_and_the_connection_survives(server):
    raw = Raw(server.path)
    raw.send(b"{this is not json\n")
    answer = raw.line()
    assert answer["ok"] is False and answer["code"] == "bad_request" and answer["id"] is None
    assert "malformed JSON" in answer["error"]
    for bad, fragment in [
        (b"[1, 2]\n", "JSON object"),
        (b'{"id": 1}\n', "cmd must be"),
        (b'{"id": 2, "cmd": "echo", "args": 5}\n', "args must be"),
        (b'{"id": 3, "cmd": "echo", "extra": 1}\n', "unknown field"),
        (b'{"id": 1.5, "cmd": "echo"}\n', "id must be"),
        (b"\xff\xfe\n", "malformed JSON"),
    ]:
        raw.send(bad)
        answer = raw.line()
        assert answer["ok"] is False and fragment in answer["error"], bad
    raw.send(b'{"id": 9, "cmd": "echo", "args": {"still": "here"}}\n')
    assert raw.line() == {"id": 9, "ok": True, "result": {"still": "here"}}
    assert server.bad_requests == 7
    raw.close()


def test_json_nested_too_deeply_is_a_bad_request_and_the_server_lives(server):
    """Found by a user's probe: one 60 KB line of nested lists raised RecursionError in the
    I/O thread, which closed the socket while the daemon ran on, unreachable for stop."""
    raw = Raw(server.path)
    raw.send(b'{"id": 1, "cmd": "ping", "args": {"a": ' + b"[" * 30_000 + b"]" * 30_000 + b"}}\n")
    answer = raw.line()
    assert answer["code"] == "bad_request" and "nested too deeply" in answer["error"]
    raw.send(b'{"id": 2, "cmd": "echo", "args": {"still": "here"}}\n')
    assert raw.line() == {"id": 2, "ok": True, "result": {"still": "here"}}
    raw.close()
    assert server.running and server.failure is None


def test_a_client_that_breaks_the_server_is_dropped_alone(server, daemon, monkeypatch):
    parse = server._parse

    def fragile(line):
        if b"poison" in line:
            raise MemoryError("a request the server did not foresee")
        return parse(line)

    monkeypatch.setattr(server, "_parse", fragile)
    with client(server) as other:
        raw = Raw(server.path)
        raw.send(b'{"cmd": "echo", "args": {"x": "poison"}}\n')
        assert raw.file.readline() == b""  # that client is closed ...
        raw.close()
        assert other.request("stop") == {"stopped": True}  # ... and the others are still served
    assert server.running and server.failure is None


def test_stop_is_served_past_the_client_limit_and_nothing_else_is(tmp_path, daemon):
    with ControlServer(
        str(tmp_path / "c.sock"), daemon.handlers(), group=OWN_GROUP, max_clients=2, stop_only_clients=2
    ) as srv:
        held = [client(srv), client(srv)]
        assert all(c.request("echo", n=1) == {"n": 1} for c in held)  # the two places are taken
        with client(srv) as late:
            assert late.request("stop") == {"stopped": True}
            assert late.request("ping")["daemon_pid"] == os.getpid()
            with pytest.raises(RequestFailedError, match="already serves 2 clients.*stop is served") as info:
                late.request("status")
            assert info.value.code == "busy"
        # the stop-only places are few and the oldest is given up for a newcomer
        idle = [Raw(srv.path) for _ in range(2)]
        with client(srv) as newest:
            assert newest.request("stop") == {"stopped": True}
        assert idle[0].file.readline() == b""
        for raw in idle:
            raw.close()
        assert all(c.request("echo", n=2) == {"n": 2} for c in held)  # the admitted ones never noticed
        for c in held:
            c.close()
        assert daemon.stops == 2


def test_over_long_line_is_refused_and_the_connection_survives(tmp_path, daemon):
    with ControlServer(str(tmp_path / "c.sock"), daemon.handlers(), group=OWN_GROUP, max_line_bytes=1024) as srv:
        raw = Raw(srv.path)
        raw.send(b'{"id": 1, "cmd": "echo", "args": {"x": "' + b"y" * 5000)
        answer = raw.line()
        assert answer["code"] == "bad_request" and "longer than 1024 bytes" in answer["error"]
        raw.send(b'"}}\n{"id": 2, "cmd": "echo"}\n')  # the tail of the long line is dropped
        assert raw.line() == {"id": 2, "ok": True, "result": {}}
        raw.close()


# -- stop comes first ----------------------------------------------------------------------------
def test_stop_is_answered_while_a_long_command_runs(server, daemon):
    with client(server) as busy, client(server) as other:
        raw = Raw(server.path)
        raw.send(b'{"id": 1, "cmd": "long"}\n')
        assert daemon.long_started.wait(5)
        assert busy.request("stop") == {"stopped": True}  # the only worker is busy: stop does not need it
        raw.send(b'{"id": 2, "cmd": "stop"}\n')  # and on the very connection that is waiting
        assert raw.line() == {"id": 2, "ok": True, "result": {"stopped": True}}
        assert other.request("ping")["uid"] == os.geteuid()
        daemon.release_long.set()
        assert raw.line() == {"id": 1, "ok": True, "result": {"done": True}}
        raw.close()
    assert daemon.stops == 2


def test_stop_in_the_same_read_is_handled_before_earlier_lines(server, daemon):
    raw = Raw(server.path)
    raw.send(b'{"id": 1, "cmd": "long"}\n{"id": 2, "cmd": "stop"}\n')  # one write, one read
    first = raw.line()
    assert first["id"] == 2 and first["result"] == {"stopped": True}
    daemon.release_long.set()
    assert raw.line()["id"] == 1
    assert [name for name, _ in daemon.calls] == ["stop", "long"]
    raw.close()


def test_stop_needs_no_seat(server, daemon):
    with client(server) as holder, client(server) as bystander:
        holder.request("seat", action="acquire")
        assert bystander.request("stop") == {"stopped": True}


def test_handlers_must_include_stop_and_not_replace_builtins(tmp_path):
    with pytest.raises(ValueError, match="'stop'"):
        ControlServer(str(tmp_path / "a.sock"), {"status": lambda a, p: {}})
    with pytest.raises(ValueError, match="built-in"):
        ControlServer(str(tmp_path / "a.sock"), {"stop": lambda a, p: {}, "seat": lambda a, p: {}})


# -- events ----------------------------------------------------------------------------------------
def test_subscription_receives_published_events(server):
    with client(server) as c, c.subscribe(timeout_s=5) as events:
        assert server.publish("demo_request", distance=1.5, slope=0.02) == 1
        server.publish("tick", index=7)
        assert next(events) == {"event": "demo_request", "distance": 1.5, "slope": 0.02}
        assert next(events) == {"event": "tick", "index": 7}
        assert c.request("ping")["uid"] == os.geteuid()  # the request connection is separate


def test_publish_without_subscribers_reaches_nobody(server):
    with client(server) as c:
        c.request("ping")
        assert server.publish("tick", index=1) == 0


def test_publish_rejects_what_json_cannot_carry(server):
    with pytest.raises(TypeError):
        server.publish("tick", value=object())
    with pytest.raises(ValueError):
        server.publish("tick", value=float("nan"))


def test_subscriber_that_stops_reading_is_dropped(tmp_path, daemon):
    with (
        ControlServer(str(tmp_path / "c.sock"), daemon.handlers(), group=OWN_GROUP, max_pending_out_bytes=4096) as srv,
        client(srv) as watcher,
        watcher.subscribe(timeout_s=5) as events,
    ):
        with client(srv) as other:
            other.request("ping")
            assert srv.client_count == 3
            payload = "x" * 4000
            sent = 0
            while srv.publish("bulk", payload=payload) and sent < 100_000:  # until it is gone
                sent += 1
            assert sent < 100_000, "a subscriber that never reads was never dropped"
            assert other.request("ping")["uid"] == os.geteuid()
        drained = sum(1 for _ in events)  # what the kernel had buffered, then EOF
        assert drained < sent


# -- the driver's seat --------------------------------------------------------------------------------
def test_seat_is_exclusive_and_released_on_disconnect(server, daemon):
    watcher = client(server).subscribe(timeout_s=5)
    first, second = client(server).connect(), client(server).connect()
    assert first.request("seat", action="acquire")["mine"] is True
    assert next(watcher)["holder"] is not None
    assert first.request("seat", action="acquire")["mine"] is True  # again: still ours, no event
    with pytest.raises(RequestFailedError) as info:
        second.request("seat", action="acquire")
    assert info.value.code == "seat_taken" and "held by client" in str(info.value)
    assert second.request("seat")["mine"] is False
    assert server.seat_holder is not None and server.seat_holder.uid == os.geteuid()

    first.close()
    released = next(watcher)
    assert released["event"] == "seat" and released["holder"] is None and "disconnected" in released["reason"]
    assert server.seat_holder is None
    assert second.request("seat", action="acquire")["mine"] is True
    assert [holder is None for holder, _ in daemon.seat_changes] == [False, True, False]
    second.close()
    watcher.close()


def test_seat_release_by_request(server):
    with client(server) as a, client(server) as b:
        a.request("seat", action="acquire")
        with pytest.raises(RequestFailedError, match="do not hold"):
            b.request("seat", action="release")
        assert a.request("seat", action="release")["held"] is False
        assert b.request("seat", action="acquire")["mine"] is True
        with pytest.raises(RequestFailedError, match="acquire, release or status"):
            b.request("seat", action="steal")


def test_seat_commands_need_the_seat(server, daemon):
    with client(server) as c:
        with pytest.raises(RequestFailedError) as info:
            c.request("drive", right=100, left=100)
        assert info.value.code == "seat_required"
        c.request("seat", action="acquire")
        assert c.request("drive", right=100, left=100) == {"accepted": {"right": 100, "left": 100}}
    assert [name for name, _ in daemon.calls] == ["drive"]


# -- who may connect -----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "uid, groups, allowed",
    [
        (0, set(), True),  # root
        (990, {990}, True),  # the daemon's own user
        (1000, {1000, 1234}, True),  # a member of the allowed group
        (1000, {1000, 27}, False),  # some other group
        (1000, set(), False),
        (NOBODY, {NOBODY}, False),
    ],
)
def test_access_decision(uid, groups, allowed):
    assert peer_allowed(uid, groups, daemon_uid=990, allowed_gid=1234) is allowed


def test_access_decision_without_a_group_allows_only_root_and_the_daemon():
    assert peer_allowed(0, set(), daemon_uid=990, allowed_gid=None)
    assert peer_allowed(990, set(), daemon_uid=990, allowed_gid=None)
    assert not peer_allowed(1000, {0, 1234}, daemon_uid=990, allowed_gid=None)


def test_groups_from_proc_status():
    text = "Name:\tscoutctl\nUid:\t1000\t1000\t1000\t1000\nGid:\t1000\t1000\t1000\t1000\nGroups:\t4 20 1234 \n"
    assert groups_from_proc_status(text) == frozenset({4, 20, 1234})
    assert groups_from_proc_status("Groups:\t\n") == frozenset()
    assert groups_from_proc_status("Name:\tx\n") is None


def test_real_peer_credentials_and_groups():
    a, b = socket.socketpair()
    with a, b:
        pid, uid, gid = cs.peer_credentials(a)
        assert (pid, uid, gid) == (os.getpid(), os.geteuid(), os.getegid())
        assert cs._groups_from_socket(a) == frozenset(os.getgroups())  # SO_PEERGROUPS answers here
        assert cs.peer_groups(a, pid, gid) == frozenset(os.getgroups()) | {gid}


def test_groups_fall_back_to_proc_when_the_socket_cannot_tell(monkeypatch):
    monkeypatch.setattr(cs, "_groups_from_socket", lambda sock: None)
    monkeypatch.setattr(cs, "_groups_from_proc", lambda pid: frozenset({1234}) if pid == 77 else None)
    assert cs.peer_groups(None, 77, 1000) == frozenset({1234, 1000})
    assert cs.peer_groups(None, 78, 1000) == frozenset({1000})  # neither answers: primary gid only


def test_own_process_groups_from_proc_match_the_kernel():
    assert cs._groups_from_proc(os.getpid()) == frozenset(os.getgroups())


def test_refusal_message_says_what_to_do():
    text = cs.refusal_message(1000, "scout")
    assert "permission denied" in text and "uid 1000" in text and "usermod -aG scout" in text


def test_a_peer_outside_the_rules_is_refused_and_logged(tmp_path, daemon, monkeypatch, caplog):
    # Credentials as an outsider would present them, through the real accept path.
    monkeypatch.setattr(cs, "peer_credentials", lambda sock: (4321, 1000, 1000))
    monkeypatch.setattr(cs, "peer_groups", lambda sock, pid, gid: frozenset({1000}))
    srv = ControlServer(str(tmp_path / "c.sock"), daemon.handlers(), group=OWN_GROUP, daemon_uid=990)
    srv.allowed_gid = 1234
    with srv, caplog.at_level(logging.WARNING, logger="scoutd.control"):
        raw = Raw(srv.path)
        try:
            raw.send(b'{"id": 1, "cmd": "stop"}\n{"id": 2, "cmd": "drive"}\n')
        except (BrokenPipeError, ConnectionResetError):
            pass  # refused and closed before the request went out: the refusal line still waits
        answer = raw.line()
        assert answer["ok"] is False and answer["code"] == "permission_denied" and answer["id"] is None
        assert "uid 1000" in answer["error"]
        assert raw.file.readline() == b""  # disconnected
        raw.close()
        with pytest.raises(ControlPermissionError, match="permission denied"):
            ControlClient(srv.path, timeout_s=5).request("stop")
    assert daemon.calls == [] and srv.refused == 2
    refused = [r.getMessage() for r in caplog.records if "control_refused" in r.getMessage()]
    assert refused and "pid=4321" in refused[0] and "uid=1000" in refused[0]


def _outsider(path: str) -> dict:
    """What an unprivileged user gets from the socket: a drive command, sent as uid 65534."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5)
    try:
        s.connect(path)
    except PermissionError:
        return {"connect": "EACCES"}
    try:
        s.sendall(b'{"id": 1, "cmd": "drive", "args": {"right": 300, "left": 300}}\n')
    except (BrokenPipeError, ConnectionResetError):
        pass  # refused and closed before the request went out; the refusal line is still there
    data = b""
    try:
        while chunk := s.recv(4096):
            data += chunk
    except ConnectionResetError:
        # The daemon closed while our request was still unread: the kernel resets the socket
        # after the lines already queued, which have been read. The real client does the same.
        pass
    return {"connect": "ok", "lines": [json.loads(line) for line in data.splitlines()]}


@pytest.fixture
def shared_dir():
    # pytest's tmp_path sits under a 0700 directory nobody cannot traverse.
    directory = tempfile.mkdtemp(prefix="scoutd-control-", dir="/tmp")
    os.chmod(directory, 0o755)
    yield directory
    for name in os.listdir(directory):
        os.unlink(os.path.join(directory, name))
    os.rmdir(directory)


def test_real_outsider_is_refused_by_mode_and_by_credentials(shared_dir, daemon, caplog):
    if os.geteuid() != 0:
        pytest.skip("switching to another uid needs root (CI runs as root)")
    path = os.path.join(shared_dir, "control.sock")
    with (
        ControlServer(path, daemon.handlers(), group=OWN_GROUP) as srv,
        caplog.at_level(logging.WARNING, logger="scoutd.control"),
    ):
        assert run_as_nobody(lambda: _outsider(path)) == {"connect": "EACCES"}  # 0660: the file mode stops it first
        os.chmod(path, 0o666)  # as if someone loosened it by hand: the credential check must hold
        result = run_as_nobody(lambda: _outsider(path))
        assert result["connect"] == "ok"
        [line] = result["lines"]
        assert line["ok"] is False and line["code"] == "permission_denied" and f"uid {NOBODY}" in line["error"]
        assert srv.refused == 1
    assert daemon.calls == []
    refused = [r.getMessage() for r in caplog.records if "control_refused" in r.getMessage()]
    assert len(refused) == 1 and f"uid={NOBODY}" in refused[0] and "pid=" in refused[0]


# -- the socket file ----------------------------------------------------------------------------------
def test_socket_is_born_0660(tmp_path, daemon, monkeypatch):
    seen = []
    real_chmod = os.chmod

    def spy_chmod(path, mode, *a, **kw):
        seen.append(stat.S_IMODE(os.stat(path).st_mode))
        return real_chmod(path, mode, *a, **kw)

    monkeypatch.setattr(cs.os, "chmod", spy_chmod)
    umask_before = os.umask(0o022)
    try:
        srv = ControlServer(str(tmp_path / "c.sock"), daemon.handlers(), group=OWN_GROUP).start()
        assert os.umask(0o022) == 0o022  # restored after bind
    finally:
        os.umask(umask_before)
    try:
        assert seen == [0o660]  # before chmod ran, straight out of bind()
        st = os.stat(srv.path)
        assert stat.S_ISSOCK(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o660
        assert st.st_gid == grp.getgrnam(OWN_GROUP).gr_gid
    finally:
        srv.close()


def test_stricter_mode_is_applied(tmp_path, daemon):
    with ControlServer(str(tmp_path / "c.sock"), daemon.handlers(), group=OWN_GROUP, mode=0o600) as srv:
        assert stat.S_IMODE(os.stat(srv.path).st_mode) == 0o600


def test_missing_group_leaves_only_root_and_the_daemon(tmp_path, daemon, caplog):
    with caplog.at_level(logging.WARNING, logger="scoutd.control"):
        srv = ControlServer(str(tmp_path / "c.sock"), daemon.handlers(), group="no-such-group-scoutd")
    assert srv.allowed_gid is None
    assert any("control_group_missing" in r.getMessage() for r in caplog.records)


def test_world_open_mode_and_abstract_paths_are_refused(tmp_path, daemon):
    with pytest.raises(ControlSocketError, match="every user"):
        ControlServer(str(tmp_path / "c.sock"), daemon.handlers(), mode=0o666)
    with pytest.raises(ControlSocketError, match="abstract"):
        ControlServer("@scoutd", daemon.handlers())
    with pytest.raises(ControlSocketError, match="absolute"):
        ControlServer("control.sock", daemon.handlers())


def test_world_writable_directory_is_refused(tmp_path, daemon):
    open_dir = tmp_path / "open"
    open_dir.mkdir()
    open_dir.chmod(0o777)
    with pytest.raises(ControlSocketError, match="writable by every user"):
        ControlServer(str(open_dir / "c.sock"), daemon.handlers()).start()
    with pytest.raises(ControlSocketError, match="does not exist"):
        ControlServer(str(tmp_path / "missing" / "c.sock"), daemon.handlers()).start()


def test_close_removes_the_socket_file(tmp_path, daemon):
    srv = ControlServer(str(tmp_path / "c.sock"), daemon.handlers(), group=OWN_GROUP).start()
    c = client(srv).connect()
    srv.close()
    srv.close()  # idempotent
    assert not os.path.exists(srv.path)
    with pytest.raises(DaemonNotRunningError):
        ControlClient(srv.path).request("ping")
    c.close()


def test_stale_socket_file_is_replaced(tmp_path, daemon):
    path = str(tmp_path / "c.sock")
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(path)
    dead.close()  # the file stays, nobody listens: what a killed daemon leaves behind
    assert stat.S_ISSOCK(os.lstat(path).st_mode)
    with ControlServer(path, daemon.handlers(), group=OWN_GROUP) as srv:
        assert client(srv).request("ping")["uid"] == os.geteuid()


def test_live_server_is_detected_and_left_alone(server, daemon):
    with pytest.raises(ControlSocketError, match="already listening"):
        ControlServer(server.path, daemon.handlers(), group=OWN_GROUP).start()
    assert os.path.exists(server.path)
    assert client(server).request("ping")["uid"] == os.geteuid()


def test_a_file_that_is_not_a_socket_is_never_replaced(tmp_path, daemon):
    path = tmp_path / "c.sock"
    path.write_text("precious")
    with pytest.raises(ControlSocketError, match="not a socket"):
        ControlServer(str(path), daemon.handlers()).start()
    assert path.read_text() == "precious"


def test_close_leaves_a_successors_socket(tmp_path, daemon):
    path = str(tmp_path / "c.sock")
    old = ControlServer(path, daemon.handlers(), group=OWN_GROUP).start()
    os.unlink(path)  # someone removed it by hand and a new daemon took the path
    with ControlServer(path, daemon.handlers(), group=OWN_GROUP) as new:
        old.close()
        assert client(new).request("ping")["uid"] == os.geteuid()


# -- the client's errors -----------------------------------------------------------------------------
def test_no_daemon_message(tmp_path):
    path = str(tmp_path / "control.sock")
    with pytest.raises(DaemonNotRunningError) as info:
        ControlClient(path).request("status")
    assert str(info.value) == (
        f"no scoutd on {path}; start it with systemctl start scoutd, or run scoutctl without a daemon"
    )


def test_client_times_out_instead_of_hanging(server, daemon):
    from scoutd.service.control_client import ControlTimeoutError

    with client(server, timeout_s=0.2) as c:
        with pytest.raises(ControlTimeoutError, match="did not answer 'long'"):
            c.request("long")
        daemon.release_long.set()
        assert c.request("echo", after="timeout") == {"after": "timeout"}  # the late answer is skipped


def test_default_path():
    assert cs.DEFAULT_SOCKET_PATH == "/run/scoutd/control.sock"
    assert ControlClient().path == "/run/scoutd/control.sock"


# -- log lines (the refusal log above uses them) ----------------------------------------------------
def test_quote_and_kv():
    assert quote("link_down") == "link_down"
    assert quote("two words") == '"two words"'
    assert quote("") == '""'
    assert quote('say "hi"\nnext') == '"say \\"hi\\"\\nnext"'
    assert (
        kv(event="control_refused", pid=12, uid=1000, reason="not in group")
        == 'event=control_refused pid=12 uid=1000 reason="not in group"'
    )


def _record(msg, *args, level=logging.WARNING, **extra):
    record = logging.LogRecord("scoutd.loop", level, __file__, 1, msg, args, None)
    record.__dict__.update(extra)
    return record


def test_formatter_keeps_field_messages_and_quotes_others():
    fmt = KeyValueFormatter(journal=True)
    assert (
        fmt.format(_record("event=link_down error=%r", "pty closed"))
        == "<4>level=warning logger=scoutd.loop event=link_down error='pty closed'"
    )
    assert (
        fmt.format(_record("robot stopped by operator", level=logging.INFO))
        == '<6>level=info logger=scoutd.loop msg="robot stopped by operator"'
    )
    assert (
        fmt.format(_record("event=x", fields={"uid": 1000, "why": "two words"}))
        == '<4>level=warning logger=scoutd.loop event=x uid=1000 why="two words"'
    )


def test_formatter_outside_journald_has_a_timestamp_and_one_line_tracebacks():
    fmt = KeyValueFormatter(journal=False)
    try:
        raise ValueError("bad\nthing")
    except ValueError:
        record = logging.LogRecord("scoutd", logging.ERROR, __file__, 1, "event=crash", (), sys.exc_info())
    line = fmt.format(record)
    assert line.startswith("ts=") and " level=error " in line and 'event=crash exc="Traceback' in line
    assert "\n" not in line


def test_journal_detection(tmp_path):
    path = tmp_path / "stream"
    with open(path, "w") as stream:
        st = os.fstat(stream.fileno())
        assert stream_is_journal(stream, {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"})
        assert not stream_is_journal(stream, {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino + 1}"})
        assert not stream_is_journal(stream, {})
        assert not stream_is_journal(stream, {"JOURNAL_STREAM": "garbage"})
    assert stream_is_journal(io.StringIO(), {"JOURNAL_STREAM": "1:2"})


def test_setup_logging_is_idempotent_and_uses_journal_form():
    root = logging.getLogger()
    before = list(root.handlers), root.level
    stream = io.StringIO()
    try:
        setup_logging("warning", stream=stream, environ={"JOURNAL_STREAM": "8:9"})
        handler = setup_logging("info", stream=stream, environ={"JOURNAL_STREAM": "8:9"})
        assert sum(getattr(h, "_scoutd_logfmt", False) for h in root.handlers) == 1
        logging.getLogger("scoutd.test").info("event=hello who=%s", "me")
        assert stream.getvalue() == "<6>level=info logger=scoutd.test event=hello who=me\n"
        with pytest.raises(ValueError, match="unknown log level"):
            setup_logging("chatty", stream=stream)
    finally:
        root.removeHandler(handler)
        root.handlers[:] = before[0]
        root.setLevel(before[1])


def test_stop_handler_may_close_the_server(tmp_path):
    holder = {}

    def stop(args, peer):
        holder["server"].close()  # a daemon shutting down from its stop command
        return {"stopped": True}

    srv = ControlServer(str(tmp_path / "c.sock"), {"stop": stop}, group=OWN_GROUP).start()
    holder["server"] = srv
    raw = Raw(srv.path)
    raw.send(b'{"id": 1, "cmd": "stop"}\n')
    assert raw.line() == {"id": 1, "ok": True, "result": {"stopped": True}}  # answered, then closed
    assert raw.file.readline() == b""
    raw.close()
    srv._thread.join(5)
    assert not srv.running and srv.failure is None
    assert not os.path.exists(srv.path)
