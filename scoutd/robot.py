"""Opening the robot for a command: a real Scout behind a serial URL, or the emulator.

Owns: turning ``--robot URL`` / ``--sim --world W`` (and ``--drive odrive-can``) into a
connected driver and the clock the control loop must run on, and, for the simulator only, the
handle that scripted demonstrators and reports use to read ground truth. With the CAN drive of
a retrofitted Scout the driver is a ``drivers.base.MergedBase``: the serial controller for the
senses, ``drivers.odrive_can.OdriveCanDrive`` for the wheels, whose start-up must reach closed
loop on both axes before ``open_robot`` returns (the axes are then idled until the first motion
command arms them again). This is the one module of ``scoutd`` that knows a simulator
exists; the runtime and learning layers never import it, and nothing here decides motion.
"""

from __future__ import annotations

import math
import urllib.parse
import uuid
from dataclasses import dataclass
from typing import TYPE_CHECKING

from drivers.base import MergedBase
from drivers.odrive_can import CanBusConfig, DriveNotReadyError, OdriveCanDrive
from drivers.scout import ReplyTimeouts, ScoutDriver
from firmware_proto.errors import LinkError
from scoutd.runtime.loop import Clock, SystemClock

if TYPE_CHECKING:
    from sim_backend.protocol_scoutsim import Serial as EmulatorPort

DEFAULT_WORLD = "straight-wall"
#: Realistic sensor noise for simulated demonstrations: Polaroid rangers jitter by about an
#: inch; wheels slip a little on a lab floor.
DEFAULT_SIM_SONAR_NOISE_IN = 1.0
DEFAULT_SIM_SLIP = 0.02
DRIVES = ("serial", "odrive-can")
#: How long start-up may take before both axes report closed loop (an ODrive enters it in
#: tens of milliseconds; heartbeats come every 100 ms).
DEFAULT_CAN_READY_TIMEOUT_S = 2.0
_NEEDS_CAN_SETTINGS = (
    "drive 'odrive-can' needs the CAN settings of the wheel controllers "
    "(CanDriveSettings: interface, channel, node ids, wheel radius, gear ratio)"
)


@dataclass(frozen=True)
class CanDriveSettings:
    """The CAN drive of a retrofitted Scout (the ``[drive]`` keys of ``scoutd.toml``).

    ``interface``/``channel`` are python-can's (socketcan can0, slcan on a serial adapter,
    virtual for tests); node ids, wheel radius (m), gear ratio (motor turns per wheel turn)
    and the sign of a forward motor turn per wheel; ``heartbeat_timeout_s`` is how long a
    missing heartbeat is tolerated before a latched stop.
    """

    interface: str = "socketcan"
    channel: str = "can0"
    right_node_id: int = 0
    left_node_id: int = 1
    wheel_radius_m: float = 0.0825
    gear_ratio: float = 1.0
    right_direction: int = 1
    left_direction: int = -1
    heartbeat_timeout_s: float = 0.3
    bitrate: int | None = None

    def __post_init__(self) -> None:
        CanBusConfig(self.interface, self.channel, self.bitrate)  # raises ValueError by name
        for name in ("right_node_id", "left_node_id"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 63:
                raise ValueError(f"CanDriveSettings.{name} = {value!r}: expected a CANSimple node id 0..63")
        if self.right_node_id == self.left_node_id:
            raise ValueError(f"CanDriveSettings: both wheels have node id {self.right_node_id}; each needs its own")
        for name in ("wheel_radius_m", "gear_ratio", "heartbeat_timeout_s"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float))
                or not (math.isfinite(value) and value > 0)
            ):
                raise ValueError(f"CanDriveSettings.{name} = {value!r}: expected a positive number")
        for name in ("right_direction", "left_direction"):
            if getattr(self, name) not in (1, -1):
                raise ValueError(f"CanDriveSettings.{name} = {getattr(self, name)!r}: expected +1 or -1")

    @classmethod
    def from_drive_section(cls, section) -> CanDriveSettings:
        """From ``scoutd.service.config.DriveSection`` (its ``can_*`` and wheel keys)."""
        return cls(
            interface=section.can_interface,
            channel=section.can_channel,
            right_node_id=section.right_node_id,
            left_node_id=section.left_node_id,
            wheel_radius_m=section.wheel_radius_m,
            gear_ratio=section.gear_ratio,
            right_direction=section.right_direction,
            left_direction=section.left_direction,
            bitrate=section.can_bitrate,
        )


