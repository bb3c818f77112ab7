"""sd_notify datagrams against a real AF_UNIX datagram socket, and the watchdog decisions."""

from __future__ import annotations

import os
import socket
import uuid
from types import SimpleNamespace

import pytest

from scoutd.service.notify import Notifier, WatchdogPinger, healthy_while_ticking


@pytest.fixture
def notify_socket(tmp_path):
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    path = tmp_path / "notify"
    sock.bind(str(path))
    sock.settimeout(5)
    yield str(path), sock
    sock.close()


@pytest.fixture
def abstract_notify_socket():
    name = f"scoutd-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind("\0" + name)
    sock.settimeout(5)
    yield "@" + name, sock
    sock.close()


def _recv(sock) -> bytes:
    return sock.recv(4096)


def test_ready_status_stopping_watchdog_datagrams(notify_socket):
    path, sock = notify_socket
    n = Notifier.from_environment({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready() is True
    assert _recv(sock) == b"READY=1"
    assert n.ready("driving at 10 Hz") is True
    assert _recv(sock) == b"READY=1\nSTATUS=driving at 10 Hz"
    assert n.status("waiting for the robot on /dev/scout") is True
    assert _recv(sock) == b"STATUS=waiting for the robot on /dev/scout"
    assert n.stopping() is True
    assert _recv(sock) == b"STOPPING=1"
    assert n.watchdog() is True
    assert _recv(sock) == b"WATCHDOG=1"
    assert n.extend_timeout(2.5) is True
    assert _recv(sock) == b"EXTEND_TIMEOUT_USEC=2500000"
    assert n.sent == 6 and n.send_errors == 0
    n.close()


def test_reloading_carries_monotonic_time(notify_socket):
    path, sock = notify_socket
    n = Notifier.from_environment({"NOTIFY_SOCKET": path})
    assert n.reloading()
    first, second = _recv(sock).split(b"\n")
    assert first == b"RELOADING=1"
    key, value = second.split(b"=")
    assert key == b"MONOTONIC_USEC" and int(value) > 0


def test_status_newlines_cannot_inject_assignments(notify_socket):
    path, sock = notify_socket
    n = Notifier.from_environment({"NOTIFY_SOCKET": path})
    n.status("link down\nREADY=1")
    assert _recv(sock) == b"STATUS=link down READY=1"


def test_abstract_socket_address(abstract_notify_socket):
    name, sock = abstract_notify_socket
    n = Notifier.from_environment({"NOTIFY_SOCKET": name})
    assert n.address == "\0" + name[1:]
    assert n.ready("up")
    assert _recv(sock) == b"READY=1\nSTATUS=up"


def test_without_socket_every_call_is_a_noop():
    n = Notifier.from_environment({})
    assert not n.enabled
    assert [n.ready(), n.status("x"), n.stopping(), n.watchdog(), n.reloading()] == [False] * 5
    assert n.watchdog_interval_s() is None
    assert n.sent == 0 and n.send_errors == 0


def test_unsupported_address_disables_notifications():
    n = Notifier.from_environment({"NOTIFY_SOCKET": "vsock:2:1234"})
    assert not n.enabled and n.ready() is False


def test_send_error_is_counted_not_raised(tmp_path, caplog):
    n = Notifier.from_environment({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens")})
    with caplog.at_level("WARNING", logger="scoutd.notify"):
        assert n.ready() is False
        assert n.watchdog() is False
        assert n.status("x") is False
    assert n.send_errors == 3
    assert len([r for r in caplog.records if "notify_failed" in r.getMessage()]) == 1


@pytest.mark.parametrize(
    "environ, expected",
    [
        ({"WATCHDOG_USEC": "2000000"}, 2.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "4242"}, 2.0),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "4243"}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "soon"}, None),
        ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "me"}, None),
        ({}, None),
    ],
)
def test_watchdog_interval_honours_pid(environ, expected):
    n = Notifier.from_environment({"NOTIFY_SOCKET": "/run/systemd/notify", **environ}, pid=4242)
    assert n.watchdog_interval_s() == expected


