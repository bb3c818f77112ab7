"""The CAN drive against the emulated controllers on a virtual bus, in virtual time: start-up
gating, driving 1 m and turning 90 degrees (odometry and true pose), stop, latched faults
(lost heartbeat, axis error, bus-off, a dead bus), refusals before sending, and MergedBase
joining the serial controller's senses with the CAN wheels, up to a ControlLoop run."""

from __future__ import annotations

import math
import time
import uuid

import can
import pytest

from drivers.base import Drive, MergedBase, OdometryDrive, WheelOdometry, merge_state
from drivers.odrive_can import CanBusConfig, DriveFaultError, DriveNotReadyError, OdriveCanDrive
from firmware_proto import messages as msg
from firmware_proto import units
from firmware_proto.errors import EncodeError, LinkError, RejectedError
from firmware_proto.state import ScoutState
from odrive_proto import cansimple as cs
from odrive_proto.cansimple import AxisError, AxisState
from sim_backend.can_motor import CanDrivenBody, CanMotorBoard, CanMotorPump, WheelMount
from sim_backend.clock import VirtualClock
from sim_backend.controller import ScoutController
from sim_backend.robot import SimRobot
from sim_backend.world import World

RIGHT, LEFT = 3, 4
RADIUS_M, GEAR = 0.08, 10.0
TICK_S = 0.1  # the control loop's 10 Hz


class Rig:
    """Emulated wheels on one end of a virtual bus, the drive on the other, one virtual clock."""

    def __init__(self, *, serial: bool = False, start: bool = True) -> None:
        self.channel = f"odrive-{uuid.uuid4().hex}"
        self.clock = VirtualClock()
        self.body = CanDrivenBody(SimRobot(World.load("straight-wall"), seed=1, sonar_noise_in=0.0))
        self.serial = ScoutController(self.body, self.clock) if serial else None
        self.board = CanMotorBoard(
            self.body,
            self.clock,
            right=WheelMount(RIGHT, RADIUS_M, GEAR, +1),
            left=WheelMount(LEFT, RADIUS_M, GEAR, -1),
            physics=self.serial,
        )
        self.emulator_bus = can.Bus(interface="virtual", channel=self.channel)
        self.host_bus = can.Bus(interface="virtual", channel=self.channel)
        self.pump = CanMotorPump(self.board, self.emulator_bus)
        self.sent: list[tuple[int, object]] = []
        self.drive = OdriveCanDrive(self.host_bus, RIGHT, LEFT, RADIUS_M, GEAR, clock=self.clock, start=False)
        self.drive.add_tap(self._record)
        if start:
            self.drive.start()

    def _record(self, direction, frame_id, data, t):
        if direction == "tx":
            self.sent.append(cs.decode(frame_id, data, False))

    def run(self, dt_s: float) -> None:
        self.pump.advance(dt_s)

    def arm(self) -> None:
        self.run(0.25)
        assert self.drive.ready

    def drive_until(self, right: int, left: int, done, limit_s: float = 10.0) -> None:
        """Command at 10 Hz until ``done(odometry)``, then command zero and let it settle."""
        t = 0.0
        while not done(self.drive.odometry()):
            assert t < limit_s, "the robot never got there"
            self.drive.drive_wheels(right, left)
            self.run(TICK_S)
            t += TICK_S
        self.drive.drive_wheels(0, 0)
        self.run(0.5)

    def close(self) -> None:
        self.drive.close()
        self.emulator_bus.shutdown()
        self.host_bus.shutdown()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_the_drive_has_the_drive_shape(rig):
    assert isinstance(rig.drive, Drive) and isinstance(rig.drive, OdometryDrive)


def test_start_up_clears_errors_selects_velocity_passthrough_and_requests_closed_loop(rig):
    for node in (RIGHT, LEFT):
        mine = [m for n, m in rig.sent if n == node]
        assert mine == [
            cs.ClearErrors(),
            cs.SetControllerMode(2, 1),
            cs.SetInputVel(0.0, 0.0),
            cs.SetAxisState(AxisState.CLOSED_LOOP_CONTROL),
        ]
    rig.run(0.25)
    assert rig.board.right.closed_loop and rig.board.left.closed_loop and rig.drive.ready


