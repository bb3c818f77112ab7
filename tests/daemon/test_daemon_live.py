"""scoutd with ``[live] enabled``: the Foxglove live view is served for the daemon's life,
attached to its loop, and browser teleop shares the control socket's driver's seat, so a
viewer and a socket client never drive at once."""

from __future__ import annotations

import socket
import threading

import pytest
from daemon_rig import WAIT_S, request, wait_for
from foxglove_client import FoxgloveClient

from scoutd.live.channels import CHANNELS, SIM_ONLY_TOPICS
from scoutd.service.control_client import ControlClient, RequestFailedError


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Publisher:
    """A viewer's Teleop panel: a Twist every 50 ms until ``stop``."""

    def __init__(self, client: FoxgloveClient, channel_id: int, linear_m_s: float) -> None:
        self._stop = threading.Event()
        client.advertise(channel_id, "/cmd_vel", "geometry_msgs/msg/Twist")

        def publish() -> None:
            while not self._stop.wait(0.05):
                client.publish_twist(channel_id, linear_m_s, 0.0)

        self._thread = threading.Thread(target=publish, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def live_daemon(rig, **live):
    port = free_port()
    daemon = rig.start_daemon(rig.config(live={"enabled": True, "port": port, **live}))
    return daemon, f"ws://127.0.0.1:{port}"


def test_the_daemon_serves_its_loop_and_a_viewer_gets_the_seat_only_when_it_is_free(rig):
    daemon, url = live_daemon(rig, allow_teleop=True, rate_hz=2.5)
    status = request(rig.socket_path, "status")
    assert status["live"] == {"url": url, "teleop": True, "rate_hz": 2.5}  # [live] rate_hz reaches the view
    viewer = FoxgloveClient(url)
    real_robot_topics = [t for t in CHANNELS if t not in SIM_ONLY_TOPICS]
    viewer.wait_for_channels(real_robot_topics)
    assert not SIM_ONLY_TOPICS & set(viewer.channels)  # the daemon's robot is on a serial line here
    viewer.subscribe("/wheels", "/log")
    viewer.first("/wheels")  # the idle loop is published

    # A socket client holds the seat: the viewer's commands are refused and the robot stays still.
    with ControlClient(rig.socket_path, timeout_s=WAIT_S) as seated:
        seated.request("seat", action="acquire")
        publisher = Publisher(viewer, 1, 0.2)
        viewer.first("/log", where=lambda p: b"holds the driver's seat" in p)
        assert not rig.wire.moving_vms()
        publisher.stop()
        seated.request("seat", action="release")

    # Free now: the viewer takes it and drives; a socket client cannot take it meanwhile.
    publisher = Publisher(viewer, 2, 0.2)
    assert wait_for(lambda: rig.wire.moving_vms())
    assert request(rig.socket_path, "status")["seat"] == "Foxglove viewer (client 1)"
    with ControlClient(rig.socket_path, timeout_s=WAIT_S) as other:
        with pytest.raises(RequestFailedError) as taken:
            other.request("seat", action="acquire")
        assert taken.value.code == "seat_taken" and "Foxglove viewer" in str(taken.value)
    publisher.stop()
    viewer.close()  # leaving frees the seat for the socket again
    assert wait_for(lambda: request(rig.socket_path, "seat", action="status")["held"] is False)
    with ControlClient(rig.socket_path, timeout_s=WAIT_S) as seated:
        assert seated.request("seat", action="acquire")["mine"] is True
    assert daemon.alive()


def test_a_busy_live_port_stops_the_daemon_with_one_line_before_the_robot_moves(rig):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        daemon = rig.start_daemon(rig.config(live={"enabled": True, "port": port}), ready=False)
        assert daemon.wait() == 1
    assert f"cannot serve the live view on 127.0.0.1:{port}" in daemon.log()
    assert "Traceback" not in daemon.log()
    assert not rig.wire.moving_vms()
