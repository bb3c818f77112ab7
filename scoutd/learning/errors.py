"""Errors of the learning pipeline (views, selection, training, bundles, monitor).

Owns: ``LearningError`` and ``BundleError``. Must never: carry behaviour beyond describing what
went wrong and what the user should change.
"""

from __future__ import annotations

from firmware_proto.errors import ScoutError


class LearningError(ScoutError, ValueError):
    """Demonstration data or a learning parameter that the method cannot work with.

    The message always says what was wrong and which parameter or data to change.
    """


class BundleError(LearningError):
    """A policy bundle file that is torn, corrupt, of another format, or inconsistent."""


class PolicyError(LearningError):
    """The policy network produced (or was fed) a non-finite value; the robot must stop."""