def test_refuses_to_drive_before_any_heartbeat_reports_closed_loop(rig):
    with pytest.raises(DriveNotReadyError, match="no heartbeat yet") as caught:
        rig.drive.drive_wheels(100, 100)
    assert isinstance(caught.value, RejectedError)
    assert not any(isinstance(m, cs.SetInputVel) and m.vel_turns_s for _, m in rig.sent)


def test_refuses_to_drive_while_one_axis_stays_out_of_closed_loop(rig):
    rig.pump.pump()  # the controllers take the start-up commands
    rig.board.raise_axis_error(LEFT, AxisError.ENCODER_FAILED)
    rig.run(0.25)
    with pytest.raises(DriveNotReadyError, match=r"left wheel controller \(node 4\).*axis error 0x100"):
        rig.drive.drive_wheels(100, 100)
    assert rig.drive.fault is None and rig.drive.is_connected  # start-up trouble is not a fault
    assert rig.board.right.input_vel_turns_s == 0.0


def test_drive_one_metre(rig):
    rig.arm()
    x0, y0, _ = rig.board.true_pose
    rig.drive_until(200, 200, lambda odo: odo.x_m >= 1.0)
    odo = rig.drive.odometry()
    true_dx = rig.board.true_pose.x - x0
    assert 1.0 <= true_dx < 1.08
    assert odo.x_m == pytest.approx(true_dx, abs=0.002)
    assert abs(odo.y_m) < 1e-3 and abs(odo.heading_rad) < 1e-3
    assert abs(rig.board.true_pose.y - y0) < 1e-3
    assert odo.right_wheel_m_s == 0.0 and odo.left_wheel_m_s == 0.0
    # Mirrored mounting: the left motor turned backwards all the way.
    assert rig.board.right.pos_turns > 0 > rig.board.left.pos_turns


def test_rotate_ninety_degrees(rig):
    rig.arm()
    pose0 = rig.board.true_pose
    rig.drive_until(100, -100, lambda odo: odo.heading_rad >= math.pi / 2)
    odo = rig.drive.odometry()
    turned = rig.board.true_pose.heading - pose0.heading
    assert math.radians(90) <= turned < math.radians(97)
    assert odo.heading_rad == pytest.approx(turned, abs=math.radians(0.5))
    assert math.hypot(odo.x_m, odo.y_m) < 0.005
    assert math.hypot(rig.board.true_pose.x - pose0.x, rig.board.true_pose.y - pose0.y) < 0.005


def test_wheel_speed_reaches_the_motor_in_turns_per_second(rig):
    rig.arm()
    rig.drive.drive_wheels(100, -50)
    rig.run(0.05)
    metres_per_turn = 2 * math.pi * RADIUS_M / GEAR
    assert rig.board.right.input_vel_turns_s == pytest.approx(0.254 / metres_per_turn, rel=1e-6)
    assert rig.board.left.input_vel_turns_s == pytest.approx(0.127 / metres_per_turn, rel=1e-6)  # mirrored


def test_command_silence_is_not_the_drives_business_but_stop_sends_zero_then_idle(rig):
    rig.arm()
    rig.drive.drive_wheels(200, 200)
    rig.run(1.0)  # nobody commands: the controllers hold the last set-point
    assert rig.board.right.input_vel_turns_s > 0 and rig.board.right.vel_turns_s > 0
    rig.sent.clear()
    rig.drive.stop()
    for node in (RIGHT, LEFT):
        assert [m for n, m in rig.sent if n == node] == [cs.SetInputVel(0.0, 0.0), cs.SetAxisState(AxisState.IDLE)]
    rig.run(0.5)
    assert rig.board.right.state is AxisState.IDLE and rig.board.right.vel_turns_s == 0.0
    x = rig.board.true_pose.x
    rig.run(0.5)
    assert rig.board.true_pose.x == x
    with pytest.raises(DriveNotReadyError, match="call start"):
        rig.drive.drive_wheels(100, 100)
    rig.drive.start()
    rig.arm()
    rig.drive.drive_wheels(100, 100)


