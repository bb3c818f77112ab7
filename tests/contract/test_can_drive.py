"""What a retrofitted Scout's CAN wheels must do when they fail, beyond what every backend does
(test_drive.py): a lost heartbeat and an axis error are latched stops, both wheels end idle,
nothing is commanded while latched, and only ``reconnect()`` brings the drive back; the axes'
own watchdog stops the wheels when the host dies (reliability row 2 for this mode); a CAN
fault looks to the control loop exactly like a lost serial link; and the emulator URL and
``open_robot`` refuse what they cannot honour with one clear error.

Durations are the emulator's own (controller time, or the board's configuration), so the same
test means the same thing on virtual time and in real time.
"""

from __future__ import annotations

import math
import uuid
from itertools import pairwise

import pytest
import serial

from drivers.base import MergedBase
from firmware_proto import units
from firmware_proto.errors import LinkError
from firmware_proto.state import ScoutState
from odrive_proto import cansimple as cs
from odrive_proto.cansimple import AxisError, AxisState
from scoutd.robot import CanDriveSettings, open_robot, sim_url
from scoutd.runtime.loop import ControlLoop, SourceOutput
from scoutd.runtime.safety import SafetyLayer, WheelCommand

WORLD = "straight-wall"
SEED = 1
TICK_S = 0.02


def controller_seconds(start: ScoutState, now: ScoutState) -> float:
    return ((now.controller_time_ms - start.controller_time_ms) % (1 << 32)) / 1000.0


def run_until(backend, command, done, max_s: float) -> ScoutState:
    first = state = command()
    while not done(state):
        assert controller_seconds(first, state) < max_s, f"not done after {max_s} s: {state}"
        backend.let_time_pass(TICK_S)
        state = command()
    return state


def moving(state: ScoutState) -> bool:
    return state.status.wheels_moving


def decode_sent(frame_id: int, data: bytes):
    """A frame the drive sent; the tap does not say "remote", but only its heartbeat requests
    are empty frames with the heartbeat's id."""
    remote = not data and frame_id & cs.MAX_COMMAND_ID == cs.Heartbeat.COMMAND_ID
    return cs.decode(frame_id, data, remote)[1]


def sent_commands(backend) -> list:
    """Every CAN message the drive sends from now on."""
    sent: list = []
    backend.driver.wheel_drive.add_tap(
        lambda direction, frame_id, data, t: direction == "tx" and sent.append(decode_sent(frame_id, data))
    )
    return sent


def wheel_ramp_m_s2(board) -> float:
    """The emulated controllers' velocity ramp at the wheel."""
    return board.config.max_accel_turns_s2 * abs(board.right.mount.metres_per_motor_turn)


def assert_wheels_stay_still(backend) -> None:
    board = backend.can_board
    braking_s = 1.0 / wheel_ramp_m_s2(board)  # from 1 m/s, more than any of these tests reach
    backend.let_time_pass(braking_s + 0.2)
    before = backend.true_pose()
    backend.let_time_pass(0.2)
    after = backend.true_pose()
    assert math.hypot(after.x - before.x, after.y - before.y) <= 1e-6
    assert board.right.state is AxisState.IDLE and board.left.state is AxisState.IDLE
    assert board.right.vel_turns_s == 0.0 and board.left.vel_turns_s == 0.0


def assert_latched(backend, sent: list, match: str) -> None:
    driver = backend.driver
    sent.clear()
    for command in (lambda: driver.drive(0.3, 0.0), driver.read_state):
        with pytest.raises(LinkError, match=match):
            command()
    assert not driver.is_connected
    assert not any(isinstance(m, cs.SetInputVel) and m.vel_turns_s != 0.0 for m in sent)


def drive_again_after_reconnect(backend) -> None:
    driver = backend.driver
    driver.reconnect()
    assert driver.is_connected
    run_until(backend, lambda: driver.drive(0.2, 0.0), moving, max_s=2.0)


def test_a_lost_heartbeat_stops_both_wheels_and_latches_until_reconnect(can_backend):
    backend, driver, board = can_backend, can_backend.driver, can_backend.can_board
    timeout_s = driver.wheel_drive.heartbeat_timeout_s
    run_until(backend, lambda: driver.drive(0.3, 0.0), moving, max_s=2.0)
    sent = sent_commands(backend)

    board.stop_heartbeats(board.left.node_id)
    with pytest.raises(LinkError, match=r"no heartbeat from the left wheel controller"):
        run_until(backend, lambda: driver.drive(0.3, 0.0), lambda s: False, max_s=timeout_s + 1.0)

    # The drive stopped the wheels itself when it latched: zero, then idle, on both axes.
    assert [m for m in sent if isinstance(m, (cs.SetInputVel, cs.SetAxisState))][-4:] == [
        cs.SetInputVel(0.0, 0.0),
        cs.SetInputVel(0.0, 0.0),
        cs.SetAxisState(AxisState.IDLE),
        cs.SetAxisState(AxisState.IDLE),
    ]
    assert_wheels_stay_still(backend)
    board.resume_heartbeats(board.left.node_id)
    backend.let_time_pass(0.3)
    assert_latched(backend, sent, "heartbeat")  # fresh heartbeats do not clear it
    drive_again_after_reconnect(backend)


