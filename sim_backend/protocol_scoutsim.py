"""The ``scoutsim://`` pyserial URL: an emulated Scout in this process, behind a serial port.

Owns: a ``serial.SerialBase`` subclass whose far end is a ``ScoutController`` in front of a
``SimRobot``, the line model between them (10 bits per byte at the port's baud rate), the
virtual-time rules that let tests run faster than real time and identically every run, and,
for a retrofitted Scout (``drive=can``), the emulated CANSimple wheel controllers on a
python-can virtual bus driving that same body. Must never: import ``drivers`` or ``scoutd``,
start a thread other than the CAN emulator's in real time, or register itself anywhere;
pyserial finds it once ``sim_backend.register_url_handler()`` has put "sim_backend" in
``serial.protocol_handler_packages``.

URL: ``scoutsim://?world=straight-wall&seed=1&virtual=1`` with these options (all optional):

========== ========== ===================================================================
option     default    meaning
========== ========== ===================================================================
world      straight-wall  shipped world name or path of a world map file
seed       0          seed of every random draw in the body (sonar noise, slip)
virtual    0          1: virtual time (see below); 0: real time (time.monotonic)
pacing     1          1: bytes take 10 bits / baud on the line; 0: they arrive at once
sonar_noise 0         standard deviation of sonar readings, inches
slip       0          relative wheel-slip standard deviation per step (odometry drift)
watchdog   0          CONF_TM value at power-on, seconds (0 = off, as §14 decides)
link       (none)     a name: every port opened with the same name while one is alive
                      shares one emulator (a driver that reconnects finds the same robot)
drive      serial     ``can``: a retrofitted Scout; see below
can_channel (none)    with drive=can, required: the python-can ``virtual`` channel the
                      emulated wheel controllers listen on (the host opens the same one)
can_nodes  0,1        right,left CANSimple node ids
wheel_radius 0.0825   wheel radius, metres
gear_ratio 1          motor turns per wheel turn
========== ========== ===================================================================

A retrofitted Scout (``drive=can``): the body is wrapped in ``CanDrivenBody`` before the
serial controller is built on it, so the serial controller keeps reporting sonar, bumpers,
e-stop and battery while the wheels obey two emulated ODrive-style controllers
(``sim_backend.can_motor``), right motor +1 and left motor mirrored (-1), as ``scoutd.toml``'s
defaults. Their velocity ramp is the Scout's own default acceleration (AC 300, 0.762 m/s^2
at the wheel), so a retrofitted robot brakes like the original and one set of demonstrations
and tolerances serves both; their axis watchdog is the emulator's default, 1 s. With
``virtual=1`` the CAN side is pumped whenever the link catches up with the clock (every
read, write and ``advance``), and also before a write's bytes take their time on the line,
so a CAN frame the host sent reaches the controllers at the virtual instant it was sent;
nothing runs between calls, so the run stays deterministic. With ``virtual=0`` a
``CanMotorThread`` pumps it in real time, stepping the shared physics under the link's lock;
it stops when the emulator is dropped. Test hook: ``port.can_board`` (fault hooks, axes).

Line and time rules (the same in both modes; only what "letting time pass" means differs):

* ``write(data)`` holds the host for the bytes' transmission time (``len * 10 / baud`` s when
  pacing), then hands them to the controller. Reply bytes follow one another on the line: the
  first arrives one byte time after the reply is sent, each next one a byte time later.
* ``read(size)`` returns the bytes that have arrived. If that is fewer than ``size`` and the
  timeout allows, time passes up to the next byte's arrival (or, while the controller holds a
  delayed reply such as WS, one physics step at a time) but never past the read deadline; with
  nothing on the way it passes straight to the deadline. ``timeout=0`` never lets time pass;
  ``timeout=None`` with nothing on the way raises ``SerialException`` rather than hanging.
  ``inter_byte_timeout`` ends a read that long after its last byte.
* ``in_waiting`` and ``reset_input_buffer`` never let time pass.
* With ``virtual=1`` "time passes" means the port's ``VirtualClock`` is advanced: a 1 s read
  timeout costs one simulated second and no real time. Tests may also call ``advance(dt_s)``
  to let time pass while not touching the port. Everything (clock start 0, seeded body) is
  deterministic.

Test hooks on an open port: ``controller``, ``robot``, ``clock``, ``virtual_time``, ``true_pose``, ``can_board``,
``advance(dt_s)``, ``unplug()`` (reads and writes raise ``SerialException`` and bytes on the
line are lost until ``replug()``; the robot keeps running).
"""