@pytest.mark.parametrize("hook", ["kill_node", "stop_heartbeats"])
def test_a_lost_heartbeat_latches_a_link_fault(rig, hook):
    rig.arm()
    rig.drive.drive_wheels(150, 150)
    rig.run(TICK_S)
    getattr(rig.board, hook)(LEFT)
    for _ in range(2):  # within the 0.3 s timeout the drive still works
        rig.drive.drive_wheels(150, 150)
        rig.run(TICK_S)
    rig.run(0.3)
    with pytest.raises(DriveFaultError, match=r"no heartbeat from the left wheel controller \(node 4\)") as caught:
        rig.drive.drive_wheels(150, 150)
    assert isinstance(caught.value, LinkError)
    assert not rig.drive.is_connected and "heartbeat" in rig.drive.fault
    if hook == "kill_node":
        rig.board.revive_node(LEFT)
    else:
        rig.board.resume_heartbeats(LEFT)
    rig.run(0.3)
    with pytest.raises(DriveFaultError):  # latched: fresh heartbeats do not clear it
        rig.drive.odometry()
    rig.drive.reconnect()
    rig.arm()
    assert rig.drive.fault is None
    rig.drive.drive_wheels(100, 100)


def test_an_axis_error_latches_a_stop(rig):
    rig.arm()
    rig.drive.drive_wheels(150, 150)
    rig.run(TICK_S)
    rig.board.raise_axis_error(RIGHT, AxisError.MOTOR_FAILED)
    rig.run(TICK_S)
    with pytest.raises(DriveFaultError, match=r"right wheel controller \(node 3\) reports axis error 0x40"):
        rig.drive.drive_wheels(150, 150)
    send_count = len(rig.sent)
    with pytest.raises(DriveFaultError):
        rig.drive.drive_wheels(150, 150)
    assert len(rig.sent) == send_count  # nothing more was commanded while latched
    rig.run(0.5)
    assert rig.board.right.vel_turns_s == 0.0
    rig.drive.reconnect()  # clears the error on the controller and arms again
    rig.arm()


def test_leaving_closed_loop_without_an_error_is_a_fault_too(rig):
    rig.arm()
    frame_id, data, _ = cs.encode(cs.SetAxisState(AxisState.IDLE), LEFT)
    rig.board.receive(frame_id, data, False)  # someone else on the bus idled the axis
    rig.run(TICK_S)
    with pytest.raises(DriveFaultError, match="left closed loop"):
        rig.drive.drive_wheels(0, 0)


def test_bus_off_latches_a_link_fault(rig):
    rig.arm()
    rig.board.bus_off()
    rig.run(TICK_S)
    with pytest.raises(DriveFaultError, match="bus-off"):
        rig.drive.drive_wheels(0, 0)
    assert "bus-off" in rig.drive.fault


def test_a_dead_bus_latches_a_link_fault(rig):
    rig.arm()
    rig.host_bus.shutdown()
    with pytest.raises(DriveFaultError, match="bus"):
        rig.drive.drive_wheels(10, 10)
    assert rig.drive.fault is not None
    rig.drive.close()  # closing a drive on a dead bus does not raise


@pytest.mark.parametrize(
    "right,left,what",
    [
        (10.5, 0, "whole number"),
        (0, math.nan, "finite"),
        ("fast", 0, "whole number"),
        (40000, 0, "beyond"),
    ],
)
def test_unencodable_speeds_are_refused_before_sending(rig, right, left, what):
    rig.arm()
    before = len(rig.sent)
    with pytest.raises(EncodeError, match=what):
        rig.drive.drive_wheels(right, left)
    assert len(rig.sent) == before


def test_zero_odometry(rig):
    rig.arm()
    rig.drive_until(200, 200, lambda odo: odo.x_m >= 0.3)
    assert rig.drive.zero_odometry() == WheelOdometry(0.0, 0.0, 0.0, 0.0, 0.0, rig.drive.odometry().samples)


@pytest.mark.parametrize(
    "kwargs,what",
    [
        ({"right_node": 3, "left_node": 3}, "both 3"),
        ({"right_node": 64}, "right_node"),
        ({"left_direction": 0}, "left_direction"),
        ({"wheel_radius_m": 0.0}, "wheel_radius_m"),
        ({"gear_ratio": math.inf}, "gear_ratio"),
        ({"heartbeat_timeout_s": -1}, "heartbeat_timeout_s"),
    ],
)
def test_bad_settings_are_refused_before_the_bus_is_touched(kwargs, what):
    args = {"right_node": RIGHT, "left_node": LEFT, "wheel_radius_m": RADIUS_M, "gear_ratio": GEAR, **kwargs}
    with pytest.raises(ValueError, match=what):
        OdriveCanDrive({"interface": "no-such-interface", "channel": "x"}, **args)


