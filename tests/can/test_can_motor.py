"""The emulated CANSimple wheel controllers: broadcasts, remote requests, closed-loop gating,
Estop and Clear_Errors, fault hooks, the virtual-bus pump, and one body shared with the serial
controller emulator. Virtual time throughout."""

from __future__ import annotations

import math
import uuid

import can
import pytest

from firmware_proto import messages as msg
from odrive_proto import cansimple as cs
from odrive_proto.cansimple import AxisError, AxisState
from sim_backend.can_motor import (
    CAN_ERR_BUSOFF,
    CanDrivenBody,
    CanMotorBoard,
    CanMotorConfig,
    CanMotorPump,
    WheelMount,
)
from sim_backend.clock import MonotonicClock, VirtualClock
from sim_backend.controller import ScoutController
from sim_backend.robot import SimRobot
from sim_backend.world import World

RIGHT, LEFT = 1, 2
RADIUS_M, GEAR = 0.08, 10.0


def make_board(config: CanMotorConfig | None = None, **kw):
    clock = VirtualClock()
    robot = SimRobot(World.load("straight-wall"), seed=1, sonar_noise_in=0.0)
    board = CanMotorBoard(
        robot,
        clock,
        right=WheelMount(RIGHT, RADIUS_M, GEAR, +1),
        left=WheelMount(LEFT, RADIUS_M, GEAR, -1),
        config=config,
        **kw,
    )
    return board, clock, robot


def send(board, node, message):
    frame_id, data, remote = cs.encode(message, node)
    return board.receive(frame_id, data, remote)


def decoded(frames):
    return [cs.decode(f.arbitration_id, f.data, f.is_remote) for f in frames if not f.is_error_frame]


def arm(board, node):
    send(board, node, cs.SetControllerMode(cs.ControlMode.VELOCITY, cs.InputMode.PASSTHROUGH))
    send(board, node, cs.SetAxisState(AxisState.CLOSED_LOOP_CONTROL))


def run(board, clock, dt_s, step_s=0.01):
    frames = []
    end = clock.now() + dt_s
    while clock.now() < end - 1e-9:
        clock.advance(step_s)
        frames += board.poll()
    return frames


def test_heartbeats_and_estimates_follow_their_periods():
    board, clock, _ = make_board(CanMotorConfig(heartbeat_period_s=0.1, encoder_period_s=0.05))
    frames = decoded(board.step_to(0.0) + run(board, clock, 1.0))
    for node in (RIGHT, LEFT):
        beats = [m for n, m in frames if n == node and isinstance(m, cs.Heartbeat)]
        estimates = [m for n, m in frames if n == node and isinstance(m, cs.EncoderEstimates)]
        assert len(beats) == 11 and len(estimates) == 21  # t = 0 .. 1.0 s inclusive
        assert beats[-1] == cs.Heartbeat(0, AxisState.IDLE, 0, 1)


def test_frames_carry_the_time_they_were_sent():
    board, clock, _ = make_board(CanMotorConfig(heartbeat_period_s=0.1, encoder_period_s=0))
    clock.advance(0.35)
    times = sorted({round(f.timestamp_s, 6) for f in board.poll()})
    assert times == [0.0, 0.1, 0.2, 0.3]


def test_encoder_broadcast_off_still_answers_remote_requests():
    board, clock, _ = make_board(CanMotorConfig(encoder_period_s=0))
    assert not any(isinstance(m, cs.EncoderEstimates) for _, m in decoded(run(board, clock, 0.5)))
    replies = decoded(send(board, RIGHT, cs.RemoteRequest(cs.EncoderEstimates)))
    assert replies == [(RIGHT, cs.EncoderEstimates(0.0, 0.0))]
    assert decoded(send(board, LEFT, cs.RemoteRequest(cs.BusVoltageCurrent))) == [
        (LEFT, cs.BusVoltageCurrent(24.0, 0.0))
    ]
    assert decoded(send(board, LEFT, cs.RemoteRequest(cs.Heartbeat))) == [(LEFT, cs.Heartbeat(0, AxisState.IDLE, 0, 1))]


