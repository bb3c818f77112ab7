"""The faults of design/reliability.md that concern the daemon (rows 1-5, 10, 13-19, 21), each
injected into the real ``scoutd --config`` running in its own process, with the emulated Scout
on a real pty and the fault proxy in the cable between them.

Every bound is computed from the configuration the daemon was given (command timeout, loop
rate, link stale threshold, CONF_TM), the unit file (WatchdogSec, TimeoutStopSec) or the
emulator's own wheel state (deceleration), and is used as a cap on a wait; assertions are
about behaviour: what reached the robot, which events and datagrams came, what the files
hold. Where a statement is about time it is counted in control ticks or in silences of a
whole watchdog interval, which load can only make longer, never fake. Measured figures are
printed (run with ``-s``); docs/reliability-tests.md maps rows to tests.
"""

from __future__ import annotations

import inspect
import itertools
import json
import math
import os
import random
import re
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest
from daemon_rig import (
    CLOCK_STEP_HOOK,
    FREEZE_HOOK,
    REPO,
    SERVER_BREAK_HOOK,
    TELEOP_PERIOD_S,
    WAIT_S,
    Seat,
    deceleration_s,
    request,
    scoutctl,
    unit_seconds,
    unit_service,
    wait_for,
    wheel_targets,
    wheels_at_rest,
)

from firmware_proto.messages import MessageType
from firmware_proto.units import tenth_inches_to_m
from scoutd.learning.bundle import load_bundle, save_bundle
from scoutd.runtime.recorder import Recorder
from scoutd.runtime.recording import open_recording
from scoutd.service.config import load_config
from scoutd.service.control_client import RequestFailedError
from sim_backend.fault_proxy import HOST_TO_ROBOT, ROBOT_TO_HOST
from support import NOBODY, run_as_nobody


def settings(rig):
    """The configuration the daemon runs with, read as the daemon reads it."""
    return load_config(rig.config())


def period_s(config) -> float:
    return 1.0 / config.loop.rate_hz


def watchdog_pings(daemon, since_s: float = float("-inf")) -> list[float]:
    return [d.time_s for d in daemon.notify.datagrams("WATCHDOG=1", since_s=since_s)]


def longest_silence(times: list[float], start_s: float, end_s: float) -> float:
    """The longest stretch inside [start_s, end_s] without a ping."""
    marks = [start_s] + [t for t in times if start_s < t < end_s] + [end_s]
    return max(b - a for a, b in itertools.pairwise(marks))


def first_zero_index(vms) -> int | None:
    return next((i for i, v in enumerate(vms) if v[1:] == (0, 0)), None)


# ---------------------------------------------------------------------- row 1: commands stop arriving


def test_row1_a_silent_driver_gets_zero_speed_within_the_command_timeout_plus_one_tick(rig):
    config = settings(rig)
    rig.start_daemon()
    driver = rig.seat()
    driver.hold(forward=1.0)
    assert wait_for(lambda: len(rig.wire.moving_vms()) >= 5)
    last_s = driver.go_silent()  # the seat stays held; only the messages stop
    pose_at_silence = rig.emulator.robot.true_pose
    speed = tenth_inches_to_m(max(abs(v) for v in rig.wire.moving_vms()[-1][1:]))
    assert wait_for(lambda: first_zero_index(rig.wire.vms(since_s=last_s)) is not None)
    # Some ticks more: the zero must hold for as long as the driver is silent.
    assert wait_for(lambda: len(rig.wire.vms(since_s=last_s)) >= first_zero_index(rig.wire.vms(since_s=last_s)) + 5)
    after = rig.wire.vms(since_s=last_s)
    zero_at = first_zero_index(after)
    allowed_ticks = math.ceil(config.safety.command_timeout_s / period_s(config)) + 1
    assert zero_at <= allowed_ticks, f"{zero_at} motion commands after the driver fell silent: {after[: zero_at + 1]}"
    assert all(v[1:] == (0, 0) for v in after[zero_at:])
    assert request(rig.socket_path, "status")["seat"] is not None  # silent, not gone
    assert wait_for(lambda: wheels_at_rest(rig.emulator))
    travel = math.dist(rig.emulator.robot.true_pose[:2], pose_at_silence[:2])
    bound = speed * config.safety.command_timeout_s * 1.6
    print(
        f"\nrow 1: zero sent {after[zero_at][0] - last_s:.3f} s after the last command ({zero_at} motion ticks; "
        f"timeout {config.safety.command_timeout_s} s + one tick {period_s(config)} s); travel {travel:.3f} m, "
        f"v x timeout x 1.6 = {bound:.3f} m"
    )


# ---------------------------------------------------------------------- row 2: the host dies


