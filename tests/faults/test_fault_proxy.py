"""The fault proxy on its own: transparent when idle, and each fault does what it says.

Most tests put a scripted robot end (a bare pty whose master the test writes) behind the proxy,
so the damage to a known byte string can be checked byte by byte. Every wait is bounded and
waits for a counter or for bytes, so a broken proxy fails a test instead of hanging it.
"""

from __future__ import annotations

import os
import select
import time
import tty
from pathlib import Path

import pytest

from firmware_proto.framing import START
from scoutd.robot import open_robot
from sim_backend.fault_proxy import (
    HOST_TO_ROBOT,
    ROBOT_TO_HOST,
    DirectionCounters,
    FaultProxy,
    FaultProxyError,
    FaultRates,
)
from sim_backend.pty_server import EmulatorThread

#: Long enough for a thread to be scheduled on a loaded machine; only ever an upper bound.
WAIT_S = 3.0
PAYLOAD = bytes(range(256)) * 2


class FakeRobotEnd:
    """A raw pty standing in for the emulator: the proxy opens ``path``, the test writes and
    reads ``master``."""

    def __init__(self) -> None:
        self.master, self._slave = os.openpty()
        for fd in (self.master, self._slave):
            tty.setraw(fd)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)

    def close(self) -> None:
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass


def open_host(path: Path) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    return fd


def read_n(fd: int, n: int, wait_s: float = WAIT_S) -> bytes:
    """Up to ``n`` bytes, waiting at most ``wait_s`` for them."""
    out = bytearray()
    deadline = time.monotonic() + wait_s
    while len(out) < n:
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            break
        try:
            out += os.read(fd, n - len(out))
        except BlockingIOError:
            continue
    return bytes(out)


def read_ready(fd: int) -> bytes:
    try:
        return os.read(fd, 65536)
    except BlockingIOError:
        return b""


def wait_for(predicate, wait_s: float = WAIT_S) -> bool:
    deadline = time.monotonic() + wait_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def balanced(c: DirectionCounters) -> bool:
    """Every byte that came in or was made up is delivered, held, dropped or lost."""
    made = c.bytes_received + c.noise_bytes + 3 * c.fake_headers + c.injected
    return c.bytes_delivered + c.held + c.lost + c.dropped == made


def settled(proxy, direction: str) -> DirectionCounters:
    """The counters once nothing is waiting (they are updated just after each write)."""
    assert wait_for(lambda: proxy.counters(direction).held == 0)
    return proxy.counters(direction)


@pytest.fixture
def robot_end():
    end = FakeRobotEnd()
    yield end
    end.close()


@pytest.fixture
def proxy(robot_end, tmp_path):
    with FaultProxy(robot_end.path, tmp_path / "scout", seed=7) as p:
        yield p


@pytest.fixture
def host(proxy):
    fd = open_host(proxy.link_path)
    yield fd
    os.close(fd)


def send_from_robot(robot_end, proxy, data: bytes) -> None:
    before = proxy.counters(ROBOT_TO_HOST).bytes_received
    os.write(robot_end.master, data)
    assert wait_for(lambda: proxy.counters(ROBOT_TO_HOST).bytes_received >= before + len(data))


# ---------------------------------------------------------------------- transparent


def test_without_faults_the_real_driver_talks_to_the_emulator_through_it(tmp_path):
    with EmulatorThread(seed=1) as emu, FaultProxy(emu.link_path, tmp_path / "scout", seed=1) as proxy:
        robot = open_robot(str(proxy.link_path))
        try:
            assert robot.driver.read_state().bumper == 0
            for speed in (0, 50, 0):
                robot.driver.drive_wheels(speed, speed)
            robot.driver.read_state()
            counters = robot.driver.counters
        finally:
            robot.close()
        to_robot, to_host = settled(proxy, HOST_TO_ROBOT), settled(proxy, ROBOT_TO_HOST)
    assert counters.frames == counters.transactions == 6  # CONF_TM, GS, 3 VM, GS
    assert counters.bad_frames == counters.timeouts == 0
    assert to_robot.bytes_delivered == to_robot.bytes_received == counters.bytes_out
    assert to_host.bytes_delivered == to_host.bytes_received == counters.bytes_in
    for c in (to_robot, to_host):
        assert c.noise_bytes == c.fake_headers == c.corrupted == c.bits_flipped == c.dropped == c.lost == 0
    assert emu.controller.counters.frames == 6 and emu.controller.counters.bad_frames == 0