def test_input_velocity_is_ignored_until_closed_loop_in_velocity_mode():
    board, clock, robot = make_board()
    start_x = robot.true_pose.x
    send(board, RIGHT, cs.SetInputVel(10.0))  # idle
    send(board, RIGHT, cs.SetAxisState(AxisState.CLOSED_LOOP_CONTROL))
    send(board, RIGHT, cs.SetInputVel(10.0))  # closed loop, but still position control
    run(board, clock, 0.5)
    assert board.right.counters.ignored_inputs == 2
    assert board.right.pos_turns == 0.0 and robot.true_pose.x == start_x
    arm(board, RIGHT)
    send(board, RIGHT, cs.SetInputVel(10.0))
    run(board, clock, 0.5)
    assert board.right.input_vel_turns_s == 10.0 and board.right.pos_turns > 0
    assert robot.true_pose != (start_x, -0.6, 0.0)


def test_mirrored_motor_turns_backwards_while_its_wheel_drives_forward():
    board, clock, robot = make_board()
    for node, vel in ((RIGHT, 10.0), (LEFT, -10.0)):
        arm(board, node)
        send(board, node, cs.SetInputVel(vel))
    x0 = robot.true_pose.x
    run(board, clock, 1.0)
    assert board.right.pos_turns > 5 and board.left.pos_turns < -5
    # Both wheels forward at 10 turns/s through a 10:1 gear on a 0.08 m wheel: 0.50 m/s.
    assert robot.true_pose.x - x0 == pytest.approx(2 * math.pi * RADIUS_M, rel=0.06)
    assert abs(robot.true_pose.heading) < 1e-6


def test_estop_sets_the_error_and_idles_until_errors_are_cleared():
    board, clock, _ = make_board()
    arm(board, RIGHT)
    send(board, RIGHT, cs.SetInputVel(5.0))
    send(board, RIGHT, cs.Estop())
    assert board.right.state is AxisState.IDLE and board.right.axis_error & AxisError.ESTOP_REQUESTED
    beat = decoded(send(board, RIGHT, cs.RemoteRequest(cs.Heartbeat)))[0][1]
    assert beat.axis_error == AxisError.ESTOP_REQUESTED and beat.axis_state == AxisState.IDLE
    send(board, RIGHT, cs.SetAxisState(AxisState.CLOSED_LOOP_CONTROL))
    assert board.right.state is AxisState.IDLE and board.right.counters.refused_states == 1
    send(board, RIGHT, cs.ClearErrors())
    assert board.right.axis_error == 0 and board.right.state is AxisState.IDLE
    send(board, RIGHT, cs.SetAxisState(AxisState.CLOSED_LOOP_CONTROL))
    assert board.right.closed_loop and board.right.input_vel_turns_s == 0.0


def test_an_unmodelled_state_request_raises_invalid_state():
    board, _, _ = make_board()
    send(board, LEFT, cs.SetAxisState(AxisState.FULL_CALIBRATION_SEQUENCE))
    assert board.left.axis_error == AxisError.INVALID_STATE


def test_idle_runs_the_motor_down():
    board, clock, _ = make_board()
    arm(board, RIGHT)
    send(board, RIGHT, cs.SetInputVel(10.0))
    run(board, clock, 0.5)
    send(board, RIGHT, cs.SetAxisState(AxisState.IDLE))
    run(board, clock, 0.5)
    assert board.right.setpoint_turns_s == 0.0 and board.right.vel_turns_s == 0.0