def test_row2_host_killed_while_moving_the_controller_watchdog_stops_the_wheels(rig):
    config = settings(rig)
    daemon = rig.start_daemon()
    driver = rig.seat()
    driver.hold(forward=1.0)
    assert wait_for(lambda: rig.emulator.robot.wheel_speeds_m_s[0] > 0 and len(rig.wire.moving_vms()) >= 5)
    expiries = rig.emulator.controller.counters.watchdog_expiries
    daemon.signal(signal.SIGKILL)
    assert daemon.wait() == -signal.SIGKILL
    # The proxy stamps its counters just after each write: let the last one land.
    assert wait_for(lambda: rig.proxy.counters(HOST_TO_ROBOT).held == 0)
    last_byte_s = rig.proxy.counters(HOST_TO_ROBOT).last_delivered_s
    decel_s = deceleration_s(rig.emulator)
    assert rig.wire.vms()[-1][1:] != (0, 0), "the host never said stop: only the controller can"
    bound_s = config.robot.watchdog_s + decel_s
    assert wait_for(lambda: wheels_at_rest(rig.emulator), bound_s + WAIT_S)
    at_rest_s = time.monotonic()
    assert rig.emulator.controller.counters.watchdog_expiries > expiries
    print(
        f"\nrow 2: wheels at rest {at_rest_s - last_byte_s:.2f} s after the host's last byte "
        f"(CONF_TM {config.robot.watchdog_s} s + deceleration {decel_s:.2f} s = {bound_s:.2f} s)"
    )


# ---------------------------------------------------------------------- row 3: NaN, inf, out of range

NON_FINITE_STICKS = [
    b'{"forward": NaN, "turn": 0.0}',
    b'{"forward": Infinity, "turn": -Infinity}',
    b'{"forward": -Infinity, "turn": NaN}',
    b'{"forward": 1e308, "turn": -1e308}',
    b'{"forward": -1e9, "turn": 1e9}',
    b'{"forward": 1.0, "turn": 1e300}',
]


def check_wire_values(rig, config) -> list[tuple[float, int, int]]:
    vms = rig.wire.vms()
    limit = config.safety.max_wheel_speed
    assert vms and all(
        isinstance(right, int) and isinstance(left, int) and abs(right) <= limit and abs(left) <= limit
        for _, right, left in vms
    ), max(vms, key=lambda v: max(abs(v[1]), abs(v[2])))
    counters = rig.emulator.controller.counters
    assert rig.wire.bad_to_robot == 0 and counters.bad_frames == 0 and counters.decode_errors == 0
    return vms


#: Sticks no joystick sends, each with the field its refusal names. ``"deadman": "false"`` once
#: drove the robot at full stick: a non-empty string read as a held deadman.
MISTYPED_STICKS = [
    (b'{"forward": 1.0, "deadman": "false"}', "deadman"),
    (b'{"forward": "0.5", "deadman": true}', "forward"),
    (b'{"forward": true, "deadman": true}', "forward"),
    (b'{"forward": 1.0, "deadman": true, "turbo": "no"}', "turbo"),
    (b'{"forward": 1.0, "deadman": true, "buttons": "abc"}', "buttons"),
    (b'{"forward": 1.0, "deadman": true, "buttons": 5}', "buttons"),
    (b'{"forward": 1.0, "deadman": true, "buttons": ["fire"]}', "buttons"),
    (b'{"forward": 1.0, "deadman": true, "bogus": 1}', "bogus"),
]


def test_row3_non_finite_absurd_or_mistyped_teleop_from_the_socket_is_refused_and_never_moves_the_robot(rig):
    config = settings(rig)
    daemon = rig.start_daemon()
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    raw.settimeout(WAIT_S)
    raw.connect(rig.socket_path)
    reader = raw.makefile("rb")

    def call(line: bytes) -> dict:
        raw.sendall(line + b"\n")
        return json.loads(reader.readline())

    assert call(b'{"id": 0, "cmd": "seat", "args": {"action": "acquire"}}')["ok"]
    start_s = time.monotonic()
    sticks = [(stick[:-1] + b', "deadman": true, "turbo": true}', "(forward|turn)") for stick in NON_FINITE_STICKS]
    for n, (args, field) in enumerate((sticks + MISTYPED_STICKS) * 2):
        answer = call(b'{"id": %d, "cmd": "teleop", "args": %s}' % (n + 1, args))
        assert answer["ok"] is False and re.match(f"teleop failed: {field}: ", answer["error"]), (args, answer)
        time.sleep(TELEOP_PERIOD_S)
    refused_s = time.monotonic()
    # the refusals are of the messages, not of the driver: a real stick still drives
    for n in range(6):
        assert call(b'{"id": %d, "cmd": "teleop", "args": {"forward": 0.5, "deadman": true}}' % (100 + n))["ok"]
        time.sleep(TELEOP_PERIOD_S)
    raw.close()
    vms = check_wire_values(rig, config)
    moved = rig.wire.moving_vms(since_s=start_s, until_s=refused_s)
    assert moved == [], moved[:3]
    assert rig.wire.moving_vms(since_s=refused_s)
    assert daemon.alive() and request(rig.socket_path, "status")["loop"]["link_errors"] == 0
    print(
        f"\nrow 3 (teleop): {2 * (len(sticks) + len(MISTYPED_STICKS))} bad sticks refused, 0 wheel commands "
        f"while they came; {len(vms)} VM commands in all, largest |speed| "
        f"{max(max(abs(v[1]), abs(v[2])) for v in vms)} (limit {config.safety.max_wheel_speed}), 0 bad values"
    )