from __future__ import annotations

import threading
import urllib.parse
import weakref
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import serial
from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from firmware_proto import units
from sim_backend.can_motor import (
    CanDrivenBody,
    CanMotorBoard,
    CanMotorConfig,
    CanMotorPump,
    CanMotorThread,
    LockedPhysics,
    WheelMount,
)
from sim_backend.clock import MonotonicClock, VirtualClock
from sim_backend.controller import ControllerConfig, ScoutController
from sim_backend.robot import SimRobot
from sim_backend.world import World

if TYPE_CHECKING:
    import can

BITS_PER_BYTE = 10
DEFAULT_WORLD = "straight-wall"
#: Times closer than this are the same instant (float sums of byte times are not exact).
_EPS_S = 1e-9
_OPTIONS = (
    "world",
    "seed",
    "virtual",
    "pacing",
    "sonar_noise",
    "slip",
    "watchdog",
    "link",
    "drive",
    "can_channel",
    "can_nodes",
    "wheel_radius",
    "gear_ratio",
)
_USAGE = (
    "scoutsim://?world=NAME|PATH&seed=N&virtual=0|1&pacing=0|1&sonar_noise=IN&slip=SIGMA"
    "&watchdog=S&link=NAME&drive=serial|can&can_channel=NAME&can_nodes=R,L&wheel_radius=M"
    "&gear_ratio=G"
)
DEFAULT_CAN_NODES = (0, 1)
DEFAULT_WHEEL_RADIUS_M = 0.0825
DEFAULT_GEAR_RATIO = 1.0
#: Mounting of the emulated retrofit: the left motor is mirrored.
CAN_RIGHT_DIRECTION, CAN_LEFT_DIRECTION = 1, -1


@dataclass
class CanSide:
    """The emulated wheel controllers of a retrofitted Scout and what moves their frames."""

    board: CanMotorBoard
    pump: CanMotorPump
    bus: can.BusABC
    thread: CanMotorThread | None = None


def _shut_can(side: CanSide) -> None:
    if side.thread is not None:
        side.thread.stop()
    side.bus.shutdown()


class SimLink:
    """One emulated robot and the cable to it: the controller, its clock and the reply line.

    Shared by every port opened with the same ``link`` name. All calls hold ``lock``.
    """

    def __init__(self, controller: ScoutController, clock, *, virtual: bool) -> None:
        self.controller = controller
        self.clock = clock
        self.virtual = virtual
        self.lock = threading.RLock()
        self.plugged_in = True
        #: Bytes on their way to the host, each with the time it finishes arriving.
        self.line: deque[tuple[float, int]] = deque()
        self.line_free_s = clock.now()
        #: The CAN wheel controllers of a retrofitted Scout (``drive=can``), else None.
        self.can: CanSide | None = None

    def attach_can(self, side: CanSide) -> None:
        """Give this robot CAN wheels; they are shut down when the link is dropped."""
        self.can = side
        weakref.finalize(self, _shut_can, side)

    def pump_can(self) -> None:
        """Virtual time: move CAN frames both ways at the present (real time has a thread)."""
        if self.can is not None and self.virtual:
            self.can.pump.pump()

    def unplug(self) -> None:
        with self.lock:
            self.plugged_in = False
            self.line.clear()
            self.controller.reset_link()

    def replug(self) -> None:
        with self.lock:
            self.plugged_in = True

    def sync(self, byte_time_s: float) -> None:
        """Catch the CAN controllers and the serial controller up with the clock and put the
        serial controller's due replies on the line."""
        # CAN first: the board steps the shared physics up to each broadcast's own time.
        self.pump_can()
        reply = self.controller.poll()
        self.send(reply, byte_time_s)

    def send(self, reply: bytes, byte_time_s: float) -> None:
        if not reply:
            return
        if not self.plugged_in:
            return  # the far end talks into a cut cable
        t = max(self.clock.now(), self.line_free_s)
        for byte in reply:
            t += byte_time_s
            self.line.append((t, byte))
        self.line_free_s = t