def test_an_axis_error_is_a_latched_stop_of_both_wheels(can_backend):
    backend, driver, board = can_backend, can_backend.driver, can_backend.can_board
    run_until(backend, lambda: driver.drive(0.3, 0.0), moving, max_s=2.0)
    sent = sent_commands(backend)

    board.raise_axis_error(board.right.node_id, AxisError.MOTOR_FAILED)
    with pytest.raises(
        LinkError, match=r"right wheel controller \(node \d+\) reports axis error 0x40 \(MOTOR_FAILED\)"
    ):
        run_until(backend, lambda: driver.drive(0.3, 0.0), lambda s: False, max_s=1.0)

    assert_wheels_stay_still(backend)  # the healthy left wheel was idled by the host
    assert_latched(backend, sent, "MOTOR_FAILED")
    drive_again_after_reconnect(backend)  # start-up clears the error on the controller
    assert board.right.axis_error == 0


def test_the_axis_watchdog_stops_the_wheels_when_the_host_dies(can_sim_backend):
    """Reliability row 2, CAN mode: wheels at 0 within the axis watchdog plus braking time
    (virtual time only: the figure is exact there)."""
    backend = can_sim_backend
    driver, board = backend.driver, backend.can_board
    speed_m_s = 0.3
    state = run_until(
        backend,
        lambda: driver.drive(speed_m_s, 0.0),
        lambda s: units.tenth_inches_to_m(s.right_wheel_speed) >= speed_m_s - 0.01,
        max_s=2.0,
    )
    assert state.status.wheels_moving
    watchdog_s = board.config.watchdog_timeout_s
    braking_s = speed_m_s / wheel_ramp_m_s2(board)

    # The host is gone: nothing more reaches either bus, the emulator's time runs on.
    backend.let_time_pass(watchdog_s - 0.1)
    assert board.right.vel_turns_s != 0.0 and board.left.vel_turns_s != 0.0  # obeying the last command
    backend.let_time_pass(0.1 + braking_s + board.config.physics_step_s)
    for axis in (board.right, board.left):
        assert axis.vel_turns_s == 0.0 and axis.state is AxisState.IDLE
        assert axis.axis_error & AxisError.WATCHDOG_TIMER_EXPIRED
        assert axis.counters.watchdog_trips == 1
    before = backend.true_pose()
    backend.let_time_pass(0.5)
    assert backend.true_pose() == before
    with pytest.raises(LinkError, match="WATCHDOG_TIMER_EXPIRED"):  # a host that comes back is told
        driver.read_state()


def test_commands_feed_the_axis_watchdog_and_nothing_else_does(can_sim_backend):
    backend = can_sim_backend
    driver, board = backend.driver, backend.can_board
    run_until(backend, lambda: driver.drive(0.2, 0.0), moving, max_s=2.0)
    for _ in range(int(3 * board.config.watchdog_timeout_s / 0.1)):  # 10 Hz for three periods
        driver.drive(0.2, 0.0)
        backend.let_time_pass(0.1)
    assert board.right.closed_loop and board.left.closed_loop and board.right.axis_error == 0
    quiet_reads = 0
    with pytest.raises(LinkError, match="WATCHDOG_TIMER_EXPIRED"):
        for _ in range(int(1.5 * board.config.watchdog_timeout_s / 0.1)):  # senses only, no wheel command
            driver.read_state()
            quiet_reads += 1
            backend.let_time_pass(0.1)
    assert quiet_reads >= int(board.config.watchdog_timeout_s / 0.1) - 1  # they ran, but fed nothing
    assert board.right.axis_error & AxisError.WATCHDOG_TIMER_EXPIRED


# -- the control loop -----------------------------------------------------------------------------


class Forward:
    def poll(self, now_s, state):
        return SourceOutput(WheelCommand(150, 150, "human"))


