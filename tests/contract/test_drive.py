"""What a Scout does when driven, written once and run against every backend (conftest.py).

Durations are read from the controller's own clock (the state's millisecond time), so the same
test means the same thing on virtual time, over a pty, and on the real robot.

Tolerances, and why:

* Stopping at a target: the host decides to brake once per control tick, and brakes using the
  acceleration it set (AC 300 = 0.762 m/s^2). The stop can land late by one tick of travel
  (about 35 ms over a pty: a 20 ms pause plus a 15.6 ms exchange at 38400 baud, i.e. 18 mm at
  0.5 m/s or 2.5 degrees at 1.2 rad/s), plus the 0.1 in / 0.1 degree wire resolution. The
  tolerance doubles that for scheduling jitter on a loaded machine: 40 mm and 5 degrees.
* Odometry against the emulator's true pose: there is no slip in these worlds, so they differ
  only by the report's resolution (0.1 in = 2.5 mm, 0.1 degree) and the physics step;
  allowed 6 mm and 0.5 degree.
* Driving straight: within those same 6 mm and 0.5 degree of the start line, except where the
  backend's wheels may take their commands a skew apart (``wheel_skew_s``, CAN in real time):
  one wheel then runs alone for the skew at start and at stop, turning the robot by up to
  v x skew / wheel separation each time, and the first turn carries it sideways over the metre.
* Sonar: no noise in these worlds; the reading is a whole number of inches, so +-1 in.
"""

from __future__ import annotations

import math
import threading
import time

import pytest

from drivers.scout import ReconnectPolicy
from firmware_proto import units
from firmware_proto.errors import LinkError
from firmware_proto.messages import STANDARD_SONAR_ORDER, MessageType
from firmware_proto.state import ScoutState

TICK_S = 0.02
ACCELERATION = 300  # 0.1 in/s^2, the §14 default, set explicitly so braking distances are known
ACCELERATION_M_S2 = units.tenth_inches_to_m(ACCELERATION)
STOP_TOLERANCE_M = 0.040
STOP_TOLERANCE_DEG = 5.0
TRUTH_TOLERANCE_M = 0.006
TRUTH_TOLERANCE_DEG = 0.5
#: §14: sonar transducers sit on a ring of 7.5 in around the centre, 22.5 degrees apart.
SONAR_RING_RADIUS_M = units.inches_to_m(7.5)
NO_ECHO_IN = 255


def controller_seconds(start: ScoutState, now: ScoutState) -> float:
    return ((now.controller_time_ms - start.controller_time_ms) % (1 << 32)) / 1000.0


def heading_change_deg(start_tenth_deg: int, now_tenth_deg: int) -> float:
    return ((now_tenth_deg - start_tenth_deg + 1800) % 3600 - 1800) / 10.0


def wrapped_deg(angle_rad: float) -> float:
    return math.degrees((angle_rad + math.pi) % (2 * math.pi) - math.pi)


def run_until(backend, command, done, max_s: float) -> ScoutState:
    """Send ``command()`` every tick until ``done(state)``; fail after ``max_s`` controller s."""
    first = state = command()
    while not done(state):
        assert controller_seconds(first, state) < max_s, f"not done after {max_s} s: {state}"
        backend.let_time_pass(TICK_S)
        state = command()
    return state


def stopped(state: ScoutState) -> bool:
    return state.right_wheel_speed == 0 and state.left_wheel_speed == 0 and not state.status.wheels_moving


def brake_then_settle(backend) -> ScoutState:
    driver = backend.driver
    run_until(backend, driver.stop, stopped, max_s=3.0)
    return driver.read_state()


def start_from_zero(backend) -> tuple[ScoutState, object]:
    driver = backend.driver
    backend.set_acceleration(ACCELERATION)
    state = driver.zero_odometry()
    assert (state.x_tenth_in, state.y_tenth_in, state.heading_tenth_deg) == (0, 0, 0)
    return state, backend.true_pose()