_shared_links: weakref.WeakValueDictionary[str, SimLink] = weakref.WeakValueDictionary()
_shared_lock = threading.Lock()


def _parse_url(url: str) -> dict[str, str]:
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "scoutsim":
        raise SerialException(f"expected a URL of the form {_USAGE}, got {url!r}")
    options: dict[str, str] = {}
    for key, values in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items():
        if key not in _OPTIONS:
            raise SerialException(f"scoutsim: unknown option {key!r}; known options: {', '.join(_OPTIONS)} ({_USAGE})")
        options[key] = values[-1]
    return options


def _number(options: dict[str, str], key: str, default, kind):
    text = options.get(key)
    if text is None or text == "":
        return default
    try:
        value = kind(text)
    except ValueError:
        raise SerialException(f"scoutsim: option {key}={text!r} is not a {kind.__name__}") from None
    if kind is float and not value >= 0:
        raise SerialException(f"scoutsim: option {key}={text!r} must be a number >= 0")
    return value


def _flag(options: dict[str, str], key: str, default: bool) -> bool:
    text = options.get(key)
    if text is None or text == "":
        return default
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise SerialException(f"scoutsim: option {key}={text!r} must be 0 or 1")


def _drive_kind(options: dict[str, str]) -> str:
    kind = (options.get("drive") or "serial").lower()
    if kind not in ("serial", "can"):
        raise SerialException(f"scoutsim: option drive={options['drive']!r} must be serial or can")
    if kind == "serial":
        extra = sorted(k for k in ("can_channel", "can_nodes", "wheel_radius", "gear_ratio") if options.get(k))
        if extra:
            raise SerialException(f"scoutsim: option(s) {', '.join(extra)} need drive=can")
    return kind


def _can_mounts(options: dict[str, str]) -> tuple[WheelMount, WheelMount]:
    text = options.get("can_nodes") or ""
    nodes: tuple[int, ...] = DEFAULT_CAN_NODES
    if text:
        try:
            nodes = tuple(int(part) for part in text.split(","))
        except ValueError:
            nodes = ()
        if len(nodes) != 2:
            raise SerialException(f"scoutsim: option can_nodes={text!r} must be two node ids, right,left (e.g. 0,1)")
    radius = _number(options, "wheel_radius", DEFAULT_WHEEL_RADIUS_M, float)
    gear = _number(options, "gear_ratio", DEFAULT_GEAR_RATIO, float)
    try:
        return (
            WheelMount(nodes[0], radius, gear, CAN_RIGHT_DIRECTION),
            WheelMount(nodes[1], radius, gear, CAN_LEFT_DIRECTION),
        )
    except ValueError as exc:
        raise SerialException(f"scoutsim: {exc}") from exc


