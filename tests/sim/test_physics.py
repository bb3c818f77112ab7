"""Body motion, wall contact and bumper zones, odometry belief and battery drain."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_proto.units import WHEEL_SEPARATION_M
from sim_backend.physics import (
    Battery,
    BatteryParams,
    DiffDriveBody,
    Odometry,
    bumper_bits,
    unicycle_pose,
)
from sim_backend.robot import SimRobot
from sim_backend.sonar import STANDARD_FIRING_ORDER, STANDARD_RATE_4MS
from sim_backend.world import Pose, World

EMPTY = World("empty", np.zeros((0, 4)), Pose(0, 0, 0))


def box_world(half_size_m: float = 1.0) -> World:
    h = half_size_m
    walls = [[-h, -h, h, -h], [h, -h, h, h], [h, h, -h, h], [-h, h, -h, -h]]
    return World("box", np.array(walls, dtype=float), Pose(0, 0, 0))


def run(body: DiffDriveBody, world: World, seconds: float, right: float, left: float, dt: float = 0.01):
    results = [body.step(dt, right, left, world) for _ in range(round(seconds / dt))]
    return results


# ----------------------------------------------------------------------------- kinematics


def test_straight_drive_covers_speed_times_time():
    body = DiffDriveBody(Pose(0.0, 0.0, math.pi / 2))
    run(body, EMPTY, 2.0, 0.25, 0.25)
    assert body.pose.x == pytest.approx(0.0, abs=1e-12)
    assert body.pose.y == pytest.approx(0.5)


def test_spin_in_place_turns_counter_clockwise_when_the_right_wheel_leads():
    body = DiffDriveBody(Pose(1.0, 2.0, 0.0))
    speed = 0.1
    seconds = (math.pi / 2) / (2 * speed / WHEEL_SEPARATION_M)
    body.step(seconds, speed, -speed, EMPTY)
    assert body.pose == pytest.approx(Pose(1.0, 2.0, math.pi / 2))


def test_arc_is_exact_whatever_the_step_size():
    # Right 0.3, left 0.1: radius = v / w; one big step and many small ones agree exactly.
    one = unicycle_pose(Pose(0, 0, 0), 0.3, 0.1, WHEEL_SEPARATION_M, 3.0)
    pose = Pose(0, 0, 0)
    for _ in range(300):
        pose = unicycle_pose(pose, 0.3, 0.1, WHEEL_SEPARATION_M, 0.01)
    assert pose == pytest.approx(one, abs=1e-9)
    radius = 0.2 / (0.2 / WHEEL_SEPARATION_M)
    angle = 3.0 * 0.2 / WHEEL_SEPARATION_M
    assert one.x == pytest.approx(radius * math.sin(angle))
    assert one.y == pytest.approx(radius * (1 - math.cos(angle)))


def test_bad_step_arguments_are_refused():
    body = DiffDriveBody()
    with pytest.raises(ValueError, match="dt_s"):
        body.step(0.0, 0.1, 0.1, EMPTY)
    with pytest.raises(ValueError, match="finite"):
        body.step(0.01, math.nan, 0.1, EMPTY)


# ----------------------------------------------------------------------------- contact


def test_driving_into_a_wall_stops_at_contact_and_presses_the_front_bumper():
    world = box_world(1.0)
    body = DiffDriveBody(Pose(0.0, 0.0, 0.0), body_radius_m=0.2)
    results = run(body, world, 5.0, 0.3, 0.3)
    assert body.pose.x == pytest.approx(0.8, abs=1e-3)
    assert body.pose.x <= 0.8
    last = results[-1]
    assert last.blocked and (last.right_m_s, last.left_m_s) == (0.0, 0.0)
    assert last.bumper_bits == 0b000001
    # Pressed against the wall the contact keeps being reported, step after step.
    assert all(r.bumper_bits == 0b000001 for r in results[-50:])


def test_even_a_coarse_step_cannot_pass_through_a_wall():
    world = World("thin", np.array([[0.5, -1.0, 0.5, 1.0]]), Pose(0, 0, 0))
    body = DiffDriveBody(Pose(0.0, 0.0, 0.0))
    result = body.step(2.0, 1.0, 1.0, world)
    assert result.blocked
    assert body.pose.x == pytest.approx(0.3, abs=1e-3)


@pytest.mark.parametrize(
    "heading_deg, zone",
    [(0, 0), (-89, 1), (-91, 2), (180, 3), (90, 4), (-60, 1), (-30 + 1, 0), (-30 - 1, 1), (30 + 1, 5)],
)
def test_bumper_zone_follows_the_bearing_of_the_contact(heading_deg, zone):
    # The wall is at +x; a robot facing heading_deg touches it at bearing -heading_deg.
    world = World("wall", np.array([[0.2, -5.0, 0.2, 5.0]]), Pose(0, 0, 0))
    pose = Pose(0.0, 0.0, math.radians(heading_deg))
    assert bumper_bits(world, pose, 0.2) == 1 << zone


def test_contacts_ahead_left_and_behind_set_their_zones():
    wall_ahead = World("a", np.array([[0.2, -1.0, 0.2, 1.0]]), Pose(0, 0, 0))
    wall_left = World("l", np.array([[-1.0, 0.2, 1.0, 0.2]]), Pose(0, 0, 0))
    wall_behind = World("b", np.array([[-0.2, -1.0, -0.2, 1.0]]), Pose(0, 0, 0))
    facing_x = Pose(0.0, 0.0, 0.0)
    assert bumper_bits(wall_ahead, facing_x, 0.2) == 1 << 0
    # Straight left is 90 deg: the boundary between zones 1 (30..90) and 2 (90..150).
    assert bumper_bits(wall_left, Pose(0.0, 0.0, 0.01), 0.2) == 1 << 1
    assert bumper_bits(wall_left, Pose(0.0, 0.0, -0.01), 0.2) == 1 << 2
    assert bumper_bits(wall_behind, facing_x, 0.2) == 1 << 3
    # In a corner two zones press at once.
    corner = World("c", np.array([[0.2, -1.0, 0.2, 1.0], [-1.0, 0.2, 1.0, 0.2]]), Pose(0, 0, 0))
    assert bumper_bits(corner, Pose(0.0, 0.0, 0.01), 0.2) == (1 << 0) | (1 << 1)
    assert bumper_bits(wall_ahead, Pose(-0.1, 0.0, 0.0), 0.2) == 0


def test_robot_pressed_on_a_wall_can_back_away_and_turn():
    world = box_world(1.0)
    body = DiffDriveBody(Pose(0.0, 0.0, 0.0))
    run(body, world, 4.0, 0.3, 0.3)
    turned = body.step(0.1, 0.1, -0.1, world)
    assert not turned.blocked and turned.bumper_bits != 0
    backed = run(body, world, 0.5, -0.2, -0.2)[-1]
    assert not backed.blocked and backed.bumper_bits == 0
    assert (backed.right_m_s, backed.left_m_s) == (-0.2, -0.2)


def test_sliding_along_a_wall_at_an_angle_is_blocked():
    world = World("floor", np.array([[-5.0, 0.0, 5.0, 0.0]]), Pose(0, 0, 0))
    body = DiffDriveBody(Pose(0.0, 0.3, math.radians(-30)))
    results = run(body, world, 3.0, 0.2, 0.2)
    assert results[-1].blocked
    assert body.pose.y == pytest.approx(0.2, abs=1e-3) and body.pose.y >= 0.2
    assert results[-1].bumper_bits == 1 << 5  # the wall lies at bearing -60 deg


# ----------------------------------------------------------------------------- odometry


def test_odometry_without_slip_tracks_the_true_motion_from_its_own_origin():
    body = DiffDriveBody(Pose(3.0, -1.0, math.pi / 2))
    odometry = Odometry()
    for right, left in [(0.2, 0.2)] * 100 + [(0.15, 0.05)] * 200:
        result = body.step(0.01, right, left, EMPTY)
        odometry.integrate(0.01, result.right_m_s, result.left_m_s)
    # Same motion, different frame: rotate the true displacement into the odometry frame.
    dx, dy = body.pose.x - 3.0, body.pose.y + 1.0
    c, s = math.cos(-math.pi / 2), math.sin(-math.pi / 2)
    assert odometry.pose.x == pytest.approx(c * dx - s * dy, abs=1e-9)
    assert odometry.pose.y == pytest.approx(s * dx + c * dy, abs=1e-9)
    assert odometry.pose.heading == pytest.approx(body.pose.heading - math.pi / 2, abs=1e-9)


def test_slip_makes_odometry_drift_and_is_reproducible_for_a_seed():
    def drive(seed):
        odometry = Odometry(slip_sigma=0.05, rng=np.random.default_rng(seed))
        for _ in range(1000):
            odometry.integrate(0.01, 0.3, 0.3)
        return odometry.pose

    exact = Odometry()
    for _ in range(1000):
        exact.integrate(0.01, 0.3, 0.3)
    slipped = drive(7)
    assert slipped == drive(7)
    assert slipped != drive(8)
    error = math.hypot(slipped.x - exact.pose.x, slipped.y - exact.pose.y)
    assert 1e-4 < error < 0.2


def test_odometry_can_be_overwritten_like_dp_da_and_zr():
    odometry = Odometry()
    odometry.integrate(1.0, 0.1, 0.1)
    odometry.set_position(2.0, -3.0)
    assert odometry.pose[:2] == (2.0, -3.0)
    odometry.set_heading(3.0 * math.pi / 2)
    assert odometry.pose.heading == pytest.approx(-math.pi / 2)
    odometry.zero()
    assert odometry.pose == Pose(0.0, 0.0, 0.0)


def test_slip_without_a_generator_is_refused():
    with pytest.raises(ValueError, match="Generator"):
        Odometry(slip_sigma=0.1)


# ----------------------------------------------------------------------------- battery


def test_battery_drains_with_time_and_faster_while_driving():
    idle, driving = Battery(), Battery()
    start = idle.motor_voltage_v
    for _ in range(3600):
        idle.step(1.0, 0.0, 0.0)
        driving.step(1.0, 0.5, 0.5)
    assert idle.motor_voltage_v == pytest.approx(start - 0.15)
    assert driving.motor_voltage_v == pytest.approx(start - 0.15 - 0.3)
    assert idle.cpu_voltage_v < Battery().cpu_voltage_v
    assert driving.charge_fraction < idle.charge_fraction < 1.0
    assert not idle.plugged_in and not idle.charging


def test_battery_charges_when_plugged_in_and_never_leaves_its_range():
    battery = Battery(BatteryParams(initial_charge=0.5))
    battery.plug_in()
    assert battery.charging
    for _ in range(20):
        battery.step(3600.0, 0.0, 0.0)
    assert battery.motor_voltage_v == pytest.approx(battery.params.motor_full_v)
    assert not battery.charging and battery.plugged_in
    battery.unplug()
    for _ in range(200):
        battery.step(3600.0, 1.0, 1.0)
    assert battery.motor_voltage_v == pytest.approx(battery.params.motor_empty_v)
    assert battery.cpu_voltage_v == pytest.approx(battery.params.cpu_empty_v)


def test_battery_parameters_are_checked():
    with pytest.raises(ValueError, match="initial_charge"):
        BatteryParams(initial_charge=1.5)


# ----------------------------------------------------------------------------- the whole robot


def drive_robot(seed: int, **settings):
    robot = SimRobot(World.load("hallway"), seed=seed, slip_sigma=0.02, sonar_noise_in=1.0, **settings)
    robot.configure_sonar(STANDARD_RATE_4MS, STANDARD_FIRING_ORDER)
    sonar, odometry = [], []
    for tick in range(1, 301):
        robot.step(0.01, 0.25, 0.2)
        robot.advance_sonar(tick * 10)
        sonar.append(robot.sonar_ranges_in)
        odometry.append(robot.odometry_pose)
    return robot, sonar, odometry


def test_sim_robot_is_deterministic_for_a_seed():
    _, sonar_a, odometry_a = drive_robot(11)
    _, sonar_b, odometry_b = drive_robot(11)
    _, sonar_c, odometry_c = drive_robot(12)
    assert sonar_a == sonar_b and odometry_a == odometry_b
    assert sonar_a != sonar_c and odometry_a != odometry_c


def test_sim_robot_starts_at_the_world_start_and_reports_its_sensors():
    robot, sonar, _ = drive_robot(1)
    assert sonar[-1][0] != 255
    assert sum(reading != 255 for reading in sonar[-1]) >= 10
    assert robot.true_pose.x > World.load("hallway").start.x + 0.6
    assert robot.wheel_speeds_m_s[0] == pytest.approx(0.25, rel=0.1)
    assert 10.0 < robot.motor_voltage_v <= 12.85 and 10.0 < robot.cpu_voltage_v <= 12.0
    assert not robot.plugged_in and not robot.charging and robot.bumper_bits == 0


def test_sim_robot_estop_cuts_the_motors_until_released():
    robot = SimRobot(World.load("straight-wall"), seed=0)
    start = robot.true_pose
    robot.press_estop()
    result = robot.step(0.5, 0.3, 0.3)
    assert robot.estop_pressed and robot.true_pose == start
    assert (result.right_m_s, result.left_m_s) == (0.0, 0.0) and robot.wheel_speeds_m_s == (0.0, 0.0)
    robot.release_estop()
    robot.step(0.5, 0.3, 0.3)
    assert robot.true_pose.x == pytest.approx(start.x + 0.15)


def test_sim_robot_at_a_wall_reports_the_bumper_and_its_odometry_stops():
    robot = SimRobot(World.load("straight-wall"), seed=0, start_pose=Pose(5.0, -0.6, math.pi / 2))
    for _ in range(300):
        result = robot.step(0.01, 0.2, 0.2)
    assert result.blocked and robot.bumper_bits == 1
    assert robot.true_pose.y == pytest.approx(-0.2, abs=1e-3)
    assert robot.odometry_pose.x == pytest.approx(0.4, abs=2e-3)  # odometry frame: +x = start heading
    assert robot.wheel_speeds_m_s == (0.0, 0.0)
