"""The simulated Scout's sonar ring: sixteen transducers and the schedule that fires them.

Owns: where each transducer sits and points (protocol reference §14: number 0 straight ahead,
counter-clockwise, 22.5 deg apart, on a 7.5 in ring), turning a wall echo into a reading in
whole inches (6 shortest, 255 no echo) with optional noise and missed echoes (ring-wide, and
per wall for weak reflectors), and the CONF_SN
firing schedule (one transducer every rate x 4 ms, in the configured order, cycling).
Must never: parse protocol bytes, read a clock (time arrives as ``now_ms``), or move the robot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from firmware_proto.units import METRES_PER_INCH
from sim_backend.world import Pose, World

SONAR_COUNT = 16
SONAR_SPACING_RAD = 2.0 * math.pi / SONAR_COUNT
RING_RADIUS_M = 7.5 * METRES_PER_INCH
DEFAULT_HALF_ANGLE_RAD = math.radians(12.5)
MIN_RANGE_IN = 6
NO_ECHO_IN = 255
#: Ends a firing order early, as in CONF_SN.
END_OF_ORDER = 255
MS_PER_RATE_UNIT = 4
#: The order and rate every Scout driver configures (§10.4): a full ring in 0.96 s.
STANDARD_FIRING_ORDER = (0, 2, 15, 1, 14, 3, 13, 4, 12, 5, 11, 6, 10, 7, 9, 8)
STANDARD_RATE_4MS = 15
_NEEDS_RNG = "sonar noise needs a seeded numpy Generator: pass rng=np.random.default_rng(seed)"


def transducer_pose(robot_pose: Pose, sonar: int) -> Pose:
    """Where sonar ``sonar`` sits on the ring and which way it points, in world coordinates."""
    bearing = robot_pose.heading + sonar * SONAR_SPACING_RAD
    return Pose(
        robot_pose.x + RING_RADIUS_M * math.cos(bearing),
        robot_pose.y + RING_RADIUS_M * math.sin(bearing),
        bearing,
    )


class SonarRing:
    """Sixteen sonar readings in inches and the schedule that refreshes them.

    Power-on state: the ring is off and every reading is 255. ``configure`` starts a schedule at
    the time of the last ``advance`` (or ``now_ms`` when given); the first transducer's reading
    appears one firing period later, the next one period after that, and so on, cycling through
    the order. A reading is held until its transducer fires again. Transducers left out of an
    order read 255, as does every transducer while the ring is off.
    """

    def __init__(
        self,
        *,
        half_angle_rad: float = DEFAULT_HALF_ANGLE_RAD,
        noise_sigma_in: float = 0.0,
        missed_echo_prob: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        if not 0.0 < half_angle_rad < math.pi / 2:
            raise ValueError(f"sonar half_angle_rad must lie in (0, pi/2), got {half_angle_rad}")
        if not (math.isfinite(noise_sigma_in) and noise_sigma_in >= 0.0):
            raise ValueError(f"sonar noise_sigma_in must be a finite number >= 0, got {noise_sigma_in}")
        if not 0.0 <= missed_echo_prob <= 1.0:
            raise ValueError(f"sonar missed_echo_prob must lie in [0, 1], got {missed_echo_prob}")
        if (noise_sigma_in > 0.0 or missed_echo_prob > 0.0) and rng is None:
            raise ValueError(_NEEDS_RNG)
        self.half_angle_rad = float(half_angle_rad)
        self.noise_sigma_in = float(noise_sigma_in)
        self.missed_echo_prob = float(missed_echo_prob)
        self._rng = rng
        self._ranges_in = [NO_ECHO_IN] * SONAR_COUNT
        self._order: tuple[int, ...] = ()
        self._rate_4ms = 0
        self._next_index = 0
        self._next_fire_ms = 0
        self._now_ms = 0
        self.firings = 0

    # ----------------------------------------------------------------------------- schedule

    @property
    def is_on(self) -> bool:
        return bool(self._order)

    @property
    def firing_order(self) -> tuple[int, ...]:
        """The active order without its 255 terminator; empty while the ring is off."""
        return self._order

    @property
    def rate_4ms(self) -> int:
        return self._rate_4ms

    def configure(self, rate_4ms: int, order: Sequence[int], *, now_ms: int | None = None) -> None:
        """Fire one transducer every ``rate_4ms`` x 4 ms in ``order`` (255 ends it), cycling.

        A rate of 0 or an order that is empty or begins with 255 turns the ring off.

        Raises:
            ValueError: the rate is not a whole number 0..255, or an order entry before the
                terminator is not a transducer number 0..15.
        """
        if isinstance(rate_4ms, bool) or not isinstance(rate_4ms, (int, np.integer)) or not 0 <= rate_4ms <= 255:
            raise ValueError(f"sonar rate must be a whole number 0..255 (x 4 ms), got {rate_4ms!r}")
        active: list[int] = []
        for position, sonar in enumerate(order):
            if sonar == END_OF_ORDER:
                break
            if isinstance(sonar, bool) or not isinstance(sonar, (int, np.integer)) or not 0 <= sonar < SONAR_COUNT:
                raise ValueError(
                    f"sonar firing order entry {position} is {sonar!r}; use transducer numbers 0..15 and 255 to end"
                )
            active.append(int(sonar))
        if now_ms is not None:
            self._check_time(now_ms)
            self._now_ms = int(now_ms)
        if rate_4ms == 0 or not active:
            self._order, self._rate_4ms = (), 0
            self._ranges_in = [NO_ECHO_IN] * SONAR_COUNT
            return
        self._order, self._rate_4ms = tuple(active), int(rate_4ms)
        for sonar in set(range(SONAR_COUNT)) - set(active):
            self._ranges_in[sonar] = NO_ECHO_IN
        self._next_index = 0
        self._next_fire_ms = self._now_ms + self._period_ms

    @property
    def _period_ms(self) -> int:
        return self._rate_4ms * MS_PER_RATE_UNIT

    def _check_time(self, now_ms: int) -> None:
        if now_ms < self._now_ms:
            raise ValueError(f"sonar time went backwards: {now_ms} ms after {self._now_ms} ms")

    def advance(self, now_ms: int, pose: Pose, world: World) -> None:
        """Fire every transducer due at or before ``now_ms`` (a monotonic, unwrapped count),
        measuring from ``pose``; the caller advances in small steps so the pose is current."""
        self._check_time(now_ms)
        self._now_ms = int(now_ms)
        if not self._order or now_ms < self._next_fire_ms:
            return
        due = (int(now_ms) - self._next_fire_ms) // self._period_ms + 1
        # After a long gap only the last cycle matters: every earlier firing would be
        # overwritten by a later one from the same pose.
        skipped = max(0, due - len(self._order))
        self._next_index = (self._next_index + skipped) % len(self._order)
        self._next_fire_ms += skipped * self._period_ms
        for _ in range(due - skipped):
            sonar = self._order[self._next_index]
            self._ranges_in[sonar] = self.measure_in(sonar, pose, world)
            self.firings += 1
            self._next_index = (self._next_index + 1) % len(self._order)
            self._next_fire_ms += self._period_ms

    # ----------------------------------------------------------------------------- readings

    @property
    def ranges_in(self) -> tuple[int, ...]:
        """The sixteen held readings in whole inches, transducer 0 first."""
        return tuple(self._ranges_in)

    def _echo_m(self, world: World, origin: Pose) -> float:
        """The range of the echo this firing hears: the nearest wall in the cone, except that a
        weak reflector (``world.echo_probability`` < 1) returns its echo only with that chance and
        otherwise lets the next wall behind it answer. Without a random generator (a noise-free
        ring) a wall answers when its chance is at least one half, the likelier outcome."""
        max_range_m = NO_ECHO_IN * METRES_PER_INCH
        if np.all(world.echo_probability == 1.0):
            return world.nearest_echo_m(origin.x, origin.y, origin.heading, self.half_angle_rad, max_range_m)
        echoes = world.echoes_in_cone_m(origin.x, origin.y, origin.heading, self.half_angle_rad, max_range_m)
        for wall in np.argsort(echoes):
            if not math.isfinite(echoes[wall]):
                break
            chance = float(world.echo_probability[wall])
            if chance >= 1.0 or (self._rng.random() < chance if self._rng is not None else chance >= 0.5):
                return float(echoes[wall])
        return math.inf

    def _noise_rng(self) -> np.random.Generator:
        """The seeded generator noise draws from (the constructor demands one when noise is on)."""
        if self._rng is None:
            raise ValueError(_NEEDS_RNG)
        return self._rng

    def measure_in(self, sonar: int, pose: Pose, world: World) -> int:
        """One firing of transducer ``sonar`` from robot ``pose``: whole inches, 6..254 or 255."""
        origin = transducer_pose(pose, sonar)
        echo_m = self._echo_m(world, origin)
        if not math.isfinite(echo_m):
            return NO_ECHO_IN
        if self.missed_echo_prob > 0.0 and self._noise_rng().random() < self.missed_echo_prob:
            return NO_ECHO_IN
        reading_in = echo_m / METRES_PER_INCH
        if self.noise_sigma_in > 0.0:
            reading_in += self._noise_rng().normal(0.0, self.noise_sigma_in)
        whole_in = round(reading_in)
        if whole_in >= NO_ECHO_IN:
            return NO_ECHO_IN
        return max(MIN_RANGE_IN, whole_in)
