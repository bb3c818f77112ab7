"""The Scout controller firmware, emulated: host bytes in, reply bytes out, physics stepped.

Owns: the "robot" end of the wire (§13.2, §14 of the protocol reference): finding the host's
frames in any chunking, answering each valid frame exactly once with the reply its type calls
for, the per-wheel motion state machine (VM, PR, ST, LP, MV, AC, SP ramps), the CONF_TM motion
watchdog, the e-stop interlock, odometry overwrites (DP, DA, ZR), the sonar schedule (CONF_SN),
delayed replies (WS, slow ZR) and the controller clock. Must never: open a port, sleep, start
a thread, or read time other than from the clock object it was given; framing and codecs are
``firmware_proto``'s, physics and sensors are the ``SimRobot``'s.

Calling it (sans-IO):

* ``receive(data) -> bytes``: feed host bytes in any chunking. Returns every reply byte that
  is due, in wire order: first any delayed reply that came due before these bytes arrived,
  then exactly one reply per valid frame the bytes completed. Garbage and frames failing their
  checksum, length or end byte get no reply at all (the finder resynchronises; counters rise).
* ``poll() -> bytes``: advance to the clock's present and return delayed replies that came due
  (WS when its wheels stopped or its timeout passed; ZR when zeroing finished; frames that a
  false start had held back, released once ``frame_gap_timeout_s`` of silence abandons it).
* ``advance_to(now_s)``: step physics at the fixed ``physics_step_s`` up to ``now_s``; delayed
  replies that come due are queued for the next ``poll()``/``receive()``.
* ``awaiting_reply``: a reply may still come without more host bytes (a transport on virtual
  time then lets time pass in physics steps rather than jumping to its read deadline).

Decisions where the sources are silent (each one a ``ControllerConfig`` setting or documented
here):

* Wheel speeds are clamped to ``max_wheel_speed`` (0.1 in/s); AC and SP values of 0 leave that
  wheel's setting unchanged, since a zero acceleration would leave a wheel unable to stop and a
  zero PR speed unable to finish.
* ST, watchdog expiry and a finished PR decelerate at the wheel's AC acceleration and then hold
  (speed target 0). LP removes the drive: the wheel runs down at the same acceleration, and its
  "moving" bit clears at once, because the motor is no longer driving it.
* Motor status bits 0/1 mean "this wheel's motor is driving it at a non-zero speed".
* PR distance is measured with the wheel speeds the body reports (wheel encoders), so a wheel
  blocked by a wall does not finish its move; WS then ends at its timeout.
* WS with timeout 0 answers at once. A frame arriving while WS is still waiting ends the wait:
  the WS reply goes out first, then the new frame's reply (one reply per frame, in order).
* Odometry beyond the s16 range (about +-83 m) is reported saturated at +-32767 and counted in
  ``counters.odometry_saturations``; the body keeps the true figure.
* SPECIAL (user packets): this Scout has no user devices; by default it answers with an empty
  user reply that echoes the request's serial number and user type (``04 00 sn ty``); a user
  packet whose header does not match its length gets a NAK. ``special_reply="nak"`` answers
  every SPECIAL with a NAK instead.
* CONF_SN with rate 0 turns the ring off, as an order beginning with 255 does.
* CONF_SER is acknowledged with a state reply and otherwise ignored; the line speed of an
  emulated link is the transport's business.
* E-stop pressed: every wheel stops at once (the hardware cuts the motors), motion commands are
  answered but not obeyed, and after release the wheels stay stopped until a new motion command.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from enum import Enum
from typing import Any

from firmware_proto import units
from firmware_proto.errors import DecodeError, FrameError
from firmware_proto.framing import DEFAULT_MAX_LENGTH, Frame, FrameFinder, encode_frame
from firmware_proto.messages import (
    COMMANDS,
    NAK,
    AccelerationReply,
    BumperReply,
    ConfigurationReply,
    MessageType,
    MVMode,
    SonarReply,
    StateReply,
    VelocityReply,
)
from firmware_proto.state import BatteryLevel, MotorStatus, ScoutState
from sim_backend.clock import Clock
from sim_backend.robot import DEFAULT_SONAR_NOISE_IN, SimRobot
from sim_backend.world import World

NAK_FRAME = NAK().to_bytes()
_U32_WRAP = 1 << 32
_S16_MAX = units.S16_MAX
#: A PR move is done when less than this much of it is left (0.1 in; 0.005 in).
_PR_DONE_TENTH_IN = 0.05


@dataclass(frozen=True)
class ControllerConfig:
    """Every firmware behaviour where a real Scout could differ (§14), as settings.

    Speeds in 0.1 in/s, accelerations in 0.1 in/s^2, times in seconds, voltages in volts.
    """

    max_wheel_speed: int = units.DEFAULT_MAX_WHEEL_SPEED
    default_acceleration: int = units.DEFAULT_ACCELERATION
    #: PR speed until SP sets another.
    default_pr_speed: int = 200
    #: Fixed physics step; 100 Hz or finer.
    physics_step_s: float = 0.005
    #: CONF_TM value at power-on in seconds; 0 = watchdog off (§14).
    power_on_watchdog_s: int = 0
    #: How long ZR takes before it replies; §14 wants the reply within 1 s.
    zeroing_time_s: float = 0.0
    #: "empty" answers SPECIAL with an empty user reply, "nak" with a NAK.
    special_reply: str = "empty"
    #: Battery level bits from the motor voltage: >= high -> HIGH, >= medium -> MEDIUM, else LOW.
    battery_high_v: float = 12.2
    battery_medium_v: float = 11.4
    #: Largest LENGTH accepted from the host; longer candidates are treated as garbage.
    max_frame_length: int = DEFAULT_MAX_LENGTH
    #: A partial frame followed by this much silence is abandoned and the bytes after its start
    #: are rescanned, so a false header claiming a long LENGTH cannot hold back the frames
    #: behind it. A frame's own bytes follow each other within microseconds at any Scout baud.
    frame_gap_timeout_s: float = 0.1

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> ValueError:
            return ValueError(f"ControllerConfig.{name} = {getattr(self, name)!r}: expected {expected}")

        if not 0 < self.max_wheel_speed <= _S16_MAX:
            raise bad("max_wheel_speed", f"1..{_S16_MAX} (0.1 in/s)")
        if not 0 < self.default_acceleration <= 0xFFFF:
            raise bad("default_acceleration", "1..65535 (0.1 in/s^2)")
        if not 0 < self.default_pr_speed <= 0xFFFF:
            raise bad("default_pr_speed", "1..65535 (0.1 in/s)")
        if not 0 < self.physics_step_s <= 0.01:
            raise bad("physics_step_s", "a step of at most 0.01 s (100 Hz or finer)")
        if not 0 <= self.power_on_watchdog_s <= 255:
            raise bad("power_on_watchdog_s", "0..255 s (0 = off)")
        if not 0 <= self.zeroing_time_s < 1.0:
            raise bad("zeroing_time_s", "0 <= t < 1 s (the Nomadic client waits 1 s for ZR)")
        if self.special_reply not in ("empty", "nak"):
            raise bad("special_reply", "'empty' or 'nak'")
        if not self.battery_medium_v < self.battery_high_v:
            raise bad("battery_medium_v", f"a voltage below battery_high_v ({self.battery_high_v})")
        if not 2 <= self.max_frame_length <= 0xFFFF:
            raise bad("max_frame_length", "2..65535")
        if not 0 < self.frame_gap_timeout_s <= 1.0:
            raise bad("frame_gap_timeout_s", "0 < t <= 1 s (the Nomadic client gives up on a reply after 1 s)")

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> ControllerConfig:
        """Build from plain settings; an unknown key is refused by name."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown controller setting(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        return cls(**values)


