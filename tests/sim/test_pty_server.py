"""The emulator on a real pseudo-terminal: stable link, raw bytes, reopen, unplug and replug.

These run in real time, so they assert what came back, never how long it took; every wait is
bounded by a serial timeout so a broken server fails the test instead of hanging it.
"""

from __future__ import annotations

import io
import os
import threading
from pathlib import Path

import pytest
import serial

from firmware_proto.framing import FrameFinder
from firmware_proto.messages import GS, ST, VM, MessageType, StateReply, decode_reply
from sim_backend.pty_server import EmulatorError, EmulatorThread, main, run_emulator


def exchange(port: serial.Serial, message, size: int = 48):
    port.write(message.to_bytes())
    data = port.read(size)
    found = FrameFinder().feed(data)
    assert len(found) == 1, (data.hex(), found)
    return decode_reply(found[0])


def test_gs_and_vm_over_the_pty_link():
    with EmulatorThread(seed=1) as emu:
        assert os.path.islink(emu.link_path)
        with serial.Serial(emu.link_path, 38400, timeout=1) as port:
            reply = exchange(port, GS())
            assert isinstance(reply, StateReply) and reply.reply_type == MessageType.GS
            assert exchange(port, VM(100, 100)).reply_type == MessageType.VM
            for _ in range(200):  # the wheels ramp up in real time; poll until they report it
                if exchange(port, GS()).state.right_wheel_speed > 0:
                    break
            else:
                pytest.fail("the wheels never started")
            exchange(port, ST())
            assert port.read(1) == b""  # exactly one reply per frame, nothing trailing
        assert emu.controller.counters.naks == 0


def test_host_closing_and_reopening_the_port_keeps_being_served():
    with EmulatorThread(seed=1) as emu:
        for _ in range(3):
            with serial.Serial(emu.link_path, 38400, timeout=1) as port:
                assert exchange(port, GS()).reply_type == MessageType.GS
        assert emu.controller.counters.frames == 3


def test_unplug_and_replug_the_cable():
    with EmulatorThread(seed=1) as emu:
        port = serial.Serial(emu.link_path, 38400, timeout=1)
        exchange(port, GS())
        emu.close_link()
        assert not os.path.lexists(emu.link_path)
        with pytest.raises(serial.SerialException):
            port.write(GS().to_bytes())
            port.read(48)
        port.close()
        emu.restore_link()
        with serial.Serial(emu.link_path, 38400, timeout=1) as port:
            assert exchange(port, GS()).reply_type == MessageType.GS
        assert emu.server.unplugs == 1


def test_a_stale_link_is_replaced_and_removed_on_stop(tmp_path: Path):
    link = tmp_path / "scout"
    os.symlink("/dev/pts/does-not-exist", link)
    with EmulatorThread(link_path=link, seed=1) as emu:
        assert os.readlink(link) == emu.server.slave_name
        with serial.Serial(str(link), 38400, timeout=1) as port:
            assert exchange(port, GS()).reply_type == MessageType.GS
    assert not os.path.lexists(link)


def test_a_regular_file_at_the_link_path_is_not_clobbered(tmp_path: Path):
    path = tmp_path / "scout"
    path.write_text("keep me")
    with pytest.raises(EmulatorError, match="not a symlink"):
        EmulatorThread(link_path=path, seed=1).start()
    assert path.read_text() == "keep me"


def test_run_emulator_prints_where_to_connect_and_stops_on_request(tmp_path: Path):
    link = tmp_path / "scout"
    stop = threading.Event()
    out = io.StringIO()
    thread = threading.Thread(target=run_emulator, args=("straight-wall", link, 38400, 1),
                              kwargs={"stop": stop, "out": out}, daemon=True)
    thread.start()
    try:
        for _ in range(500):
            if link.is_symlink():
                break
            threading.Event().wait(0.01)
        with serial.Serial(str(link), 38400, timeout=1) as port:
            assert exchange(port, GS()).reply_type == MessageType.GS
    finally:
        stop.set()
        thread.join(timeout=5)
    assert not thread.is_alive()
    assert f"emulator: world=straight-wall, connect to {link} (38400 8N1)" in out.getvalue()
    assert not link.is_symlink()


def test_main_reports_an_unknown_world_in_one_line(tmp_path: Path, capsys):
    assert main(["--world", "no-such-world", "--link", str(tmp_path / "scout")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no-such-world" in err and "\n" not in err


def test_main_refuses_a_baud_the_scout_does_not_use(capsys):
    with pytest.raises(SystemExit):
        main(["--baud", "115200"])
    assert "115200" in capsys.readouterr().err
