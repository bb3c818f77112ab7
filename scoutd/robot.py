"""Opening the robot for a command: a real Scout behind a serial URL, or the emulator.

Owns: turning ``--robot URL`` / ``--sim --world W`` into a connected ``ScoutDriver`` and the
clock the control loop must run on, and, for the simulator only, the handle that scripted
demonstrators and reports use to read ground truth. This is the one module of ``scoutd`` that
knows a simulator exists; the runtime and learning layers never import it, and nothing here
decides motion.
"""

from __future__ import annotations

import urllib.parse
from dataclasses import dataclass

from drivers.scout import ReplyTimeouts, ScoutDriver
from scoutd.runtime.loop import Clock, SystemClock

DEFAULT_WORLD = "straight-wall"
#: Realistic sensor noise for simulated demonstrations: Polaroid rangers jitter by about an
#: inch; wheels slip a little on a lab floor.
DEFAULT_SIM_SONAR_NOISE_IN = 1.0
DEFAULT_SIM_SLIP = 0.02


@dataclass
class RobotHandle:
    """A connected robot. ``sim`` is the emulator's port (true pose, e-stop) or None."""

    driver: ScoutDriver
    clock: Clock
    url: str
    sim: object | None = None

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


def sim_url(world: str = DEFAULT_WORLD, *, seed: int = 0, virtual: bool = True,
            sonar_noise_in: float = DEFAULT_SIM_SONAR_NOISE_IN, slip: float = DEFAULT_SIM_SLIP,
            link: str | None = None) -> str:
    query = {"world": world, "seed": seed, "virtual": int(virtual), "sonar_noise": sonar_noise_in,
             "slip": slip}
    if link:
        query["link"] = link
    return "scoutsim://?" + urllib.parse.urlencode(query)


def open_robot(url: str, *, watchdog_s: int = 1, reply_timeout_s: float = 1.0) -> RobotHandle:
    """Open ``url`` (device path, socket://, scoutsim://). Raises ``LinkError`` with a one-line
    explanation when the device is missing or busy."""
    driver = ScoutDriver.open(url, watchdog_s=watchdog_s, timeouts=ReplyTimeouts(default_s=reply_timeout_s))
    sim = None
    clock: Clock = SystemClock()
    if url.startswith("scoutsim://"):
        sim = driver.link.port
        clock = sim.clock
    return RobotHandle(driver, clock, url, sim)
