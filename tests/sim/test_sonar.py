"""The sonar ring: transducer geometry, readings in inches, and the CONF_SN firing schedule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_backend.sonar import (
    NO_ECHO_IN,
    RING_RADIUS_M,
    STANDARD_FIRING_ORDER,
    STANDARD_RATE_4MS,
    SonarRing,
    transducer_pose,
)
from sim_backend.world import Pose, World

CENTRE = Pose(0.0, 0.0, 0.0)


def box_world(half_size_m: float = 1.0) -> World:
    h = half_size_m
    walls = [[-h, -h, h, -h], [h, -h, h, h], [h, h, -h, h], [-h, h, -h, -h]]
    return World("box", np.array(walls, dtype=float), CENTRE)


def wall_ahead(distance_m: float) -> World:
    return World("ahead", np.array([[distance_m, -3.0, distance_m, 3.0]]), CENTRE)


def count_fresh(ring: SonarRing) -> int:
    return sum(r != NO_ECHO_IN for r in ring.ranges_in)


# ----------------------------------------------------------------------------- geometry


def test_transducers_sit_on_the_ring_counter_clockwise_from_straight_ahead():
    left = transducer_pose(Pose(1.0, 2.0, 0.0), 4)
    assert left == pytest.approx(Pose(1.0, 2.0 + RING_RADIUS_M, math.pi / 2))
    behind = transducer_pose(Pose(0.0, 0.0, math.pi / 2), 8)
    assert behind == pytest.approx(Pose(0.0, -RING_RADIUS_M, 3 * math.pi / 2))


def test_reading_is_the_distance_from_the_transducer_in_whole_inches():
    ring = SonarRing()
    # (1.0 m - 7.5 in) / 0.0254 = 31.87 in
    assert ring.measure_in(0, CENTRE, wall_ahead(1.0)) == 32
    # Left sonar against the straight wall at the following distance: (0.6 m - 7.5 in) = 16.1 in
    straight = World.load("straight-wall")
    assert ring.measure_in(4, straight.task_start("wall-follow-left"), straight) == 16


def test_short_far_and_missing_echoes_clamp_to_6_and_255():
    ring = SonarRing()
    assert ring.measure_in(0, CENTRE, wall_ahead(0.21)) == 6
    assert ring.measure_in(0, CENTRE, wall_ahead(7.0)) == NO_ECHO_IN
    assert ring.measure_in(8, CENTRE, wall_ahead(1.0)) == NO_ECHO_IN


def test_noise_and_missed_echoes_follow_their_settings_and_the_seed():
    world = wall_ahead(1.0)

    def readings(seed, **settings):
        ring = SonarRing(rng=np.random.default_rng(seed), **settings)
        return np.array([ring.measure_in(0, CENTRE, world) for _ in range(1000)])

    noisy = readings(3, noise_sigma_in=2.0)
    assert np.array_equal(noisy, readings(3, noise_sigma_in=2.0))
    assert not np.array_equal(noisy, readings(4, noise_sigma_in=2.0))
    assert abs(noisy.mean() - 31.87) < 0.3
    assert 1.6 < noisy.std() < 2.4
    missed = readings(5, missed_echo_prob=0.3)
    assert 0.25 < np.mean(missed == NO_ECHO_IN) < 0.35
    assert set(missed[missed != NO_ECHO_IN]) == {32}


def test_noise_without_a_generator_is_refused():
    with pytest.raises(ValueError, match="Generator"):
        SonarRing(noise_sigma_in=1.0)


# ----------------------------------------------------------------------------- schedule


def test_power_on_ring_is_off_and_reads_255():
    ring = SonarRing()
    ring.advance(5000, CENTRE, box_world())
    assert not ring.is_on
    assert ring.ranges_in == (NO_ECHO_IN,) * 16


def test_standard_schedule_gives_one_reading_per_60_ms_and_a_full_ring_in_960_ms():
    world = box_world()
    ring = SonarRing()
    ring.advance(1000, CENTRE, world)
    ring.configure(STANDARD_RATE_4MS, STANDARD_FIRING_ORDER)
    ring.advance(1059, CENTRE, world)
    assert count_fresh(ring) == 0
    ring.advance(1060, CENTRE, world)
    assert count_fresh(ring) == 1 and ring.ranges_in[0] != NO_ECHO_IN
    fresh_order = [0]
    for now_ms in range(1061, 1961):
        before = ring.ranges_in
        ring.advance(now_ms, CENTRE, world)
        fresh_order += [i for i, (a, b) in enumerate(zip(before, ring.ranges_in, strict=True)) if a != b]
    assert tuple(fresh_order) == STANDARD_FIRING_ORDER
    assert count_fresh(ring) == 16 and ring.firings == 16


def test_readings_are_held_until_their_transducer_fires_again():
    world = box_world()
    ring = SonarRing()
    ring.configure(STANDARD_RATE_4MS, STANDARD_FIRING_ORDER, now_ms=0)
    ring.advance(960, CENTRE, world)
    full = ring.ranges_in
    moved = Pose(0.5, 0.0, 0.0)
    ring.advance(1019, moved, world)
    assert ring.ranges_in == full
    ring.advance(1020, moved, world)
    changed = [i for i in range(16) if ring.ranges_in[i] != full[i]]
    assert changed == [0] and ring.ranges_in[0] < full[0]


def test_rate_zero_or_an_order_starting_with_255_turns_the_ring_off():
    world = box_world()
    for rate, order in [(0, STANDARD_FIRING_ORDER), (15, [255, 0, 1]), (15, [])]:
        ring = SonarRing()
        ring.configure(STANDARD_RATE_4MS, STANDARD_FIRING_ORDER, now_ms=0)
        ring.advance(960, CENTRE, world)
        ring.configure(rate, order)
        ring.advance(3000, CENTRE, world)
        assert not ring.is_on and ring.ranges_in == (NO_ECHO_IN,) * 16


def test_a_255_terminated_short_order_fires_only_its_transducers_in_turn():
    world = box_world()
    ring = SonarRing()
    ring.configure(10, [4, 12, 255, 0, 1], now_ms=0)
    assert ring.firing_order == (4, 12)
    ring.advance(40, CENTRE, world)
    assert [i for i, r in enumerate(ring.ranges_in) if r != NO_ECHO_IN] == [4]
    ring.advance(80, CENTRE, world)
    ring.advance(160, CENTRE, world)
    assert [i for i, r in enumerate(ring.ranges_in) if r != NO_ECHO_IN] == [4, 12]
    assert ring.firings == 4


def test_reconfiguring_clears_transducers_left_out_of_the_new_order():
    world = box_world()
    ring = SonarRing()
    ring.configure(STANDARD_RATE_4MS, STANDARD_FIRING_ORDER, now_ms=0)
    ring.advance(960, CENTRE, world)
    ring.configure(STANDARD_RATE_4MS, [0, 8, 255])
    kept = [i for i, r in enumerate(ring.ranges_in) if r != NO_ECHO_IN]
    assert kept == [0, 8]


def test_a_long_gap_catches_up_without_replaying_every_missed_firing():
    world = box_world()
    ring = SonarRing()
    ring.configure(STANDARD_RATE_4MS, STANDARD_FIRING_ORDER, now_ms=0)
    ring.advance(600_000, CENTRE, world)
    assert count_fresh(ring) == 16 and ring.firings == 16
    ring.advance(600_060, CENTRE, world)
    assert ring.firings == 17


def test_bad_configuration_and_backward_time_are_refused():
    ring = SonarRing()
    with pytest.raises(ValueError, match="order entry 1"):
        ring.configure(15, [0, 16, 255])
    with pytest.raises(ValueError, match="rate"):
        ring.configure(256, STANDARD_FIRING_ORDER)
    ring.advance(100, CENTRE, box_world())
    with pytest.raises(ValueError, match="backwards"):
        ring.advance(99, CENTRE, box_world())
