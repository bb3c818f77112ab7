"""Synthetic demonstrations for the learning tests, and checks that they are what they claim.

A unicycle robot with the Scout's sonar ring (16 transducers, 22.5 degrees apart, counter-
clockwise from straight ahead, on a 7.5 in ring) drives beside walls. A scripted demonstrator
holds the task, sometimes repositions the robot (turns away and drives off: labelled True), and
then corrects back. A sonar echoes from a wall only when its beam meets the wall within 60
degrees of the normal; otherwise it reads 255 (no echo), as a specular Polaroid sonar does.
"""

from __future__ import annotations

import math

import numpy as np

from firmware_proto.units import WHEEL_SEPARATION_IN
from scoutd.learning.dataset import DemoArrays

DT_S = 0.1
RING_RADIUS_IN = 7.5
SONAR_ANGLES = np.deg2rad(np.arange(16) * 22.5)
#: Filter settings for this generator. Its sonars are fresh at every step and a repositioning
#: lasts 1-2 s, so the 1 s slope window and 3-sigma tolerance first tuned on it fit it better
#: than the defaults, which are chosen on the simulator's recordings (ring refresh ~1 s,
#: repositionings of 3-5 s; docs/learning.md, tests/learning/test_learning_quality.py).
SYNTHETIC_FILTER = {"key_mode": "relative", "slope_window_s": 1.0, "tolerance_k": 3.0, "method": "paper"}
TARGET_LEFT_IN = 18.0  # what sonar 4 reads when the robot is where the demonstrator wants it


def _ranges_to_walls(y_in, heading, walls, rng, noise_in):
    """Sonar readings for a robot at lateral position y_in between horizontal walls."""
    phi = heading + SONAR_ANGLES
    sin_phi = np.sin(phi)
    ring_y = y_in + RING_RADIUS_IN * sin_phi
    ranges = np.full(16, 255.0)
    for wall_y in walls:
        toward = np.sign(wall_y - y_in)
        facing = toward * sin_phi > 0.5
        r = (wall_y - ring_y) / np.where(facing, sin_phi, 1.0)
        ranges = np.where(facing & (r > 0), np.minimum(ranges, r), ranges)
    ranges = np.where(ranges < 255, ranges + rng.normal(0.0, noise_in, 16), 255.0)
    return np.clip(np.round(ranges), 6, 255)


def _drive(steps, rng, error_of, walls_at, events, noise_in, speed_in_s=10.0):
    """Run the demonstrator; error_of(y) > 0 means 'too far right of where I want to be'."""
    y, heading = 0.0, 0.0
    sonar = np.empty((steps, 16))
    cmd = np.empty((steps, 2))
    label = np.zeros(steps, dtype=bool)
    error = np.empty(steps)
    pose = np.zeros((steps, 3))
    x = 0.0
    for i in range(steps):
        event = next((e for e in events if e[0] <= i < e[0] + e[1]), None)
        if event is not None:
            target_heading = event[2]
            label[i] = True
        else:
            target_heading = float(np.clip(0.04 * error_of(y, x), -0.35, 0.35))
        omega = 4.0 * (target_heading - heading) + rng.normal(0.0, 0.05)
        sonar[i] = _ranges_to_walls(y, heading, walls_at(x), rng, noise_in)
        right = (speed_in_s + omega * WHEEL_SEPARATION_IN / 2.0) * 10.0
        left = (speed_in_s - omega * WHEEL_SEPARATION_IN / 2.0) * 10.0
        cmd[i] = (right, left)
        error[i] = error_of(y, x)
        pose[i] = (x * 0.0254, y * 0.0254, heading)
        heading += omega * DT_S
        x += speed_in_s * math.cos(heading) * DT_S
        y += speed_in_s * math.sin(heading) * DT_S
    # Ground truth of "moving away": the repositioning itself plus the turn-around after it,
    # while the true distance from the wanted pose is still growing.
    magnitude = np.abs(error)
    for start, length, _ in events:
        i = start + length
        while i < steps - 1 and magnitude[i + 1] > magnitude[i]:
            label[i] = True
            i += 1
    return sonar, cmd, label, pose


