"""The wheel drive of a retrofitted Scout: two ODrive-style CANSimple controllers on one bus.

Owns: the start-up sequence (clear errors, velocity control with passthrough input, zero
set-point, closed loop), the gate that refuses to drive until both axes report closed loop in
their heartbeats, turning wheel speeds in 0.1 in/s into motor turns/s (wheel radius, gear
ratio, mounting direction), wheel odometry integrated from the encoder estimates, fault
detection (a heartbeat missing longer than ``heartbeat_timeout_s``, an axis error, an axis that
leaves closed loop, a bus error or bus-off) latched until ``reconnect()``, and stop / shut-down
(zero velocity, then idle). Must never: decide what the robot should do (no host-side command
timeout, no clamping: that is the runtime's safety layer), parse frames itself
(``odrive_proto.cansimple`` does), import ``sim_backend`` or ``scoutd``, or read the wall clock.

The drive is pull-driven: every public call first drains the frames waiting on the bus, so
heartbeats and estimates are seen at the caller's rate (the control loop's 10 Hz is plenty;
the bus queue holds what arrives between calls). A fault is reported the way a lost serial
link is: ``DriveFaultError`` (a ``LinkError``) on the next call, the reason kept in ``fault``.
Latching a fault also sends zero velocity, then idle, to both axes (best effort: a dead bus
carries nothing), so every stop the drive decides itself ends the way ``stop()`` does.

If the host dies, nothing here runs, and the serial controller's CONF_TM watchdog does not
reach these motors. The controllers' own axis watchdog must therefore be configured on them
(ODrive: ``axis.config.watchdog_timeout`` and ``axis.config.enable_watchdog``, set once over
USB and saved; the CANSimple subset used here cannot set it). With it, an axis that hears no
Set_Input_Vel for that long sets WATCHDOG_TIMER_EXPIRED and goes idle; the drive then reports
the axis error as a latched fault. Choose it well above the command period (1 s at the
runtime's 10 Hz, as the emulated controllers default to), and remember that a drive armed but
not commanded for that long trips it.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Protocol

from drivers.base import WheelOdometry
from firmware_proto import codecs, units
from firmware_proto.errors import EncodeError, LinkError, RejectedError
from odrive_proto import cansimple as cs
from odrive_proto.cansimple import AxisError, AxisState, ControlMode, InputMode

if TYPE_CHECKING:  # python-can is imported when a bus is opened, not with the module
    import can

#: SocketCAN error class "bus off" in an error frame's identifier (linux/can/error.h).
CAN_ERR_BUSOFF = 0x040
#: Frames handled per call at most, so a babbling bus cannot hold the control loop here.
_MAX_FRAMES_PER_SERVICE = 2000

#: tap(direction "tx"/"rx", arbitration_id, data, t_monotonic) sees every frame before decoding.
CanTap = Callable[[str, int, bytes, float], None]


class DriveNotReadyError(RejectedError):
    """The drive is not armed: an axis has not yet reported closed loop (or was stopped)."""


class DriveFaultError(LinkError):
    """A latched drive fault (lost heartbeat, axis error, bus error); ``reconnect()`` to retry."""


@dataclass(frozen=True)
class CanBusConfig:
    """How to open the bus: python-can's ``interface`` and ``channel``, optional ``bitrate``."""

    interface: str
    channel: str
    bitrate: int | None = None

    def __post_init__(self) -> None:
        for name in ("interface", "channel"):
            value = getattr(self, name)
            if not (isinstance(value, str) and value):
                raise ValueError(
                    f"CanBusConfig.{name} = {value!r}: expected a non-empty name "
                    f"(e.g. interface='socketcan', channel='can0')"
                )
        if self.bitrate is not None and (
            isinstance(self.bitrate, bool) or not isinstance(self.bitrate, int) or self.bitrate <= 0
        ):
            raise ValueError(f"CanBusConfig.bitrate = {self.bitrate!r}: expected bits per second, e.g. 500000")

    @classmethod
    def from_dict(cls, values: Mapping[str, object]) -> CanBusConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown CAN bus setting(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        return cls(**values)  # type: ignore[arg-type]  # unchecked values: __post_init__ validates each

    def open(self) -> can.BusABC:
        import can

        try:
            if self.bitrate is None:
                return can.Bus(interface=self.interface, channel=self.channel)
            return can.Bus(interface=self.interface, channel=self.channel, bitrate=self.bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise LinkError(
                f"cannot open CAN bus {self.interface}:{self.channel}: {exc}; check the "
                f"interface is up (ip link set {self.channel} up type can bitrate ...)"
            ) from exc


@dataclass
class DriveCounters:
    frames_in: int = 0
    frames_out: int = 0
    bad_frames: int = 0
    foreign_frames: int = 0
    non_finite_estimates: int = 0
    bus_errors: int = 0
    tap_errors: int = 0
    starts: int = 0


class DriveClock(Protocol):
    """The time a drive judges heartbeats and waits by: monotonic seconds."""

    def now(self) -> float: ...

    def sleep(self, dt_s: float) -> None: ...


class _MonotonicClock:
    def now(self) -> float:
        return time.monotonic()

    def sleep(self, dt_s: float) -> None:
        if dt_s > 0:
            time.sleep(dt_s)


class _Wheel:
    """What the host knows of one wheel's controller."""

    def __init__(self, side: str, node_id: int, metres_per_turn: float) -> None:
        self.side = side
        self.node_id = node_id
        self.metres_per_turn = metres_per_turn
        self.forget()

    def forget(self) -> None:
        self.heartbeat: cs.Heartbeat | None = None
        self.heard_s: float | None = None
        self.last_pos_turns: float | None = None
        self.pending_m = 0.0
        self.fresh = False
        self.speed_m_s = 0.0

    @property
    def name(self) -> str:
        return f"the {self.side} wheel controller (node {self.node_id})"

    @property
    def closed_loop(self) -> bool:
        hb = self.heartbeat
        return hb is not None and hb.axis_error == 0 and hb.axis_state == AxisState.CLOSED_LOOP_CONTROL

    def describe(self) -> str:
        hb = self.heartbeat
        if hb is None:
            return f"{self.name} has sent no heartbeat yet"
        state = AxisState(hb.axis_state).name if hb.axis_state in AxisState._value2member_map_ else str(hb.axis_state)
        error = f", {describe_axis_error(hb.axis_error)}" if hb.axis_error else ""
        return f"{self.name} reports state {state}{error}"


def describe_axis_error(bits: int) -> str:
    """``axis error 0x840 (MOTOR_FAILED, WATCHDOG_TIMER_EXPIRED)``: the bits and their names."""
    names = [flag.name for flag in AxisError if flag.name and bits & flag]
    unknown = bits & ~sum(int(flag) for flag in AxisError)
    if unknown:
        names.append(f"unknown 0x{unknown:X}")
    return f"axis error 0x{bits:X} ({', '.join(names)})"


def _whole(value: object, name: str) -> int:
    if isinstance(value, float) and not math.isfinite(value):
        raise EncodeError(f"{name} must be finite, got {value!r}; nothing was sent")
    whole = codecs.whole_number(value)
    if whole is None:
        raise EncodeError(
            f"{name} must be a whole number of 0.1 in/s, got {value!r}; round it first (nothing was sent)"
        )
    if abs(whole) > units.S16_MAX:
        raise EncodeError(
            f"{name} = {whole} is beyond ±{units.S16_MAX} 0.1 in/s, the range the serial "
            f"Scout accepts; nothing was sent"
        )
    return whole


def _positive(value: object, name: str, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} = {value!r}: expected {what}")
    return float(value)


class OdriveCanDrive:
    """Two CANSimple wheel controllers, driven like the Scout's own wheels (0.1 in/s).

    ``bus_or_config`` is an open python-can bus (the caller keeps owning it) or a
    ``CanBusConfig`` / mapping of its fields (the drive opens the bus and closes it). With
    ``start`` the start-up sequence is sent at once; ``clock`` (``now()``, ``sleep()``)
    defaults to monotonic time. Every argument is checked before the bus is touched
    (``ValueError`` names it). Calls may raise:

    * ``EncodeError`` (a ``ValueError``) before anything is sent, for a speed that cannot go
      on the wire;
    * ``DriveNotReadyError`` (a ``RejectedError``) while an axis is not in closed loop;
    * ``DriveFaultError`` (a ``LinkError``) once a fault is latched, until ``reconnect()``.
    """

    def __init__(
        self,
        bus_or_config: can.BusABC | CanBusConfig | Mapping[str, object],
        right_node: int,
        left_node: int,
        wheel_radius_m: float,
        gear_ratio: float,
        right_direction: int = +1,
        left_direction: int = -1,
        heartbeat_timeout_s: float = 0.3,
        *,
        wheel_separation_m: float = units.WHEEL_SEPARATION_M,
        clock: DriveClock | None = None,
        start: bool = True,
    ) -> None:
        for name, node in (("right_node", right_node), ("left_node", left_node)):
            if isinstance(node, bool) or not isinstance(node, int) or not 0 <= node <= cs.MAX_NODE_ID:
                raise ValueError(f"{name} = {node!r}: expected a CANSimple node id 0..{cs.MAX_NODE_ID}")
        if right_node == left_node:
            raise ValueError(f"right_node and left_node are both {right_node}; each wheel needs its own node")
        for name, direction in (("right_direction", right_direction), ("left_direction", left_direction)):
            if direction not in (1, -1):
                raise ValueError(f"{name} = {direction!r}: expected +1 or -1 (-1 for a mirrored motor)")
        radius = _positive(wheel_radius_m, "wheel_radius_m", "the wheel radius in metres, > 0")
        gear = _positive(gear_ratio, "gear_ratio", "motor turns per wheel turn, > 0")
        self.heartbeat_timeout_s = _positive(heartbeat_timeout_s, "heartbeat_timeout_s", "seconds, > 0")
        self.wheel_separation_m = _positive(wheel_separation_m, "wheel_separation_m", "metres, > 0")
        config = CanBusConfig.from_dict(bus_or_config) if isinstance(bus_or_config, Mapping) else bus_or_config
        self._config = config if isinstance(config, CanBusConfig) else None
        metres_per_wheel_turn = 2.0 * math.pi * radius / gear
        self.right = _Wheel("right", right_node, right_direction * metres_per_wheel_turn)
        self.left = _Wheel("left", left_node, left_direction * metres_per_wheel_turn)
        self._wheels = {right_node: self.right, left_node: self.left}
        self.clock = clock or _MonotonicClock()
        self.counters = DriveCounters()
        self._taps: list[CanTap] = []
        self._lock = threading.RLock()
        self._closed = False
        self._fault: str | None = None
        self._started_s: float | None = None
        self._armed = False
        self._pose = (0.0, 0.0, 0.0)
        self._samples = 0
        self._bus = config.open() if isinstance(config, CanBusConfig) else config
        if start:
            try:
                self.start()
            except BaseException:
                if self._config is not None:  # half a drive is none: release the bus it opened
                    self._shutdown_bus()
                raise

    # -- life-cycle -------------------------------------------------------------------------------
    def start(self) -> None:
        """Clear errors, select velocity control with passthrough input, zero the set-point and
        request closed loop on both axes. Returns at once; ``ready`` turns true when both
        heartbeats report closed loop. Raises ``DriveFaultError`` if the bus refuses a frame."""
        with self._lock:
            self._check_open()
            self._drain_stale()
            for wheel in (self.right, self.left):
                wheel.forget()
            self._armed = False
            self._started_s = self.clock.now()
            self.counters.starts += 1
            for wheel in (self.right, self.left):
                self._send(wheel.node_id, cs.ClearErrors())
                self._send(wheel.node_id, cs.SetControllerMode(ControlMode.VELOCITY, InputMode.PASSTHROUGH))
                self._send(wheel.node_id, cs.SetInputVel(0.0, 0.0))
                self._send(wheel.node_id, cs.SetAxisState(AxisState.CLOSED_LOOP_CONTROL))

    def wait_ready(self, timeout_s: float = 1.0, *, poll_s: float = 0.005) -> None:
        """Service the bus until both axes are in closed loop (real time, or a clock whose
        ``sleep`` lets the controllers run). Raises ``DriveNotReadyError`` after ``timeout_s``.

        Asks each axis not yet in closed loop for a heartbeat once (a remote frame), so arming
        takes one round trip rather than up to a heartbeat period."""
        deadline = self.clock.now() + timeout_s
        asked = False
        while True:
            with self._lock:
                self._service_or_raise()
                if self._armed:
                    return
                if not asked and self._started_s is not None:
                    asked = True
                    for wheel in (self.right, self.left):
                        if not wheel.closed_loop:
                            self._send(wheel.node_id, cs.RemoteRequest(cs.Heartbeat))
                if self.clock.now() >= deadline:
                    raise DriveNotReadyError(f"not in closed loop after {timeout_s:g} s: {self._not_ready_reason()}")
            self.clock.sleep(poll_s)

    def reconnect(self, policy: object | None = None) -> None:
        """Clear the latched fault and run the start-up again (a bus opened from a config is
        re-opened first). ``policy`` is accepted for the ``ScoutDriver`` shape and unused: the
        outcome shows on later calls (ready, or the fault again after the heartbeat timeout)."""
        with self._lock:
            if self._closed:
                raise LinkError("the CAN drive is closed; open a new one")
            if self._config is not None and self._fault is not None:
                self._shutdown_bus()
                self._bus = self._config.open()
            self._fault = None
            self.start()

    def stop(self) -> WheelOdometry:
        """Zero velocity, then idle, on both axes; the drive is disarmed until ``start()``.

        Sent even when a fault is latched (best effort toward stopping); raises
        ``DriveFaultError`` if the bus refuses the frames."""
        with self._lock:
            self._check_open()
            self._armed = False
            self._started_s = None
            for wheel in (self.right, self.left):
                self._send(wheel.node_id, cs.SetInputVel(0.0, 0.0))
            for wheel in (self.right, self.left):
                self._send(wheel.node_id, cs.SetAxisState(AxisState.IDLE))
            return self._odometry()

    def close(self) -> None:
        """Stop (zero velocity, idle) if the bus still works, then release a bus the drive
        opened. Idempotent."""
        with self._lock:
            if self._closed:
                return
            try:
                self.stop()
            except LinkError:
                pass  # the bus is already gone; nothing more can reach the wheels
            finally:
                self._closed = True
                if self._config is not None:
                    self._shutdown_bus()

    def __enter__(self) -> OdriveCanDrive:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    @property
    def is_connected(self) -> bool:
        """Open and without a latched fault (it may still be waiting for closed loop)."""
        return not self._closed and self._fault is None

    @property
    def fault(self) -> str | None:
        """Why the drive stopped, latched until ``reconnect()``; None while healthy."""
        return self._fault

    @property
    def stopped(self) -> bool:
        """No start-up is under way: before the first ``start()``, or after ``stop()`` (axes
        idle) until the next. A latched fault does not count: ``reconnect()`` clears that."""
        return self._started_s is None

    @property
    def ready(self) -> bool:
        """Both axes reported closed loop since the last start (reads the bus first)."""
        with self._lock:
            if self._closed or self._fault is not None:
                return False
            self._service()
            return self._armed and self._fault is None

    # -- driving ----------------------------------------------------------------------------------
    def drive_wheels(self, right_wheel_speed: int, left_wheel_speed: int) -> WheelOdometry:
        """Run the wheels at these speeds (0.1 in/s, whole numbers, as the serial VM) until
        replaced; returns the odometry as of the frames read before sending."""
        right = _whole(right_wheel_speed, "right_wheel_speed")
        left = _whole(left_wheel_speed, "left_wheel_speed")
        commands = [
            (wheel.node_id, cs.SetInputVel(self._turns_s(wheel, speed), 0.0))
            for wheel, speed in ((self.right, right), (self.left, left))
        ]
        for node_id, message in commands:  # an unencodable value fails here, before any is sent
            cs.encode(message, node_id)
        with self._lock:
            self._service_or_raise()
            if not self._armed:
                raise DriveNotReadyError(f"refusing to drive: {self._not_ready_reason()}")
            for node_id, message in commands:
                self._send(node_id, message)
            return self._odometry()

    @staticmethod
    def _turns_s(wheel: _Wheel, speed_tenth_in_s: int) -> float:
        return units.tenth_inches_to_m(speed_tenth_in_s) / wheel.metres_per_turn

    def odometry(self) -> WheelOdometry:
        """Pose (SI, from the last zeroing) and wheel speeds from the encoder estimates read so
        far (reads the bus first). Raises ``DriveFaultError`` once a fault is latched."""
        with self._lock:
            self._service_or_raise()
            return self._odometry()

    def zero_odometry(self) -> WheelOdometry:
        """The pose becomes (0, 0, 0); the encoders keep counting from where they are."""
        with self._lock:
            self._service_or_raise()
            self._pose = (0.0, 0.0, 0.0)
            return self._odometry()

    def _odometry(self) -> WheelOdometry:
        x, y, heading = self._pose
        return WheelOdometry(x, y, heading, self.right.speed_m_s, self.left.speed_m_s, self._samples)

    # -- observation ------------------------------------------------------------------------------
    def add_tap(self, tap: CanTap) -> None:
        """Call ``tap(direction, arbitration_id, data, t_monotonic)`` for every frame sent
        ("tx") and received ("rx"), before decoding. A tap that raises is counted, not fatal."""
        self._taps.append(tap)

    def remove_tap(self, tap: CanTap) -> None:
        self._taps.remove(tap)

    def _tap(self, direction: str, arbitration_id: int, data: bytes) -> None:
        for tap in self._taps:
            try:
                tap(direction, arbitration_id, data, self.clock.now())
            except Exception:
                self.counters.tap_errors += 1

    # -- the bus ----------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise LinkError("the CAN drive is closed; open a new one")

    def _latch(self, reason: str) -> None:
        first = self._fault is None
        if first:
            self._fault = reason
        self._armed = False
        if first:
            self._stop_axes_best_effort()

    def _stop_axes_best_effort(self) -> None:
        """Zero velocity, then idle, on both axes; a bus that refuses is already latched."""
        for message in (cs.SetInputVel(0.0, 0.0), cs.SetAxisState(AxisState.IDLE)):
            for wheel in (self.right, self.left):
                try:
                    self._send(wheel.node_id, message)
                except DriveFaultError:
                    return

    def _raise_fault(self) -> None:
        raise DriveFaultError(f"CAN drive fault: {self._fault}; call reconnect() once it is fixed")

    def _send(self, node_id: int, message: cs.Message | cs.RemoteRequest) -> None:
        import can

        frame_id, data, remote = cs.encode(message, node_id)
        try:
            self._bus.send(
                can.Message(
                    arbitration_id=frame_id,
                    data=data,
                    is_extended_id=False,
                    is_remote_frame=remote,
                    dlc=message.dlc if isinstance(message, cs.RemoteRequest) else len(data),
                )
            )
        except (can.CanError, OSError) as exc:
            self.counters.bus_errors += 1
            self._latch(f"the bus refused a frame: {exc}")
            raise DriveFaultError(f"CAN drive fault: {self._fault}; call reconnect() once it is fixed") from exc
        self.counters.frames_out += 1
        self._tap("tx", frame_id, data)

    def _recv_waiting(self) -> can.Message | None:
        import can

        try:
            return self._bus.recv(timeout=0.0)
        except (can.CanError, OSError) as exc:
            self.counters.bus_errors += 1
            self._latch(f"the bus failed while reading: {exc}")
            return None

    def _drain_stale(self) -> None:
        """Frames from before a start describe a previous session: counted, not believed."""
        for _ in range(_MAX_FRAMES_PER_SERVICE):
            if self._recv_waiting() is None:
                return
            self.counters.frames_in += 1

    def _service_or_raise(self) -> None:
        self._check_open()
        if self._fault is None:
            self._service()
        if self._fault is not None:
            self._raise_fault()

    def _service(self) -> None:
        """Read every waiting frame, then check each node's heartbeat age."""
        for _ in range(_MAX_FRAMES_PER_SERVICE):
            message = self._recv_waiting()
            if message is None:
                break
            self._on_frame(message)
            if self._fault is not None:
                return
        if self._started_s is None:
            return
        now = self.clock.now()
        for wheel in (self.right, self.left):
            heard = wheel.heard_s if wheel.heard_s is not None else self._started_s
            if now - heard > self.heartbeat_timeout_s:
                self._latch(
                    f"no heartbeat from {wheel.name} for {now - heard:.2f} s (limit {self.heartbeat_timeout_s:g} s)"
                )
                return
        if not self._armed and self.right.closed_loop and self.left.closed_loop:
            self._armed = True

    def _on_frame(self, message: can.Message) -> None:
        self.counters.frames_in += 1
        data = bytes(message.data)
        self._tap("rx", message.arbitration_id, data)
        if message.is_error_frame:
            self.counters.bus_errors += 1
            kind = "bus-off" if message.arbitration_id & CAN_ERR_BUSOFF else "error frame"
            self._latch(f"the CAN interface reported a bus error ({kind}, class 0x{message.arbitration_id:X})")
            return
        if message.is_extended_id or message.is_remote_frame:
            self.counters.foreign_frames += 1
            return
        try:
            node_id, _ = cs.split_arbitration_id(message.arbitration_id)
        except cs.CanFrameError:
            self.counters.bad_frames += 1
            return
        wheel = self._wheels.get(node_id)
        if wheel is None:
            self.counters.foreign_frames += 1
            return
        try:
            _, decoded = cs.decode(message.arbitration_id, data, False)
        except cs.CanFrameError:
            self.counters.bad_frames += 1
            return
        if isinstance(decoded, cs.Heartbeat):
            self._on_heartbeat(wheel, decoded)
        elif isinstance(decoded, cs.EncoderEstimates):
            self._on_estimate(wheel, decoded)
        # Our own commands echoed by another host, bus voltage: nothing the drive acts on.

    def _on_heartbeat(self, wheel: _Wheel, heartbeat: cs.Heartbeat) -> None:
        wheel.heartbeat = heartbeat
        wheel.heard_s = self.clock.now()
        if not self._armed:
            return  # while starting, an old error or idle state only keeps the drive unready
        if heartbeat.axis_error:
            self._latch(f"{wheel.name} reports {describe_axis_error(heartbeat.axis_error)}")
        elif heartbeat.axis_state != AxisState.CLOSED_LOOP_CONTROL:
            self._latch(f"{wheel.describe()}: it left closed loop")

    def _on_estimate(self, wheel: _Wheel, estimate: cs.EncoderEstimates) -> None:
        if not (math.isfinite(estimate.pos_turns) and math.isfinite(estimate.vel_turns_s)):
            self.counters.non_finite_estimates += 1
            return
        wheel.speed_m_s = estimate.vel_turns_s * wheel.metres_per_turn
        if wheel.last_pos_turns is not None:
            wheel.pending_m += (estimate.pos_turns - wheel.last_pos_turns) * wheel.metres_per_turn
            wheel.fresh = True
        wheel.last_pos_turns = estimate.pos_turns
        if self.right.fresh and self.left.fresh:
            self._integrate(self.right.pending_m, self.left.pending_m)
            for w in (self.right, self.left):
                w.pending_m, w.fresh = 0.0, False

    def _integrate(self, right_m: float, left_m: float) -> None:
        """Differential drive over one pair of encoder updates, heading taken at mid-step."""
        x, y, heading = self._pose
        travelled = (right_m + left_m) / 2.0
        turned = (right_m - left_m) / self.wheel_separation_m
        mid = heading + turned / 2.0
        heading = math.remainder(heading + turned, 2.0 * math.pi)
        self._pose = (x + travelled * math.cos(mid), y + travelled * math.sin(mid), heading)
        self._samples += 1

    def _not_ready_reason(self) -> str:
        if self._started_s is None:
            return "the drive was stopped; call start() to arm it again"
        waiting = [w.describe() for w in (self.right, self.left) if not w.closed_loop]
        return "; ".join(waiting) or "waiting for both heartbeats to report closed loop"

    def _shutdown_bus(self) -> None:
        try:
            self._bus.shutdown()
        except Exception:  # a broken interface may fail to close; it is being dropped anyway
            pass