def pose_in_start_frame(start, now) -> tuple[float, float, float]:
    """The true displacement since ``start``, in the robot's start frame (x ahead, y left)."""
    dx, dy = now.x - start.x, now.y - start.y
    c, s = math.cos(start.heading), math.sin(start.heading)
    return c * dx + s * dy, -s * dx + c * dy, wrapped_deg(now.heading - start.heading)


def turn_left_90(backend, angular_rad_s: float = 1.2) -> ScoutState:
    driver = backend.driver
    start = driver.read_state()
    alpha = ACCELERATION_M_S2 / (units.WHEEL_SEPARATION_M / 2.0)  # rad/s^2 when wheels brake

    def braking_point(state: ScoutState) -> bool:
        omega = units.wheels_to_twist(state.right_wheel_speed, state.left_wheel_speed)[1]
        brake_deg = math.degrees(omega * omega / (2.0 * alpha))
        return heading_change_deg(start.heading_tenth_deg, state.heading_tenth_deg) + brake_deg >= 90.0

    run_until(backend, lambda: driver.drive(0.0, angular_rad_s), braking_point, max_s=4.0)
    return brake_then_settle(backend)


def test_drive_one_metre_forward(backend):
    driver = backend.driver
    _, truth_start = start_from_zero(backend)

    def braking_point(state: ScoutState) -> bool:
        v = units.wheels_to_twist(state.right_wheel_speed, state.left_wheel_speed)[0]
        return state.x_m + v * v / (2.0 * ACCELERATION_M_S2) >= 1.0

    run_until(backend, lambda: driver.drive(0.5, 0.0), braking_point, max_s=5.0)
    end = brake_then_settle(backend)

    skew_turn_rad = 0.5 * backend.wheel_skew_s / units.WHEEL_SEPARATION_M
    assert end.x_m == pytest.approx(1.0, abs=STOP_TOLERANCE_M)
    assert abs(end.y_m) <= TRUTH_TOLERANCE_M + skew_turn_rad * 1.0
    assert abs(heading_change_deg(0, end.heading_tenth_deg)) <= TRUTH_TOLERANCE_DEG + math.degrees(2 * skew_turn_rad)
    if truth_start is not None:
        ahead, left, turned = pose_in_start_frame(truth_start, backend.true_pose())
        assert ahead == pytest.approx(end.x_m, abs=TRUTH_TOLERANCE_M)
        assert left == pytest.approx(end.y_m, abs=TRUTH_TOLERANCE_M)
        assert abs(turned) <= TRUTH_TOLERANCE_DEG


def test_rotate_90_degrees_counter_clockwise(backend):
    _, truth_start = start_from_zero(backend)
    end = turn_left_90(backend)

    assert heading_change_deg(0, end.heading_tenth_deg) == pytest.approx(90.0, abs=STOP_TOLERANCE_DEG)
    assert math.hypot(end.x_m, end.y_m) <= TRUTH_TOLERANCE_M  # turned on the spot
    if truth_start is not None:
        _, _, turned = pose_in_start_frame(truth_start, backend.true_pose())
        assert turned == pytest.approx(heading_change_deg(0, end.heading_tenth_deg), abs=TRUTH_TOLERANCE_DEG)


def test_controller_watchdog_stops_the_wheels_when_the_host_goes_silent(backend):
    driver = backend.driver
    watchdog_s = 1
    backend.set_acceleration(ACCELERATION)
    driver.set_watchdog(watchdog_s)
    moving = run_until(backend, lambda: driver.drive(0.3, 0.0), lambda s: s.status.wheels_moving, max_s=2.0)
    speed_m_s = units.wheels_to_twist(moving.right_wheel_speed, moving.left_wheel_speed)[0]

    # Silence: no frame at all for the watchdog period plus the time to decelerate, plus margin.
    backend.let_time_pass(watchdog_s + 0.3 / ACCELERATION_M_S2 + 0.3)
    truth_before = backend.true_pose()
    backend.let_time_pass(0.2)
    truth_after = backend.true_pose()

    assert speed_m_s > 0.0
    if backend.silence_latches_a_fault:
        with pytest.raises(LinkError, match="WATCHDOG_TIMER_EXPIRED"):
            driver.read_state()
        assert not driver.is_connected
    else:
        assert stopped(driver.read_state())
    if truth_before is not None:
        assert math.hypot(truth_after.x - truth_before.x, truth_after.y - truth_before.y) <= 1e-6