def test_frames_for_other_nodes_and_garbage_are_counted_not_obeyed():
    board, _, _ = make_board()
    send(board, 7, cs.SetAxisState(AxisState.CLOSED_LOOP_CONTROL))
    board.receive(cs.arbitration_id(RIGHT, cs.SetInputVel.COMMAND_ID), b"\x00\x01", False)
    board.receive(0x1234, bytes(8), False, is_extended_id=True)
    assert board.counters.foreign_frames == 2 and board.counters.bad_frames == 1
    assert not board.right.closed_loop and not board.left.closed_loop


def test_stopped_heartbeats_leave_the_estimates_running():
    board, clock, _ = make_board()
    board.stop_heartbeats(LEFT)
    frames = decoded(run(board, clock, 0.5))
    assert not any(n == LEFT and isinstance(m, cs.Heartbeat) for n, m in frames)
    assert any(n == LEFT and isinstance(m, cs.EncoderEstimates) for n, m in frames)
    assert any(n == RIGHT and isinstance(m, cs.Heartbeat) for n, m in frames)


def test_a_dead_node_is_silent_deaf_and_its_wheel_stops():
    board, clock, _ = make_board()
    arm(board, LEFT)
    send(board, LEFT, cs.SetInputVel(-10.0))
    run(board, clock, 0.3)
    board.kill_node(LEFT)
    assert send(board, LEFT, cs.RemoteRequest(cs.Heartbeat)) == []
    frames = decoded(run(board, clock, 0.5))
    assert all(n == RIGHT for n, _ in frames)
    assert board.left.vel_turns_s == 0.0
    board.revive_node(LEFT)
    assert decoded(send(board, LEFT, cs.RemoteRequest(cs.Heartbeat)))[0][1].axis_state == AxisState.IDLE


def test_raised_axis_error_shows_in_the_heartbeat_and_disarms():
    board, clock, _ = make_board()
    arm(board, RIGHT)
    board.raise_axis_error(RIGHT, AxisError.MOTOR_FAILED)
    beats = [m for n, m in decoded(run(board, clock, 0.2)) if n == RIGHT and isinstance(m, cs.Heartbeat)]
    assert beats and all(b.axis_error == AxisError.MOTOR_FAILED and b.axis_state == AxisState.IDLE for b in beats)


def test_bus_off_sends_one_error_frame_then_nothing_until_recovery():
    board, clock, _ = make_board()
    board.bus_off()
    frames = run(board, clock, 0.5)
    assert [(f.is_error_frame, f.arbitration_id) for f in frames] == [(True, CAN_ERR_BUSOFF)]
    assert send(board, RIGHT, cs.RemoteRequest(cs.Heartbeat)) == []
    board.recover_bus()
    assert any(isinstance(m, cs.Heartbeat) for _, m in decoded(run(board, clock, 0.2)))


def test_real_time_catch_up_skips_late_broadcasts_instead_of_bursting():
    board, clock, _ = make_board(CanMotorConfig(heartbeat_period_s=0.1, encoder_period_s=0.01))
    board.step_to(0.0)
    clock.advance(1.0)
    frames = decoded(board.poll(replay=False))
    assert len(frames) == 4  # one heartbeat and one estimate per node, not a second's worth
    assert board.counters.late_broadcasts > 0


def test_the_pump_carries_frames_both_ways_on_a_virtual_bus():
    board, clock, _ = make_board()
    channel = f"can-motor-{uuid.uuid4().hex}"
    emulator_bus = can.Bus(interface="virtual", channel=channel)
    host = can.Bus(interface="virtual", channel=channel)
    try:
        pump = CanMotorPump(board, emulator_bus)
        frame_id, data, _ = cs.encode(cs.SetAxisState(AxisState.CLOSED_LOOP_CONTROL), RIGHT)
        host.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        pump.advance(0.2)
        assert board.right.closed_loop
        seen = []
        while (m := host.recv(timeout=0)) is not None:
            seen.append(cs.decode(m.arbitration_id, bytes(m.data), m.is_remote_frame))
        assert (RIGHT, cs.Heartbeat(0, AxisState.CLOSED_LOOP_CONTROL, 0, 1)) in seen
    finally:
        emulator_bus.shutdown()
        host.shutdown()


