"""The emulator on a real pseudo-terminal: stable link, raw bytes, reopen, unplug and replug.

These run in real time, so they assert what came back, never how long it took; every wait is
bounded by a serial timeout so a broken server fails the test instead of hanging it.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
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
    thread = threading.Thread(
        target=run_emulator, args=("straight-wall", link, 38400, 1), kwargs={"stop": stop, "out": out}, daemon=True
    )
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


# -- one emulator per link ------------------------------------------------------------------

PROJECT = Path(__file__).resolve().parents[2]


def _scoutctl_emulator(link: Path) -> subprocess.Popen:
    """``scoutctl emulator --link LINK`` in its own process, as a second user would start it."""
    env = dict(os.environ, PYTHONPATH=str(PROJECT))
    return subprocess.Popen(
        [sys.executable, "-m", "scoutd.cli", "emulator", "--link", str(link), "--no-pacing"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_link(link: Path, process: subprocess.Popen) -> str:
    for _ in range(3000):  # bounded: the child is up within seconds or has failed
        if os.path.exists(link):
            return os.readlink(link)
        assert process.poll() is None, process.communicate()
        threading.Event().wait(0.01)
    raise AssertionError(f"{link} never appeared")


def test_a_second_emulator_refuses_a_link_a_live_one_serves_and_leaves_it_alone(tmp_path: Path):
    link = tmp_path / "scout"
    owner = _scoutctl_emulator(link)
    try:
        target = _wait_for_link(link, owner)
        second = subprocess.run(
            [sys.executable, "-m", "scoutd.cli", "emulator", "--link", str(link)],
            env=dict(os.environ, PYTHONPATH=str(PROJECT)),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert second.returncode != 0
        err = second.stderr.strip()
        assert "\n" not in err and "Traceback" not in err
        assert f"{link} is served by another emulator (process {owner.pid}" in err
        assert "--link another path" in err
        # The owner's link is untouched and still served.
        assert os.readlink(link) == target
        with serial.Serial(str(link), 38400, timeout=1) as port:
            assert exchange(port, GS()).reply_type == MessageType.GS
        # In-process, the same refusal.
        with pytest.raises(EmulatorError, match="served by another emulator"):
            EmulatorThread(link_path=link, seed=1).start()
        assert os.readlink(link) == target
    finally:
        owner.kill()
        owner.wait(timeout=30)
    # Killed with SIGKILL: its lock died with it and its pty vanished, so the link is stale.
    assert os.path.lexists(link) and not os.path.exists(link)
    with EmulatorThread(link_path=link, seed=1) as emu:
        assert os.readlink(link) == emu.server.slave_name
        with serial.Serial(str(link), 38400, timeout=1) as port:
            assert exchange(port, GS()).reply_type == MessageType.GS
    assert not os.path.lexists(link) and not os.path.lexists(f"{link}.lock")


def test_a_link_to_a_pty_another_program_holds_is_refused(tmp_path: Path):
    link = tmp_path / "scout"
    master, slave = os.openpty()  # e.g. socat's pty, published without our lock
    try:
        os.symlink(os.ttyname(slave), link)
        with pytest.raises(EmulatorError, match="another program holds open"):
            EmulatorThread(link_path=link, seed=1).start()
        assert os.readlink(link) == os.ttyname(slave)
        assert not os.path.lexists(f"{link}.lock")
    finally:
        os.close(master)
        os.close(slave)


def test_a_link_left_by_a_dead_emulator_is_replaced_even_if_its_pty_number_was_reused(tmp_path: Path):
    link = tmp_path / "scout"
    master, slave = os.openpty()  # someone's terminal that now has the dead emulator's number
    try:
        os.symlink(os.ttyname(slave), link)
        Path(f"{link}.lock").write_text(f"999999 {os.ttyname(slave)}\n")  # lock not held
        with EmulatorThread(link_path=link, seed=1) as emu:
            assert os.readlink(link) == emu.server.slave_name != os.ttyname(slave)
            assert Path(f"{link}.lock").read_text() == f"{os.getpid()} {emu.server.slave_name}\n"
    finally:
        os.close(master)
        os.close(slave)
    assert not os.path.lexists(link)


def test_on_exit_the_link_is_removed_only_while_it_points_at_our_pty(tmp_path: Path):
    link = tmp_path / "scout"
    elsewhere = tmp_path / "elsewhere"
    with EmulatorThread(link_path=link, seed=1):
        os.unlink(link)
        os.symlink(elsewhere, link)  # someone re-pointed it meanwhile
    assert os.readlink(link) == str(elsewhere)
    assert not os.path.lexists(f"{link}.lock")


def test_an_unplugged_emulator_keeps_its_claim_on_the_link(tmp_path: Path):
    link = tmp_path / "scout"
    with EmulatorThread(link_path=link, seed=1) as emu:
        emu.close_link()
        assert not os.path.lexists(link)
        with pytest.raises(EmulatorError, match="served by another emulator"):
            EmulatorThread(link_path=link, seed=2).start()
        emu.restore_link()
        assert os.readlink(link) == emu.server.slave_name