def test_sonar_facing_the_wall_reads_its_distance(emulated_backend):
    backend = emulated_backend
    driver = backend.driver
    driver.configure_sonar(15, STANDARD_SONAR_ORDER)
    backend.let_time_pass(16 * 15 * 0.004 + 0.2)  # one full ring of firings, and some
    state = driver.read_state()

    pose = backend.true_pose()
    # Straight-wall world: the wall is the line y = 0, to the robot's left (sonar 4 faces +90°).
    assert pose.heading == pytest.approx(0.0, abs=1e-9) and pose.y < 0
    expected_in = units.m_to_inches(-pose.y - SONAR_RING_RADIUS_M)
    assert state.sonar_ranges_in[4] == pytest.approx(expected_in, abs=1.0)
    assert state.sonar_ranges_in[12] == NO_ECHO_IN  # facing away: nothing within range
    assert driver.read_sonar().sonar_ranges_in == state.sonar_ranges_in


def test_driving_into_the_wall_presses_the_front_bumper_and_the_body_stops(emulated_backend):
    backend = emulated_backend
    driver = backend.driver
    backend.set_acceleration(ACCELERATION)
    turn_left_90(backend)  # now facing the wall

    bumped = run_until(backend, lambda: driver.drive(0.2, 0.0), lambda s: s.bumper != 0, max_s=5.0)
    assert 0 in bumped.bumper_zones
    at_contact = backend.true_pose()
    # Keep pushing: the wall holds the body where it touched.
    run_until(backend, lambda: driver.drive(0.2, 0.0), lambda s: controller_seconds(bumped, s) >= 0.3, max_s=1.0)
    pushed = backend.true_pose()
    state = brake_then_settle(backend)

    assert 0 in state.bumper_zones
    assert math.hypot(pushed.x - at_contact.x, pushed.y - at_contact.y) <= 0.005
    assert pushed.y <= 0.0  # never through the wall


def test_unplugging_mid_motion_gives_a_link_error_and_reconnect_follows_the_replug(emulated_backend):
    backend = emulated_backend
    driver = backend.driver
    run_until(backend, lambda: driver.drive(0.2, 0.0), lambda s: s.status.wheels_moving, max_s=2.0)

    backend.unplug()
    with pytest.raises(LinkError):
        for _ in range(3):  # a byte may still sit in the kernel's buffer; the line is dead after
            driver.drive(0.2, 0.0)
    assert not driver.is_connected

    sent_after: list[bytes] = []
    driver.add_tap(lambda direction, data, t: direction == "tx" and sent_after.append(data))
    outcome: list[BaseException | None] = []

    def reconnect() -> None:
        try:
            driver.reconnect(ReconnectPolicy(initial_delay_s=0.02, max_delay_s=0.1, deadline_s=10.0))
            outcome.append(None)
        except BaseException as exc:  # handed to the test thread below
            outcome.append(exc)

    worker = threading.Thread(target=reconnect)
    worker.start()
    deadline = time.monotonic() + 10.0
    while driver.counters.reconnect_attempts < 2 and time.monotonic() < deadline:
        time.sleep(0.005)
    backend.replug()
    worker.join(timeout=15.0)

    assert outcome == [None]
    assert driver.is_connected and driver.counters.reconnects == 1
    assert driver.counters.reconnect_attempts >= 2
    # The watchdog was armed again; no motion was re-sent on the driver's own initiative.
    assert {frame[3] for frame in sent_after} <= {MessageType.CONF_TM}
    assert driver.read_state().controller_time_ms > 0
