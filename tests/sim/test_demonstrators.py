"""Scripted demonstrators driving SimRobot: path keeping, labels, and what the filter relies on."""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
import pytest

from firmware_proto.units import METRES_PER_TENTH_INCH, twist_to_wheels
from sim_backend.demonstrators import (
    DEFAULT_MAX_ANGULAR_RAD_S,
    DEFAULT_MAX_LINEAR_M_S,
    DEMONSTRATOR_STYLES,
    DemonstratorStep,
    make_demonstrator,
)
from sim_backend.robot import SimRobot
from sim_backend.sonar import NO_ECHO_IN, STANDARD_FIRING_ORDER, STANDARD_RATE_4MS
from sim_backend.world import Pose, World

CONTROL_DT_S = 0.1
LEFT_SONAR = 4
RIGHT_SONAR = 12


@dataclass(frozen=True)
class Run:
    steps: list[DemonstratorStep]
    poses: np.ndarray  # (T, 3) true pose after each step
    sonar_in: np.ndarray  # (T, 16)
    path_distance_m: np.ndarray
    bumper_bits: np.ndarray
    blocked: np.ndarray
    finished: np.ndarray

    @property
    def label(self) -> np.ndarray:
        return np.array([s.repositioning for s in self.steps])

    def phases(self) -> list[slice]:
        """Contiguous stretches labelled repositioning."""
        padded = np.concatenate(([0], self.label.astype(int), [0]))
        starts = np.flatnonzero(np.diff(padded) == 1)
        ends = np.flatnonzero(np.diff(padded) == -1)
        return [slice(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]


@cache
def run(task: str, world_name: str, seed: int, seconds: float = 60.0, style: str = "brisk") -> Run:
    world = World.load(world_name)
    demonstrator = make_demonstrator(task, world, seed, style=style)
    robot = SimRobot(world, seed=seed, start_pose=world.task_start(task))
    robot.configure_sonar(STANDARD_RATE_4MS, STANDARD_FIRING_ORDER, now_ms=0)
    steps, poses, sonar, distance, bumpers, blocked, finished = [], [], [], [], [], [], []
    for tick in range(round(seconds / CONTROL_DT_S)):
        stick = demonstrator.step(tick * CONTROL_DT_S, robot.true_pose)
        gain = 1.0 if stick.deadman else 0.0
        right, left = twist_to_wheels(
            gain * stick.forward * DEFAULT_MAX_LINEAR_M_S, gain * stick.turn * DEFAULT_MAX_ANGULAR_RAD_S
        )
        result = robot.step(CONTROL_DT_S, right * METRES_PER_TENTH_INCH, left * METRES_PER_TENTH_INCH)
        robot.advance_sonar(round((tick + 1) * CONTROL_DT_S * 1000))
        pose = robot.true_pose
        steps.append(stick)
        poses.append(pose)
        sonar.append(robot.sonar_ranges_in)
        distance.append(world.distance_to_ideal_path(task, pose.x, pose.y))
        bumpers.append(result.bumper_bits)
        blocked.append(result.blocked)
        finished.append(demonstrator.finished)
    return Run(
        steps,
        np.array(poses),
        np.array(sonar, dtype=float),
        np.array(distance),
        np.array(bumpers),
        np.array(blocked),
        np.array(finished),
    )


WALL_RUNS = [("wall-follow-left", "straight-wall", seed) for seed in (0, 1, 2)]
MIDLINE_RUNS = [("midline", "hallway", seed) for seed in (0, 1, 2)]


# ----------------------------------------------------------------------------- driving


@pytest.mark.parametrize("task, world_name, seed", WALL_RUNS + MIDLINE_RUNS)
def test_a_minute_of_demonstration_stays_near_the_path_and_never_touches_a_wall(task, world_name, seed):
    demo = run(task, world_name, seed)
    assert demo.path_distance_m.max() < 0.8
    assert np.mean(demo.path_distance_m < 0.15) > 0.5
    assert not demo.bumper_bits.any() and not demo.blocked.any()
    assert all(-1.0 <= s.forward <= 1.0 and -1.0 <= s.turn <= 1.0 for s in demo.steps)
    assert not any(s.turbo for s in demo.steps)
    # It makes progress along the task rather than dithering.
    assert demo.poses[-1, 0] - demo.poses[0, 0] > 6.0


@pytest.mark.parametrize("task, world_name, seed", WALL_RUNS + MIDLINE_RUNS)
def test_repositioning_is_a_minority_in_several_separate_phases_each_moving_away(task, world_name, seed):
    demo = run(task, world_name, seed)
    assert 0.10 <= demo.label.mean() <= 0.35
    phases = demo.phases()
    assert len(phases) >= 3
    for phase in phases:
        before = demo.path_distance_m[max(phase.start - 1, 0)]
        assert demo.path_distance_m[phase.stop - 1] > before + 0.1
        assert all(s.deadman for s in demo.steps[phase])


@pytest.mark.parametrize("task, world_name, seed", WALL_RUNS)
def test_wall_following_repositions_both_towards_and_away_from_the_wall(task, world_name, seed):
    demo = run(task, world_name, seed)
    path_y = World.load(world_name).task(task).ideal_path[0, 1]
    sides = {np.sign(demo.poses[phase.stop - 1, 1] - path_y) for phase in demo.phases()}
    assert sides == {1.0, -1.0}


def test_left_sonar_is_steadier_while_demonstrating_than_while_repositioning():
    demonstrating, repositioning = [], []
    for key in WALL_RUNS:
        demo = run(*key)
        settled = slice(round(1.0 / CONTROL_DT_S), None)  # the ring needs 0.96 s to fill
        left = demo.sonar_in[settled, LEFT_SONAR]
        label = demo.label[settled]
        assert NO_ECHO_IN not in left
        assert left[~label].std() < left[label].std()
        demonstrating.append(left[~label].std())
        repositioning.append(left[label].std())
    assert np.mean(demonstrating) < 0.8 * np.mean(repositioning)


def test_midline_left_right_difference_is_steadier_while_demonstrating():
    ratios = []
    for key in MIDLINE_RUNS:
        demo = run(*key)
        settled = slice(round(1.0 / CONTROL_DT_S), None)
        difference = demo.sonar_in[settled, LEFT_SONAR] - demo.sonar_in[settled, RIGHT_SONAR]
        label = demo.label[settled]
        ratios.append(difference[~label].std() / difference[label].std())
    assert max(ratios) < 1.0 and np.mean(ratios) < 0.8


@pytest.mark.parametrize(
    "task, world_name, end_x", [("wall-follow-left", "straight-wall", 9.5), ("midline", "hallway", 11.4)]
)
def test_the_person_stops_before_the_world_ends(task, world_name, end_x):
    demo = run(task, world_name, 0, seconds=100.0)
    assert demo.finished[-1]
    first = int(np.argmax(demo.finished))
    assert all(not s.deadman and s.forward == 0.0 and s.turn == 0.0 for s in demo.steps[first:])
    assert demo.poses[:, 0].max() < end_x
    assert not demo.bumper_bits.any()


def test_room_wall_following_goes_round_a_corner_without_stopping():
    demo = run("wall-follow-left", "room", 0, seconds=40.0)
    assert not demo.finished.any() and not demo.bumper_bits.any()
    headings = np.unwrap(demo.poses[:, 2])
    assert headings[-1] - headings[0] < -math.radians(60)  # clockwise round the room


# ----------------------------------------------------------------------------- the person


def test_same_seed_same_demonstration_and_another_seed_differs():
    assert run("midline", "hallway", 5, 20.0).steps == run("midline", "hallway", 5, 20.0).steps
    again = run.__wrapped__("midline", "hallway", 5, 20.0)
    assert again.steps == run("midline", "hallway", 5, 20.0).steps
    assert again.steps != run.__wrapped__("midline", "hallway", 6, 20.0).steps


def test_the_person_reacts_to_what_they_saw_a_reaction_time_ago():
    world = World.load("straight-wall")
    demonstrator = make_demonstrator(
        "wall-follow-left", world, 0, reaction_delay_s=0.3, stick_noise=0.0, first_reposition_after_s=(100.0, 100.0)
    )
    on_path = world.task_start("wall-follow-left")
    off_path = Pose(on_path.x, on_path.y - 0.4, on_path.heading)
    turns = {}
    for tick in range(20):
        t = tick * 0.1
        pose = on_path if t < 1.0 - 1e-9 else off_path
        turns[tick] = demonstrator.step(t, pose).turn
    assert turns[9] == pytest.approx(0.0, abs=1e-9)
    assert turns[10] == turns[11] == turns[12] == turns[9]
    assert turns[13] > 0.5  # now it sees the robot right of the path and steers left


def test_unknown_task_world_without_the_task_and_unknown_parameter_are_refused():
    world = World.load("straight-wall")
    with pytest.raises(ValueError, match="wall-follow-left.*midline"):
        make_demonstrator("wall-follow-right", world, 0)
    with pytest.raises(ValueError, match="no task 'midline'"):
        make_demonstrator("midline", world, 0)
    with pytest.raises(ValueError, match="unknown demonstrator parameter.*reaction_time"):
        make_demonstrator("wall-follow-left", world, 0, reaction_time=0.3)
    with pytest.raises(ValueError, match="offset_m"):
        make_demonstrator("wall-follow-left", world, 0, offset_m=(0.5, 0.2))


def test_stick_scale_constants_match_the_test_convention():
    assert (DEFAULT_MAX_LINEAR_M_S, DEFAULT_MAX_ANGULAR_RAD_S) == (0.3, 0.8)


# ----------------------------------------------------------------------------- styles


@pytest.mark.parametrize("task, world_name", [("wall-follow-left", "straight-wall"), ("midline", "hallway")])
def test_the_deliberate_person_drives_out_slower_and_still_stays_safe_and_mostly_on_the_path(task, world_name):
    brisk, deliberate = run(task, world_name, 1), run(task, world_name, 1, style="deliberate")
    assert not deliberate.bumper_bits.any() and not deliberate.blocked.any()
    assert 0.1 < deliberate.label.mean() < 0.45 and len(deliberate.phases()) >= 3

    def drive_out_forward(r: Run) -> float:
        return float(np.mean([s.forward for s in r.steps if s.repositioning]))

    assert drive_out_forward(deliberate) < 0.8 * drive_out_forward(brisk)


def test_an_unknown_style_is_refused_and_parameters_still_override_a_style():
    world = World.load("straight-wall")
    with pytest.raises(ValueError, match="style"):
        make_demonstrator("wall-follow-left", world, 0, style="sloppy")
    person = make_demonstrator("wall-follow-left", world, 0, style="deliberate", reaction_delay_s=0.1)
    assert person.params.reaction_delay_s == 0.1
    assert person.params.cruise_forward == DEMONSTRATOR_STYLES["deliberate"]["cruise_forward"]
