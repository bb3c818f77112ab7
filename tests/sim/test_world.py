"""World maps: loading, validation, and the cone geometry every sonar reading rests on."""

from __future__ import annotations

import json
import math
from itertools import pairwise

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_proto.units import METRES_PER_INCH
from sim_backend.sonar import NO_ECHO_IN, RING_RADIUS_M, SonarRing
from sim_backend.world import Pose, World, WorldFileError, available_worlds

SHIPPED = {
    "straight-wall",
    "hallway",
    "room",
    "wall-ends",
    "hallway-narrowing",
    "wall-bends-away",
    "hallway-widening",
    "wall-weak-echoes",
    "wall-end-round",
    "hallway-straight",
    "hallway-opens-out",
    "hallway-closes-in",
}
HALF_12_5 = math.radians(12.5)


def world_of(walls) -> World:
    return World("test", np.array(walls, dtype=float), Pose(0.0, 0.0, 0.0))


# ----------------------------------------------------------------------------- cone geometry


def test_cone_range_to_a_perpendicular_wall_is_the_perpendicular_distance():
    world = world_of([[2.0, -1.0, 2.0, 1.0]])
    assert world.nearest_echo_m(0.0, 0.0, 0.0, HALF_12_5, 10.0) == pytest.approx(2.0)


def test_wall_just_outside_the_cone_gives_no_echo():
    # The near end of the wall lies at atan(0.25) = 14.04 deg, beyond the 12.5 deg half-angle.
    world = world_of([[2.0, 0.5, 2.0, 1.0]])
    assert world.nearest_echo_m(0.0, 0.0, 0.0, HALF_12_5, 10.0) == math.inf
    # A 15 deg half-angle catches its near end.
    assert world.nearest_echo_m(0.0, 0.0, 0.0, math.radians(15), 10.0) == pytest.approx(math.hypot(2.0, 0.5))


def test_nearest_point_is_a_segment_endpoint_when_the_perpendicular_foot_misses_the_segment():
    world = world_of([[2.0, 0.1, 5.0, 0.1]])
    assert world.nearest_echo_m(0.0, 0.0, 0.0, HALF_12_5, 10.0) == pytest.approx(math.hypot(2.0, 0.1))


def test_oblique_cone_hits_the_wall_at_its_edge_nearest_the_normal():
    world = world_of([[2.0, -3.0, 2.0, 3.0]])
    distance = world.nearest_echo_m(0.0, 0.0, math.radians(30), math.radians(10), 10.0)
    assert distance == pytest.approx(2.0 / math.cos(math.radians(20)))


def test_wall_behind_or_beyond_range_gives_no_echo():
    world = world_of([[-2.0, -1.0, -2.0, 1.0]])
    assert world.nearest_echo_m(0.0, 0.0, 0.0, HALF_12_5, 10.0) == math.inf
    ahead = world_of([[2.0, -1.0, 2.0, 1.0]])
    assert ahead.nearest_echo_m(0.0, 0.0, 0.0, HALF_12_5, 1.5) == math.inf


def test_nearest_of_several_walls_wins_and_an_empty_world_echoes_nothing():
    world = world_of([[3.0, -1.0, 3.0, 1.0], [1.5, -1.0, 1.5, 1.0], [0.5, 2.0, 0.5, 3.0]])
    assert world.nearest_echo_m(0.0, 0.0, 0.0, HALF_12_5, 10.0) == pytest.approx(1.5)
    assert World("empty", np.zeros((0, 4)), Pose(0, 0, 0)).nearest_echo_m(0, 0, 0, HALF_12_5, 10) == math.inf


def test_half_angle_outside_its_range_is_refused():
    world = world_of([[2.0, -1.0, 2.0, 1.0]])
    with pytest.raises(ValueError, match="half_angle_rad"):
        world.nearest_echo_m(0.0, 0.0, 0.0, math.radians(95), 10.0)


coordinate = st.integers(-500, 500).map(lambda cm: cm / 100.0)