@dataclass
class ControllerCounters:
    frames: int = 0
    bad_frames: int = 0
    replies: int = 0
    naks: int = 0
    decode_errors: int = 0
    unsupported: int = 0
    watchdog_expiries: int = 0
    estop_refusals: int = 0
    ws_interrupted: int = 0
    odometry_saturations: int = 0
    abandoned_partials: int = 0
    physics_steps: int = 0


class WheelMode(Enum):
    VELOCITY = "velocity"  # run at target (ST and VM both end up here)
    POSITION = "position"  # PR: travel the remaining distance at the SP speed
    LIMP = "limp"  # drive off


@dataclass
class WheelDrive:
    """One wheel's motion state, in firmware units (0.1 in, 0.1 in/s, 0.1 in/s^2)."""

    acceleration: float
    pr_speed: float
    mode: WheelMode = WheelMode.VELOCITY
    target_speed: float = 0.0
    remaining_tenth_in: float = 0.0
    speed: float = 0.0  # the ramped speed sent to the motor this step

    @property
    def stopped(self) -> bool:
        return self.speed == 0.0 and (
            self.mode is WheelMode.LIMP or (self.mode is WheelMode.VELOCITY and self.target_speed == 0.0)
        )

    @property
    def driving(self) -> bool:
        return self.mode is not WheelMode.LIMP and self.speed != 0.0

    def run_at(self, speed: float) -> None:
        self.mode = WheelMode.VELOCITY
        self.target_speed = speed

    def move_by(self, distance_tenth_in: float) -> None:
        self.mode = WheelMode.POSITION
        self.remaining_tenth_in = float(distance_tenth_in)

    def stop(self) -> None:
        self.run_at(0.0)

    def limp(self) -> None:
        self.mode = WheelMode.LIMP
        self.target_speed = 0.0

    def halt_now(self) -> None:
        """Motors cut: speed 0 this instant, nothing left to do."""
        self.stop()
        self.speed = 0.0

    def plan(self, dt_s: float, max_speed: float) -> float:
        """Ramp ``speed`` toward what the mode wants for the next ``dt_s``; returns it."""
        if self.mode is WheelMode.POSITION:
            left = self.remaining_tenth_in
            # The fastest speed from which the wheel can still stop within what is left.
            braking = math.sqrt(2.0 * self.acceleration * abs(left))
            wanted = math.copysign(min(self.pr_speed, braking, max_speed), left)
        else:
            wanted = self.target_speed
        step = self.acceleration * dt_s
        self.speed = min(wanted, self.speed + step) if wanted > self.speed else max(wanted, self.speed - step)
        if self.mode is WheelMode.POSITION and abs(self.speed) * dt_s > abs(self.remaining_tenth_in):
            self.speed = self.remaining_tenth_in / dt_s  # land on the goal, never past it
        return self.speed

    def travelled(self, distance_tenth_in: float) -> None:
        """Account for what the wheel really turned; finishes a PR move."""
        if self.mode is not WheelMode.POSITION:
            return
        before = self.remaining_tenth_in
        self.remaining_tenth_in -= distance_tenth_in
        if abs(self.remaining_tenth_in) < _PR_DONE_TENTH_IN or (before > 0) != (self.remaining_tenth_in > 0):
            self.remaining_tenth_in = 0.0
            self.halt_now()


