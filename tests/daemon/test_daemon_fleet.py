"""scoutd in the fleet: with [fleet] endpoints it joins (status from the daemon's own state, a
fleet stop is the daemon's stop), with none it opens no port, and a fleet it cannot join is one
log line while the daemon runs on."""

from __future__ import annotations

import socket
import subprocess

from daemon_rig import WAIT_S, request, wait_for

from scoutd.fleet.config import FleetSettings
from scoutd.fleet.workstation import FleetClient


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening_sockets_of(pid: int) -> int:
    listing = subprocess.run(["ss", "-ltnupH"], capture_output=True, text=True, check=True).stdout
    return listing.count(f"pid={pid},")


def test_the_daemon_joins_publishes_its_state_and_a_fleet_stop_latches(rig):
    port = free_port()
    with FleetClient(FleetSettings("workstation", listen=(f"tcp/127.0.0.1:{port}",))) as workstation:
        daemon = rig.start_daemon(rig.config(fleet={"robot_id": "scout-7", "connect": [f"tcp/127.0.0.1:{port}"]}))

        def status_of_scout_7() -> dict | None:
            rows = [r for r in workstation.status() if r.robot == "scout-7" and not r.stale]
            return rows[0].status if rows and rows[0].status["loop"]["ticks"] > 0 else None

        assert wait_for(lambda: status_of_scout_7() is not None, WAIT_S)
        status = status_of_scout_7()
        assert status["mode"] == "idle" and status["safety"] == "armed" and status["model"] is None
        assert status["battery_v"] > 0 and status["loop"]["ticks"] > 0
        assert request(rig.socket_path, "status")["fleet"]["robot"] == "scout-7"
        events = []
        workstation.watch(lambda robot, event: events.append((robot, event.get("kind"))))
        reply = workstation.command("scout-7", "stop")
        assert "stopped" in reply["result"], reply
        assert request(rig.socket_path, "status")["latched"] is not None
        assert wait_for(lambda: ("scout-7", "operator_stop") in events, WAIT_S), events
        refused = workstation.command("scout-7", "reset")
        assert "offers no command 'reset'" in refused["error"]  # nothing starts over the fleet
        assert "fleet_joined" in daemon.log()


def test_without_a_fleet_section_the_daemon_opens_no_port(rig):
    daemon = rig.start_daemon()
    assert request(rig.socket_path, "status")["fleet"] is None
    assert listening_sockets_of(daemon.pid) == 0


def test_a_fleet_it_cannot_join_is_one_log_line_and_the_daemon_runs_on(rig):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        daemon = rig.start_daemon(rig.config(fleet={"listen": [f"tcp/127.0.0.1:{port}"]}))
        status = request(rig.socket_path, "status")
        assert status["ready"] is True and "cannot join the fleet" in status["fleet"]["error"]  # status says so
        failed = [line for line in daemon.log().splitlines() if "fleet_failed" in line]
        assert len(failed) == 1 and "cannot join the fleet" in failed[0], daemon.log()
        assert "Traceback" not in daemon.log()


def test_a_logged_request_is_offered_without_its_sensor_history(tmp_path):
    from types import MappingProxyType

    from scoutd.fleet.robot import FleetNode
    from scoutd.jobs.events import JobEvent
    from scoutd.service.fleet_member import offer_logged_request

    node = FleetNode(FleetSettings("scout-7"), tmp_path, dict)  # never started: offers only queue
    record = {"id": "abc", "kind": "distance", "unix_s": 1.0, "pose": [0, 0, 0], "model": "m", "detail": {}}
    offer_logged_request(node, JobEvent("alert", "alert at t=1.0 s", MappingProxyType({})))
    offer_logged_request(node, JobEvent("request", "request abc logged", MappingProxyType({"record": record})))
    assert list(node._queue) == [("request", {**record, "status": "open"})]


def test_scoutctl_fleet_stop_stops_the_robots_named_and_says_so(rig, tmp_path, capsys):
    """README and docs/fleet.md speak of stopping from the workstation; only the Python client
    could. Now `scoutctl fleet stop`, and a robot that does not answer fails the command."""
    from scoutd import cli

    port = free_port()
    config = tmp_path / "fleet.toml"
    config.write_text(f'[fleet]\nrobot_id = "workstation"\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    rig.start_daemon(rig.config(fleet={"robot_id": "scout-8", "connect": [f"tcp/127.0.0.1:{port}"]}))
    argv = ["--state-dir", str(tmp_path / "ws"), "fleet", "stop", "--config", str(config), "--wait", str(WAIT_S)]
    code = cli.main([*argv, "--robot", "scout-8"])
    out = capsys.readouterr().out
    assert code == 0 and out.startswith("scout-8: stopped, latched: ") and len(out.splitlines()) == 1, out
    assert request(rig.socket_path, "status")["latched"] is not None
    code = cli.main([*argv[:-2], "--wait", "1", "--robot", "scout-nobody"])
    out = capsys.readouterr().out
    assert code == 1 and out.startswith("scout-nobody: NOT stopped: scout-nobody did not answer"), out
