"""One simulated Super Scout: body, odometry, sonar ring, bumpers, battery and e-stop together.

Owns: wiring the physical parts to one world and one seed, and the read-outs the firmware
emulation turns into the Scout state package. Must never: parse or build protocol bytes, ramp
or limit wheel speeds, enforce a watchdog, read a clock, or start a thread; those belong to
the firmware emulation that calls it.

The firmware should call :meth:`SimRobot.step` at 100 Hz or finer with the wheel speeds it
has already ramped, and :meth:`SimRobot.advance_sonar` with its controller time after each
step. Coarser steps stay collision-safe (the body sub-steps) but make bumper and sonar timing
coarse; the demonstrator tests drive at 10 Hz for speed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sim_backend.physics import (
    DEFAULT_BODY_RADIUS_M,
    Battery,
    BatteryParams,
    DiffDriveBody,
    Odometry,
    StepResult,
    bumper_bits,
)
from sim_backend.sonar import DEFAULT_HALF_ANGLE_RAD, SonarRing
from sim_backend.world import Pose, World

DEFAULT_SONAR_NOISE_IN = 0.5
DEFAULT_MISSED_ECHO_PROB = 0.0


class SimRobot:
    """A Scout in a world. ``step`` moves it; the properties are what its sensors report.

    Each random part (wheel slip, sonar noise) draws from its own stream spawned from ``seed``,
    so enabling one never changes the numbers another produces.
    """

    def __init__(
        self,
        world: World,
        *,
        seed: int,
        body_radius_m: float = DEFAULT_BODY_RADIUS_M,
        slip_sigma: float = 0.0,
        sonar_noise_in: float = DEFAULT_SONAR_NOISE_IN,
        missed_echo_prob: float = DEFAULT_MISSED_ECHO_PROB,
        sonar_half_angle_rad: float = DEFAULT_HALF_ANGLE_RAD,
        battery: BatteryParams = BatteryParams(),
        start_pose: Pose | None = None,
    ) -> None:
        slip_seed, sonar_seed = np.random.SeedSequence(seed).spawn(2)
        self.world = world
        self.body = DiffDriveBody(start_pose if start_pose is not None else world.start, body_radius_m=body_radius_m)
        self.odometry = Odometry(slip_sigma=slip_sigma, rng=np.random.default_rng(slip_seed))
        self.sonar = SonarRing(
            half_angle_rad=sonar_half_angle_rad,
            noise_sigma_in=sonar_noise_in,
            missed_echo_prob=missed_echo_prob,
            rng=np.random.default_rng(sonar_seed),
        )
        self.battery = Battery(battery)
        self._estop_pressed = False
        self._bumper_bits = bumper_bits(world, self.body.pose, self.body.body_radius_m)
        self._wheel_speeds_m_s = (0.0, 0.0)

    # ----------------------------------------------------------------------------- motion

    def step(self, dt_s: float, right_m_s: float, left_m_s: float) -> StepResult:
        """Drive for ``dt_s`` at the requested wheel speeds (right, left in m/s).

        A wall stops the body at contact and the achieved speeds are then 0; with the e-stop
        pressed the motors have no power and nothing moves. Odometry and battery follow what
        the wheels actually did.

        Raises:
            ValueError: ``dt_s`` is not positive or a speed is not finite.
        """
        if self._estop_pressed:
            right_m_s = left_m_s = 0.0
        result = self.body.step(dt_s, right_m_s, left_m_s, self.world)
        self.odometry.integrate(dt_s, result.right_m_s, result.left_m_s)
        self.battery.step(dt_s, result.right_m_s, result.left_m_s)
        self._bumper_bits = result.bumper_bits
        self._wheel_speeds_m_s = self.odometry.wheel_speeds_m_s
        return result

    def place(self, pose: Pose) -> None:
        """Lift the robot to ``pose`` (a person carrying it); odometry does not see the move."""
        self.body.place(pose)
        self._bumper_bits = bumper_bits(self.world, pose, self.body.body_radius_m)

    # ----------------------------------------------------------------------------- sonar

    def configure_sonar(self, rate_4ms: int, order: Sequence[int], *, now_ms: int | None = None) -> None:
        """CONF_SN: see :meth:`SonarRing.configure`."""
        self.sonar.configure(rate_4ms, order, now_ms=now_ms)

    def advance_sonar(self, now_ms: int) -> None:
        """Fire the transducers due by controller time ``now_ms`` from the current true pose."""
        self.sonar.advance(now_ms, self.body.pose, self.world)

    # ----------------------------------------------------------------------------- e-stop

    def press_estop(self) -> None:
        self._estop_pressed = True

    def release_estop(self) -> None:
        self._estop_pressed = False

    # ----------------------------------------------------------------------------- read-outs

    @property
    def true_pose(self) -> Pose:
        return self.body.pose

    @property
    def odometry_pose(self) -> Pose:
        return self.odometry.pose

    @property
    def wheel_speeds_m_s(self) -> tuple[float, float]:
        """(right, left) wheel speeds as the encoders measured them over the last step."""
        return self._wheel_speeds_m_s

    @property
    def bumper_bits(self) -> int:
        return self._bumper_bits

    @property
    def sonar_ranges_in(self) -> tuple[int, ...]:
        return self.sonar.ranges_in

    @property
    def cpu_voltage_v(self) -> float:
        return self.battery.cpu_voltage_v

    @property
    def motor_voltage_v(self) -> float:
        return self.battery.motor_voltage_v

    @property
    def plugged_in(self) -> bool:
        return self.battery.plugged_in

    @property
    def charging(self) -> bool:
        return self.battery.charging

    @property
    def estop_pressed(self) -> bool:
        return self._estop_pressed
