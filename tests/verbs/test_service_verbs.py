"""``scoutctl status | watch | stop | reset`` as a person sees them: one line on standard error
and exit 3 when no daemon runs, what the status says, and a watch that ends with its daemon."""

from __future__ import annotations

import grp
import json
import os
import threading

import pytest

from scoutd import cli
from scoutd.service.control_socket import ControlServer

OWN_GROUP = grp.getgrgid(os.getegid()).gr_name


@pytest.mark.parametrize("verb", ["status", "watch", "stop", "reset"])
def test_with_no_daemon_each_verb_says_so_once_on_standard_error_and_exits_3(tmp_path, capsys, verb):
    """Found by a user: status and stop printed to stdout and exited 3, watch and reset printed
    a traceback-free but different line to stderr and exited 1."""
    path = tmp_path / "control.sock"
    assert cli.main(["--socket", str(path), verb]) == 3
    captured = capsys.readouterr()
    assert captured.out == ""
    [line] = captured.err.splitlines()
    assert line.startswith(f"scoutctl: no scoutd on {path}; ")


def test_status_json_with_no_daemon_is_json(tmp_path, capsys):
    path = tmp_path / "control.sock"
    assert cli.main(["--socket", str(path), "status", "--json"]) == 3
    assert json.loads(capsys.readouterr().out) == {"running": False, "socket": str(path)}


def daemon_like(path, status: dict, stopped: dict) -> ControlServer:
    return ControlServer(
        str(path),
        {"stop": lambda args, peer: stopped, "status": lambda args, peer: status},
        group=OWN_GROUP,
    ).start()


STATUS = {
    "status": "ready: idle",
    "mode": "idle",
    "robot": "/dev/scout",
    "latched": None,
    "loop": None,
    "job": None,
    "seat": None,
    "live": {"url": "ws://127.0.0.1:8765", "teleop": True, "rate_hz": 5.0},
    "fleet": {"error": "cannot open tcp/0.0.0.0:7447: Address family not supported"},
    "pid": 1,
}


def test_status_text_shows_the_live_view_and_a_fleet_that_could_not_be_joined(tmp_path, capsys):
    server = daemon_like(tmp_path / "c.sock", STATUS, {"stopped": True, "latched": None})
    try:
        assert cli.main(["--socket", server.path, "status"]) == 0
    finally:
        server.close()
    out = capsys.readouterr().out
    assert "live view: ws://127.0.0.1:8765 (teleop allowed, 5.0 Hz)" in out
    assert "fleet: NOT joined (cannot open tcp/0.0.0.0:7447: Address family not supported)" in out


def test_stop_before_the_robot_is_connected_says_nothing_was_moving(tmp_path, capsys):
    server = daemon_like(tmp_path / "c.sock", STATUS, {"stopped": True, "latched": None})
    try:
        assert cli.main(["--socket", server.path, "stop"]) == 0
    finally:
        server.close()
    out = capsys.readouterr().out
    assert "no robot connected yet" in out and "latched (None)" not in out


def test_watch_ends_with_one_line_and_exit_1_when_the_daemon_goes_away(tmp_path, capsys):
    server = daemon_like(tmp_path / "c.sock", STATUS, {"stopped": True, "latched": None})

    def publish_then_close():
        while server.publish("tick", n=1) == 0:  # until the watcher has subscribed
            threading.Event().wait(0.01)
        server.close()

    closer = threading.Thread(target=publish_then_close)
    closer.start()
    code = cli.main(["--socket", server.path, "watch"])
    closer.join()
    captured = capsys.readouterr()
    # (the one event may or may not be flushed before the close: either way the watch says so)
    assert code == 1 and "closed the connection after" in captured.err and "it stopped or restarted" in captured.err


def test_a_state_dir_the_daemon_cannot_make_is_one_line_naming_the_key(tmp_path, capsys):
    """Found by a user: a state_dir under a file gave `scoutd: [Errno 20] Not a directory`."""
    from scoutd.service.daemon import main

    (tmp_path / "afile").write_text("")
    config = tmp_path / "scoutd.toml"
    config.write_text(
        f'[paths]\nstate_dir = "{tmp_path}/afile/state"\n[socket]\npath = "{tmp_path}/run/control.sock"\n'
    )
    assert main(["--config", str(config)]) == 1
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith(f"scoutd: [paths] state_dir = '{tmp_path}/afile/state': cannot make ")
    assert "Not a directory" in line and "StateDirectory=" in line
    assert not (tmp_path / "run").exists()  # stopped before it opened anything


def test_a_reader_that_goes_away_ends_the_command_quietly(tmp_path):
    """`scoutctl status | head -1` printed `[Errno 32] Broken pipe`."""
    import subprocess
    import sys

    done = subprocess.run(
        f"{sys.executable} -m scoutd.cli --socket {tmp_path}/none.sock demo --help | head -c 10",
        shell=True,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(__import__("pathlib").Path(__file__).resolve().parents[2])},
    )
    assert "Broken pipe" not in done.stderr and "Traceback" not in done.stderr, done.stderr


def test_a_socket_named_where_no_daemon_answers_is_said_before_running_here(tmp_path, capsys):
    """Found by a user: an explicit --socket pointing at nothing fell back to the simulator unseen."""
    code = cli.main(["--socket", str(tmp_path / "none.sock"), "train", str(tmp_path / "missing.mcap"), "--out", "m"])
    err = capsys.readouterr().err
    assert code != 0
    assert f"no scoutd answers on {tmp_path / 'none.sock'}; running train here instead" in err