@dataclass
class _PendingReply:
    """A reply held back until ``done()`` holds or ``deadline_s`` passes."""

    frame_type: int
    deadline_s: float
    done: Callable[[], bool]
    on_due: Callable[[], None] = lambda: None


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


class ScoutController:
    """The emulated Scout controller board in front of a simulated body.

    ``robot`` is the body (``sim_backend.robot.SimRobot`` or anything with its read-outs);
    ``clock`` the only time source. Not thread-safe: one caller at a time (transports that
    serve it from a thread hold a lock around every call).
    """

    def __init__(self, robot: Any, clock: Clock, *, config: ControllerConfig | None = None) -> None:
        self.robot = robot
        self.clock = clock
        self.config = config or ControllerConfig()
        self.counters = ControllerCounters()
        self._finder = FrameFinder(self.config.max_frame_length)
        self._last_rx_s = clock.now()
        self._power_on_s = clock.now()
        self._sim_time_s = self._power_on_s
        self._right = WheelDrive(self.config.default_acceleration, self.config.default_pr_speed)
        self._left = WheelDrive(self.config.default_acceleration, self.config.default_pr_speed)
        self._watchdog_s = self.config.power_on_watchdog_s
        self._watchdog_deadline_s: float | None = None
        self._arm_watchdog(self._power_on_s)
        self._pending: _PendingReply | None = None
        self._outbox = bytearray()
        self._last_wheel_speeds = (0.0, 0.0)  # measured, 0.1 in/s
        self.robot.configure_sonar(0, (), now_ms=0)
        self._handlers: dict[int, Callable[[Any, float], bytes | None]] = {
            MessageType.AC: self._on_ac,
            MessageType.SP: self._on_sp,
            MessageType.PR: self._on_pr,
            MessageType.VM: self._on_vm,
            MessageType.MV: self._on_mv,
            MessageType.GS: self._on_state_only,
            MessageType.ST: self._on_st,
            MessageType.LP: self._on_lp,
            MessageType.DP: self._on_dp,
            MessageType.DA: self._on_da,
            MessageType.ZR: self._on_zr,
            MessageType.WS: self._on_ws,
            MessageType.CONF_SN: self._on_conf_sn,
            MessageType.CONF_TM: self._on_conf_tm,
            MessageType.CONF_SER: self._on_state_only,
            MessageType.GET_SN: self._on_get_sn,
            MessageType.GET_RC: self._on_get_rc,
            MessageType.GET_RV: self._on_get_rv,
            MessageType.GET_RA: self._on_get_ra,
            MessageType.GET_BP: self._on_get_bp,
            MessageType.SPECIAL: self._on_special,
        }

    # ------------------------------------------------------------------ the sans-IO surface

    def receive(self, data: bytes) -> bytes:
        """Feed host bytes; return the reply bytes now due (see the module docstring)."""
        now_s = self.clock.now()
        self.advance_to(now_s)
        if data:
            self._last_rx_s = now_s
            self._handle_found(self._finder.feed(data), now_s)
        return self._take_outbox()

    def poll(self) -> bytes:
        """Advance to the clock's present; return delayed replies that came due."""
        self.advance_to(self.clock.now())
        return self._take_outbox()

    def advance_to(self, now_s: float) -> None:
        """Step physics in fixed steps up to ``now_s``; an earlier time is a no-op."""
        dt = self.config.physics_step_s
        # A hair of tolerance so that a clock advanced by exactly k steps runs k steps.
        while self._sim_time_s + dt <= now_s + 1e-9:
            self._physics_step(dt)
        if self._finder.pending and now_s - self._last_rx_s >= self.config.frame_gap_timeout_s - 1e-9:
            self.counters.abandoned_partials += 1
            self._handle_found(self._finder.flush(), now_s)

    @property
    def awaiting_reply(self) -> bool:
        """A reply may still come without more host bytes: a delayed one (WS, slow ZR) is
        waiting for its condition, or a partial frame is waiting out the frame gap."""
        return self._pending is not None or bool(self._finder.pending)

    # ------------------------------------------------------------------ hooks for tests/tools

    @property
    def true_pose(self):
        """The body's ground-truth pose (metres, radians), which the wire never reveals."""
        return self.robot.true_pose

    @property
    def controller_time_ms(self) -> int:
        return self._time_ms(self.clock.now())

    @property
    def watchdog_s(self) -> int:
        return self._watchdog_s

    @property
    def wheel_drives(self) -> tuple[WheelDrive, WheelDrive]:
        """(right, left) motion state, read-only by convention."""
        return self._right, self._left

    @property
    def finder_counters(self):
        return self._finder.counters

    def reset_link(self) -> None:
        """Forget a partial frame (the cable was pulled mid-frame); motion is unaffected."""
        self._finder.reset()

    # ------------------------------------------------------------------ frames

    def _handle_found(self, found: list, now_s: float) -> None:
        for item in found:
            if isinstance(item, FrameError):
                self.counters.bad_frames += 1
            else:
                self._on_frame(item, now_s)

    def _on_frame(self, frame: Frame, now_s: float) -> None:
        self.counters.frames += 1
        self._arm_watchdog(now_s)
        if self._pending is not None:
            self.counters.ws_interrupted += 1
            self._release_pending(self._pending, now_s)
        reply = self._answer(frame, now_s)
        if reply is not None:
            self._emit(reply)

    def _answer(self, frame: Frame, now_s: float) -> bytes | None:
        handler = self._handlers.get(frame.type)
        if handler is None:  # unknown types, and those a Scout does not support (§14)
            self.counters.unsupported += 1
            return self._nak()
        try:
            message = COMMANDS[frame.type].decode_payload(frame.payload)
        except DecodeError:
            self.counters.decode_errors += 1
            return self._nak()
        return handler(message, now_s)

    def _emit(self, reply: bytes) -> None:
        self.counters.replies += 1
        self._outbox += reply

    def _take_outbox(self) -> bytes:
        out = bytes(self._outbox)
        self._outbox.clear()
        return out

    def _nak(self) -> bytes:
        self.counters.naks += 1
        return NAK_FRAME

    def _state_reply(self, frame_type: int, now_s: float) -> bytes:
        return StateReply(frame_type, self.state(now_s)).to_bytes()

    # ------------------------------------------------------------------ command handlers

    def _motion_allowed(self) -> bool:
        if self.robot.estop_pressed:
            self.counters.estop_refusals += 1
            return False
        return True

    def _on_state_only(self, message, now_s: float) -> bytes:
        return self._state_reply(message.TYPE, now_s)

    def _on_ac(self, message, now_s: float) -> bytes:
        self._set_acceleration(self._right, message.right_wheel)
        self._set_acceleration(self._left, message.left_wheel)
        return self._state_reply(message.TYPE, now_s)

    def _on_sp(self, message, now_s: float) -> bytes:
        self._set_pr_speed(self._right, message.right_wheel)
        self._set_pr_speed(self._left, message.left_wheel)
        return self._state_reply(message.TYPE, now_s)

    def _on_vm(self, message, now_s: float) -> bytes:
        if self._motion_allowed():
            self._right.run_at(self._limit_speed(message.right_wheel))
            self._left.run_at(self._limit_speed(message.left_wheel))
        return self._state_reply(message.TYPE, now_s)

    def _on_pr(self, message, now_s: float) -> bytes:
        if self._motion_allowed():
            self._right.move_by(message.right_wheel)
            self._left.move_by(message.left_wheel)
        return self._state_reply(message.TYPE, now_s)

    def _on_st(self, message, now_s: float) -> bytes:
        self._right.stop()
        self._left.stop()
        return self._state_reply(message.TYPE, now_s)

    def _on_lp(self, message, now_s: float) -> bytes:
        self._right.limp()
        self._left.limp()
        return self._state_reply(message.TYPE, now_s)

    _MV_MODES = frozenset({MVMode.IGNORE, MVMode.VM, MVMode.PR, MVMode.LP, MVMode.AC, MVMode.SP})

    def _on_mv(self, message, now_s: float) -> bytes:
        axes = (
            (self._right, message.right_mode, message.right_value),
            (self._left, message.left_mode, message.left_value),
        )
        # Validate every axis before touching any, so a NAKed MV changes nothing.
        if any(mode not in self._MV_MODES for mode in (message.right_mode, message.left_mode, message.unused_mode)):
            self.counters.unsupported += 1
            return self._nak()
        moves = any(mode in (MVMode.VM, MVMode.PR) for _, mode, _ in axes)
        allowed = not moves or self._motion_allowed()
        for wheel, mode, value in axes:
            if mode == MVMode.VM and allowed:
                wheel.run_at(self._limit_speed(value))
            elif mode == MVMode.PR and allowed:
                wheel.move_by(value)
            elif mode == MVMode.LP:
                wheel.limp()
            elif mode == MVMode.AC:
                self._set_acceleration(wheel, abs(value))
            elif mode == MVMode.SP:
                self._set_pr_speed(wheel, abs(value))
        return self._state_reply(message.TYPE, now_s)

    def _on_dp(self, message, now_s: float) -> bytes:
        self.robot.odometry.set_position(
            units.tenth_inches_to_m(message.x_tenth_in), units.tenth_inches_to_m(message.y_tenth_in)
        )
        return self._state_reply(message.TYPE, now_s)

    def _on_da(self, message, now_s: float) -> bytes:
        self.robot.odometry.set_heading(units.tenth_degrees_to_rad(message.heading_tenth_deg))
        return self._state_reply(message.TYPE, now_s)

    def _zero_odometry(self) -> None:
        self.robot.odometry.zero()

    def _on_zr(self, message, now_s: float) -> bytes | None:
        if self.config.zeroing_time_s <= 0:
            self._zero_odometry()
            return self._state_reply(message.TYPE, now_s)
        self._pending = _PendingReply(
            message.TYPE, now_s + self.config.zeroing_time_s, done=lambda: False, on_due=self._zero_odometry
        )
        return None

    def _on_ws(self, message, now_s: float) -> bytes | None:
        wheels = [w for w, chosen in ((self._right, message.right_wheel), (self._left, message.left_wheel)) if chosen]

        def all_stopped() -> bool:
            return all(w.stopped for w in wheels)

        if message.timeout_s == 0 or all_stopped():
            return self._state_reply(message.TYPE, now_s)
        self._pending = _PendingReply(message.TYPE, now_s + message.timeout_s, done=all_stopped)
        return None

    def _on_conf_sn(self, message, now_s: float) -> bytes:
        order = message.firing_order if message.rate_4ms > 0 else ()
        self.robot.configure_sonar(message.rate_4ms if order else 0, order, now_ms=self._elapsed_ms(now_s))
        return self._state_reply(message.TYPE, now_s)

    def _on_conf_tm(self, message, now_s: float) -> bytes:
        self._watchdog_s = message.timeout_s
        self._arm_watchdog(now_s)
        return self._state_reply(message.TYPE, now_s)

    def _on_get_sn(self, message, now_s: float) -> bytes:
        return SonarReply(self._sonar_ranges_in(), self._time_ms(now_s)).to_bytes()

    def _on_get_rc(self, message, now_s: float) -> bytes:
        x, y, heading = self._odometry_wire()
        return ConfigurationReply(x, y, heading, 0).to_bytes()

    def _on_get_rv(self, message, now_s: float) -> bytes:
        right, left = self._wheel_speeds_wire()
        return VelocityReply(right, left, 0).to_bytes()

    def _on_get_ra(self, message, now_s: float) -> bytes:
        return AccelerationReply(
            int(min(self._right.acceleration, _S16_MAX)), int(min(self._left.acceleration, _S16_MAX)), 0
        ).to_bytes()

    def _on_get_bp(self, message, now_s: float) -> bytes:
        return BumperReply(self.robot.bumper_bits, self._time_ms(now_s)).to_bytes()

    def _on_special(self, message, now_s: float) -> bytes:
        packet = message.user_packet
        if self.config.special_reply == "nak" or len(packet) < 4 or (packet[0] | packet[1] << 8) != len(packet):
            return self._nak()
        return encode_frame(MessageType.SPECIAL, bytes((4, 0, packet[2], packet[3])))

    # ------------------------------------------------------------------ settings helpers

    def _limit_speed(self, speed: int) -> float:
        return _clamp(float(speed), self.config.max_wheel_speed)

    @staticmethod
    def _set_acceleration(wheel: WheelDrive, value: int) -> None:
        if value > 0:
            wheel.acceleration = float(value)

    def _set_pr_speed(self, wheel: WheelDrive, value: int) -> None:
        if value > 0:
            wheel.pr_speed = float(min(value, self.config.max_wheel_speed))

    # ------------------------------------------------------------------ time, watchdog, physics

    def _elapsed_ms(self, at_s: float) -> int:
        """Milliseconds since power-on, unwrapped (the sonar schedule needs a monotonic count)."""
        return int(math.floor((at_s - self._power_on_s) * 1000.0 + 1e-6))

    def _time_ms(self, at_s: float) -> int:
        """The controller time field: milliseconds since power-on, u32, wrapping."""
        return self._elapsed_ms(at_s) % _U32_WRAP

    def _arm_watchdog(self, now_s: float) -> None:
        self._watchdog_deadline_s = now_s + self._watchdog_s if self._watchdog_s > 0 else None

    def _physics_step(self, dt: float) -> None:
        t_end = self._sim_time_s + dt
        if self._watchdog_deadline_s is not None and t_end >= self._watchdog_deadline_s:
            self._watchdog_deadline_s = None
            self.counters.watchdog_expiries += 1
            self._right.stop()
            self._left.stop()
        if self.robot.estop_pressed:
            self._right.halt_now()
            self._left.halt_now()
        max_speed = self.config.max_wheel_speed
        right_cmd = self._right.plan(dt, max_speed)
        left_cmd = self._left.plan(dt, max_speed)
        self.robot.step(dt, units.tenth_inches_to_m(right_cmd), units.tenth_inches_to_m(left_cmd))
        right_m_s, left_m_s = self.robot.wheel_speeds_m_s
        self._right.travelled(units.m_to_tenth_inches(right_m_s) * dt)
        self._left.travelled(units.m_to_tenth_inches(left_m_s) * dt)
        self._sim_time_s = t_end
        self.robot.advance_sonar(self._elapsed_ms(t_end))
        self.counters.physics_steps += 1
        pending = self._pending
        if pending is not None and (pending.done() or t_end >= pending.deadline_s - 1e-9):
            self._release_pending(pending, t_end)

    def _release_pending(self, pending: _PendingReply, at_s: float) -> None:
        self._pending = None
        pending.on_due()
        self._emit(self._state_reply(pending.frame_type, at_s))

    # ------------------------------------------------------------------ the state package

    def _sonar_ranges_in(self) -> tuple[int, ...]:
        return tuple(max(0, min(255, int(r))) for r in self.robot.sonar_ranges_in)

    def _saturate(self, value_tenth: float) -> int:
        rounded = int(round(value_tenth))
        if abs(rounded) > _S16_MAX:
            self.counters.odometry_saturations += 1
            return _S16_MAX if rounded > 0 else -_S16_MAX
        return rounded

    def _odometry_wire(self) -> tuple[int, int, int]:
        x_m, y_m, heading_rad = self.robot.odometry_pose
        return (
            self._saturate(units.m_to_tenth_inches(x_m)),
            self._saturate(units.m_to_tenth_inches(y_m)),
            units.heading_to_wire(heading_rad),
        )

    def _wheel_speeds_wire(self) -> tuple[int, int]:
        right_m_s, left_m_s = self.robot.wheel_speeds_m_s
        return (self._saturate(units.m_to_tenth_inches(right_m_s)), self._saturate(units.m_to_tenth_inches(left_m_s)))

    def _battery_level(self, motor_v: float) -> BatteryLevel:
        if motor_v >= self.config.battery_high_v:
            return BatteryLevel.HIGH
        if motor_v >= self.config.battery_medium_v:
            return BatteryLevel.MEDIUM
        return BatteryLevel.LOW

    def state(self, at_s: float | None = None) -> ScoutState:
        """The state package the controller would send at ``at_s`` (default: now)."""
        at_s = self.clock.now() if at_s is None else at_s
        robot = self.robot
        x, y, heading = self._odometry_wire()
        right, left = self._wheel_speeds_wire()
        cpu_v, motor_v = robot.cpu_voltage_v, robot.motor_voltage_v
        status = MotorStatus.build(
            left_moving=self._left.driving,
            right_moving=self._right.driving,
            battery=self._battery_level(motor_v),
            plugged_in=robot.plugged_in,
            charging=robot.charging,
            emergency_stop=robot.estop_pressed,
        )
        return ScoutState(
            sonar_ranges_in=self._sonar_ranges_in(),
            bumper=robot.bumper_bits,
            x_tenth_in=x,
            y_tenth_in=y,
            heading_tenth_deg=heading,
            right_wheel_speed=right,
            left_wheel_speed=left,
            motor_status=status.raw,
            controller_time_ms=self._time_ms(at_s),
            cpu_voltage_raw=units.voltage_to_raw(cpu_v, units.RANGE_CPU_VOLTAGE),
            motor_voltage_raw=units.voltage_to_raw(motor_v, units.RANGE_MOTOR_VOLTAGE),
        )


def build_controller(
    world: str | World,
    *,
    clock: Clock,
    seed: int = 0,
    sonar_noise_in: float = DEFAULT_SONAR_NOISE_IN,
    slip: float = 0.0,
    config: ControllerConfig | None = None,
) -> ScoutController:
    """A powered-on controller in front of a fresh ``SimRobot`` at the world's start pose.

    ``world`` is a ``World`` or a shipped world name or map path. Raises ``ValueError`` for an
    unknown world, a bad map file or a bad setting.
    """
    if not isinstance(world, World):
        world = World.load(world)
    robot = SimRobot(world, seed=seed, sonar_noise_in=sonar_noise_in, slip_sigma=slip)
    return ScoutController(robot, clock, config=config)