def test_a_bus_config_is_opened_and_closed_by_the_drive():
    with pytest.raises(ValueError, match="unknown CAN bus setting"):
        OdriveCanDrive({"interface": "virtual", "channel": "x", "speed": 1}, RIGHT, LEFT, RADIUS_M, GEAR)
    channel = f"odrive-{uuid.uuid4().hex}"
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        drive = OdriveCanDrive(CanBusConfig("virtual", channel), RIGHT, LEFT, RADIUS_M, GEAR, clock=VirtualClock())
        assert listener.recv(timeout=0) is not None  # the start-up went out on that bus
        drive.close()
        drive.close()
        with pytest.raises(LinkError, match="closed"):
            drive.drive_wheels(0, 0)
    finally:
        listener.shutdown()


# -- MergedBase -----------------------------------------------------------------------------------


class FakeSensing:
    """A serial controller stand-in whose wheel fields are deliberately wrong."""

    def __init__(self) -> None:
        self.calls: list[str] = []
        self.is_connected = True
        self.link = "serial-link"
        self.counters = "serial-counters"
        self.state = ScoutState(
            sonar_ranges_in=tuple(range(16)),
            bumper=0b10,
            x_tenth_in=999,
            right_wheel_speed=77,
            left_wheel_speed=77,
            motor_status=0x43,
            controller_time_ms=1234,
        )

    def read_state(self):
        self.calls.append("GS")
        return self.state

    def set_watchdog(self, timeout_s):
        self.calls.append(f"CONF_TM {timeout_s}")
        return self.state

    def configure_sonar(self, rate_4ms, order):
        self.calls.append(f"CONF_SN {rate_4ms}")
        return self.state

    def reconnect(self, policy=None):
        self.calls.append("reconnect")
        self.is_connected = True

    def close(self):
        self.calls.append("close")


def test_merge_takes_pose_and_wheels_from_the_drive_and_the_rest_from_the_serial_controller():
    sensed = FakeSensing().state
    merged = merge_state(sensed, WheelOdometry(1.0, -0.5, math.pi / 2, 0.254, 0.0))
    assert merged.sonar_ranges_in == sensed.sonar_ranges_in and merged.bumper == sensed.bumper
    assert merged.controller_time_ms == 1234 and merged.emergency_stop
    assert (merged.x_tenth_in, merged.y_tenth_in, merged.heading_tenth_deg) == (394, -197, 900)
    assert (merged.right_wheel_speed, merged.left_wheel_speed) == (100, 0)
    assert merged.status.right_wheel_moving and not merged.status.left_wheel_moving
    far = merge_state(sensed, WheelOdometry(-200.0, 0.0, -0.1))
    assert far.x_tenth_in == -units.S16_MAX and far.heading_tenth_deg == 3542


def test_merged_base_drives_the_can_wheels_and_reads_the_senses(rig):
    sensing = FakeSensing()
    base = MergedBase(sensing, rig.drive)
    state = base.set_watchdog(1)
    assert base.configure_sonar(15, msg.STANDARD_SONAR_ORDER).sonar_ranges_in == tuple(range(16))
    assert state.x_tenth_in == 0 and state.right_wheel_speed == 0
    rig.arm()
    for _ in range(10):
        state = base.drive_wheels(200, 200)
        rig.run(TICK_S)
    assert sensing.calls[:2] == ["CONF_TM 1", "CONF_SN 15"] and sensing.calls.count("GS") == 10
    assert state.right_wheel_speed == 200 and state.x_tenth_in > 100
    assert base.last_state is state and base.link == "serial-link" and base.counters == "serial-counters"
    assert base.zero_odometry().x_tenth_in == 0
    assert base.is_connected


def test_merged_base_raises_a_link_error_on_a_can_fault_and_reconnects_only_the_can_side(rig):
    sensing = FakeSensing()
    base = MergedBase(sensing, rig.drive)
    rig.arm()
    rig.board.kill_node(RIGHT)
    rig.run(0.5)
    with pytest.raises(LinkError, match="right wheel"):
        base.drive_wheels(100, 100)
    assert not base.is_connected
    rig.board.revive_node(RIGHT)
    base.reconnect()
    assert "reconnect" not in sensing.calls  # the serial link was never down
    rig.arm()
    assert base.drive_wheels(0, 0).sonar_ranges_in == tuple(range(16))
    base.stop()
    base.close()
    assert sensing.calls[-1] == "close" and not rig.drive.is_connected


