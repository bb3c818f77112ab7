"""From a teleop input snapshot to a wheel command request.

Owns: the scaling of stick deflection to body velocity (`TeleopMapping`) and the deadman rule
(`DeadmanGate`): while the deadman is held the operator commands the robot; its release
sends exactly one zero command, after which teleop is silent so the safety layer's command
timeout, not a stream of zeros, governs what happens next. Must never: send anything, read a
device, or bypass the safety layer (its output is a request for `SafetyLayer.filter`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.joystick import JoystickInput
from firmware_proto.units import twist_to_wheels
from scoutd.runtime.safety import WheelCommand


def _unit(value: float) -> float:
    """A stick reading forced into -1..1; anything non-finite reads as centred (stop)."""
    if not math.isfinite(value):
        return 0.0
    return max(-1.0, min(1.0, value))


@dataclass(frozen=True)
class TeleopMapping:
    """Full stick deflection -> ``max_linear_m_s`` / ``max_angular_rad_s`` (x ``turbo_factor``)."""

    max_linear_m_s: float = 0.3
    max_angular_rad_s: float = 0.8
    turbo_factor: float = 2.0

    def __post_init__(self) -> None:
        for name in ("max_linear_m_s", "max_angular_rad_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"TeleopMapping.{name} must be a number above 0, got {value!r}")
        factor = self.turbo_factor
        if not (isinstance(factor, (int, float)) and math.isfinite(factor) and factor >= 1):
            raise ValueError(f"TeleopMapping.turbo_factor must be at least 1, got {factor!r}")

    def wheel_speeds(self, joystick: JoystickInput) -> tuple[int, int]:
        """(right, left) in 0.1 in/s, truncated toward zero; (0, 0) unless the deadman is held."""
        if not (joystick.deadman and joystick.connected):
            return (0, 0)
        factor = self.turbo_factor if joystick.turbo else 1.0
        right, left = twist_to_wheels(
            _unit(joystick.forward) * self.max_linear_m_s * factor,
            _unit(joystick.turn) * self.max_angular_rad_s * factor,
        )
        return int(right), int(left)


class DeadmanGate:
    """Teleop requests: commands while the deadman is held, one zero on release, then None."""

    def __init__(self, mapping: TeleopMapping | None = None) -> None:
        self.mapping = mapping or TeleopMapping()
        self._was_held = False

    def command(self, joystick: JoystickInput) -> WheelCommand | None:
        held = joystick.deadman and joystick.connected
        if held:
            self._was_held = True
            right, left = self.mapping.wheel_speeds(joystick)
            return WheelCommand(right, left, "human")
        if self._was_held:
            self._was_held = False
            return WheelCommand(0, 0, "human")
        return None
