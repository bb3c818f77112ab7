"""The fleet's errors: one sentence each, saying what was wrong and what to do.

Owns: ``FleetError`` and its kinds. Must never: carry a traceback to the user (front ends print
``str(error)`` and exit non-zero).
"""

from __future__ import annotations

from firmware_proto.errors import ScoutError


class FleetError(ScoutError):
    """The fleet could not do what was asked."""


class FleetConfigError(FleetError):
    """The ``[fleet]`` settings cannot be used (names the key)."""


class TransferError(FleetError):
    """A file transfer failed: hash mismatch, a robot gone mid-transfer, a refused name."""
