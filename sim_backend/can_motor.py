"""Emulated CANSimple wheel controllers (one ODrive-style node per wheel) of a retrofitted Scout.

Owns: each wheel controller's state machine (``EmulatedAxis``: idle / closed loop, control and
input mode, velocity set-point with an acceleration ramp, axis error bits, encoder position and
speed integrated from what the simulated wheel actually did), the periodic Heartbeat and
Encoder_Estimates schedule on absolute deadlines, answers to remote requests, fault hooks for
tests (a dead node, an axis error, bus-off), and the hook that lets these controllers drive the
same ``SimRobot`` the serial controller emulator reports sonar and bumpers from. Must never:
import ``drivers`` or ``scoutd``, read time other than from its clock or the ``now_s`` it is
given, or parse CAN bytes itself (``odrive_proto.cansimple`` does).

Layers, smallest first:

* ``CanMotorBoard`` is sans-IO: ``receive(arbitration_id, data, is_remote)`` and
  ``step_to(now_s)`` / ``poll()`` return the ``CanFrame`` objects the controllers put on the
  bus, stamped with the emulated time they were sent.
* ``CanMotorPump`` moves frames between a board and a python-can bus (``virtual`` in tests);
  ``CanMotorThread`` runs a pump in real time.

Sharing one body with the serial controller. ``CanDrivenBody`` wraps the ``SimRobot`` and looks
like one to ``sim_backend.controller.ScoutController`` (its ``robot`` may be "anything with
the SimRobot's read-outs"). Its ``step`` ignores the wheel speeds the serial firmware asks for
and uses the CAN controllers' set-points instead, then tells the board what the wheels did, so
sonar, bumpers, e-stop and battery stay the serial controller's while the wheels obey CAN:

    body = CanDrivenBody(SimRobot(world, seed=1))
    serial = ScoutController(body, clock)                 # physics owner: sonar, bumpers
    board = CanMotorBoard(body, clock, right=..., left=..., physics=serial)

Without ``physics`` (CAN-only mode) the board steps the body itself at ``physics_step_s``.

Decisions where the CANSimple message list is silent:

* Set_Input_Vel is obeyed only in closed loop with velocity control; otherwise it is counted
  in ``ignored_inputs`` and dropped. Entering closed loop starts from a zero set-point.
* Set_Axis_State(closed loop) with an axis error present leaves the axis idle (errors must be
  cleared first); a state this emulator does not model sets INVALID_STATE.
* Idle, Estop, an axis error and a dead node all bring the motor's set-point to 0 along the
  same ramp (a Scout on a lab floor stops within centimetres either way). Estop sets
  ESTOP_REQUESTED and goes idle. Clear_Errors clears the bits and leaves the state alone.
* Axis watchdog (what an ODrive's ``axis.config.enable_watchdog`` / ``watchdog_timeout`` do):
  an axis in closed loop that hears no Set_Input_Vel for ``watchdog_timeout_s`` sets
  WATCHDOG_TIMER_EXPIRED and goes idle, so the wheels stop when the host dies. Only
  Set_Input_Vel feeds it (the one message a live host sends every tick); entering closed loop
  starts a fresh period. Time is the motor's own: the physics steps it is planned over.
* Bus-off: the board puts one error frame on the bus (SocketCAN's CAN_ERR_BUSOFF class, what
  the host's interface reports), then neither hears nor sends until ``recover_bus()``; the
  motors keep their last set-point, which is why the host must treat it as a fault.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from firmware_proto.errors import EncodeError
from odrive_proto import cansimple as cs
from odrive_proto.cansimple import AxisError, AxisState, ControlMode, InputMode
from sim_backend.clock import Clock, VirtualClock

#: SocketCAN error class "bus off" (linux/can/error.h), carried in an error frame's id.
CAN_ERR_BUSOFF = 0x040
_EPS_S = 1e-9


@dataclass(frozen=True)
class CanFrame:
    """One frame on the bus as the emulator sent it (``timestamp_s`` on the board's clock)."""

    arbitration_id: int
    data: bytes = b""
    is_remote: bool = False
    is_error_frame: bool = False
    dlc: int | None = None
    timestamp_s: float = 0.0


@dataclass(frozen=True)
class WheelMount:
    """How one controller's motor is fitted: its node id, the wheel it turns, and which way.

    ``gear_ratio`` is motor turns per wheel turn; ``direction`` +1 when positive motor turns
    drive the robot forward on that side, -1 for a mirrored mounting.
    """

    node_id: int
    wheel_radius_m: float
    gear_ratio: float
    direction: int = 1

    def __post_init__(self) -> None:
        if (
            isinstance(self.node_id, bool)
            or not isinstance(self.node_id, int)
            or not 0 <= self.node_id <= cs.MAX_NODE_ID
        ):
            raise ValueError(f"WheelMount.node_id = {self.node_id!r}: expected 0..{cs.MAX_NODE_ID}")
        if not (math.isfinite(self.wheel_radius_m) and self.wheel_radius_m > 0):
            raise ValueError(
                f"WheelMount.wheel_radius_m = {self.wheel_radius_m!r}: expected a positive radius in metres"
            )
        if not (math.isfinite(self.gear_ratio) and self.gear_ratio > 0):
            raise ValueError(f"WheelMount.gear_ratio = {self.gear_ratio!r}: expected motor turns per wheel turn, > 0")
        if self.direction not in (1, -1):
            raise ValueError(f"WheelMount.direction = {self.direction!r}: expected +1 or -1")

    @property
    def metres_per_motor_turn(self) -> float:
        return self.direction * 2.0 * math.pi * self.wheel_radius_m / self.gear_ratio

    def wheel_m_s(self, motor_turns_s: float) -> float:
        return motor_turns_s * self.metres_per_motor_turn

    def motor_turns_s(self, wheel_m_s: float) -> float:
        return wheel_m_s / self.metres_per_motor_turn


@dataclass(frozen=True)
class CanMotorConfig:
    """Settings of both emulated controllers. Periods in seconds; 0 turns a broadcast off."""

    heartbeat_period_s: float = 0.1
    #: 0: encoder estimates only on a remote request.
    encoder_period_s: float = 0.01
    #: Motor-side acceleration limit of the velocity set-point, turns/s^2.
    max_accel_turns_s2: float = 200.0
    #: Fixed physics step in CAN-only mode (the serial controller's own step otherwise).
    physics_step_s: float = 0.005
    bus_voltage_v: float = 24.0
    #: Axis watchdog: idle with WATCHDOG_TIMER_EXPIRED after this long without Set_Input_Vel
    #: in closed loop; 0 turns it off.
    watchdog_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        def bad(name: str, expected: str) -> ValueError:
            return ValueError(f"CanMotorConfig.{name} = {getattr(self, name)!r}: expected {expected}")

        for name in ("heartbeat_period_s", "encoder_period_s", "watchdog_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise bad(name, "a period >= 0 s (0 = off)")
        if not (math.isfinite(self.max_accel_turns_s2) and self.max_accel_turns_s2 > 0):
            raise bad("max_accel_turns_s2", "a positive acceleration")
        if not 0 < self.physics_step_s <= 0.01:
            raise bad("physics_step_s", "a step of at most 0.01 s (100 Hz or finer)")


@dataclass
class AxisCounters:
    frames: int = 0
    bad_frames: int = 0
    ignored_inputs: int = 0
    refused_states: int = 0
    remote_requests: int = 0
    watchdog_trips: int = 0


class EmulatedAxis:
    """One wheel controller's state, in CANSimple terms (motor turns, turns/s)."""

    def __init__(self, mount: WheelMount, config: CanMotorConfig) -> None:
        self.mount = mount
        self.config = config
        self.state = AxisState.IDLE
        self.control_mode = int(ControlMode.POSITION)  # an ODrive's power-on default
        self.input_mode = int(InputMode.PASSTHROUGH)
        self.input_vel_turns_s = 0.0
        self.axis_error = 0
        self.setpoint_turns_s = 0.0
        self.pos_turns = 0.0
        self.vel_turns_s = 0.0
        self.powered = True
        self.counters = AxisCounters()
        # The bus side only counts feeds and the motor side only reads them, so a pump thread
        # and a physics thread never race on one variable (see ``plan``).
        self._feeds = 0
        self._feeds_seen = 0
        self._unfed_s = 0.0

    @property
    def node_id(self) -> int:
        return self.mount.node_id

    @property
    def closed_loop(self) -> bool:
        return self.state is AxisState.CLOSED_LOOP_CONTROL

    # -- commands -----------------------------------------------------------------------------
    def handle(self, message) -> list:
        """Obey one decoded message addressed to this node; returns the messages it answers."""
        self.counters.frames += 1
        if isinstance(message, cs.RemoteRequest):
            self.counters.remote_requests += 1
            return [self.report(message.message)]
        if isinstance(message, cs.SetInputVel):
            self._feeds += 1
            if self.closed_loop and self.control_mode == ControlMode.VELOCITY:
                self.input_vel_turns_s = message.vel_turns_s
            else:
                self.counters.ignored_inputs += 1
        elif isinstance(message, cs.SetAxisState):
            self._request_state(message.requested_state)
        elif isinstance(message, cs.SetControllerMode):
            self.control_mode, self.input_mode = message.control_mode, message.input_mode
        elif isinstance(message, cs.ClearErrors):
            self.axis_error = 0
        elif isinstance(message, cs.Estop):
            self.fail(AxisError.ESTOP_REQUESTED)
        # Heartbeats and estimates with our id come from a node sharing it: not ours to obey.
        return []

    def _request_state(self, requested: int) -> None:
        if requested == AxisState.IDLE:
            self._go_idle()
        elif requested == AxisState.CLOSED_LOOP_CONTROL:
            if self.axis_error:
                self.counters.refused_states += 1
                return
            self.state = AxisState.CLOSED_LOOP_CONTROL
            self.input_vel_turns_s = 0.0
            self._feeds += 1  # a fresh watchdog period, as the firmware starts one on arming
        else:
            self.counters.refused_states += 1
            self.fail(AxisError.INVALID_STATE)

    def _go_idle(self) -> None:
        self.state = AxisState.IDLE
        self.input_vel_turns_s = 0.0

    def fail(self, error: int) -> None:
        """Set ``error`` bits and disarm, as a controller does on any fault."""
        self.axis_error |= int(error)
        self._go_idle()

    # -- reports --------------------------------------------------------------------------------
    def report(self, message_type: type):
        if message_type is cs.Heartbeat:
            return cs.Heartbeat(self.axis_error, int(self.state), 0, 1)
        if message_type is cs.EncoderEstimates:
            return cs.EncoderEstimates(self.pos_turns, self.vel_turns_s)
        return cs.BusVoltageCurrent(self.config.bus_voltage_v, 0.0)

    # -- the motor ------------------------------------------------------------------------------
    def plan(self, dt_s: float) -> float:
        """Ramp the set-point toward its target for ``dt_s``; returns the wheel speed (m/s)."""
        self._run_watchdog(dt_s)
        driving = self.powered and self.closed_loop and self.control_mode == ControlMode.VELOCITY
        target = self.input_vel_turns_s if driving else 0.0
        step = self.config.max_accel_turns_s2 * dt_s
        self.setpoint_turns_s += max(-step, min(step, target - self.setpoint_turns_s))
        return self.mount.wheel_m_s(self.setpoint_turns_s)

    def _run_watchdog(self, dt_s: float) -> None:
        if self._feeds != self._feeds_seen:
            self._feeds_seen = self._feeds
            self._unfed_s = 0.0
        timeout = self.config.watchdog_timeout_s
        if timeout <= 0 or not (self.powered and self.closed_loop):
            return
        self._unfed_s += dt_s
        if self._unfed_s > timeout + _EPS_S:  # float sums of steps land a hair off the period
            self.counters.watchdog_trips += 1
            self.fail(AxisError.WATCHDOG_TIMER_EXPIRED)

    def moved(self, dt_s: float, wheel_m_s: float) -> None:
        """What the wheel actually did (a wall stops it): the encoder's view."""
        self.vel_turns_s = self.mount.motor_turns_s(wheel_m_s)
        self.pos_turns += self.vel_turns_s * dt_s


class CanDrivenBody:
    """A ``SimRobot`` whose wheels obey the CAN controllers, whoever steps the physics.

    Every attribute other than ``step`` is the robot's own, so the serial controller emulator
    can be built on this object and keep reporting sonar, bumpers, e-stop and battery.
    """

    def __init__(self, robot) -> None:
        self.robot = robot
        self._board: CanMotorBoard | None = None

    def attach(self, board: CanMotorBoard) -> None:
        if self._board is not None and self._board is not board:
            raise ValueError("this body's wheels already obey another CanMotorBoard")
        self._board = board

    def step(self, dt_s: float, right_m_s: float = 0.0, left_m_s: float = 0.0):
        """One physics step; the speeds the caller asks for are ignored (the CAN set-points rule)."""
        board = self._board
        right, left = board.wheel_commands_m_s(dt_s) if board is not None else (0.0, 0.0)
        result = self.robot.step(dt_s, right, left)
        if board is not None:
            board.wheels_moved(dt_s, *self.robot.wheel_speeds_m_s)
        return result

    def __getattr__(self, name: str):
        if name == "robot":  # not yet set: avoid recursing while unpickling or half-built
            raise AttributeError(name)
        return getattr(self.robot, name)


class _OwnPhysics:
    """CAN-only mode: the board steps the body itself in fixed steps."""

    def __init__(self, body: CanDrivenBody, step_s: float, start_s: float) -> None:
        self._body = body
        self._step_s = step_s
        self._sim_time_s = start_s

    def advance_to(self, now_s: float) -> None:
        while self._sim_time_s + self._step_s <= now_s + _EPS_S:
            self._body.step(self._step_s)
            self._sim_time_s += self._step_s


class LockedPhysics:
    """Shared mode in real time: step the serial emulator's physics under its own lock
    (``protocol_scoutsim.SimLink.lock``, ``pty_server``'s), so two threads never step it at once."""

    def __init__(self, physics, lock) -> None:
        self._physics = physics
        self._lock = lock

    def advance_to(self, now_s: float) -> None:
        with self._lock:
            self._physics.advance_to(now_s)


@dataclass
class BoardCounters:
    late_broadcasts: int = 0
    bad_frames: int = 0
    foreign_frames: int = 0
    frames_sent: int = 0
    frames_dropped_bus_off: int = 0


class CanMotorBoard:
    """Both wheel controllers on one bus, sans-IO (see the module docstring).

    ``body`` is a ``CanDrivenBody`` (a bare ``SimRobot`` is wrapped in one). ``physics`` is the
    object that steps the body (``ScoutController``, through its ``advance_to``); ``None``
    steps it here. Not thread-safe: one caller at a time.
    """

    def __init__(
        self,
        body,
        clock: Clock,
        *,
        right: WheelMount,
        left: WheelMount,
        config: CanMotorConfig | None = None,
        physics=None,
    ) -> None:
        if right.node_id == left.node_id:
            raise ValueError(f"both wheels have node id {right.node_id}; each controller needs its own")
        if not isinstance(body, CanDrivenBody):
            body = CanDrivenBody(body)
        self.body = body
        self.clock = clock
        self.config = config or CanMotorConfig()
        self.right = EmulatedAxis(right, self.config)
        self.left = EmulatedAxis(left, self.config)
        self._axes = {right.node_id: self.right, left.node_id: self.left}
        self.counters = BoardCounters()
        body.attach(self)
        now = clock.now()
        self.physics = physics if physics is not None else _OwnPhysics(body, self.config.physics_step_s, now)
        self._heartbeats_on = {node: True for node in self._axes}
        self._next_heartbeat_s = now if self.config.heartbeat_period_s > 0 else math.inf
        self._next_encoder_s = now if self.config.encoder_period_s > 0 else math.inf
        self._bus_off = False
        self._announce_bus_off = False

    # -- the sans-IO surface ---------------------------------------------------------------------
    def receive(
        self,
        arbitration_id: int,
        data: bytes = b"",
        is_remote: bool = False,
        *,
        is_error_frame: bool = False,
        is_extended_id: bool = False,
    ) -> list[CanFrame]:
        """One frame from the bus at the clock's present. Returns the frames now due: first the
        broadcasts that came due before it, then any answer to it."""
        now_s = self.clock.now()
        out = self.step_to(now_s)
        if self._bus_off or is_error_frame:
            return out
        if is_extended_id:  # CANSimple is 11-bit only; someone else's traffic
            self.counters.foreign_frames += 1
            return out
        try:
            node_id, message = cs.decode(arbitration_id, data, is_remote)
        except cs.CanFrameError:
            self.counters.bad_frames += 1
            return out
        axis = self._axes.get(node_id)
        if axis is None:
            self.counters.foreign_frames += 1
            return out
        if not axis.powered:
            return out
        for reply in axis.handle(message):
            out.append(self._frame(axis, reply, now_s))
        return out

    def step_to(self, now_s: float, *, replay: bool = True) -> list[CanFrame]:
        """Run both controllers and the body up to ``now_s``; return the broadcasts sent.

        ``replay`` True (virtual time) emits every broadcast that fell due, each after the
        physics up to its own time; False (real time, running late) counts the ones older
        than a period as late and skips them rather than sending a burst of stale frames.
        """
        out: list[CanFrame] = []
        if self._announce_bus_off:
            self._announce_bus_off = False
            out.append(CanFrame(CAN_ERR_BUSOFF, bytes(8), is_error_frame=True, timestamp_s=now_s))
        if not replay:
            self._skip_late(now_s)
        while True:
            due_s = min(self._next_heartbeat_s, self._next_encoder_s)
            if due_s > now_s + _EPS_S:
                break
            self.physics.advance_to(due_s)
            if self._next_heartbeat_s <= due_s:
                self._next_heartbeat_s += self.config.heartbeat_period_s
                out.extend(self._broadcast(cs.Heartbeat, due_s, heartbeat=True))
            if self._next_encoder_s <= due_s:
                self._next_encoder_s += self.config.encoder_period_s
                out.extend(self._broadcast(cs.EncoderEstimates, due_s, heartbeat=False))
        self.physics.advance_to(now_s)
        return out

    def poll(self, *, replay: bool = True) -> list[CanFrame]:
        """``step_to`` the clock's present."""
        return self.step_to(self.clock.now(), replay=replay)

    def _skip_late(self, now_s: float) -> None:
        for name, period in (
            ("_next_heartbeat_s", self.config.heartbeat_period_s),
            ("_next_encoder_s", self.config.encoder_period_s),
        ):
            due = getattr(self, name)
            # The tolerance keeps float sums of periods from leaving a second stale frame due.
            skipped = int((now_s - due) / period + 1e-6) if period > 0 else 0
            if skipped >= 1:
                self.counters.late_broadcasts += skipped
                setattr(self, name, due + skipped * period)

    def _broadcast(self, message_type: type, at_s: float, *, heartbeat: bool) -> list[CanFrame]:
        frames = []
        for node_id, axis in self._axes.items():
            if not axis.powered or (heartbeat and not self._heartbeats_on[node_id]):
                continue
            if self._bus_off:
                self.counters.frames_dropped_bus_off += 1
                continue
            frames.append(self._frame(axis, axis.report(message_type), at_s))
        return frames

    def _frame(self, axis: EmulatedAxis, message, at_s: float) -> CanFrame:
        try:
            frame_id, data, _ = cs.encode(message, axis.node_id)
        except EncodeError as exc:  # a state the emulator let grow beyond float32: its own bug
            raise RuntimeError(f"emulated node {axis.node_id} cannot encode {message!r}: {exc}") from exc
        self.counters.frames_sent += 1
        return CanFrame(frame_id, data, timestamp_s=at_s)

    # -- the body hook ---------------------------------------------------------------------------
    def wheel_commands_m_s(self, dt_s: float) -> tuple[float, float]:
        """(right, left) wheel speeds the motors drive for the next ``dt_s`` (the body asks)."""
        return self.right.plan(dt_s), self.left.plan(dt_s)

    def wheels_moved(self, dt_s: float, right_m_s: float, left_m_s: float) -> None:
        """What the wheels did over the last step (the body tells)."""
        self.right.moved(dt_s, right_m_s)
        self.left.moved(dt_s, left_m_s)

    # -- read-outs and fault hooks for tests -----------------------------------------------------
    def axis(self, node_id: int) -> EmulatedAxis:
        try:
            return self._axes[node_id]
        except KeyError:
            raise ValueError(f"no emulated controller has node id {node_id}; known: {sorted(self._axes)}") from None

    @property
    def true_pose(self):
        return self.body.robot.true_pose

    def stop_heartbeats(self, node_id: int) -> None:
        """The node keeps working but its heartbeat stops (a firmware hang of that task)."""
        self.axis(node_id)
        self._heartbeats_on[node_id] = False

    def resume_heartbeats(self, node_id: int) -> None:
        self.axis(node_id)
        self._heartbeats_on[node_id] = True

    def kill_node(self, node_id: int) -> None:
        """The node loses power: silent, deaf, and its motor runs down."""
        self.axis(node_id).powered = False

    def revive_node(self, node_id: int) -> None:
        """Power returns: the node boots idle, error-free, with heartbeats."""
        axis = self.axis(node_id)
        axis.powered = True
        axis.axis_error = 0
        axis.state = AxisState.IDLE
        axis.input_vel_turns_s = 0.0
        self._heartbeats_on[node_id] = True

    def raise_axis_error(self, node_id: int, error: int = AxisError.MOTOR_FAILED) -> None:
        self.axis(node_id).fail(error)

    def bus_off(self) -> None:
        """The bus fails: one error frame reaches the host, then nothing passes until recovery."""
        self._bus_off = True
        self._announce_bus_off = True

    def recover_bus(self) -> None:
        self._bus_off = False


class CanMotorPump:
    """Moves frames between a ``CanMotorBoard`` and a python-can bus. Nothing runs by itself."""

    def __init__(self, board: CanMotorBoard, bus) -> None:
        import can  # only the pump touches python-can; the board stays sans-IO

        self._can = can
        self.board = board
        self.bus = bus

    def pump(self, *, recv_timeout_s: float = 0.0, replay: bool = True) -> int:
        """Feed every waiting frame to the board, send what it answers and what came due.

        Waits up to ``recv_timeout_s`` for the first frame. Returns the number of frames sent.
        """
        sent = 0
        timeout = recv_timeout_s
        while True:
            message = self.bus.recv(timeout=timeout)
            timeout = 0.0
            if message is None:
                break
            sent += self._send(
                self.board.receive(
                    message.arbitration_id,
                    bytes(message.data),
                    message.is_remote_frame,
                    is_error_frame=message.is_error_frame,
                    is_extended_id=message.is_extended_id,
                )
            )
        return sent + self._send(self.board.poll(replay=replay))

    def advance(self, dt_s: float, *, step_s: float = 0.005, between: Callable[[], None] | None = None) -> None:
        """Virtual time only: let ``dt_s`` pass in ``step_s`` steps, pumping at each one and
        calling ``between()`` after it (a test's chance to service the host side)."""
        clock = self.board.clock
        if not isinstance(clock, VirtualClock):
            raise TypeError(f"advance() lets virtual time pass; this board runs on a {type(clock).__name__}")
        end = clock.now() + dt_s
        self.pump()
        while clock.now() < end - _EPS_S:
            clock.advance(min(step_s, end - clock.now()))
            self.pump()
            if between is not None:
                between()

    def _send(self, frames: list[CanFrame]) -> int:
        for frame in frames:
            self.bus.send(
                self._can.Message(
                    arbitration_id=frame.arbitration_id,
                    data=frame.data,
                    is_extended_id=False,
                    is_remote_frame=frame.is_remote,
                    is_error_frame=frame.is_error_frame,
                    dlc=frame.dlc if frame.dlc is not None else len(frame.data),
                )
            )
        return len(frames)


@dataclass
class _ThreadState:
    failure: BaseException | None = None
    stop: threading.Event = field(default_factory=threading.Event)


class CanMotorThread:
    """Runs a pump in real time on its own thread until ``stop()``.

    An exception in the pump stops the thread and is kept in ``failure`` (never swallowed).
    In shared mode the serial emulator's physics is stepped from this thread: give the board
    ``physics=LockedPhysics(controller, lock)`` with the lock that emulator's server holds.
    """

    def __init__(self, pump: CanMotorPump, *, wake_s: float = 0.001) -> None:
        self.pump = pump
        self.wake_s = wake_s
        self._state = _ThreadState()
        self._thread = threading.Thread(target=self._run, name="can-motor-emulator", daemon=True)

    @property
    def failure(self) -> BaseException | None:
        return self._state.failure

    def start(self) -> CanMotorThread:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._state.stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def __enter__(self) -> CanMotorThread:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    def _run(self) -> None:
        try:
            while not self._state.stop.is_set():
                self.pump.pump(recv_timeout_s=self.wake_s, replay=False)
        except BaseException as exc:  # kept for the supervisor, see ``failure``
            self._state.failure = exc