@dataclass
class RobotHandle:
    """A connected robot. ``sim`` is the emulator's port (true pose, e-stop) or None.

    ``driver`` is a ``ScoutDriver``, or a ``MergedBase`` with the CAN drive (same calls)."""

    driver: ScoutDriver | MergedBase
    clock: Clock
    url: str
    sim: EmulatorPort | None = None
    drive: str = "serial"

    @property
    def simulated(self) -> bool:
        return self.sim is not None

    def true_pose(self) -> tuple[float, float, float] | None:
        """Ground truth (x m, y m, heading rad) in simulation, None on a real robot."""
        if self.sim is None:
            return None
        pose = self.sim.true_pose
        return (float(pose[0]), float(pose[1]), float(pose[2]))

    def close(self) -> None:
        self.driver.close()


def sim_url(
    world: str = DEFAULT_WORLD,
    *,
    seed: int = 0,
    virtual: bool = True,
    sonar_noise_in: float = DEFAULT_SIM_SONAR_NOISE_IN,
    slip: float = DEFAULT_SIM_SLIP,
    link: str | None = None,
    drive: str = "serial",
    can_channel: str | None = None,
) -> str:
    """The ``scoutsim://`` URL of an emulated Scout. ``drive="odrive-can"`` (or ``"can"``)
    makes it a retrofitted one, its wheel controllers on the python-can virtual channel
    ``can_channel`` (a fresh unique name when None)."""
    query = {"world": world, "seed": seed, "virtual": int(virtual), "sonar_noise": sonar_noise_in, "slip": slip}
    if link:
        query["link"] = link
    if _drive_name(drive) == "odrive-can":
        query["drive"] = "can"
        query["can_channel"] = can_channel or f"scoutsim-can-{uuid.uuid4().hex[:12]}"
    elif can_channel:
        raise ValueError("sim_url: can_channel needs drive='odrive-can'")
    return "scoutsim://?" + urllib.parse.urlencode(query)


def _drive_name(drive: str) -> str:
    name = "odrive-can" if drive == "can" else drive
    if name not in DRIVES:
        raise ValueError(f"drive = {drive!r}: expected one of {', '.join(DRIVES)}")
    return name


def _sim_options(url: str) -> dict[str, str]:
    return {k: v[-1] for k, v in urllib.parse.parse_qs(urllib.parse.urlsplit(url).query).items()}


def _sim_can_settings(options: dict[str, str], given: CanDriveSettings | None) -> CanDriveSettings:
    """The host side of the emulator's CAN bus: its channel and its wheels' mounting."""
    if given is not None:
        return given
    from sim_backend import protocol_scoutsim as sim  # the one place scoutd looks at the emulator

    right, left = (int(n) for n in (options.get("can_nodes") or "{},{}".format(*sim.DEFAULT_CAN_NODES)).split(","))
    return CanDriveSettings(
        interface="virtual",
        channel=options["can_channel"],
        right_node_id=right,
        left_node_id=left,
        wheel_radius_m=float(options.get("wheel_radius") or sim.DEFAULT_WHEEL_RADIUS_M),
        gear_ratio=float(options.get("gear_ratio") or sim.DEFAULT_GEAR_RATIO),
        right_direction=sim.CAN_RIGHT_DIRECTION,
        left_direction=sim.CAN_LEFT_DIRECTION,
    )


