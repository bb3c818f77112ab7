"""The backends every contract test runs against, behind one small interface.

* ``sim``: the emulator in this process through ``scoutsim://`` on virtual time (fast, exact);
* ``pty``: the emulator in a thread on a real pseudo-terminal, in real time, bytes paced at
  38400 baud, reached through its stable symlink like ``/dev/scout``;
* ``can``: a retrofitted Scout in this process on virtual time: the serial emulator for the
  senses, emulated CANSimple wheel controllers on a python-can virtual bus for the wheels, the
  driver a ``MergedBase`` from ``scoutd.robot.open_robot(..., drive="odrive-can")``;
* ``can-realtime``: the same in real time, the CAN emulator on its own thread (only in the
  ``backend`` cases, which every backend must pass);
* ``hardware``: a real Scout, only when ``SCOUT_HW_URL`` names its port (e.g. ``/dev/scout``).
  The robot then really drives: give it 1.5 m of clear floor ahead and to its left.

A backend lets time pass (virtual clocks jump, real ones sleep), tells the true pose when it
knows it, and can pull the cable when it is an emulator. Tests that need the world's geometry
or the cable use ``emulated_backend``, which never includes the hardware; tests of the CAN
wheels' own faults use ``can_backend``.

Where the two drives differ by design, the backend says so instead of the test guessing:
``set_acceleration`` is an AC command to a serial Scout, while the CAN controllers' ramp is
configured on them (the emulated ones use the Scout's default, which the backend checks);
``silence_latches_a_fault`` is true where the wheels' own watchdog stopping them is a fault
the host must reconnect from (an axis error), not a quiet stop.
"""

from __future__ import annotations

import os
import sys
import time
import uuid

import pytest

from drivers.scout import ScoutDriver
from firmware_proto import units
from scoutd.robot import open_robot, sim_url
from sim_backend.pty_server import EmulatorThread

WORLD = "straight-wall"
SEED = 1
HARDWARE_URL_ENV = "SCOUT_HW_URL"


class Backend:
    name = ""
    has_world = False
    silence_latches_a_fault = False
    #: How much later one wheel's command may take effect than the other's. A VM sets both
    #: wheels in one frame; a CAN base sends one frame per axis (see ``CanBackend``).
    wheel_skew_s = 0.0

    def __init__(self) -> None:
        self.driver: ScoutDriver | None = None

    def set_acceleration(self, tenth_in_s2: int) -> None:
        self.driver.set_acceleration(tenth_in_s2)

    def open_driver(self, url: str) -> ScoutDriver:
        self.driver = ScoutDriver.open(url)
        return self.driver

    def let_time_pass(self, dt_s: float) -> None:
        time.sleep(dt_s)

    def true_pose(self):
        """The body's pose in the world (x, y metres, heading radians), or ``None``."""
        return None

    def unplug(self) -> None:
        raise NotImplementedError

    def replug(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        if self.driver is not None:
            try:
                if self.driver.is_connected:
                    self.driver.stop()
            finally:
                self.driver.close()


class InProcessBackend(Backend):
    name = "sim"
    has_world = True

    def __init__(self) -> None:
        super().__init__()
        # A link name shared by every port opened on this URL, so a reconnect finds the same robot.
        url = f"scoutsim://?world={WORLD}&seed={SEED}&virtual=1&link=contract-{uuid.uuid4().hex}"
        self.open_driver(url)
        # Held here so the emulated robot outlives the driver's port across a reconnect.
        self._port = self.driver.link.port

    def let_time_pass(self, dt_s: float) -> None:
        self._port.advance(dt_s)

    def true_pose(self):
        return self._port.true_pose

    def unplug(self) -> None:
        self._port.unplug()

    def replug(self) -> None:
        self._port.replug()


class PtyBackend(Backend):
    name = "pty"
    has_world = True

    def __init__(self) -> None:
        super().__init__()
        self.emulator = EmulatorThread(world=WORLD, seed=SEED).start()
        try:
            self.open_driver(self.emulator.link_path)
        except BaseException:
            self.emulator.stop()
            raise

    def true_pose(self):
        with self.emulator.lock:
            return self.emulator.controller.true_pose

    def unplug(self) -> None:
        self.emulator.close_link()

    def replug(self) -> None:
        self.emulator.restore_link()

    def close(self) -> None:
        try:
            super().close()
        finally:
            self.emulator.stop()


class CanBackend(Backend):
    """A retrofitted Scout: the emulator's serial controller senses, its CAN controllers drive."""

    name = "can"
    has_world = True
    silence_latches_a_fault = True

    def __init__(self, *, virtual: bool = True) -> None:
        super().__init__()
        url = sim_url(
            WORLD,
            seed=SEED,
            virtual=virtual,
            sonar_noise_in=0.0,
            slip=0.0,
            link=f"contract-can-{uuid.uuid4().hex}",
            drive="odrive-can",
        )
        self.robot = open_robot(url)
        self.driver = self.robot.driver
        self._port = self.robot.sim
        self.can_board = self._port.can_board
        self.virtual = virtual
        if not virtual:
            # The two axes' frames go out one after the other, and here the CAN emulator is a
            # thread of this process: it may take the GIL between them and run the other wheel
            # alone for a switch interval (5 ms), twice on a loaded machine. On a real bus the
            # skew is one frame's time, about 0.13 ms at 1 Mbit/s.
            self.wheel_skew_s = 2.0 * sys.getswitchinterval()

    def set_acceleration(self, tenth_in_s2: int) -> None:
        """The CAN controllers' ramp is theirs to configure; check it is the one asked for."""
        axis = self.can_board.right
        wheel_m_s2 = axis.config.max_accel_turns_s2 * abs(axis.mount.metres_per_motor_turn)
        assert wheel_m_s2 == pytest.approx(units.tenth_inches_to_m(tenth_in_s2), rel=1e-9)

    def let_time_pass(self, dt_s: float) -> None:
        self._port.advance(dt_s)

    def true_pose(self):
        return self._port.true_pose

    def unplug(self) -> None:
        self._port.unplug()

    def replug(self) -> None:
        self._port.replug()

    def close(self) -> None:
        self.robot.close()  # zero velocity, idle, then the serial port


class HardwareBackend(Backend):
    name = "hardware"

    def __init__(self, url: str) -> None:
        super().__init__()
        self.open_driver(url)


def _make(name: str) -> Backend:
    if name == "sim":
        return InProcessBackend()
    if name == "pty":
        return PtyBackend()
    if name == "can":
        return CanBackend()
    if name == "can-realtime":
        return CanBackend(virtual=False)
    return HardwareBackend(os.environ[HARDWARE_URL_ENV])


EMULATED = ["sim", "pty", "can"]
ALL_BACKENDS = EMULATED + ["can-realtime"] + (["hardware"] if os.environ.get(HARDWARE_URL_ENV) else [])


@pytest.fixture(params=ALL_BACKENDS)
def backend(request):
    made = _make(request.param)
    yield made
    made.close()


@pytest.fixture(params=EMULATED)
def emulated_backend(request):
    made = _make(request.param)
    yield made
    made.close()


@pytest.fixture(params=["can", "can-realtime"])
def can_backend(request):
    made = _make(request.param)
    yield made
    made.close()


@pytest.fixture
def can_sim_backend():
    """The retrofitted Scout on virtual time only, for figures that are exact there."""
    made = _make("can")
    yield made
    made.close()