def test_bytes_pass_unchanged_both_ways(robot_end, proxy, host):
    os.write(host, PAYLOAD)
    assert read_n(robot_end.master, len(PAYLOAD)) == PAYLOAD
    os.write(robot_end.master, PAYLOAD[::-1])
    assert read_n(host, len(PAYLOAD)) == PAYLOAD[::-1]
    assert settled(proxy, HOST_TO_ROBOT).bytes_delivered == len(PAYLOAD)
    assert settled(proxy, ROBOT_TO_HOST).bytes_delivered == len(PAYLOAD)


def test_host_can_close_and_reopen_the_link(robot_end, proxy):
    for _ in range(3):
        fd = open_host(proxy.link_path)
        os.write(robot_end.master, b"hello")
        assert read_n(fd, 5) == b"hello"
        os.close(fd)


# ---------------------------------------------------------------------- each fault


@pytest.mark.parametrize(
    "fault, check",
    [
        (
            "corrupt_rate",
            lambda sent, got: len(got) == len(sent) and all(a != b for a, b in zip(sent, got, strict=True)),
        ),
        (
            "bit_flip_rate",
            lambda sent, got: (
                len(got) == len(sent) and all(bin(a ^ b).count("1") == 1 for a, b in zip(sent, got, strict=True))
            ),
        ),
        ("noise_rate", lambda sent, got: len(got) == 2 * len(sent) and got[1::2] == sent),
        (
            "fake_header_rate",
            lambda sent, got: len(got) == 4 * len(sent) and got[3::4] == sent and set(got[0::4]) == {START},
        ),
    ],
)
def test_each_fault_at_certainty_damages_every_byte(robot_end, proxy, host, fault, check):
    proxy.plan.set(ROBOT_TO_HOST, **{fault: 1.0})
    send_from_robot(robot_end, proxy, PAYLOAD)
    expansion = {"noise_rate": 2, "fake_header_rate": 4}.get(fault, 1)
    got = read_n(host, expansion * len(PAYLOAD))
    assert check(PAYLOAD, got)
    c = settled(proxy, ROBOT_TO_HOST)
    counter = {
        "corrupt_rate": c.corrupted,
        "bit_flip_rate": c.bits_flipped,
        "noise_rate": c.noise_bytes,
        "fake_header_rate": c.fake_headers,
    }[fault]
    assert counter == len(PAYLOAD)
    assert c.bytes_delivered == len(got) and balanced(c)


def test_drop_at_certainty_delivers_nothing_and_counts_every_byte(robot_end, proxy, host):
    proxy.plan.set(ROBOT_TO_HOST, drop_rate=1.0)
    send_from_robot(robot_end, proxy, PAYLOAD)
    assert read_ready(host) == b""
    c = proxy.counters(ROBOT_TO_HOST)
    assert c.dropped == len(PAYLOAD) and c.bytes_delivered == 0 and balanced(c)


def test_corruption_counter_matches_the_bytes_that_changed(robot_end, proxy, host):
    proxy.plan.set(ROBOT_TO_HOST, corrupt_rate=0.1)
    data = PAYLOAD * 4
    send_from_robot(robot_end, proxy, data)
    got = read_n(host, len(data))
    assert len(got) == len(data)
    changed = sum(a != b for a, b in zip(data, got, strict=True))
    assert 0 < changed == settled(proxy, ROBOT_TO_HOST).corrupted < len(data)


