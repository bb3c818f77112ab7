"""Scripted demonstrators: a simulated person with a joystick teaching a task to the robot.

Owns: the person's behaviour for left wall-following and hallway midline traversal. They watch
the robot (its true pose, seen ~0.3 s late), steer it along the task's ideal path with a noisy
hand, and every so often deliberately drive it off to one side and set it at an angle
(repositioning), then show the correction back, as in Figure 1 of the paper. Each step carries
the ground-truth label ``repositioning``: True exactly while the person is moving the robot
away from the characteristic behaviour, False while demonstrating (including corrections).
When a robot touched a wall, the person lifts it back onto the ideal path before the contact
(:func:`lift_clear` says where to set it down). Must never: produce wheel speeds (the runtime
maps sticks to wheels, e.g. with :data:`DEFAULT_MAX_LINEAR_M_S` and
:data:`DEFAULT_MAX_ANGULAR_RAD_S`), read a clock, or touch the robot; it only sees the time and
pose it is given.

The person never presses turbo: the paper's demonstrations run at one steady speed. When the
ideal path of an open task ends, the person stops and lets go of the deadman button
(``finished`` becomes True); a closed path (a room) goes round for as long as it is driven.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from sim_backend.physics import DEFAULT_BODY_RADIUS_M, bumper_bits
from sim_backend.world import PathGeometry, Pose, World, wrap_angle

DEFAULT_MAX_LINEAR_M_S = 0.3
DEFAULT_MAX_ANGULAR_RAD_S = 0.8
DEMONSTRATOR_TASKS = ("wall-follow-left", "midline")


@dataclass(frozen=True)
class DemonstratorStep:
    """Joystick state: sticks in [-1, 1] (turn positive = counter-clockwise) and buttons."""

    forward: float
    turn: float
    deadman: bool
    turbo: bool
    repositioning: bool


@dataclass(frozen=True)
class DemonstratorParams:
    """How the simulated person drives. Ranges are (low, high) drawn uniformly per use."""

    reaction_delay_s: float = 0.3
    stick_noise: float = 0.04
    stick_noise_tau_s: float = 0.4
    cruise_forward: float = 0.5
    #: People drive the robot off the path briskly; the correction is shown at cruise speed.
    reposition_forward: float = 0.75
    #: Time from the end of one repositioning to the start of the next, once back on the path.
    reposition_interval_s: tuple[float, float] = (8.0, 15.0)
    first_reposition_after_s: tuple[float, float] = (4.0, 8.0)
    offset_m: tuple[float, float] = (0.2, 0.55)
    approach_deg: tuple[float, float] = (30.0, 50.0)
    #: Heading the robot is left at, relative to the path; positive points further away.
    final_heading_deg: tuple[float, float] = (-15.0, 25.0)
    #: Space the person keeps between the body and a wall when repositioning towards it.
    wall_margin_m: float = 0.15
    body_radius_m: float = DEFAULT_BODY_RADIUS_M
    lookahead_m: float = 0.3
    #: How sharply the person steers back: degrees of cut-back angle per metre off the path.
    cut_back_rad_per_m: float = 4.0
    max_cut_back_deg: float = 45.0
    #: No new repositioning this close to the end of an open path: the correction needs room.
    reposition_reserve_m: float = 2.0
    #: Stop this far before the end of an open path.
    end_margin_m: float = 0.6
    max_linear_m_s: float = DEFAULT_MAX_LINEAR_M_S
    max_angular_rad_s: float = DEFAULT_MAX_ANGULAR_RAD_S
    #: What the ground-truth label means. "motion" (default): True while the robot is being
    #: taken away from the path: the whole drive-out, the heading set-up while it still drifts
    #: away, and the tail after the person has begun the correction while the robot is still
    #: carried away (it cannot turn instantly). "intent": True exactly during the person's
    #: repositioning phases, as a person pressing a "don't record" button would mark them.
    label_mode: str = "motion"

    def __post_init__(self) -> None:
        if self.label_mode not in ("motion", "intent"):
            raise ValueError(f"demonstrator label_mode must be 'motion' or 'intent', got {self.label_mode!r}")
        for name in (
            "reposition_interval_s",
            "first_reposition_after_s",
            "offset_m",
            "approach_deg",
            "final_heading_deg",
        ):
            low, high = getattr(self, name)
            if not low <= high:
                raise ValueError(f"demonstrator {name} must be (low, high) with low <= high, got {(low, high)}")
        if not 0.0 <= self.reaction_delay_s <= 2.0:
            raise ValueError(f"demonstrator reaction_delay_s must lie in [0, 2] s, got {self.reaction_delay_s}")
        if not 0.0 < self.cruise_forward <= 1.0:
            raise ValueError(f"demonstrator cruise_forward must lie in (0, 1], got {self.cruise_forward}")
        if self.offset_m[0] <= 0.0:
            raise ValueError(f"demonstrator offset_m must be positive, got {self.offset_m}")


class _Phase(Enum):
    FOLLOW = "follow"
    DRIVE_OUT = "drive-out"
    SET_HEADING = "set-heading"
    FINISHED = "finished"


class JoystickDemonstrator:
    """A person demonstrating one task in one world; call :meth:`step` at the control rate."""

    def __init__(self, task: str, world: World, rng: np.random.Generator, params: DemonstratorParams) -> None:
        self.task = task
        self.world = world
        self.params = params
        self._rng = rng
        self._path = PathGeometry(world.task(task).ideal_path)
        self._seen: deque[tuple[float, Pose]] = deque()
        self._phase = _Phase.FOLLOW
        self._last_t: float | None = None
        self._noise = np.zeros(2)
        self._next_reposition_t = float(rng.uniform(*params.first_reposition_after_s))
        self._sides: list[float] = []
        self._side = 1.0
        self._offset_m = 0.0
        self._approach_rad = 0.0
        self._final_rad = 0.0
        self._prev_offset_m: float | None = None
        self._carried_away = False

    @property
    def finished(self) -> bool:
        return self._phase is _Phase.FINISHED

    @property
    def start_pose(self) -> Pose:
        return self.world.task_start(self.task)

    def step(self, t_s: float, true_pose: Pose) -> DemonstratorStep:
        """The joystick at time ``t_s`` given where the robot truly is now.

        Raises:
            ValueError: time went backwards.
        """
        if self._last_t is not None and t_s < self._last_t:
            raise ValueError(f"demonstrator time went backwards: {t_s} s after {self._last_t} s")
        dt = 0.0 if self._last_t is None else t_s - self._last_t
        self._last_t = t_s
        seen = self._perceive(t_s, true_pose)
        forward, turn = self._decide(t_s, seen)
        if self._phase is _Phase.FINISHED:
            return DemonstratorStep(0.0, 0.0, deadman=False, turbo=False, repositioning=False)
        forward, turn = np.clip(np.array([forward, turn]) + self._hand_noise(dt), -1.0, 1.0)
        return DemonstratorStep(
            float(forward), float(turn), deadman=True, turbo=False, repositioning=self._label(true_pose)
        )

    def _label(self, true_pose: Pose) -> bool:
        """Ground truth for this step (see ``DemonstratorParams.label_mode``)."""
        offset = abs(self._path.project(true_pose.x, true_pose.y)[1])
        moving_away = self._prev_offset_m is not None and offset > self._prev_offset_m
        self._prev_offset_m = offset
        if self.params.label_mode == "intent":
            return self._phase in (_Phase.DRIVE_OUT, _Phase.SET_HEADING)
        if self._phase is _Phase.DRIVE_OUT:
            self._carried_away = True
            return True
        if self._phase is _Phase.SET_HEADING:
            self._carried_away = True
            return moving_away
        # Following: the correction has begun, but until the robot actually turns back it is
        # still being carried away from the path by the repositioning.
        self._carried_away = self._carried_away and moving_away
        return self._carried_away

    # ----------------------------------------------------------------------------- the person

    def _perceive(self, t_s: float, pose: Pose) -> Pose:
        """The pose as the person's reaction lets them act on it: the one from a delay ago."""
        self._seen.append((t_s, pose))
        horizon = t_s - self.params.reaction_delay_s
        while len(self._seen) > 1 and self._seen[1][0] <= horizon:
            self._seen.popleft()
        return self._seen[0][1]

    def _hand_noise(self, dt: float) -> np.ndarray:
        # Correlated noise: a hand wobbles smoothly, it does not jitter at the control rate.
        keep = math.exp(-dt / self.params.stick_noise_tau_s) if dt > 0 else 1.0
        fresh = self._rng.normal(0.0, self.params.stick_noise, size=2)
        self._noise = keep * self._noise + math.sqrt(1.0 - keep * keep) * fresh
        return self._noise

    def _decide(self, t_s: float, seen: Pose) -> tuple[float, float]:
        p = self.params
        s, lateral, path_heading = self._path.project(seen.x, seen.y)
        if not self._path.closed and s >= self._path.length - p.end_margin_m:
            self._phase = _Phase.FINISHED
        if self._phase is _Phase.FINISHED:
            return 0.0, 0.0
        relative_heading = wrap_angle(seen.heading - path_heading)

        if self._phase is _Phase.FOLLOW and t_s >= self._next_reposition_t:
            on_path = abs(lateral) < 0.1 and abs(relative_heading) < math.radians(12)
            if on_path and (self._path.closed or s < self._path.length - p.reposition_reserve_m):
                self._begin_repositioning(s, t_s)

        if self._phase is _Phase.DRIVE_OUT and self._side * lateral >= self._offset_m:
            self._phase = _Phase.SET_HEADING
        if self._phase is _Phase.SET_HEADING and abs(
            wrap_angle(relative_heading - self._side * self._final_rad)
        ) < math.radians(5):
            self._phase = _Phase.FOLLOW
            self._next_reposition_t = t_s + float(self._rng.uniform(*p.reposition_interval_s))

        if self._phase is _Phase.DRIVE_OUT:
            desired = path_heading + self._side * self._approach_rad
            forward = p.reposition_forward
        elif self._phase is _Phase.SET_HEADING:
            desired = path_heading + self._side * self._final_rad
            forward = 0.3 * p.cruise_forward
        else:
            # Aim along the path a little ahead (so corners are taken early) and cut back
            # towards it at an angle that grows with the offset, as a driver does.
            cut_back = min(math.radians(p.max_cut_back_deg), p.cut_back_rad_per_m * abs(lateral))
            desired = self._path.heading_at(s + p.lookahead_m) - math.copysign(cut_back, lateral)
            error = abs(wrap_angle(desired - seen.heading))
            # People slow down while the robot points well off where they want it to go.
            forward = p.cruise_forward * (1.0 - 0.5 * min(1.0, error / math.radians(60)))
        turn_rate = 2.0 * wrap_angle(desired - seen.heading)
        return forward * self._room_ahead(seen), turn_rate / p.max_angular_rad_s

    def _room_ahead(self, seen: Pose) -> float:
        """Forward scale in [0, 1]: a person eases off as the robot closes on a wall ahead."""
        ahead_m = self.world.nearest_echo_m(seen.x, seen.y, seen.heading, math.radians(35), 3.0)
        clearance = ahead_m - self.params.body_radius_m
        return float(np.clip((clearance - 0.05) / 0.35, 0.0, 1.0))

    def _begin_repositioning(self, s: float, t_s: float) -> None:
        p = self.params
        if not self._sides:
            # Both sides in every pair of excursions, in random order: towards and away.
            self._sides = list(self._rng.permutation([1.0, -1.0]))
        for side in (self._sides[0], -self._sides[0]):
            room = self._room_beside(s, side) - p.body_radius_m - p.wall_margin_m
            if room >= p.offset_m[0]:
                break
        else:
            self._next_reposition_t = t_s + 2.0
            return
        self._sides.pop(0)
        self._side = side
        self._offset_m = float(self._rng.uniform(p.offset_m[0], min(p.offset_m[1], room)))
        self._approach_rad = math.radians(self._rng.uniform(*p.approach_deg))
        final_high = p.final_heading_deg[1] if room >= p.offset_m[1] else min(p.final_heading_deg[1], 10.0)
        self._final_rad = math.radians(self._rng.uniform(p.final_heading_deg[0], final_high))
        self._phase = _Phase.DRIVE_OUT

    def _room_beside(self, s: float, side: float) -> float:
        """Free distance from the path towards ``side`` over the stretch an excursion covers."""
        room = math.inf
        for ahead in np.arange(0.0, 3.01, 0.5):
            point = self._path.point_at(s + ahead)
            normal = self._path.heading_at(s + ahead) + side * math.pi / 2
            room = min(room, self.world.nearest_echo_m(point[0], point[1], normal, math.radians(30), 5.0))
        return room