class EmulatorSensing:
    """The serial controller emulator (sans-IO) answering the calls MergedBase makes."""

    def __init__(self, controller: ScoutController) -> None:
        self.controller = controller
        self.is_connected = True
        self.link = None
        self.counters = controller.counters

    def _command(self, message) -> ScoutState:
        self.controller.receive(message.to_bytes())
        return self.controller.state()

    def read_state(self):
        return self._command(msg.GS())

    def set_watchdog(self, timeout_s):
        return self._command(msg.CONF_TM(timeout_s))

    def configure_sonar(self, rate_4ms, order):
        return self._command(msg.CONF_SN(rate_4ms, tuple(order)))

    def reconnect(self, policy=None):
        pass

    def close(self):
        self.is_connected = False


class PumpedClock:
    """The loop's clock: sleeping lets virtual time pass with the CAN emulator pumped."""

    def __init__(self, rig: Rig) -> None:
        self._rig = rig

    def now(self) -> float:
        return self._rig.clock.now()

    def sleep(self, dt_s: float) -> None:
        if dt_s > 0:
            self._rig.run(dt_s)


def test_the_control_loop_runs_a_retrofitted_scout_through_merged_base():
    from scoutd.runtime.loop import ControlLoop, SourceOutput
    from scoutd.runtime.safety import SafetyLayer, WheelCommand

    class Forward:
        def poll(self, now_s, state):
            return SourceOutput(WheelCommand(150, 150, "human"))

    rig = Rig(serial=True)
    try:
        base = MergedBase(EmulatorSensing(rig.serial), rig.drive)
        ticks = []
        loop = ControlLoop(base, SafetyLayer(), rate_hz=10, clock=PumpedClock(rig))
        loop.add_listener(type("L", (), {"on_tick": lambda self, t: ticks.append(t)})())
        loop.set_source(Forward())
        x0 = rig.board.true_pose.x
        loop.run(3.0)
        moved = rig.board.true_pose.x - x0
        assert moved > 0.5
        last = [t.state for t in ticks if t.state is not None][-1]
        assert last.sonar_ranges_in[4] != 255  # senses from the serial controller
        assert units.tenth_inches_to_m(last.x_tenth_in) == pytest.approx(moved, abs=0.05)
        rig.pump.pump()
        assert rig.board.right.input_vel_turns_s == 0.0  # the loop's shutdown sent zero
    finally:
        rig.close()


def test_real_time_thread_brings_the_drive_to_closed_loop():
    """Real time on the emulator's thread; the generous timeout only bounds a broken run."""
    from sim_backend.can_motor import CanMotorThread
    from sim_backend.clock import MonotonicClock

    channel = f"odrive-{uuid.uuid4().hex}"
    clock = MonotonicClock()
    board = CanMotorBoard(
        SimRobot(World.load("straight-wall"), seed=1),
        clock,
        right=WheelMount(RIGHT, RADIUS_M, GEAR, +1),
        left=WheelMount(LEFT, RADIUS_M, GEAR, -1),
    )
    emulator_bus = can.Bus(interface="virtual", channel=channel)
    host_bus = can.Bus(interface="virtual", channel=channel)
    thread = CanMotorThread(CanMotorPump(board, emulator_bus)).start()
    try:
        drive = OdriveCanDrive(host_bus, RIGHT, LEFT, RADIUS_M, GEAR, clock=clock)
        drive.wait_ready(5.0)
        drive.drive_wheels(50, 50)
        drive.close()
    finally:
        thread.stop()
        host_bus.shutdown()
    assert thread.failure is None
    emulator_bus.shutdown()
    dead = CanMotorThread(CanMotorPump(board, emulator_bus)).start()
    for _ in range(500):  # the thread ends on its own once the closed bus raises
        if dead.failure is not None:
            break
        time.sleep(0.01)
    dead.stop()
    assert isinstance(dead.failure, can.CanOperationError)  # kept, not swallowed


def test_wait_ready_names_what_it_waited_for(rig):
    with pytest.raises(DriveNotReadyError, match="not in closed loop after 0.05 s"):
        rig.drive.wait_ready(0.05)  # nobody pumps the emulator: virtual time passes in vain