def test_faults_apply_only_to_their_direction(robot_end, proxy, host):
    proxy.plan.set(ROBOT_TO_HOST, corrupt_rate=1.0, noise_rate=1.0)
    os.write(host, PAYLOAD)
    assert read_n(robot_end.master, len(PAYLOAD)) == PAYLOAD
    assert proxy.plan.rates(HOST_TO_ROBOT) == FaultRates()


def _damage_with_seed(seed: int, tmp_path: Path) -> bytes:
    end = FakeRobotEnd()
    try:
        with FaultProxy(end.path, tmp_path / f"scout-{seed}-{time.monotonic_ns()}", seed=seed) as proxy:
            fd = open_host(proxy.link_path)
            proxy.plan.set(
                ROBOT_TO_HOST,
                noise_rate=0.05,
                corrupt_rate=0.05,
                bit_flip_rate=0.05,
                drop_rate=0.05,
                fake_header_rate=0.05,
            )
            send_from_robot(end, proxy, PAYLOAD * 2)
            assert wait_for(lambda: proxy.counters(ROBOT_TO_HOST).held == 0)
            got = read_n(fd, proxy.counters(ROBOT_TO_HOST).bytes_delivered)
            assert balanced(proxy.counters(ROBOT_TO_HOST))
            os.close(fd)
            return got
    finally:
        end.close()


def test_the_same_seed_does_the_same_damage(tmp_path):
    first, again, other = (_damage_with_seed(s, tmp_path) for s in (3, 3, 4))
    assert first == again
    assert first != other


# ---------------------------------------------------------------------- stall, unplug, inject


def test_a_stall_holds_bytes_with_the_port_open_and_resume_delivers_them_in_order(robot_end, proxy, host):
    proxy.stall(ROBOT_TO_HOST)
    send_from_robot(robot_end, proxy, PAYLOAD)
    os.write(host, b"still going")  # the other direction keeps flowing
    assert read_n(robot_end.master, 11) == b"still going"
    assert read_ready(host) == b""
    assert proxy.counters(ROBOT_TO_HOST).held == len(PAYLOAD)
    proxy.resume()
    assert read_n(host, len(PAYLOAD)) == PAYLOAD
    assert settled(proxy, ROBOT_TO_HOST).bytes_delivered == len(PAYLOAD)


def test_resume_with_discard_drops_what_was_held(robot_end, proxy, host):
    proxy.stall()
    send_from_robot(robot_end, proxy, PAYLOAD)
    proxy.resume(discard=True)
    os.write(robot_end.master, b"fresh")
    assert read_n(host, 5) == b"fresh"
    c = settled(proxy, ROBOT_TO_HOST)
    assert c.dropped == len(PAYLOAD) and balanced(c)


def test_unplug_removes_the_link_and_hangs_up_the_host_then_replug_serves_again(robot_end, proxy, host):
    proxy.unplug()
    assert not os.path.lexists(proxy.link_path) and not proxy.plugged_in
    with pytest.raises(OSError):
        os.write(host, b"x")
        read_n(host, 1)
        os.read(host, 1)  # a hung-up pty reads as EIO (or end of file, caught above)
    send_from_robot(robot_end, proxy, b"into the void")
    assert proxy.counters(ROBOT_TO_HOST).lost == len(b"into the void")
    proxy.replug()
    fd = open_host(proxy.link_path)
    try:
        os.write(robot_end.master, b"back")
        assert read_n(fd, 4) == b"back"
    finally:
        os.close(fd)
    assert proxy.unplugs == 1


def test_inject_puts_bytes_on_the_line_untouched_by_the_rates(robot_end, proxy, host):
    proxy.plan.set(ROBOT_TO_HOST, corrupt_rate=1.0)
    proxy.inject(ROBOT_TO_HOST, b"\x01\xff\xff")
    assert read_n(host, 3) == b"\x01\xff\xff"
    c = settled(proxy, ROBOT_TO_HOST)
    assert c.injected == 3 and c.corrupted == 0 and balanced(c)