@settings(max_examples=80, deadline=None)
@given(
    segment=st.tuples(coordinate, coordinate, coordinate, coordinate).filter(
        lambda s: math.hypot(s[2] - s[0], s[3] - s[1]) > 0.05
    ),
    bearing=st.floats(-math.pi, math.pi),
    half_angle=st.floats(0.05, 1.4),
)
def test_cone_range_matches_dense_sampling_of_the_wall(segment, bearing, half_angle):
    world = world_of([list(segment)])
    exact = world.nearest_echo_m(0.0, 0.0, bearing, half_angle, 100.0)
    t = np.linspace(0.0, 1.0, 20001)
    xs = segment[0] + t * (segment[2] - segment[0])
    ys = segment[1] + t * (segment[3] - segment[1])
    off_axis = np.abs((np.arctan2(ys, xs) - bearing + math.pi) % (2 * math.pi) - math.pi)
    distances = np.hypot(xs, ys)
    # Points a hair inside the cone bound the answer from above, a hair outside from below,
    # so rounding on the cone's edge cannot decide the outcome.
    surely_inside = distances[off_axis <= half_angle - 1e-6]
    maybe_inside = distances[off_axis <= half_angle + 1e-6]
    if surely_inside.size:
        assert exact <= surely_inside.min() + 1e-9
    if math.isfinite(exact) and maybe_inside.size:
        assert exact >= maybe_inside.min() - 2e-3


# ----------------------------------------------------------------------------- loading


def test_every_shipped_world_loads():
    assert set(available_worlds()) >= SHIPPED
    for name in SHIPPED:
        world = World.load(name)
        assert world.name == name
        assert world.walls.ndim == 2 and world.walls.shape[1] == 4 and world.walls.shape[0] >= 1


def test_unknown_world_name_lists_the_shipped_worlds():
    with pytest.raises(ValueError) as error:
        World.load("no-such-world")
    for name in SHIPPED:
        assert name in str(error.value)


def test_a_file_path_loads_like_a_shipped_name(tmp_path):
    path = tmp_path / "tiny.json"
    path.write_text(
        json.dumps(
            {
                "name": "tiny",
                "description": "",
                "walls": [[0, 0, 1, 0]],
                "start": {"x": 0.5, "y": -0.5, "heading_deg": 90},
                "tasks": {},
            }
        )
    )
    world = World.load(path)
    assert world.start == pytest.approx(Pose(0.5, -0.5, math.pi / 2))
    assert world.walls.tolist() == [[0.0, 0.0, 1.0, 0.0]]


def write_map(tmp_path, **document):
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(document))
    return path


GOOD_START = {"x": 0, "y": 0, "heading_deg": 0}


def test_missing_key_names_file_and_key(tmp_path):
    path = write_map(tmp_path, name="x", walls=[[0, 0, 1, 0]])
    with pytest.raises(WorldFileError, match=r"broken\.json.*'start'"):
        World.load(path)
    path = write_map(tmp_path, name="x", walls=[[0, 0, 1, 0]], start={"x": 0, "y": 0})
    with pytest.raises(WorldFileError, match=r"broken\.json.*start\.heading_deg"):
        World.load(path)
    path = write_map(tmp_path, name="x", walls=[], start=GOOD_START, tasks={"midline": {"start": GOOD_START}})
    with pytest.raises(WorldFileError, match=r"broken\.json.*tasks\.midline\.ideal_path"):
        World.load(path)


def test_degenerate_or_malformed_walls_are_refused(tmp_path):
    path = write_map(tmp_path, name="x", walls=[[0, 0, 1, 0], [2, 2, 2, 2]], start=GOOD_START)
    with pytest.raises(WorldFileError, match=r"broken\.json.*walls\[1\].*zero length"):
        World.load(path)
    path = write_map(tmp_path, name="x", walls=[[0, 0, 1]], start=GOOD_START)
    with pytest.raises(WorldFileError, match=r"walls\[0\]"):
        World.load(path)


def test_invalid_json_names_the_file(tmp_path):
    path = tmp_path / "garbage.json"
    path.write_text("{not json")
    with pytest.raises(WorldFileError, match="garbage.json"):
        World.load(path)


# ----------------------------------------------------------------------------- tasks


def test_straight_wall_task_starts_on_its_path_with_the_wall_on_the_left():
    world = World.load("straight-wall")
    start = world.task_start("wall-follow-left")
    assert world.distance_to_ideal_path("wall-follow-left", start.x, start.y) == pytest.approx(0.0)
    # Looking left (heading + 90 deg) from the start, the wall is at the following distance.
    left = world.nearest_echo_m(start.x, start.y, start.heading + math.pi / 2, math.radians(5), 10.0)
    assert left == pytest.approx(0.6)
    assert world.distance_to_ideal_path("wall-follow-left", 3.0, 0.0) == pytest.approx(0.6)


def test_unknown_task_lists_the_worlds_tasks():
    with pytest.raises(ValueError, match="wall-follow-left"):
        World.load("straight-wall").task_start("midline")