def _events(rng, steps, count, away_sign):
    """``count`` repositionings spread over the episode, each followed by time to correct."""
    spacing = (steps - 100) // count
    events = []
    for j in range(count):
        start = 60 + j * spacing + int(rng.integers(0, 20))
        length = int(rng.integers(40, 65))
        events.append((start, length, away_sign(rng) * float(rng.uniform(0.35, 0.55))))
    return events


def _episode(e, sonar, cmd, label, pose, source):
    """One synthetic episode ``e`` as DemoArrays (10 Hz steps, episodes 1000 s apart)."""
    steps = len(sonar)
    return DemoArrays(
        sonar_in=sonar,
        cmd=cmd,
        episode=np.full(steps, e, dtype=np.int64),
        t=np.arange(steps) * DT_S + 1000.0 * e,
        label=label,
        pose=pose,
        source=source,
    )


def wall_following(episodes=3, steps=900, seed=0, noise_in=0.7, dead_sonar=None, repositionings=3):
    """Left wall following: the wall is on the robot's left, sonar 4 reads ~18 in."""
    rng = np.random.default_rng(seed)
    wall_y = TARGET_LEFT_IN + RING_RADIUS_IN  # the robot starts (y = 0) where it should be
    parts = []
    for e in range(episodes):
        # Repositioning mostly drives away from the wall (never into it).
        events = _events(rng, steps, repositionings, lambda r: -1.0) if repositionings else []
        sonar, cmd, label, pose = _drive(
            steps,
            rng,
            lambda y, x: -y,
            lambda x: (wall_y,),
            events,
            noise_in,
        )
        if dead_sonar is not None:
            sonar[:, dead_sonar] = 40.0
        parts.append(_episode(e, sonar, cmd, label, pose, f"synthetic-wall-{e}"))
    return DemoArrays.concatenate(parts)


def midline_traversal(episodes=3, steps=900, seed=1, noise_in=0.7):
    """Hallway centre line; the hallway changes width every 15 ft, so no single sonar is steady."""
    rng = np.random.default_rng(seed)

    def half_width(x):
        return (30.0, 45.0, 36.0, 50.0)[int(x // 180.0) % 4]

    parts = []
    for e in range(episodes):
        events = _events(rng, steps, 3, lambda r: float(r.choice([-1.0, 1.0])))
        sonar, cmd, label, pose = _drive(
            steps,
            rng,
            lambda y, x: -y,
            lambda x: (half_width(x), -half_width(x)),
            events,
            noise_in,
        )
        parts.append(_episode(e, sonar, cmd, label, pose, f"synthetic-hall-{e}"))
    return DemoArrays.concatenate(parts)


def test_wall_following_sonar_4_tracks_the_wall_and_the_right_side_sees_nothing():
    demo = wall_following(episodes=1)
    steady = ~demo.label
    assert abs(np.median(demo.sonar_in[steady, 4]) - TARGET_LEFT_IN) < 3.0
    assert np.all(demo.sonar_in[:, 12] == 255.0)
    assert 0.1 < demo.label.mean() < 0.5


def test_without_repositioning_the_robot_stays_near_the_wall():
    demo = wall_following(episodes=1, repositionings=0)
    assert not demo.label.any()
    assert np.all(np.abs(demo.sonar_in[:, 4] - TARGET_LEFT_IN) < 5.0)


def test_midline_traversal_sees_both_walls():
    demo = midline_traversal(episodes=1)
    assert np.all(demo.sonar_in[:, 4] < 255) and np.all(demo.sonar_in[:, 12] < 255)
    assert np.all(demo.sonar_in[:, 0] == 255.0)
    assert 0.1 < demo.label.mean() < 0.5
