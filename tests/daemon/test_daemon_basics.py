"""The daemon's ordinary life, end to end: the real ``scoutd --config`` in its own process,
the emulator on a real pty behind the fault proxy (left clean here), a fake systemd.

What is checked: READY only after the robot's first valid frame, with STATUS lines before it;
watchdog pings while the loop ticks; ``status`` over the socket; one source of motion at a
time (the driver's seat, and a demonstration job that records the seat's driving); stop
latches and reset re-arms; SIGTERM ends with STOPPING=1 and exit code 0.
"""

from __future__ import annotations

import json
import os
import re
import signal

import pytest
from daemon_rig import WAIT_S, request, unit_seconds, wait_for, wheels_at_rest

from scoutd.runtime.recording import open_recording
from scoutd.service.control_client import ControlClient, RequestFailedError


def test_ready_after_the_first_frame_then_watchdog_status_and_a_clean_stop(rig):
    daemon = rig.start_daemon()
    ready = daemon.wait_ready()
    first_reply_s = rig.wire.replies[0][0]
    # READY only after the robot's first valid frame, and STATUS said what it waited for.
    assert first_reply_s < ready.time_s
    before = [d.status() for d in daemon.notify.datagrams() if d.time_s < ready.time_s and d.status()]
    assert any("waiting for the robot" in s for s in before), before
    assert "ready" in ready.status()
    # The loop ticks, so the watchdog is fed: two pings (a ping period is half WatchdogSec).
    assert wait_for(
        lambda: len(daemon.notify.datagrams("WATCHDOG=1", since_s=ready.time_s)) >= 2,
        2 * unit_seconds("WatchdogSec") + WAIT_S,
    )
    status = request(rig.socket_path, "status")
    assert status["ready"] is True and status["mode"] == "idle" and status["latched"] is None
    assert status["pid"] == daemon.pid and status["loop"]["ticks"] > 0 and status["state"] is not None
    assert oct(os.stat(rig.socket_path).st_mode & 0o777) == oct(0o660)
    daemon.signal(signal.SIGTERM)
    assert daemon.wait() == 0
    assert daemon.notify.datagrams("STOPPING=1")
    assert not os.path.exists(rig.socket_path)  # the socket file goes with the daemon
    assert rig.wire.vms()[-1][1:] == (0, 0)


def test_the_seat_is_the_one_source_of_motion_and_a_demo_records_what_it_drives(rig):
    daemon = rig.start_daemon(rig.config(fleet={"robot_id": "scout-7"}))  # named, no endpoints: no port
    driver = rig.seat()
    with ControlClient(rig.socket_path, timeout_s=WAIT_S) as other:
        with pytest.raises(RequestFailedError) as taken:
            other.request("seat", action="acquire")
        assert taken.value.code == "seat_taken"
        with pytest.raises(RequestFailedError) as refused:
            other.request("teleop", forward=1.0, deadman=True)
        assert refused.value.code == "seat_required"
    queued = request(
        rig.socket_path, "demo", task="wall-follow-left", episodes=1, episode_time=2.0, reset_time=0.3, wait=False
    )
    assert queued == {"queued": "demo"}
    assert wait_for(lambda: request(rig.socket_path, "status")["mode"] == "demo")
    with pytest.raises(RequestFailedError, match="busy"):
        request(rig.socket_path, "demo", episodes=1, episode_time=1.0, wait=False)
    driver.hold(forward=0.5)
    assert wait_for(lambda: request(rig.socket_path, "status")["mode"] == "idle", 2.0 + 0.3 + WAIT_S)
    driver.go_silent()
    [path] = list((rig.state_dir / "demos").glob("*.mcap"))
    recording = open_recording(path)
    assert not recording.torn
    [episode] = recording.episodes.values()
    assert episode.status == "complete" and episode.steps
    moving = [s for s in episode.steps if s["cmd"]["right"] or s["cmd"]["left"]]
    assert moving and all(s["source"] == "human" for s in moving)
    assert recording.meta["input"] == "socket"  # the seat holder drove
    assert recording.meta["robot"]["id"] == "scout-7"  # what `scoutctl train` counts steps by
    assert daemon.alive()


def test_stop_latches_while_the_seat_keeps_pushing_and_reset_rearms(rig):
    rig.start_daemon()
    driver = rig.seat()
    driver.hold(forward=0.5)
    assert wait_for(lambda: rig.wire.moving_vms())
    answer = request(rig.socket_path, "stop")
    assert answer["stopped"] is True and answer["latched"] == "operator_stop"
    stopped_s = driver.last_answered_s
    # The seat keeps pushing; the robot is held at zero until someone re-arms it.
    assert wait_for(lambda: len(rig.wire.vms(since_s=stopped_s)) >= 5)
    latched_vms = rig.wire.vms(since_s=stopped_s)
    assert latched_vms[-1][1:] == (0, 0)
    assert request(rig.socket_path, "status")["latched"] == "operator_stop"
    rearmed = request(rig.socket_path, "reset")
    assert rearmed["latched"] is None
    rearm_s = driver.last_answered_s
    assert wait_for(lambda: rig.wire.moving_vms(since_s=rearm_s))
    driver.go_silent()
    assert wait_for(lambda: wheels_at_rest(rig.emulator))
    print(
        f"\nstop: {len([v for v in latched_vms if v[1:] == (0, 0)])} zero commands while latched; "
        f"status {json.dumps(request(rig.socket_path, 'status')['loop'])}"
    )


def test_scoutctl_train_through_the_daemon_trains_with_every_option_given(rig, tmp_path):
    """The daemon takes the filter's options as the verb does: the key sensors named, and a
    tolerance, reach the training it runs (they used to be dropped on the way)."""
    import csv

    import numpy as np
    from daemon_rig import scoutctl

    rng = np.random.default_rng(0)
    demo = tmp_path / "wall.csv"
    with open(demo, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["episode", "t"] + [f"sonar_{i}" for i in range(16)] + ["cmd_right", "cmd_left"])
        for step in range(300):
            sonar = [255] * 16
            sonar[3], sonar[4], sonar[0] = 40 + int(rng.integers(0, 30)), 30 + step % 7, 100 + int(rng.integers(0, 50))
            out.writerow([0, step / 10, *sonar, 50, 50])
    rig.start_daemon()
    model = tmp_path / "m.safetensors"
    done = scoutctl(
        "--socket", rig.socket_path, "train", str(demo), "--out", str(model), "--view", "raw",
        "--key-sensor", "sonar_3", "--key-sensor", "sonar_4", "--tolerance", "0.5", "--epochs", "2", "--seeds", "1",
        "--json",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "handing train to scoutd" in done.stderr
    summary = json.loads(done.stdout)
    assert summary["key_sensors"] == ["sonar_3", "sonar_4"]
    assert summary["tolerance"] == pytest.approx(0.5)
    assert model.exists()


def test_a_demo_input_the_daemon_cannot_drive_with_is_refused_before_the_job_starts(rig):
    """It used to be queued, announced with job_started, and only then failed."""
    rig.start_daemon()
    for name, says in [("keyboard", "no terminal for 'keyboard'"), ("foxglove", "set [live] enabled = true")]:
        with pytest.raises(RequestFailedError, match=f"input: .*{re.escape(says)}"):
            request(rig.socket_path, "demo", input=name, episodes=1, episode_time=1.0, wait=False)
    assert request(rig.socket_path, "status")["mode"] == "idle"