class _EmulatorClock:
    """The drive's clock on virtual time: sleeping lets the emulated controllers run."""

    def __init__(self, port) -> None:
        self._port = port

    def now(self) -> float:
        return self._port.clock.now()

    def sleep(self, dt_s: float) -> None:
        if dt_s > 0:
            self._port.advance(dt_s)


def open_robot(
    url: str,
    *,
    watchdog_s: int = 1,
    reply_timeout_s: float = 1.0,
    drive: str | None = None,
    can: CanDriveSettings | None = None,
    ready_timeout_s: float = DEFAULT_CAN_READY_TIMEOUT_S,
) -> RobotHandle:
    """Open ``url`` (device path, socket://, scoutsim://). Raises ``LinkError`` with a one-line
    explanation when the device is missing or busy.

    ``drive`` "serial" (the Scout controller drives its wheels) or "odrive-can" (CAN wheel
    controllers per ``can``); None takes it from a ``scoutsim://`` URL's ``drive`` option and
    is "serial" otherwise. With "odrive-can" the start-up sequence runs before this returns;
    ``LinkError`` says so if the axes do not report closed loop within ``ready_timeout_s``.
    On a real robot, "odrive-can" needs ``can``; in the emulator it defaults to the emulator's.
    """
    is_sim = url.startswith("scoutsim://")
    options = _sim_options(url) if is_sim else {}
    sim_drive = "odrive-can" if options.get("drive") == "can" else "serial"
    kind = sim_drive if drive is None else _drive_name(drive)
    if is_sim and kind != sim_drive:
        raise ValueError(
            f"drive {kind!r} does not match the emulator's ({sim_drive!r}); "
            f"build the URL with sim_url(..., drive={kind!r})"
        )
    if kind == "odrive-can" and not is_sim and can is None:
        raise ValueError(_NEEDS_CAN_SETTINGS)  # before the serial link opens
    driver = ScoutDriver.open(url, watchdog_s=watchdog_s, timeouts=ReplyTimeouts(default_s=reply_timeout_s))
    sim = None
    clock: Clock = SystemClock()
    if is_sim:
        link = driver.link
        if link is None:  # down again already: nothing to drive
            driver.close()
            raise LinkError(f"{url}: the emulator's link went down while opening; try again")
        sim = link.port
        clock = sim.clock
    if kind == "serial":
        return RobotHandle(driver, clock, url, sim)
    try:
        settings = _sim_can_settings(options, can) if is_sim else can
        if settings is None:
            raise ValueError(_NEEDS_CAN_SETTINGS)
        base = _open_can_base(driver, settings, sim, ready_timeout_s)
    except BaseException:
        driver.close()
        raise
    return RobotHandle(base, clock, url, sim, drive="odrive-can")


def _open_can_base(sensing: ScoutDriver, settings: CanDriveSettings, sim, ready_timeout_s: float) -> MergedBase:
    virtual_time = sim is not None and sim.virtual_time
    bus = CanBusConfig(settings.interface, settings.channel, settings.bitrate)
    drive = OdriveCanDrive(
        bus,
        settings.right_node_id,
        settings.left_node_id,
        settings.wheel_radius_m,
        settings.gear_ratio,
        settings.right_direction,
        settings.left_direction,
        settings.heartbeat_timeout_s,
        clock=_EmulatorClock(sim) if virtual_time else None,
    )
    try:
        drive.wait_ready(ready_timeout_s)
    except (DriveNotReadyError, LinkError) as exc:  # unready, or silent past the heartbeat timeout
        drive.close()
        raise LinkError(
            f"the CAN wheel controllers on {settings.interface}:{settings.channel} did not "
            f"reach closed loop: {exc}; check their power, node ids "
            f"({settings.right_node_id} right, {settings.left_node_id} left) and errors"
        ) from exc
    except BaseException:
        drive.close()
        raise
    # Armed once to prove both controllers answer, then idle until the first motion command
    # (MergedBase arms them again): an armed axis that nobody commands trips its watchdog.
    drive.stop()
    return MergedBase(sensing, drive, ready_timeout_s=ready_timeout_s)