def test_row3_a_runaway_policy_is_clamped_and_a_non_finite_one_stops_the_robot(rig, bundles, events):
    config = settings(rig)
    rig.start_daemon()
    log = events()
    # Long enough for the acceleration limit to ramp the wheels up to the speed limit, with room
    # for ticks skipped on a loaded machine (a late tick is skipped, so the ramp takes longer).
    ramp_s = config.safety.max_wheel_speed / config.safety.max_wheel_accel
    result = request(rig.socket_path, "run", model=str(bundles["runaway"]), duration=3 * ramp_s + 5 * period_s(config))
    assert result["model"] == str(bundles["runaway"])
    limit = config.safety.max_wheel_speed
    assert any(abs(v[1]) == limit or abs(v[2]) == limit for v in rig.wire.vms()), "the clamp was never needed"
    assert log.events("speed_clamped")
    assert request(rig.socket_path, "stop")["latched"] == "operator_stop"
    assert wait_for(lambda: wheels_at_rest(rig.emulator))
    request(rig.socket_path, "reset")
    before_s = time.monotonic()
    with pytest.raises(RequestFailedError, match="policy failed") as failed:
        request(rig.socket_path, "run", model=str(bundles["infinite"]), duration=1.0)
    assert str(bundles["infinite"]) in str(failed.value)
    assert rig.wire.moving_vms(since_s=before_s) == []  # its first output was inf: never sent
    assert log.wait_for("source_error", since_s=before_s) is not None
    vms = check_wire_values(rig, config)
    print(f"\nrow 3 (policy): {len(vms)} VM commands, clamped to {limit}; non-finite policy: {failed.value}")


# ---------------------------------------------------------------------- row 4: replies stop


