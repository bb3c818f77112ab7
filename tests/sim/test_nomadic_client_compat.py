"""What an unmodified Nomadic client does to the emulator's pty, done by hand: open the port
cooked (9600, canonical, echo) to clear wedged state, close, reopen raw with VMIN=0 VTIME=10,
then for each call: drain, write the request once, read one reply (first byte within 1 s),
and take whatever else is buffered as the start of the next reply. The emulator must answer
every golden request with exactly one frame of the golden reply's type and length and send
nothing more.

The Nomadic C library itself is not available here (and no public code is copied into this
project), so this reproduces its serial behaviour from the protocol reference (§1.1, §4, §8.1).
"""

from __future__ import annotations

import os
import select
import termios
import time

import pytest

from firmware_proto.framing import decode_frame
from firmware_proto.messages import VM
from sim_backend.pty_server import EmulatorThread
from support import nomadic_client_vectors

VECTORS = nomadic_client_vectors()


def _cooked_then_closed(path: str) -> None:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        attrs = termios.tcgetattr(fd)
        attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL | termios.HUPCL
        attrs[3] = termios.ICANON | termios.ECHO | termios.ISIG
        attrs[4] = attrs[5] = termios.B9600
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    finally:
        os.close(fd)


def _open_raw(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    attrs = termios.tcgetattr(fd)
    attrs[0] = 0  # no input processing, no XON/XOFF
    attrs[1] = 0
    attrs[2] = termios.B38400 | termios.CS8 | termios.CREAD | termios.CLOCAL
    attrs[3] = 0  # no echo, not canonical
    attrs[4] = attrs[5] = termios.B38400
    attrs[6][termios.VMIN] = 0
    attrs[6][termios.VTIME] = 10
    termios.tcsetattr(fd, termios.TCSANOW, attrs)
    return fd


def _read_reply(fd: int) -> bytes:
    ready, _, _ = select.select([fd], [], [], 1.0)  # NORMAL_TIMEOUT for the first byte
    assert ready, "no reply within 1 s"
    data = bytearray(os.read(fd, 3))
    while len(data) < 3:
        data += os.read(fd, 3 - len(data))
    need = (data[1] | data[2] << 8) + 1
    while need:
        chunk = os.read(fd, need)  # VTIME=10: each read waits at most 1 s
        assert chunk, "gap of more than 1 s inside a reply"
        data += chunk
        need -= len(chunk)
    return bytes(data)


@pytest.fixture
def emulator(tmp_path):
    with EmulatorThread("straight-wall", tmp_path / "scout", seed=3) as emu:
        yield emu


def test_the_nomadic_client_sequence_gets_one_reply_per_call_and_nothing_more(emulator):
    _cooked_then_closed(emulator.link_path)
    fd = _open_raw(emulator.link_path)
    try:
        for vector in VECTORS:
            while select.select([fd], [], [], 0)[0] and os.read(fd, 4096):
                pass  # drain, as the client does before every command
            request = bytes.fromhex(vector["request_hex"])
            os.write(fd, request)
            reply = _read_reply(fd)
            golden = bytes.fromhex(vector["reply_hex"])
            frame = decode_frame(reply)
            assert frame.type == golden[3], vector["call"]
            assert len(reply) == len(golden), vector["call"]
            # Nothing trailing: the client would take it as the start of the next reply.
            assert not select.select([fd], [], [], 0.15)[0], f"extra bytes after the reply to {vector['call']}"
    finally:
        os.close(fd)


def test_a_client_driving_the_robot_moves_it(emulator):
    fd = _open_raw(emulator.link_path)
    try:
        os.write(fd, bytes.fromhex("01 03 00 12 02 18 5c"))  # conf_tm(2)
        _read_reply(fd)
        start_x = emulator.robot.true_pose.x
        deadline = time.monotonic() + 1.5
        while time.monotonic() < deadline:
            os.write(fd, VM(100, 100).to_bytes())  # vm(100, 100, 0): 10 in/s on both wheels
            _read_reply(fd)
            time.sleep(0.1)
        assert emulator.robot.true_pose.x > start_x + 0.1
    finally:
        os.close(fd)