#: How far back along the ideal path, from the point nearest a contact, a person sets down a
#: robot they lift off a wall: the run-up to the situation they then demonstrate.
LIFT_BACK_M = 0.5


def lift_clear(world: World, task: str, contact: Pose, back_m: float = LIFT_BACK_M) -> Pose:
    """Where a person sets down a robot that touched a wall: on ``task``'s ideal path, ``back_m``
    before the path point nearest the contact (clamped to an open path's start), facing along it,
    as a demonstration's repositioning sets it at the task's start.

    Raises:
        ValueError: the world has no such task, or that pose would touch a wall too.
    """
    path = PathGeometry(world.task(task).ideal_path)
    s = path.project(contact.x, contact.y)[0] - back_m
    if not path.closed:
        s = max(s, 0.0)
    point = path.point_at(s)
    pose = Pose(float(point[0]), float(point[1]), path.heading_at(s))
    if bumper_bits(world, pose, DEFAULT_BODY_RADIUS_M):
        raise ValueError(
            f"the ideal path of {task!r} in {world.name} touches a wall at {pose}; nowhere to set the robot down"
        )
    return pose


#: Demonstrator styles: whole people, not single knobs. "brisk" is the default person above.
#: "deliberate" is a second, different person used to score the filter without retuning it on
#: them: slower everywhere, slower to react (0.6 s), gradual shallow drive-outs at cruise-like
#: speed, smaller offsets, headings left pointing further away, gentler and longer corrections,
#: a shakier hand, and repositionings that come more often.
DEMONSTRATOR_STYLES: dict[str, dict[str, Any]] = {
    "brisk": {},
    "deliberate": {
        "reaction_delay_s": 0.6,
        "stick_noise": 0.06,
        "stick_noise_tau_s": 0.7,
        "cruise_forward": 0.4,
        "reposition_forward": 0.45,
        "reposition_interval_s": (8.0, 14.0),
        "first_reposition_after_s": (3.0, 6.0),
        "offset_m": (0.15, 0.45),
        "approach_deg": (20.0, 35.0),
        "final_heading_deg": (-5.0, 35.0),
        "cut_back_rad_per_m": 2.5,
        "max_cut_back_deg": 35.0,
    },
}


def make_demonstrator(task: str, world: World, seed: int, style: str = "brisk", **params: Any) -> JoystickDemonstrator:
    """A seeded person demonstrating ``task`` (one of :data:`DEMONSTRATOR_TASKS`) in ``world``.

    ``style`` names one of :data:`DEMONSTRATOR_STYLES`; keyword arguments override its
    :class:`DemonstratorParams` fields.

    Raises:
        ValueError: unknown task, style or parameter, a world without that task, or a bad value.
    """
    if task not in DEMONSTRATOR_TASKS:
        raise ValueError(f"no demonstrator for task {task!r}; choose one of: {', '.join(DEMONSTRATOR_TASKS)}")
    if style not in DEMONSTRATOR_STYLES:
        raise ValueError(f"no demonstrator style {style!r}; choose one of: {', '.join(DEMONSTRATOR_STYLES)}")
    world.task(task)
    known = {f.name for f in dataclasses.fields(DemonstratorParams)}
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(f"unknown demonstrator parameter(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    merged = {**DEMONSTRATOR_STYLES[style], **params}
    return JoystickDemonstrator(task, world, np.random.default_rng(seed), DemonstratorParams(**merged))