class Watch:
    """The real ``scoutctl watch --json`` in its own process, its lines collected."""

    def __init__(self, socket_path: str) -> None:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        self.popen = subprocess.Popen(
            [os.sys.executable, "-m", "scoutd.cli", "--socket", socket_path, "watch", "--json"],
            env=env,
            cwd=str(REPO),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        self.lines: list[tuple[float, dict]] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self.popen.stdout:
            self.lines.append((time.monotonic(), json.loads(line)))

    def events(self, kind: str, since_s: float = float("-inf")) -> list[dict]:
        return [e for t, e in list(self.lines) if e["event"] == kind and t >= since_s]

    def close(self) -> None:
        self.popen.terminate()
        self.popen.wait()
        self._thread.join()
        self.popen.stdout.close()
        self.popen.stderr.close()


def test_row4_replies_stop_link_goes_stale_robot_stopped_watch_sees_it_watchdog_still_fed(rig):
    config = settings(rig)
    daemon = rig.start_daemon()
    watch = Watch(rig.socket_path)
    try:
        assert wait_for(lambda: watch.events("tick"), WAIT_S * 2), "scoutctl watch printed nothing"
        driver = rig.seat()
        driver.hold(forward=0.5)
        assert wait_for(lambda: len(rig.wire.moving_vms()) >= 3)
        stalled_s = time.monotonic()
        rig.proxy.stall(ROBOT_TO_HOST)
        assert wait_for(lambda: watch.events("link_stale", stalled_s))
        stale = watch.events("link_stale", stalled_s)[0]
        assert wait_for(lambda: watch.events("link_lost", stalled_s))
        # Declared for this stall, not before it (the loop's own tests pin the threshold; here a
        # reply that came too late and was drained would blur the reference point).
        last_reply_s = rig.proxy.counters(ROBOT_TO_HOST).last_delivered_s
        assert stale["time_s"] > stalled_s and stale["time_s"] > last_reply_s
        # The port is open, so commands still reach the robot: from the stale tick on, zeros.
        assert wait_for(lambda: len(rig.wire.vms(since_s=stale["time_s"])) >= 4)
        after_stale = rig.wire.vms(since_s=stale["time_s"])
        assert all(v[1:] == (0, 0) for v in after_stale[1:]), after_stale
        # Riding out a stall is not a frozen loop: stay stalled past a whole WatchdogSec.
        watchdog_s = unit_seconds("WatchdogSec")
        assert not wait_for(lambda: not daemon.alive(), watchdog_s * 1.1)
        resumed_s = time.monotonic()
        silence = longest_silence(watchdog_pings(daemon), stalled_s, resumed_s)
        assert silence < watchdog_s, f"no watchdog ping for {silence:.2f} s while the link was stalled"
        rig.proxy.resume(ROBOT_TO_HOST, discard=True)
        assert wait_for(lambda: watch.events("link_restored", resumed_s))
        assert request(rig.socket_path, "status")["latched"] == "link_lost"
        assert rig.wire.moving_vms(since_s=stale["time_s"]) == []
        request(rig.socket_path, "reset")
        rearmed_s = time.monotonic()
        assert wait_for(lambda: rig.wire.moving_vms(since_s=rearmed_s))
    finally:
        watch.close()
    print(
        f"\nrow 4: link_stale {stale['time_s'] - last_reply_s:.3f} s after the last reply (threshold "
        f"{config.loop.link_stale_s} s + one read timeout); longest watchdog silence while stalled "
        f"{silence:.2f} s (WatchdogSec {watchdog_s:g})"
    )


# ---------------------------------------------------------------------- row 5: unplugged mid-motion


def test_row5_unplug_mid_motion_daemon_stays_up_backs_off_and_stays_stopped_until_reset(rig, events):
    daemon = rig.start_daemon()
    log = events()
    driver = rig.seat()
    driver.hold(forward=1.0)  # the person keeps pushing the stick through everything below
    assert wait_for(lambda: len(rig.wire.moving_vms()) >= 3)
    unplugged_s = time.monotonic()
    rig.proxy.unplug()
    assert log.wait_for("link_down", since_s=unplugged_s) is not None

    def retries() -> list[float]:
        return [float(x) for x in re.findall(r"event=reconnect_failed retry_in_s=([0-9.]+)", daemon.log())]

    assert wait_for(lambda: len(retries()) >= 3), daemon.log()[-2000:]
    watchdog_s = unit_seconds("WatchdogSec")
    replugged_s = time.monotonic()
    rig.proxy.replug()
    assert log.wait_for("link_restored", since_s=replugged_s) is not None
    assert wait_for(lambda: len(rig.wire.vms(since_s=replugged_s)) >= 5)
    status = request(rig.socket_path, "status")
    assert status["latched"] == "link_lost" and status["loop"]["reconnects"] == 1
    reset_s = time.monotonic()
    request(rig.socket_path, "reset")
    assert wait_for(lambda: rig.wire.moving_vms(since_s=reset_s))
    # Not one motion command between the unplug and the re-arm, though the stick never let go.
    assert rig.wire.moving_vms(since_s=unplugged_s, until_s=reset_s) == []
    assert rig.wire.vms(since_s=replugged_s, until_s=reset_s)
    delays = retries()
    assert delays == sorted(delays) and delays[-1] > delays[0], f"no back-off: {delays}"
    assert daemon.alive() and not driver.errors
    silence = longest_silence(watchdog_pings(daemon), unplugged_s, reset_s)
    assert silence < watchdog_s, f"no watchdog ping for {silence:.2f} s while unplugged"
    print(
        f"\nrow 5: reconnect delays {delays} s; reconnected {status['loop']['reconnects']}x; 0 motion commands "
        f"before the reset; longest watchdog silence {silence:.2f} s (WatchdogSec {watchdog_s:g})"
    )


# ---------------------------------------------------------------------- row 10: kill -9 while recording

KILLS = 3


def test_row10_kill_9_during_a_demo_recording_loses_no_step_older_than_the_fsync_interval(rig):
    fsync_interval_s = inspect.signature(Recorder).parameters["fsync_interval_s"].default
    rng = random.Random(10)
    checked = []
    for kill in range(KILLS):
        daemon = rig.start_daemon()  # after the first kill: a restart on the same socket and port
        driver = rig.seat()
        driver.hold(forward=0.4, turn=0.3)
        known = set((rig.state_dir / "demos").glob("*.mcap")) if (rig.state_dir / "demos").exists() else set()
        request(rig.socket_path, "demo", episodes=1, episode_time=60.0, reset_time=0.0, wait=False)
        assert wait_for(lambda known=known: set((rig.state_dir / "demos").glob("*.mcap")) - known)
        [path] = set((rig.state_dir / "demos").glob("*.mcap")) - known
        time.sleep(rng.uniform(fsync_interval_s * 1.1, fsync_interval_s * 1.6))
        daemon.signal(signal.SIGKILL)
        killed_s = time.monotonic()
        assert daemon.wait() == -signal.SIGKILL
        driver.close()
        recording = open_recording(path, recover=True)
        assert recording.torn and not recording.live and recording.recovered_path.exists()
        [episode] = recording.episodes.values()
        assert episode.status == "open"
        assert [s["step"] for s in episode.steps] == list(range(len(episode.steps)))
        readable = {s["controller_time_ms"] for s in episode.steps}
        assert readable, f"kill {kill}: nothing recorded"
        # Every VM reply the robot sent after the episode began, longer ago than the fsync
        # interval, was a step; each of them must be readable.
        old = {
            state.controller_time_ms
            for t, kind, state in list(rig.wire.replies)
            if kind == MessageType.VM
            and state is not None
            and t < killed_s - fsync_interval_s
            and state.controller_time_ms >= min(readable)
        }
        assert old and old <= readable, f"kill {kill}: lost {sorted(old - readable)[:5]}"
        checked.append((len(old), len(readable)))
    rig.start_daemon()  # the last kill too leaves nothing that stops a restart
    print(f"\nrow 10: {KILLS} kills; (steps older than {fsync_interval_s} s, readable) per kill: {checked}; 0 lost")


# ---------------------------------------------------------------------- row 13: crash while saving a model

KILL_POINTS = 24


def test_row13_killing_a_process_that_saves_models_never_leaves_a_torn_model(trained, tmp_path):
    target = tmp_path / "model.pt"
    started = time.monotonic()
    save_bundle(target, trained.result, trained.selection, {"version": 0})
    save_s = time.monotonic() - started
    rng = random.Random(13)
    current = {0}
    new_versions = 0
    for kill in range(KILL_POINTS):
        read_end, write_end = os.pipe()
        pid = os.fork()
        if pid == 0:  # the saver: only save_bundle, os.write and os._exit, never back into pytest
            try:
                os.close(read_end)
                for n in range(1, 1_000_000):
                    save_bundle(target, trained.result, trained.selection, {"version": (kill + 1) * 1_000_000 + n})
                    os.write(write_end, b".")
            finally:
                os._exit(0)
        os.close(write_end)
        time.sleep(rng.uniform(0.0, 4.0 * save_s))
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        with os.fdopen(read_end, "rb") as pipe:
            saved = len(pipe.read())
        version = load_bundle(target)["monitor"]["version"]  # raises BundleError for a torn file
        # The old model, or one the child finished (or was renaming in place) when it died.
        allowed = current | {(kill + 1) * 1_000_000 + n for n in range(1, saved + 2)}
        assert version in allowed, f"kill {kill}: version {version} after {saved} saves"
        if version not in current:
            new_versions += 1
        current = {version}
    leftovers = [p.name for p in tmp_path.iterdir() if p != target]
    assert all(name.lstrip(".").startswith("model.pt.") and name.endswith(".tmp") for name in leftovers), leftovers
    assert new_versions > 0, "no kill point came after a finished save: the test saw only the old model"
    print(
        f"\nrow 13: {KILL_POINTS} kill points over saves of {save_s * 1000:.0f} ms: every one loads a valid model "
        f"({new_versions} new, {KILL_POINTS - new_versions} old); {len(leftovers)} temporary files left behind"
    )


# ---------------------------------------------------------------------- row 14: the loop freezes


def test_row14_a_frozen_control_loop_stops_the_watchdog_pings_until_it_thaws(rig):
    watchdog_s = unit_seconds("WatchdogSec")
    daemon = rig.start_daemon(hook=FREEZE_HOOK)
    assert wait_for(lambda: len(watchdog_pings(daemon)) >= 2, watchdog_s * 2 + WAIT_S)
    daemon.signal(signal.SIGUSR1)
    frozen_s = time.monotonic()

    def silent_for_a_watchdog_interval() -> bool:
        pings = watchdog_pings(daemon)
        return time.monotonic() - max(pings[-1], frozen_s) >= watchdog_s

    # systemd kills a unit that is silent for WatchdogSec; the frozen daemon must go that silent.
    assert wait_for(silent_for_a_watchdog_interval, watchdog_s * 3 + WAIT_S)
    last_ping_s = watchdog_pings(daemon)[-1]
    ticks = len(rig.wire.vms())
    assert wait_for(lambda: False, watchdog_s / 2) is False  # stay frozen a little longer
    assert watchdog_pings(daemon, since_s=last_ping_s + 1e-9) == []
    assert len(rig.wire.vms()) == ticks  # frozen: the robot hears nothing either
    assert daemon.alive()  # the process is fine; only its loop is stuck, which is what the pings tell
    daemon.signal(signal.SIGUSR2)
    thawed_s = time.monotonic()
    assert wait_for(lambda: watchdog_pings(daemon, since_s=thawed_s), watchdog_s + WAIT_S)
    print(
        f"\nrow 14: last ping {last_ping_s - frozen_s:.2f} s after the freeze; then silent for more than "
        f"WatchdogSec {watchdog_s:g} s until thawed; pings resumed "
        f"{watchdog_pings(daemon, since_s=thawed_s)[0] - thawed_s:.2f} s after"
    )


def test_row14_the_unit_restarts_on_watchdog_failure_and_stop_robot_really_stops_the_robot(rig):
    service = unit_service()
    assert service["Restart"] == ["on-failure"] and unit_seconds("WatchdogSec") > 0
    assert service["Type"] == ["notify"] and service["NotifyAccess"] == ["main"]
    [stop_post] = service["ExecStopPost"]
    words = stop_post.lstrip("-").split()
    assert Path(words[0]).name == "scoutctl" and words[1] == "stop-robot" and words[2] == "--robot"
    assert words[3] == load_config(REPO / "systemd" / "scoutd.toml").robot.url  # the daemon's own robot
    # The robot moves and its controller watchdog would not stop it for a long while...
    from drivers.scout import ScoutDriver

    with ScoutDriver.open(rig.robot_url, watchdog_s=255) as driver:
        driver.drive_wheels(200, 200)
    assert wait_for(lambda: rig.emulator.robot.wheel_speeds_m_s[0] > 0)
    expiries = rig.emulator.controller.counters.watchdog_expiries
    before_s = time.monotonic()
    # ...then what ExecStopPost runs, with the pty as the device.
    done = scoutctl("stop-robot", "--robot", rig.robot_url)
    assert done.returncode == 0, done.stderr
    kinds = rig.wire.kinds(since_s=before_s)
    assert "ST" in kinds and rig.wire.vms(since_s=before_s)[0][1:] == (0, 0)
    assert wheel_targets(rig.emulator) == (0.0, 0.0)
    assert wait_for(lambda: wheels_at_rest(rig.emulator))
    assert rig.emulator.controller.counters.watchdog_expiries == expiries  # stopped by the command
    print(f"\nrow 14: stop-robot sent {kinds}; {done.stdout.strip()}")


def test_a_control_socket_that_stops_serving_stops_the_robot_and_the_daemon_exits_for_a_restart(rig):
    """Nobody could send stop any more: the daemon must not run on, unreachable, with the robot
    moving (a user's probe once left it so); it stops the robot and exits 1 for systemd."""
    daemon = rig.start_daemon(hook=SERVER_BREAK_HOOK)
    seat = Seat(rig.socket_path)
    seat.hold(0.5)
    assert wait_for(lambda: rig.wire.moving_vms())
    daemon.signal(signal.SIGUSR1)
    broken_s = time.monotonic()
    assert wait_for(lambda: not daemon.alive(), 10.0 + WAIT_S)
    seat.close()
    assert daemon.popen.returncode == 1
    log = daemon.log()
    assert "event=control_server_failed" in log and "robot stopped, daemon exits" in log
    last = rig.wire.vms(since_s=broken_s)[-1]
    assert last[1:] == (0, 0) and wait_for(lambda: wheels_at_rest(rig.emulator))
    assert not os.path.exists(rig.socket_path)
    print(f"\ncontrol socket broken: daemon exited 1 {time.monotonic() - broken_s:.2f} s later, wheels at rest")


# ---------------------------------------------------------------------- row 15: no robot at start


def test_row15_no_ready_until_the_robot_answers_and_status_says_what_it_waits_for(bare_rig):
    rig = bare_rig
    daemon = rig.start_daemon(ready=False)
    assert wait_for(lambda: sum("waiting for the robot" in s for s in daemon.notify.statuses()) >= 2)
    status = request(rig.socket_path, "status")
    assert status["ready"] is False and "waiting for the robot" in status["status"]
    with pytest.raises(RequestFailedError, match="not ready"):
        request(rig.socket_path, "demo", episodes=1, wait=False)
    # The robot appears, but says nothing: a port that opens is not a valid frame.
    rig.attach_robot(stall_replies=True)
    assert wait_for(lambda: any("nothing answered" in s for s in daemon.notify.statuses()), WAIT_S * 2), (
        daemon.notify.statuses()
    )
    assert rig.proxy.counters(ROBOT_TO_HOST).bytes_delivered == 0
    assert daemon.notify.datagrams("READY=1") == []
    resumed_s = time.monotonic()
    rig.proxy.resume(ROBOT_TO_HOST, discard=True)
    ready = daemon.wait_ready(WAIT_S * 2)
    assert ready.time_s > resumed_s and len(daemon.notify.datagrams("READY=1")) == 1
    assert request(rig.socket_path, "status")["ready"] is True
    print(
        f"\nrow 15: {len(daemon.notify.statuses())} STATUS lines before READY, e.g. "
        f"{[s for s in daemon.notify.statuses() if 'nothing answered' in s][0]!r}; READY "
        f"{ready.time_s - resumed_s:.2f} s after the first reply could arrive"
    )


# ---------------------------------------------------------------------- row 16: an outsider


def _outsider_tries_to_drive(path: str) -> dict:
    """As uid 65534: connect, ask for the seat, drive, run a model, record a demo."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(WAIT_S)
    try:
        s.connect(path)
    except PermissionError:
        return {"connect": "EACCES"}
    lines = [
        {"id": 1, "cmd": "seat", "args": {"action": "acquire"}},
        {"id": 2, "cmd": "teleop", "args": {"forward": 1.0, "deadman": True}},
        {"id": 3, "cmd": "run", "args": {"model": "/tmp/any.pt"}},
        {"id": 4, "cmd": "demo", "args": {"episodes": 1}},
        {"id": 5, "cmd": "reset"},
    ]
    try:
        s.sendall(b"".join(json.dumps(line).encode() + b"\n" for line in lines))
    except (BrokenPipeError, ConnectionResetError):
        pass  # refused and closed before the requests went out; the refusal line is still there
    data = b""
    try:
        while chunk := s.recv(4096):
            data += chunk
    except ConnectionResetError:
        pass
    return {"connect": "ok", "lines": [json.loads(line) for line in data.splitlines()]}


def test_row16_an_unauthorised_user_cannot_command_motion(rig):
    assert os.geteuid() == 0, "this test switches to uid 65534 and so must run as root (as CI does)"
    daemon = rig.start_daemon()
    start_s = time.monotonic()
    assert run_as_nobody(lambda: _outsider_tries_to_drive(rig.socket_path)) == {
        "connect": "EACCES"
    }  # the socket's mode stops it first
    os.chmod(rig.socket_path, 0o666)  # as if loosened by hand: the credential check must hold alone
    result = run_as_nobody(lambda: _outsider_tries_to_drive(rig.socket_path))
    assert result["connect"] == "ok"
    [refusal] = result["lines"]  # one line, then the door closes: no request was ever run
    assert refusal["ok"] is False and refusal["code"] == "permission_denied" and f"uid {NOBODY}" in refusal["error"]
    status = request(rig.socket_path, "status")
    assert status["seat"] is None and status["job"] is None and status["mode"] == "idle"
    assert wait_for(lambda: len(rig.wire.vms(since_s=start_s)) >= 3)
    assert rig.wire.moving_vms(since_s=start_s) == [] and wheels_at_rest(rig.emulator)
    refused = [line for line in daemon.log().splitlines() if "event=control_refused" in line]
    assert len(refused) == 1 and f"uid={NOBODY}" in refused[0]
    print(
        f"\nrow 16: outsider refused by mode (EACCES) and by credentials ({refusal['error'][:60]}...); "
        f"0 motion commands"
    )


# ---------------------------------------------------------------------- row 17: a second daemon


def test_row17_a_second_daemon_exits_with_a_clear_message_and_never_writes_to_the_robot(rig):
    first = rig.start_daemon()
    ticks = request(rig.socket_path, "status")["loop"]["ticks"]
    cases = {
        "same socket": (rig.config("second.toml"), "another scoutd is already listening on " + rig.socket_path),
        "same robot": (
            rig.config(
                "third.toml",
                socket={"path": str(rig.runtime_dir / "other.sock")},
                paths={"state_dir": str(rig.tmp_path / "state")},
            ),
            "is busy: another program holds it",
        ),
    }
    figures = {}
    for name, (config, message) in cases.items():
        started_s = time.monotonic()
        second = rig.start_daemon(config, ready=False)
        code = second.wait(WAIT_S)
        figures[name] = time.monotonic() - started_s
        assert code == 1, f"{name}: exit code {code}"
        errors = [line for line in second.log().splitlines() if line.startswith("scoutd:")]
        assert len(errors) == 1 and message in errors[0], second.log()
        assert sum(message in line for line in second.log().splitlines()) == 1, second.log()  # said once
        assert second.notify.datagrams("READY=1") == []
        # Not one byte from the second: only the first's steady VMs since it started.
        assert set(rig.wire.kinds(since_s=started_s)) <= {"VM"}
    assert not os.path.exists(rig.runtime_dir / "other.sock")
    assert first.alive() and request(rig.socket_path, "status")["loop"]["ticks"] > ticks
    assert rig.wire.bad_to_robot == 0 and rig.emulator.controller.counters.bad_frames == 0
    assert request(rig.socket_path, "status")["loop"]["link_errors"] == 0
    print(
        "\nrow 17: the second daemon exited 1 after "
        + ", ".join(f"{k} {v:.2f} s" for k, v in figures.items())
        + " (process start included); the first kept ticking, 0 interleaved bytes"
    )


# ---------------------------------------------------------------------- row 18: the wall clock steps

#: Where durations are measured: the loop, safety, teleop, jobs, the daemon, its socket and
#: notifications, and the driver. None of them may read the wall clock.
DURATION_PATHS = [
    "scoutd/runtime/loop.py",
    "scoutd/runtime/safety.py",
    "scoutd/runtime/teleop.py",
    "scoutd/runtime/sources.py",
    "scoutd/runtime/demo.py",
    "scoutd/runtime/policy_source.py",
    "scoutd/service/daemon.py",
    "scoutd/service/notify.py",
    "scoutd/service/control_socket.py",
    "scoutd/service/control_client.py",
    "scoutd/verbs/run.py",
    "drivers/scout.py",
    "drivers/link.py",
]
WALL_CLOCK = re.compile(r"\btime\.time(_ns)?\(|from time import[^\n]*\btime\b|\bdatetime\.(now|utcnow|today)\(")


def test_row18_no_duration_is_measured_on_the_wall_clock():
    offenders = [
        f"{path}:{n}: {line.strip()}"
        for path in DURATION_PATHS
        for n, line in enumerate((REPO / path).read_text().splitlines(), start=1)
        if WALL_CLOCK.search(line) and not line.lstrip().startswith("#")
    ]
    assert offenders == []


def test_row18_stepping_the_wall_clock_by_an_hour_causes_no_event(rig, events):
    watchdog_s = unit_seconds("WatchdogSec")
    daemon = rig.start_daemon(hook=CLOCK_STEP_HOOK)
    log = events()
    driver = rig.seat()
    driver.hold(forward=0.5)
    assert wait_for(lambda: len(rig.wire.moving_vms()) >= 3)
    start_s = time.monotonic()
    for signum in (signal.SIGUSR1, signal.SIGUSR2):  # an hour ahead, then an hour behind the truth
        daemon.signal(signum)
        stepped_s = time.monotonic()
        assert wait_for(lambda stepped_s=stepped_s: len(rig.wire.vms(since_s=stepped_s)) >= 8)
    request(rig.socket_path, "status")  # a fresh connection is logged, stamped by the stepped clock
    end_s = time.monotonic()
    stamps = re.findall(r"ts=(\S+) level=info logger=scoutd.control event=control_connected", daemon.log())
    logged = time.mktime(time.strptime(stamps[-1].split(".")[0], "%Y-%m-%dT%H:%M:%S"))
    assert abs((time.time() - logged) - 3600.0) < 60.0, "the hook did not step the daemon's wall clock"
    vms = rig.wire.vms(since_s=start_s, until_s=end_s)
    assert vms and all(v[1] and v[2] for v in vms), "a zero crept in while the clock stepped"
    kinds = {e["event"] for e in log.events(since_s=start_s)} - {"tick"}
    assert kinds == set(), f"events caused by the step: {kinds}"
    assert request(rig.socket_path, "status")["latched"] is None
    assert longest_silence(watchdog_pings(daemon), start_s, end_s) < watchdog_s
    print(f"\nrow 18: wall clock stepped +1 h and -2 h; {len(vms)} motion commands, 0 events, no watchdog gap")


# ---------------------------------------------------------------------- row 19: SIGTERM at full rate


def test_row19_sigterm_at_full_rate_zero_speed_recorder_closed_stopping_exit_0(rig):
    stop_s = unit_seconds("TimeoutStopSec")
    daemon = rig.start_daemon()
    driver = rig.seat()
    driver.hold(forward=1.0, turbo=True)
    request(rig.socket_path, "demo", episodes=1, episode_time=60.0, reset_time=0.0, wait=False)
    assert wait_for(lambda: list((rig.state_dir / "demos").glob("*.mcap")))
    assert wait_for(lambda: request(rig.socket_path, "status")["mode"] == "demo")
    moving_s = time.monotonic()

    def at_full_stick() -> bool:  # the acceleration ramp is over: the same top speed twice
        vms = rig.wire.moving_vms(since_s=moving_s)
        return len(vms) >= 2 and vms[-1][1:] == vms[-2][1:]

    assert wait_for(at_full_stick)
    top_speed = max(max(abs(v[1]), abs(v[2])) for v in rig.wire.moving_vms())
    term_s = time.monotonic()
    daemon.signal(signal.SIGTERM)
    assert daemon.wait(stop_s) == 0
    exited_s = time.monotonic()
    assert daemon.notify.datagrams("STOPPING=1", since_s=term_s)
    after = rig.wire.vms(since_s=term_s)
    zero_at = first_zero_index(after)
    assert zero_at is not None and all(v[1:] == (0, 0) for v in after[zero_at:]), after
    assert wheel_targets(rig.emulator) == (0.0, 0.0)
    [path] = list((rig.state_dir / "demos").glob("*.mcap"))
    recording = open_recording(path)
    assert not recording.torn and recording.torn_at is None and not recording.live
    [episode] = recording.episodes.values()
    # whole and closed, and marked as cut short: it did not run its course
    assert episode.status == "interrupted" and len(episode.steps) >= 5
    assert max(max(abs(s["cmd"]["right"]), abs(s["cmd"]["left"])) for s in episode.steps) == top_speed
    print(
        f"\nrow 19: exit 0 {exited_s - term_s:.2f} s after SIGTERM (TimeoutStopSec {stop_s:g}); zero speed "
        f"after {zero_at} in-flight commands at {top_speed}; recording closed, episode interrupted, "
        f"{len(episode.steps)} steps"
    )


# ---------------------------------------------------------------------- row 21: bad config, bad model

BAD_CONFIGS = {
    "syntax": ('[robot]\nurl = "{url}"\nwatchdog_s = = 1\n', "TOML syntax error at line 3"),
    "range": ('[robot]\nurl = "{url}"\n[loop]\nrate_hz = 1000.0\n', "loop.rate_hz: 1000.0 is wrong"),
    "unknown key": ('[robot]\nurl = "{url}"\nwatchdog = 1\n', "robot.watchdog: is not a known key"),
    "mismatch": ('[robot]\nurl = "{url}"\nwatchdog_s = 1\n[loop]\nrate_hz = 0.5\n', "loop.rate_hz: 0.5 Hz"),
}


def test_row21_a_bad_config_is_one_clear_error_before_the_port_is_opened(rig):
    for name, (text, message) in BAD_CONFIGS.items():
        config = rig.config(f"{name.replace(' ', '-')}.toml", text=text.format(url=rig.robot_url))
        daemon = rig.start_daemon(config, ready=False)
        assert daemon.wait(WAIT_S) == 2, f"{name}: {daemon.log()}"
        output = daemon.log().strip()
        assert output.startswith(f"scoutd: {config}") and message in output, f"{name}: {output}"
        assert len([line for line in output.splitlines() if line.startswith("scoutd:")]) == 1
        assert daemon.notify.datagrams() == []  # not even a STATUS: it never got that far
    assert rig.proxy.counters(HOST_TO_ROBOT).bytes_received == 0 and rig.wire.commands == []
    assert not os.path.exists(rig.socket_path)


def test_row21_a_corrupt_or_foreign_model_is_refused_by_scoutctl_run_and_the_robot_stays_still(rig, bundles):
    rig.start_daemon()
    start_s = time.monotonic()
    done = scoutctl("--socket", rig.socket_path, "run", str(bundles["foreign"]), "--duration", "1")
    assert done.returncode != 0
    [error] = [line for line in done.stderr.splitlines() if line.startswith("scoutctl run:")]
    assert str(bundles["foreign"]) in error and "sonar numbering" in error, done.stderr
    with pytest.raises(RequestFailedError) as corrupt:
        request(rig.socket_path, "run", model=str(bundles["corrupt"]), duration=1.0)
    assert str(bundles["corrupt"]) in str(corrupt.value) and "torn" in str(corrupt.value)
    assert wait_for(lambda: len(rig.wire.vms(since_s=start_s)) >= 3)
    assert rig.wire.moving_vms(since_s=start_s) == [] and wheels_at_rest(rig.emulator)
    assert request(rig.socket_path, "status")["mode"] == "idle"
    print(f"\nrow 21: {error}\n        {corrupt.value}")