def _attach_can(link: SimLink, body: CanDrivenBody, options: dict[str, str], serial_config: ControllerConfig) -> None:
    import can  # only a retrofitted Scout needs python-can

    channel = options.get("can_channel")
    if not channel:
        raise SerialException(
            "scoutsim: drive=can needs can_channel=NAME, the python-can virtual channel the host's CAN drive opens"
        )
    right, left = _can_mounts(options)
    if right.node_id == left.node_id:
        raise SerialException(f"scoutsim: can_nodes gives both wheels node {right.node_id}; each needs its own")
    wheel_accel_m_s2 = units.tenth_inches_to_m(serial_config.default_acceleration)
    config = CanMotorConfig(max_accel_turns_s2=wheel_accel_m_s2 / abs(right.metres_per_motor_turn))
    physics = link.controller if link.virtual else LockedPhysics(link.controller, link.lock)
    board = CanMotorBoard(body, link.clock, right=right, left=left, config=config, physics=physics)
    try:
        bus = can.Bus(interface="virtual", channel=channel)
    except (can.CanError, OSError, ValueError) as exc:
        raise SerialException(f"scoutsim: cannot open the virtual CAN channel {channel!r}: {exc}") from exc
    pump = CanMotorPump(board, bus)
    side = CanSide(board, pump, bus)
    if not link.virtual:
        side.thread = CanMotorThread(pump)
    link.attach_can(side)
    if side.thread is not None:
        side.thread.start()


def _build_link(options: dict[str, str]) -> SimLink:
    virtual = _flag(options, "virtual", False)
    clock = VirtualClock() if virtual else MonotonicClock()
    watchdog = _number(options, "watchdog", 0, int)
    kind = _drive_kind(options)
    try:
        world = World.load(options.get("world") or DEFAULT_WORLD)
        robot = SimRobot(
            world,
            seed=_number(options, "seed", 0, int),
            sonar_noise_in=_number(options, "sonar_noise", 0.0, float),
            slip_sigma=_number(options, "slip", 0.0, float),
        )
        config = ControllerConfig(power_on_watchdog_s=watchdog)
        can_body = CanDrivenBody(robot) if kind == "can" else None
        controller = ScoutController(robot if can_body is None else can_body, clock, config=config)
    except ValueError as exc:  # unknown world, bad map file, bad setting
        raise SerialException(f"scoutsim: {exc}") from exc
    link = SimLink(controller, clock, virtual=virtual)
    if can_body is not None:
        _attach_can(link, can_body, options, config)
    return link