def test_a_latched_can_fault_is_a_lost_link_to_the_control_loop():
    robot = open_robot(sim_url(WORLD, seed=SEED, sonar_noise_in=0.0, slip=0.0, drive="odrive-can"))
    board = robot.sim.can_board
    starts: list[float] = []
    robot.driver.wheel_drive.add_tap(
        lambda d, frame_id, data, t: (
            d == "tx"
            and frame_id & cs.MAX_COMMAND_ID == cs.ClearErrors.COMMAND_ID
            and frame_id >> cs.COMMAND_ID_BITS == board.right.node_id
            and starts.append(t)
        )
    )
    ticks = []
    loop = ControlLoop(
        robot.driver, SafetyLayer(), rate_hz=10, clock=robot.clock, reconnect_initial_s=0.1, reconnect_max_s=0.8
    )
    loop.add_listener(type("Ticks", (), {"on_tick": lambda self, tick: ticks.append(tick)})())
    loop.set_source(Forward())
    try:
        loop.run(2.0, shutdown=False)
        assert ticks[-1].state.status.wheels_moving
        board.kill_node(board.left.node_id)
        first_fault = len(ticks)
        loop.run(5.0, connect=False, shutdown=False)  # the node stays dead: every attempt fails
        attempts_while_dead = list(starts)
        board.revive_node(board.left.node_id)
        loop.run(2.0, connect=False, shutdown=False)
    finally:
        loop.shutdown()
        robot.close()

    after = ticks[first_fault:]
    kinds = [[e.kind for e in t.events] for t in after]
    down = next(i for i, k in enumerate(kinds) if "link_down" in k)
    down_event = next(e for e in after[down].events if e.kind == "link_down")
    assert "no heartbeat from the left wheel controller" in down_event.detail["error"]
    assert after[down].latched is not None and after[down].state is None
    restored = next(i for i, k in enumerate(kinds) if "link_restored" in k)
    assert restored > down and loop.stats.reconnects == 1 and loop.stats.link_errors == 1
    # Stopped from the fault on, and still after the link came back: latched until re-armed.
    assert all(t.command in (None, (0, 0)) and t.latched is not None for t in after[down:])
    # Back-off: attempts while the node was dead came further and further apart.
    gaps = [b - a for a, b in pairwise(attempts_while_dead[1:])]
    assert len(gaps) >= 3 and gaps == sorted(gaps) and gaps[-1] > gaps[0]
    assert loop.failure is None


# -- refusals ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "query,what",
    [
        ("drive=can", "needs can_channel"),
        ("drive=odrive", "must be serial or can"),
        ("can_channel=x", "need drive=can"),
        ("drive=can&can_channel=x&can_nodes=1", "two node ids"),
        ("drive=can&can_channel=x&can_nodes=2,2", "each needs its own"),
        ("drive=can&can_channel=x&gear_ratio=0", "gear_ratio"),
    ],
)
def test_the_emulator_url_refuses_what_it_cannot_build(query, what):
    with pytest.raises(serial.SerialException, match=what):
        serial.serial_for_url(f"scoutsim://?virtual=1&{query}")


def test_the_emulator_port_exposes_its_can_board_only_when_retrofitted():
    plain = serial.serial_for_url("scoutsim://?virtual=1")
    retrofitted = serial.serial_for_url(
        f"scoutsim://?virtual=1&drive=can&can_channel=t-{uuid.uuid4().hex}&can_nodes=5,9"
    )
    assert plain.can_board is None
    assert (retrofitted.can_board.right.node_id, retrofitted.can_board.left.node_id) == (5, 9)


def test_open_robot_names_what_an_odrive_drive_is_missing():
    with pytest.raises(ValueError, match="needs the CAN settings"):
        open_robot("/dev/does-not-exist", drive="odrive-can")
    with pytest.raises(ValueError, match="does not match the emulator"):
        open_robot(sim_url(WORLD, drive="serial"), drive="odrive-can")


def test_open_robot_says_so_when_the_axes_never_reach_closed_loop():
    url = sim_url(WORLD, seed=SEED, drive="odrive-can", can_channel=f"t-{uuid.uuid4().hex}")
    channel = dict(part.split("=") for part in url.split("?")[1].split("&"))["can_channel"]
    wrong_nodes = CanDriveSettings(interface="virtual", channel=channel, right_node_id=7, left_node_id=8)
    with pytest.raises(LinkError, match=r"did not reach closed loop.*node ids \(7 right, 8 left\)"):
        open_robot(url, can=wrong_nodes, ready_timeout_s=0.5)


def test_a_retrofitted_robot_handle_is_a_merged_base_over_the_serial_senses():
    robot = open_robot(sim_url(WORLD, seed=SEED, sonar_noise_in=0.0, drive="odrive-can"))
    try:
        assert isinstance(robot.driver, MergedBase) and robot.drive == "odrive-can"
        assert robot.driver.wheel_drive.stopped  # idle until the first motion command
        state = robot.driver.drive_wheels(0, 0)  # a zero command leaves the idle axes alone
        assert robot.driver.wheel_drive.stopped and state.sonar_ranges_in == robot.driver.read_state().sonar_ranges_in
        assert robot.sim.can_board.right.state is AxisState.IDLE
    finally:
        robot.close()
