"""The backends every contract test runs against, behind one small interface.

* ``sim``: the emulator in this process through ``scoutsim://`` on virtual time (fast, exact);
* ``pty``: the emulator in a thread on a real pseudo-terminal, in real time, bytes paced at
  38400 baud, reached through its stable symlink like ``/dev/scout``;
* ``hardware``: a real Scout, only when ``SCOUT_HW_URL`` names its port (e.g. ``/dev/scout``).
  The robot then really drives: give it 1.5 m of clear floor ahead and to its left.

A backend lets time pass (virtual clocks jump, real ones sleep), tells the true pose when it
knows it, and can pull the cable when it is an emulator. Tests that need the world's geometry
or the cable use ``emulated_backend``, which never includes the hardware.
"""

from __future__ import annotations

import os
import time
import uuid

import pytest

from drivers.scout import ScoutDriver
from sim_backend.pty_server import EmulatorThread

WORLD = "straight-wall"
SEED = 1
HARDWARE_URL_ENV = "SCOUT_HW_URL"


class Backend:
    name = ""
    has_world = False

    def __init__(self) -> None:
        self.driver: ScoutDriver | None = None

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
    return HardwareBackend(os.environ[HARDWARE_URL_ENV])


EMULATED = ["sim", "pty"]
ALL_BACKENDS = EMULATED + (["hardware"] if os.environ.get(HARDWARE_URL_ENV) else [])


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