def test_inject_ahead_of_next_goes_out_just_before_the_sources_next_bytes(robot_end, proxy, host):
    proxy.inject(ROBOT_TO_HOST, b"garbage", ahead_of_next=True)
    proxy.inject(HOST_TO_ROBOT, b"x")  # requests are carried out in order: once this one is...
    assert read_n(robot_end.master, 1) == b"x"
    assert read_ready(host) == b""  # ...the first was too, and it is still waiting
    os.write(robot_end.master, b"reply")
    assert read_n(host, 12) == b"garbagereply"
    c = settled(proxy, ROBOT_TO_HOST)
    assert c.injected == 7 and c.bytes_received == 5 and balanced(c)


def test_the_proxy_finds_the_emulator_again_after_the_emulator_unplugs(tmp_path):
    with EmulatorThread(seed=2) as emu, FaultProxy(emu.link_path, tmp_path / "scout", seed=1) as proxy:
        robot = open_robot(str(proxy.link_path), reply_timeout_s=0.5)
        try:
            emu.close_link()
            assert wait_for(lambda: not proxy.robot_end_connected)
            emu.restore_link()
            assert wait_for(lambda: proxy.robot_end_connected)
            # The host's side never went away: the same driver carries on without reconnecting.
            assert robot.driver.read_state() is not None
            assert robot.driver.counters.reconnects == 0
        finally:
            robot.close()
        assert proxy.upstream_losses == 1


# ---------------------------------------------------------------------- errors


def test_an_error_in_the_thread_is_kept_and_raised_by_close_once(robot_end, tmp_path):
    proxy = FaultProxy(robot_end.path, tmp_path / "scout", seed=1)

    def broken_tap(direction, received, delivered):
        raise RuntimeError("tap on fire")

    proxy.add_tap(broken_tap)
    os.write(robot_end.master, b"x")
    assert wait_for(lambda: proxy.error is not None)
    with pytest.raises(FaultProxyError, match="unplug|failed"):
        proxy.unplug()
    with pytest.raises(FaultProxyError, match="tap on fire"):
        proxy.close()
    proxy.close()  # idempotent
    assert not os.path.lexists(tmp_path / "scout")


def test_a_missing_robot_end_is_one_clear_error(tmp_path):
    with pytest.raises(FaultProxyError, match="start the emulator first"):
        FaultProxy(tmp_path / "nothing-here", tmp_path / "scout", seed=1)
    assert not os.path.lexists(tmp_path / "scout")


def test_a_link_path_that_is_a_real_file_is_refused(robot_end, tmp_path):
    (tmp_path / "scout").write_text("not a link")
    with pytest.raises(FaultProxyError, match="not a symlink"):
        FaultProxy(robot_end.path, tmp_path / "scout", seed=1)


@pytest.mark.parametrize(
    "rates, message",
    [
        ({"corrupt_rate": 1.5}, "corrupt_rate must be a probability"),
        ({"drop_rate": float("nan")}, "drop_rate must be a probability"),
        ({"noise_rate": -0.1}, "noise_rate must be a probability"),
        ({"garble_rate": 0.1}, "unknown fault rate garble_rate"),
    ],
)
def test_bad_rates_are_refused_by_name(proxy, rates, message):
    with pytest.raises(ValueError, match=message):
        proxy.plan.set(ROBOT_TO_HOST, **rates)
    assert proxy.plan.rates(ROBOT_TO_HOST) == FaultRates()


def test_bad_direction_and_baud_are_refused(robot_end, proxy, tmp_path):
    with pytest.raises(ValueError, match="direction must be"):
        proxy.plan.set("sideways", noise_rate=0.1)
    with pytest.raises(ValueError, match="not a Scout rate"):
        FaultProxy(robot_end.path, tmp_path / "other", seed=1, baud=115200)