def test_hallway_width_varies_and_its_midline_is_centred():
    world = World.load("hallway")
    widths = []
    path = world.task("midline").ideal_path
    for x in np.linspace(0.5, 11.5, 23):
        left_wall_y = -0.2 + world.nearest_echo_m(x, -0.2, math.pi / 2, 1e-3, 10.0)
        right_wall_y = -0.2 - world.nearest_echo_m(x, -0.2, -math.pi / 2, 1e-3, 10.0)
        widths.append(left_wall_y - right_wall_y)
        centre_y = np.interp(x, path[:, 0], path[:, 1])
        assert centre_y == pytest.approx((left_wall_y + right_wall_y) / 2, abs=0.01)
    assert min(widths) == pytest.approx(1.6, abs=0.01) and max(widths) == pytest.approx(2.6, abs=0.01)


def test_every_task_path_keeps_clear_of_walls_and_starts_on_the_path():
    for name in SHIPPED:
        world = World.load(name)
        for task, entry in world.tasks.items():
            start = entry.start
            assert world.distance_to_ideal_path(task, start.x, start.y) < 0.05, (name, task)
            path = entry.ideal_path
            for a, b in pairwise(path):
                for t in np.linspace(0, 1, 20):
                    point = a + t * (b - a)
                    assert world.distances_to_walls(*point).min() >= 0.35, (name, task, point)


# ----------------------------------------------------------------------------- gradual worlds


def test_the_bending_wall_turns_away_a_little_more_every_half_metre():
    walls = World.load("wall-bends-away").walls
    headings = np.degrees(np.arctan2(walls[:, 3] - walls[:, 1], walls[:, 2] - walls[:, 0]))
    assert headings[0] == pytest.approx(0.0) and walls[0, 2] == pytest.approx(4.0)
    turns = np.diff(headings)
    assert np.all((turns > -0.05) & (turns < 3.05)) and headings.max() == pytest.approx(30.0, abs=0.05)


def test_the_widening_hallways_far_wall_is_beyond_the_sonars_reach_from_its_path():
    world = World.load("hallway-widening")
    ring = SonarRing()
    start = world.task_start("wall-follow-left")
    # Only the left wall answers from the start: the right-hand sonars hear nothing.
    assert all(ring.measure_in(sonar, start, world) == NO_ECHO_IN for sonar in (10, 11, 12, 13, 14))
    assert ring.measure_in(4, start, world) < NO_ECHO_IN


