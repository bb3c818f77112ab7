"""The Super Scout, simulated: a world, a body with sensors, and the controller firmware.

Owns: everything on the robot's side of the wire. Must never: import ``drivers`` or
``scoutd``. Importing this package registers nothing; call ``register_url_handler()`` to make
``serial.serial_for_url("scoutsim://...")`` reach ``sim_backend.protocol_scoutsim``.
"""

from __future__ import annotations

URL_HANDLER_PACKAGE = "sim_backend"


def register_url_handler() -> None:
    """Let pyserial open ``scoutsim://`` URLs. Idempotent: registers the package once."""
    import serial

    if URL_HANDLER_PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(URL_HANDLER_PACKAGE)
