"""``--live`` on the verbs that drive, ``demo --input foxglove`` and ``demos export --foxglove``:
the view is served from the process itself, a simulated robot moves in real time for it, a bad
or busy address is one line before anything moves, and a person drives from the Teleop panel."""

from __future__ import annotations

import socket
import threading

import pytest
import websockets.exceptions
from foxglove_client import FoxgloveClient, fields
from test_live_recording import check_standard, read, record

from scoutd import cli
from scoutd.jobs.common import RobotChoice, make_input_source
from scoutd.jobs.demo import DemoRequest, record_demonstrations
from scoutd.jobs.drive import DriveRequest, run_drive
from scoutd.jobs.events import Listeners
from scoutd.jobs.live import live_robot_choice
from scoutd.jobs.request import RequestError
from scoutd.live.channels import CHANNELS
from scoutd.live.server import LiveView, LiveViewError
from scoutd.robot import open_robot, sim_url
from scoutd.runtime.recording import open_recording
from scoutd.userdata import DataLayout


@pytest.fixture
def run_cli(capsys):
    def run(*argv) -> tuple[int, str, str]:
        try:
            code = cli.main([str(a) for a in argv])
        except SystemExit as exc:  # the parser's refusals
            code = exc.code
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return run


@pytest.fixture
def busy_port():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        yield busy.getsockname()[1]


class Ticks:
    def __init__(self) -> None:
        self.ticks = []

    def on_tick(self, tick) -> None:
        self.ticks.append(tick)


class LiveUrl:
    """Catches the live view's address from the job's notice, for a viewer to connect."""

    def __init__(self) -> None:
        self.url = None
        self.ready = threading.Event()

    def on_job_event(self, event) -> None:
        if event.kind == "notice" and "live_url" in event.detail:
            self.url = event.detail["live_url"]
            self.ready.set()