def _along_ideal_path(world_name: str, task: str, sonar: int, step_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(distance along, noise-free reading in inches) of ``sonar`` at poses on the task's ideal path."""
    from sim_backend.world import PathGeometry

    world = World.load(world_name)
    path = PathGeometry(np.asarray(world.task(task).ideal_path, dtype=float))
    ring = SonarRing()
    along = np.arange(0.0, path.length - 0.5, step_m)
    readings = []
    for s in along:
        x, y = path.point_at(s)
        readings.append(ring.measure_in(sonar, Pose(float(x), float(y), path.heading_at(s)), world))
    return along, np.asarray(readings, dtype=float)


@pytest.mark.parametrize(
    "world_name, change_in", [("hallway-opens-out", 0.5 / 0.0254), ("hallway-closes-in", -0.3 / 0.0254)]
)
def test_a_gradual_hallway_changes_both_side_readings_along_its_midline(world_name, change_in):
    # A midline follower cannot keep its trained side readings here: on the ideal path itself both
    # sides move, by the wall's whole step, a little every tenth of a metre over the taper.
    for sonar in (4, 12):
        along, here = _along_ideal_path(world_name, "midline", sonar)
        _, trained = _along_ideal_path("hallway-straight", "midline", sonar)
        n = min(along.size, trained.size)
        before = along[:n] < 3.3  # the beam's cone reaches the taper from about 0.6 m before x = 4 m
        assert np.array_equal(here[:n][before], trained[:n][before])
        taper = (along[:n] > 3.6) & (along[:n] < 6.2)
        steps = np.diff(here[:n][taper])
        assert np.all(steps * np.sign(change_in) >= 0) and np.count_nonzero(steps) >= 8
        assert (here[:n] - trained[:n])[-1] == pytest.approx(change_in, abs=1.5)


@pytest.mark.parametrize("world_name", ["wall-bends-away", "hallway-widening"])
def test_a_wall_turning_or_stepping_away_slowly_keeps_the_followers_key_reading_on_its_ideal_path(world_name):
    # Why these worlds cannot test "the ideal path's picture departs": 0.6 m from a wall that
    # turns or steps away slowly, the left sonar reads what it read beside the straight wall.
    _, here = _along_ideal_path(world_name, "wall-follow-left", 4)
    _, straight = _along_ideal_path("straight-wall", "wall-follow-left", 4)
    assert np.abs(here - straight[0]).max() <= 1.0


# ----------------------------------------------------------------------------- weak echoes


def test_echo_probability_defaults_to_one_per_wall_and_is_read_from_the_file():
    assert np.all(World.load("straight-wall").echo_probability == 1.0)
    weak = World.load("wall-weak-echoes")
    assert weak.echo_probability.shape == (weak.walls.shape[0],)
    assert weak.echo_probability[0] == 1.0 and np.all(np.diff(weak.echo_probability) < 0)


@pytest.mark.parametrize("bad", [[0.5], [1.0, 0.0], [1.0, 1.5], [1.0, "x"], "1"])
def test_a_bad_echo_probability_names_the_key_and_what_it_needs(tmp_path, bad):
    path = tmp_path / "weak.json"
    path.write_text(
        json.dumps(
            {
                "name": "weak",
                "walls": [[0, 0, 1, 0], [1, 0, 2, 0]],
                "echo_probability": bad,
                "start": {"x": 0, "y": -0.5, "heading_deg": 0},
            }
        )
    )
    with pytest.raises(WorldFileError, match=r"'echo_probability' must list one number in \(0, 1\] per wall"):
        World.load(path)


def test_echoes_in_cone_lists_every_wall_and_nearest_echo_is_their_minimum():
    world = world_of([[3.0, -1.0, 3.0, 1.0], [1.5, -1.0, 1.5, 1.0], [0.5, 2.0, 0.5, 3.0]])
    echoes = world.echoes_in_cone_m(0.0, 0.0, 0.0, HALF_12_5, 10.0)
    assert echoes == pytest.approx([3.0, 1.5, math.inf])
    assert world.nearest_echo_m(0.0, 0.0, 0.0, HALF_12_5, 10.0) == pytest.approx(1.5)


def _weak_front_wall(chance: float) -> World:
    """A weak reflector 1 m ahead of a good one 2 m ahead."""
    return World(
        "weak",
        np.array([[1.0, -1.0, 1.0, 1.0], [2.0, -1.0, 2.0, 1.0]]),
        Pose(0.0, 0.0, 0.0),
        echo_probability=np.array([chance, 1.0]),
    )


def test_a_weak_wall_answers_as_often_as_its_echo_probability_and_the_wall_behind_it_otherwise():
    ring = SonarRing(rng=np.random.default_rng(5))
    world = _weak_front_wall(0.3)
    pose = Pose(0.0, 0.0, 0.0)
    readings = np.array([ring.measure_in(0, pose, world) for _ in range(2000)])
    near, far = round((1.0 - RING_RADIUS_M) / METRES_PER_INCH), round((2.0 - RING_RADIUS_M) / METRES_PER_INCH)
    assert set(readings.tolist()) == {near, far}
    assert np.mean(readings == near) == pytest.approx(0.3, abs=0.04)


def test_a_lone_weak_wall_that_does_not_answer_reads_no_echo_and_a_noise_free_ring_takes_the_likelier_outcome():
    lone = World("lone", np.array([[1.0, -1.0, 1.0, 1.0]]), Pose(0, 0, 0), echo_probability=np.array([0.2]))
    noisy = SonarRing(rng=np.random.default_rng(1))
    assert NO_ECHO_IN in {noisy.measure_in(0, Pose(0, 0, 0), lone) for _ in range(50)}
    assert SonarRing().measure_in(0, Pose(0, 0, 0), lone) == NO_ECHO_IN
    assert SonarRing().measure_in(0, Pose(0, 0, 0), _weak_front_wall(0.6)) == round(
        (1.0 - RING_RADIUS_M) / METRES_PER_INCH
    )


def test_full_echo_probability_gives_the_readings_of_a_world_without_the_key():
    walls = np.array([[0.0, 0.0, 10.0, 0.0]])
    plain = World("plain", walls, Pose(0, 0, 0))
    explicit = World("explicit", walls, Pose(0, 0, 0), echo_probability=np.array([1.0]))
    a, b = (
        SonarRing(noise_sigma_in=0.5, rng=np.random.default_rng(3)),
        SonarRing(noise_sigma_in=0.5, rng=np.random.default_rng(3)),
    )
    pose = Pose(1.0, -0.6, 0.1)
    assert [a.measure_in(k, pose, plain) for k in range(16)] == [b.measure_in(k, pose, explicit) for k in range(16)]