def test_watchdog_pid_defaults_to_this_process():
    env = {"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid())}
    assert Notifier.from_environment(env).watchdog_interval_s() == 1.0


# -- the pinger ----------------------------------------------------------------------------------
class RecordingNotifier(Notifier):
    def __init__(self, interval_s):
        super().__init__("/fake", watchdog_interval_s=interval_s)
        self.pinged_at = []

    def send(self, *lines):
        self.pinged_at.append(lines)
        return True


def test_should_ping_at_half_interval_only_when_healthy():
    p = WatchdogPinger(RecordingNotifier(2.0), healthy=lambda: True)
    assert p.should_ping(10.0, None, True)
    assert not p.should_ping(10.9, 10.0, True)
    assert p.should_ping(11.0, 10.0, True)
    assert not p.should_ping(11.0, 10.0, False)
    assert not p.should_ping(100.0, None, False)


def test_check_pings_on_schedule_and_withholds_while_unhealthy():
    notifier = RecordingNotifier(2.0)
    state = {"healthy": True}
    p = WatchdogPinger(notifier, healthy=lambda: state["healthy"])
    assert [p.check(t) for t in (0.0, 0.5, 1.0, 1.5, 2.0)] == [True, False, True, False, True]
    state["healthy"] = False
    assert [p.check(t) for t in (3.0, 4.0, 5.0)] == [False, False, False]
    assert p.withheld == 3
    state["healthy"] = True
    assert p.check(5.5) is True
    assert notifier.pinged_at == [("WATCHDOG=1",)] * 4


def test_health_check_exception_counts_as_unhealthy(caplog):
    def broken():
        raise RuntimeError("loop object gone")

    p = WatchdogPinger(RecordingNotifier(2.0), healthy=broken)
    with caplog.at_level("ERROR", logger="scoutd.notify"):
        assert p.check(0.0) is False
        assert p.check(1.0) is False
    assert p.notifier.pinged_at == []
    assert sum("watchdog_health_check_failed" in r.getMessage() for r in caplog.records) == 1


def test_no_watchdog_means_inactive_and_no_thread():
    p = WatchdogPinger(Notifier(None, watchdog_interval_s=None), healthy=lambda: True)
    assert not p.active
    assert p.check(0.0) is False
    assert p.start() is False


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def now(self):
        return self.t


def test_frozen_loop_stops_the_pings_unplugged_robot_does_not():
    clock = FakeClock()
    loop = SimpleNamespace(clock=clock, stats=SimpleNamespace(last_tick_s=None), stopping=False)
    notifier = RecordingNotifier(2.0)
    p = WatchdogPinger(notifier, healthy_while_ticking(loop, max_tick_age_s=0.5), clock=clock.now)
    assert p.check() is False  # never ticked: nothing to vouch for yet
    for _ in range(16):  # ticking at 8 Hz (exact binary steps); link state is not consulted
        clock.t += 0.125
        loop.stats.last_tick_s = clock.t
        p.check()
    assert p.pings == 2 and p.last_ping_s == 101.125
    for _ in range(40):  # the loop is stuck inside a tick: last_tick_s stays at 102.0
        clock.t += 0.125
        p.check()
    # one more ping fell due while the last tick was still fresh (102.125), none after it
    assert p.pings == 3 and p.last_ping_s == 102.125
    assert p.withheld == 1 + 36  # the check before the first tick, and every stale one
    loop.stats.last_tick_s = clock.t
    loop.stopping = True
    clock.t += 5
    assert p.check() is False


def test_healthy_while_ticking_rejects_nonpositive_age():
    with pytest.raises(ValueError, match="max_tick_age_s"):
        healthy_while_ticking(SimpleNamespace(), 0)


def test_thread_sends_real_pings_and_stops(notify_socket):
    path, sock = notify_socket
    notifier = Notifier(path, watchdog_interval_s=0.2)
    p = WatchdogPinger(notifier, healthy=lambda: True)
    assert p.start() is True
    assert _recv(sock) == b"WATCHDOG=1"
    assert _recv(sock) == b"WATCHDOG=1"
    p.stop()
    sent = notifier.sent
    p.stop()  # idempotent
    assert notifier.sent == sent
    notifier.close()
