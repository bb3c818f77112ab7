"""The one place for a user's data: where recordings, models, requests and figures go by default.

Owns: choosing the data directory (``--state-dir``, else ``$SUPERSCOUT_STATE_DIR``, else
``$XDG_DATA_HOME/superscout``, else ``~/.local/share/superscout``) and its layout
(``DataLayout``), which the daemon shares with its configured ``paths.state_dir`` so that a
folder means the same on a laptop and on the robot. Every default path of every verb comes
from here. Must never: create folders (the writer does, when it writes) or default to the
current folder, which is often a source checkout.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

#: Overrides the XDG location when no --state-dir is given (a lab's shared data disk, CI).
STATE_DIR_ENV = "SUPERSCOUT_STATE_DIR"
APP_NAME = "superscout"


def default_state_dir(env: Mapping[str, str] | None = None) -> Path:
    """``$SUPERSCOUT_STATE_DIR``, else ``$XDG_DATA_HOME/superscout``, else
    ``~/.local/share/superscout`` (the XDG base directory rule: a relative XDG value is ignored)."""
    env = os.environ if env is None else env
    if env.get(STATE_DIR_ENV):
        return Path(env[STATE_DIR_ENV]).expanduser()
    xdg = env.get("XDG_DATA_HOME", "")
    if xdg and os.path.isabs(xdg):
        return Path(xdg) / APP_NAME
    home = env.get("HOME") or os.path.expanduser("~")
    return Path(home) / ".local" / "share" / APP_NAME


@dataclass(frozen=True)
class DataLayout:
    """The folders and files under one data directory (a user's, or the daemon's state_dir)."""

    root: Path

    @property
    def demos(self) -> Path:
        return self.root / "demos"

    @property
    def models(self) -> Path:
        return self.root / "models"

    @property
    def interventions(self) -> Path:
        return self.root / "interventions"

    @property
    def requests(self) -> Path:
        return self.root / "requests.jsonl"

    @property
    def figures(self) -> Path:
        return self.root / "figures"

    @property
    def quickstart(self) -> Path:
        return self.root / "quickstart"

    @property
    def experiments(self) -> Path:
        return self.root / "experiments"


def data_layout(state_dir: str | os.PathLike | None = None) -> DataLayout:
    """The layout under ``state_dir`` (the global ``--state-dir``), or under the default."""
    root = Path(state_dir).expanduser() if state_dir else default_state_dir()
    return DataLayout(root)
