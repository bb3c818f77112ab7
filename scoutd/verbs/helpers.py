"""Small helpers shared by the verbs and the daemon: session file names, the software version.

Owns: those, the on-alert vocabulary and the lazy import of verb functions. Must never: grow into a grab bag; anything with logic of its own
gets its own module.
"""

from __future__ import annotations

import importlib
import time
from pathlib import Path

#: What an on-line monitor alert does during ``scoutctl run`` (the daemon's [monitor] section too).
ON_ALERT = ("stop", "slow", "continue")


def lazy(module: str, name: str):
    """``module.name`` imported on first call: the parser stays quick (torch takes seconds to
    import, and ``scoutctl stop`` must not wait for it)."""

    def call(*args, **kwargs):
        return getattr(importlib.import_module(module), name)(*args, **kwargs)

    call.__name__ = name
    return call


def software_version() -> str:
    try:
        from importlib.metadata import version

        return version("superscout")
    except Exception:
        return "0+unknown"


def new_session_path(out_dir: Path, stem: str, suffix: str = ".mcap") -> Path:
    """A fresh ``<stem>-<date>-<time>[-n]<suffix>`` in ``out_dir`` (created if missing)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    base = f"{stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    path = out_dir / f"{base}{suffix}"
    n = 1
    while path.exists():
        n += 1
        path = out_dir / f"{base}-{n}{suffix}"
    return path


#: What to install for the verbs that train (the robot's base install has no torch).
TRAIN_EXTRA_HINT = "pip install 'superscout[train]'"


def require_torch(verb: str) -> None:
    """Refuse, before any work starts, a verb that trains where torch is not installed.

    Raises:
        LearningError: torch is missing, with the command that adds it.
    """
    import importlib.util

    from scoutd.learning.errors import LearningError

    if importlib.util.find_spec("torch") is None:
        raise LearningError(f"{verb} trains networks and needs torch, which this install does not have: "
                            f"{TRAIN_EXTRA_HINT} (running a model on the robot needs only the base install)")