def test_the_pump_lets_only_virtual_time_pass():
    robot = SimRobot(World.load("straight-wall"), seed=1, sonar_noise_in=0.0)
    mounts = {"right": WheelMount(RIGHT, RADIUS_M, GEAR, +1), "left": WheelMount(LEFT, RADIUS_M, GEAR, -1)}
    board = CanMotorBoard(robot, MonotonicClock(), **mounts)
    bus = can.Bus(interface="virtual", channel=f"can-motor-{uuid.uuid4().hex}")
    try:
        with pytest.raises(TypeError, match="lets virtual time pass; this board runs on a MonotonicClock"):
            CanMotorPump(board, bus).advance(0.2)
    finally:
        bus.shutdown()


def test_settings_are_checked_by_name():
    with pytest.raises(ValueError, match="encoder_period_s"):
        CanMotorConfig(encoder_period_s=-1)
    with pytest.raises(ValueError, match="direction"):
        WheelMount(1, RADIUS_M, GEAR, 0)
    with pytest.raises(ValueError, match="node id 1"):
        CanMotorBoard(
            SimRobot(World.load("straight-wall"), seed=1),
            VirtualClock(),
            right=WheelMount(1, RADIUS_M, GEAR),
            left=WheelMount(1, RADIUS_M, GEAR),
        )


def test_the_serial_controller_and_the_can_wheels_share_one_body():
    """Sonar and bumpers stay the serial controller's; its VM is ignored; the CAN set-points
    move the body, stepped once per physics step whoever asks."""
    clock = VirtualClock()
    body = CanDrivenBody(SimRobot(World.load("straight-wall"), seed=1, sonar_noise_in=0.0))
    serial = ScoutController(body, clock)
    board = CanMotorBoard(
        body,
        clock,
        right=WheelMount(RIGHT, RADIUS_M, GEAR, +1),
        left=WheelMount(LEFT, RADIUS_M, GEAR, -1),
        physics=serial,
    )
    serial.receive(msg.CONF_SN(15, msg.STANDARD_SONAR_ORDER).to_bytes())
    serial.receive(msg.VM(300, -300).to_bytes())  # a serial wheel command: no motors obey it
    x0 = body.true_pose.x
    run(board, clock, 0.5)
    serial.poll()
    assert body.true_pose.x == x0 and body.true_pose.heading == 0.0
    for node, vel in ((RIGHT, 10.0), (LEFT, -10.0)):
        arm(board, node)
        send(board, node, cs.SetInputVel(vel))
    run(board, clock, 1.0)
    serial.poll()  # the serial side catching up must not step the body a second time
    travelled = body.true_pose.x - x0
    assert travelled == pytest.approx(2 * math.pi * RADIUS_M, rel=0.06)
    state = serial.state()
    assert state.sonar_ranges_in[4] != 255  # the ring has fired at the wall on the left
    assert state.x_tenth_in == round(travelled / 0.00254)  # serial odometry sees the real motion


def test_locked_physics_steps_the_serial_controller_under_its_lock():
    import threading

    clock = VirtualClock()
    body = CanDrivenBody(SimRobot(World.load("straight-wall"), seed=1, sonar_noise_in=0.0))
    serial = ScoutController(body, clock)
    lock = threading.Lock()
    seen = []

    class Spy:
        def advance_to(self, now_s):
            seen.append(lock.locked())
            serial.advance_to(now_s)

    from sim_backend.can_motor import LockedPhysics

    board = CanMotorBoard(
        body,
        clock,
        right=WheelMount(RIGHT, RADIUS_M, GEAR),
        left=WheelMount(LEFT, RADIUS_M, GEAR),
        physics=LockedPhysics(Spy(), lock),
    )
    run(board, clock, 0.1)
    assert seen and all(seen) and serial.counters.physics_steps == 20