class Serial(SerialBase):
    """A serial port whose far end is an emulated Scout (see the module docstring)."""

    is_open: bool  # SerialBase's, set by its __init__, open() and close()

    def __init__(self, *args, **kwargs) -> None:
        self._link: SimLink | None = None
        self._pacing = True
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------------ pyserial hooks

    def open(self) -> None:
        if self.is_open:
            raise SerialException("scoutsim: port is already open")
        if self._port is None:
            raise SerialException("scoutsim: port must be configured before it can be used")
        options = _parse_url(self._port)
        self._pacing = _flag(options, "pacing", True)
        if self._link is None:
            name = options.get("link")
            if name:
                with _shared_lock:
                    link = _shared_links.get(name)
                    if link is None:
                        link = _build_link(options)
                        _shared_links[name] = link
                self._link = link
            else:
                self._link = _build_link(options)
        self._reconfigure_port()
        self.is_open = True

    def close(self) -> None:
        # The emulator outlives a close, so reopening the same object finds the same robot.
        self.is_open = False

    def _reconfigure_port(self) -> None:
        if not isinstance(self._baudrate, int) or self._baudrate <= 0:
            raise ValueError(f"scoutsim: invalid baud rate {self._baudrate!r}; the Scout uses 38400")

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    def _update_break_state(self) -> None:
        pass

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True

    # ------------------------------------------------------------------ data

    @property
    def _byte_time_s(self) -> float:
        return BITS_PER_BYTE / self._baudrate if self._pacing else 0.0

    def _live_link(self) -> SimLink:
        if not self.is_open or self._link is None:
            raise PortNotOpenError()
        if not self._link.plugged_in:
            raise SerialException("scoutsim: the cable is unplugged (device reports EIO); replug() to reconnect")
        return self._link

    def write(self, data) -> int:
        link = self._live_link()
        data = serial.serialutil.to_bytes(data)
        with link.lock:
            link.pump_can()  # CAN frames the host sent before these bytes arrive when they were sent
            link.clock.sleep(len(data) * self._byte_time_s)
            link.sync(self._byte_time_s)
            link.send(link.controller.receive(data), self._byte_time_s)
        return len(data)

    def _arrived(self, link: SimLink, limit: int) -> bytearray:
        now = link.clock.now()
        out = bytearray()
        while link.line and len(out) < limit and link.line[0][0] <= now + _EPS_S:
            out.append(link.line.popleft()[1])
        return out

    def read(self, size: int = 1) -> bytes:
        link = self._live_link()
        out = bytearray()
        if size <= 0:
            return bytes(out)
        deadline = None if self._timeout is None else link.clock.now() + self._timeout
        while True:
            with link.lock:
                link.sync(self._byte_time_s)
                got = self._arrived(link, size - len(out))
                out += got
                if len(out) >= size or self._timeout == 0:
                    break
                now = link.clock.now()
                if got and self._inter_byte_timeout is not None:
                    byte_deadline = now + self._inter_byte_timeout
                    deadline = byte_deadline if deadline is None else min(deadline, byte_deadline)
                wake = self._next_arrival(link, now)
            if wake is None and deadline is None:
                raise SerialException("scoutsim: read without timeout would block forever: nothing is on its way")
            if deadline is not None and (wake is None or wake > deadline):
                if now >= deadline - _EPS_S:
                    break
                wake = deadline
            # Outside the lock, so a test thread can read the robot while a real-time read waits.
            link.clock.sleep(max(0.0, wake - now))
            if not link.plugged_in:
                raise SerialException("scoutsim: the cable was unplugged during a read")
        return bytes(out)

    def _next_arrival(self, link: SimLink, now: float) -> float | None:
        if link.line:
            return link.line[0][0]
        if link.controller.awaiting_reply:
            return now + link.controller.config.physics_step_s
        return None

    @property
    def in_waiting(self) -> int:
        link = self._live_link()
        with link.lock:
            link.sync(self._byte_time_s)
            now = link.clock.now()
            return sum(1 for t, _ in link.line if t <= now + _EPS_S)

    @property
    def out_waiting(self) -> int:
        self._live_link()
        return 0

    def reset_input_buffer(self) -> None:
        link = self._live_link()
        with link.lock:
            link.sync(self._byte_time_s)
            self._arrived(link, len(link.line))

    def reset_output_buffer(self) -> None:
        self._live_link()

    def flush(self) -> None:
        self._live_link()

    # ------------------------------------------------------------------ test hooks

    def _any_link(self) -> SimLink:
        if self._link is None:
            raise PortNotOpenError()
        return self._link

    @property
    def controller(self) -> ScoutController:
        return self._any_link().controller

    @property
    def robot(self):
        return self._any_link().controller.robot

    @property
    def clock(self):
        return self._any_link().clock

    @property
    def virtual_time(self) -> bool:
        """True when this emulator runs on virtual time (``virtual=1``)."""
        return self._any_link().virtual

    @property
    def can_board(self) -> CanMotorBoard | None:
        """The emulated CAN wheel controllers (``drive=can``), None for a serial-only Scout."""
        side = self._any_link().can
        return side.board if side is not None else None

    @property
    def true_pose(self):
        """Ground truth, after catching the body up with the clock."""
        link = self._any_link()
        with link.lock:
            link.sync(self._byte_time_s)
            return link.controller.true_pose

    def advance(self, dt_s: float) -> None:
        """Let ``dt_s`` pass without touching the port (virtual clocks jump, real ones sleep)."""
        link = self._any_link()
        with link.lock:
            link.pump_can()
            link.clock.sleep(dt_s)
            link.sync(self._byte_time_s)

    def unplug(self) -> None:
        """Pull the cable: I/O raises ``SerialException`` until ``replug()``."""
        self._any_link().unplug()

    def replug(self) -> None:
        self._any_link().replug()
