"""The ``scoutsim://`` pyserial URL: opening, line timing in virtual time, test hooks, unplug."""

from __future__ import annotations

import pytest
import serial

import sim_backend
from firmware_proto.framing import FrameFinder
from firmware_proto.messages import CONF_TM, GS, PR, VM, WS, MessageType, StateReply, decode_reply
from sim_backend.clock import VirtualClock

URL = "scoutsim://?world=straight-wall&seed=1&virtual=1"
BYTE_S = 10 / 38400


@pytest.fixture(autouse=True)
def _handler():
    sim_backend.register_url_handler()


def open_port(url: str = URL, **kwargs) -> serial.SerialBase:
    kwargs.setdefault("timeout", 1)
    return serial.serial_for_url(url, baudrate=38400, **kwargs)


def one_reply(data: bytes):
    found = FrameFinder().feed(data)
    assert len(found) == 1, found
    return decode_reply(found[0])


def test_register_url_handler_is_idempotent():
    sim_backend.register_url_handler()
    sim_backend.register_url_handler()
    assert serial.protocol_handler_packages.count("sim_backend") == 1


def test_gs_over_the_url_returns_one_state_reply_after_the_wire_time():
    port = open_port()
    assert isinstance(port.clock, VirtualClock)
    port.write(GS().to_bytes())
    reply = one_reply(port.read(48))
    assert isinstance(reply, StateReply) and reply.reply_type == MessageType.GS
    # 6 request bytes and 48 reply bytes at 10 bits each: the line time and nothing else.
    assert port.clock.now() == pytest.approx(54 * BYTE_S)
    assert port.in_waiting == 0


def test_same_url_same_seed_gives_identical_bytes():
    def session() -> bytes:
        port = open_port()
        out = b""
        for message in (GS(), VM(200, 150), GS()):
            port.write(message.to_bytes())
            out += port.read(48)
        port.advance(2.0)
        port.write(GS().to_bytes())
        return out + port.read(48)

    first, second = session(), session()
    assert first == second and len(first) == 4 * 48


def test_read_with_nothing_on_the_way_costs_the_timeout_in_virtual_time_only():
    port = open_port(timeout=0.5)
    assert port.read(10) == b""
    assert port.clock.now() == pytest.approx(0.5)
    port.timeout = 0
    assert port.read(10) == b""
    assert port.clock.now() == pytest.approx(0.5)


def test_bytes_arrive_one_byte_time_apart():
    port = open_port(timeout=0)
    port.write(GS().to_bytes())
    assert port.in_waiting == 0  # the reply is still on the line
    port.advance(10 * BYTE_S)
    assert port.in_waiting == 10
    assert len(port.read(100)) == 10


def test_pacing_off_delivers_the_reply_at_once():
    port = open_port(URL + "&pacing=0", timeout=0)
    port.write(GS().to_bytes())
    assert port.in_waiting == 48
    assert port.clock.now() == 0.0


def test_ws_reply_arrives_when_the_move_ends():
    port = open_port(timeout=10)
    port.write(PR(200, 200).to_bytes())
    port.read(48)
    port.write(WS(True, True, False, 10).to_bytes())
    reply = one_reply(port.read(48))
    assert reply.reply_type == MessageType.WS and not reply.state.status.wheels_moving
    assert 1.0 < port.clock.now() < 5.0  # the move's time, not the 10 s timeout


def test_watchdog_option_and_true_pose_hook():
    port = open_port(URL + "&watchdog=1")
    start = port.true_pose
    port.write(VM(200, 200).to_bytes())
    port.read(48)
    port.advance(5.0)
    moved = port.true_pose.x - start.x
    assert 0.3 < moved < 0.7  # about 1 s of driving, then braked by the power-on watchdog
    assert port.controller.counters.watchdog_expiries == 1


def test_estop_through_the_robot_hook():
    port = open_port()
    port.robot.press_estop()
    port.write(GS().to_bytes())
    assert one_reply(port.read(48)).state.emergency_stop


def test_unplug_makes_io_raise_until_replug():
    port = open_port()
    port.write(VM(100, 100).to_bytes())
    port.unplug()
    with pytest.raises(serial.SerialException, match="unplugged"):
        port.read(48)
    with pytest.raises(serial.SerialException, match="unplugged"):
        port.write(GS().to_bytes())
    port.replug()
    assert port.read(48) == b""  # the VM reply was lost with the cable
    port.write(GS().to_bytes())
    assert one_reply(port.read(48)).state.right_wheel_speed == 100


def test_ports_sharing_a_link_name_reach_the_same_robot():
    first = open_port(URL + "&link=bench-a")
    second = open_port(URL + "&link=bench-a")
    other = open_port(URL + "&link=bench-b")
    assert first.controller is second.controller
    assert first.controller is not other.controller


def test_close_and_reopen_keeps_the_robot():
    port = open_port()
    port.write(CONF_TM(7).to_bytes())
    port.read(48)
    controller = port.controller
    port.close()
    with pytest.raises(serial.SerialException):
        port.write(GS().to_bytes())
    port.open()
    assert port.controller is controller and controller.watchdog_s == 7


def test_reset_input_buffer_discards_what_has_arrived():
    port = open_port()
    port.write(GS().to_bytes())
    port.advance(0.1)
    assert port.in_waiting == 48
    port.reset_input_buffer()
    assert port.in_waiting == 0


def test_blocking_read_with_nothing_coming_raises_instead_of_hanging():
    port = open_port(timeout=None)
    with pytest.raises(serial.SerialException, match="block forever"):
        port.read(1)


@pytest.mark.parametrize(
    "url, message",
    [
        ("scoutsim://?colour=red", "unknown option 'colour'"),
        ("scoutsim://?world=no-such-world&virtual=1", "no-such-world"),
        ("scoutsim://?seed=abc", "seed"),
        ("scoutsim://?virtual=maybe", "virtual"),
    ],
)
def test_bad_urls_are_refused_with_what_was_wrong(url, message):
    with pytest.raises(serial.SerialException, match=message):
        open_port(url)