def in_thread(target):
    box = {}

    def run():
        try:
            box["result"] = target()
        except BaseException as exc:  # handed to the test
            box["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, box


def test_a_busy_address_is_one_line_and_the_robot_never_moves(run_cli, busy_port):
    code, out, err = run_cli("drive", "--sim", "--live", f"127.0.0.1:{busy_port}")
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and f"cannot serve the live view on 127.0.0.1:{busy_port}" in err
    assert "--live ADDR:PORT" in err and "Traceback" not in err
    ticks = Ticks()
    with pytest.raises(LiveViewError):
        run_drive(DriveRequest(live=f"127.0.0.1:{busy_port}"), RobotChoice(sim=True), tick_listeners=[ticks])
    assert ticks.ticks == []  # the loop never ran: nothing was sent to the wheels


@pytest.mark.parametrize("verb", [("drive",), ("demo",), ("run", "model.pt")])
def test_a_malformed_address_is_refused_by_the_parser(run_cli, verb):
    code, _, err = run_cli(*verb, "--sim", "--live", "localhost")
    assert code == 2 and "argument --live: must be ADDR:PORT" in err
    with pytest.raises(RequestError, match="--live"):
        DriveRequest(live="127.0.0.1:99999")


def test_a_live_view_makes_the_emulator_run_in_real_time():
    assert "virtual=0" in live_robot_choice(RobotChoice(sim=True), "127.0.0.1:0").url()
    assert "virtual=1" in live_robot_choice(RobotChoice(sim=True), None).url()
    assert live_robot_choice(RobotChoice(robot="/dev/scout"), "127.0.0.1:0").url() == "/dev/scout"


def test_drive_with_live_serves_the_world_and_the_true_pose_in_real_time():
    live = LiveUrl()
    thread, box = in_thread(
        lambda: run_drive(DriveRequest(live="127.0.0.1:0"), RobotChoice(sim=True), listeners=Listeners([live]))
    )
    assert live.ready.wait(30)
    viewer = FoxgloveClient(live.url)
    viewer.wait_for_channels(CHANNELS)  # the simulated channels included
    viewer.subscribe("/sim/world", "/tf")
    _, scene = viewer.first("/sim/world")
    assert fields(scene)[2]  # the walls
    viewer.first("/tf", where=lambda p: b"base_link_true" in p)
    viewer.close()
    thread.join(60)
    assert "error" not in box, box.get("error")
    assert "virtual=0" in box["result"].url


def test_foxglove_input_needs_teleop_allowed():
    robot = open_robot(sim_url("straight-wall", link="live-front-ends-off"))
    try:
        with pytest.raises(RequestError, match="allow_teleop"):
            make_input_source(
                "foxglove",
                robot,
                world_name="straight-wall",
                task="wall-follow-left",
                live_view=LiveView(port=0, allow_teleop=False),
            )
        with pytest.raises(RequestError, match="must be one of"):  # no live view: not an input at all
            make_input_source("foxglove", robot, world_name="straight-wall", task="wall-follow-left")
    finally:
        robot.close()


def test_a_demonstration_driven_from_the_teleop_panel_is_recorded(tmp_path):
    live = LiveUrl()
    request = DemoRequest(
        input="foxglove", live="127.0.0.1:0", episodes=1, episode_time=3.0, reset_time=0.0, out=str(tmp_path)
    )
    thread, box = in_thread(
        lambda: record_demonstrations(
            request, RobotChoice(sim=True), data=DataLayout(tmp_path), listeners=Listeners([live])
        )
    )
    assert live.ready.wait(30)
    viewer = FoxgloveClient(live.url)
    viewer.wait_for_channels(["/wheels"])
    viewer.advertise(3, "/cmd_vel", "geometry_msgs/msg/Twist")
    stop = threading.Event()

    def publish():
        # The view closes when the demonstration ends; a viewer then stops sending, as a browser
        # tab does when its connection goes.
        while not stop.wait(0.05):
            try:
                viewer.publish_twist(3, 0.2, 0.0)
            except websockets.exceptions.ConnectionClosed:
                return

    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    thread.join(60)
    stop.set()
    publisher.join()
    viewer.close()
    assert "error" not in box, box.get("error")
    recording = open_recording(box["result"].file)
    assert recording.meta["input"] == "foxglove"
    [episode] = recording.episodes.values()
    moving = [s for s in episode.steps if s["cmd"]["right"] > 0 and s["cmd"]["left"] > 0]
    assert moving and all(s["source"] == "human" for s in moving)
    assert moving[-1]["joystick"]["input"] == "foxglove"


def test_demo_input_foxglove_implies_live_on_the_default_address(run_cli, monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    seen = {}

    def refuse_to_listen(self):
        seen["where"] = (self.address, self.requested_port, self.allow_teleop)
        raise LiveViewError("stand-in: not listening in this test")

    monkeypatch.setattr(LiveView, "start", refuse_to_listen)
    code, _, err = run_cli("demo", "--sim", "--input", "foxglove", "--out", tmp_path)
    assert code == 1 and "stand-in" in err
    assert seen["where"] == ("127.0.0.1", 8765, True)  # the explicit allow of the command line
    assert not list(tmp_path.glob("*.mcap"))  # refused before a session file was opened


def test_demos_export_foxglove_converts_an_older_recording(run_cli, tmp_path):
    old = tmp_path / "old.mcap"
    record(old, standard_channels=False)
    assert "/sonar/scan" not in read(old)[0]
    out = tmp_path / "view.mcap"
    code, stdout, err = run_cli("demos", "export", old, "--foxglove", out)
    assert code == 0, err
    assert "standard Foxglove messages added" in stdout
    check_standard(out, steps=6)
    code, _, err = run_cli("demos", "export", old, "--foxglove", out)
    assert code != 0 and err.count("\n") == 1 and "--force" in err
    code, _, err = run_cli("demos", "export", old, "--foxglove", out, "--force")
    assert code == 0, err
    code, _, err = run_cli("demos", "export", old, "--foxglove", out, "--csv", tmp_path / "x.csv")
    assert code == 2 and "not allowed with argument" in err


def test_a_job_handed_to_scoutd_says_that_live_is_not_served_from_here(run_cli, monkeypatch):
    from scoutd.verbs import service_verbs

    sent = {}
    monkeypatch.setattr(service_verbs, "daemon_available", lambda path: True)
    monkeypatch.setattr(
        service_verbs, "forward_to_daemon", lambda verb, payload, path: sent.update(verb=verb, payload=payload) or 0
    )
    code, _, err = run_cli("run", "model.pt", "--live")
    assert code == 0 and sent["verb"] == "run" and "live" not in sent["payload"]
    assert "--live is not served for a job scoutd runs" in err and "[live] enabled = true" in err
