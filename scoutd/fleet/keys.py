"""Key expressions of the fleet: everything a robot says or answers lives under
``superscout/<robot>/``.

Owns: the one table of key expressions (publications and queryables) and the check that a robot
id or a file name is a single, wildcard-free key chunk. Must never: open a session or know what
the payloads hold.

Publications (JSON): ``status`` (1 Hz and on change), ``event`` (safety, monitor alerts),
``request`` (demonstration requests as they are logged), ``live`` (2 Hz state).
Queryables: ``status``, ``catalog`` (recordings, sidecars, models with sizes and sha256),
``requests``, ``file/<kind>/<name>`` (one chunk per query), ``model/install`` (begin, chunk,
commit), ``command/<name>`` (what the runtime chose to offer, e.g. stop).
"""

from __future__ import annotations

import re

from scoutd.fleet.errors import FleetError

ROOT = "superscout"
ALL_ROBOTS = "*"

STATUS = "status"
EVENT = "event"
REQUEST = "request"
LIVE = "live"
CATALOG = "catalog"
REQUESTS = "requests"
FILE = "file"
INSTALL = "model/install"
COMMAND = "command"

#: Folders of the state directory a robot serves files from (``scoutd.userdata.DataLayout``).
FILE_KINDS = ("demos", "interventions", "models")

_CHUNK = re.compile(r"[A-Za-z0-9_-]{1,64}")
#: File names the recorder, the selection and ``scoutctl train`` write; nothing that could climb
#: out of a folder or be a wildcard.
_FILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,199}")


def check_robot_id(robot: str) -> str:
    if not _CHUNK.fullmatch(robot):
        raise FleetError(
            f"robot id {robot!r} is not usable in the fleet: letters, digits, - and _ only "
            "(at most 64); set fleet.robot_id"
        )
    return robot


def check_file_name(name: str) -> str:
    if not _FILE_NAME.fullmatch(name) or ".." in name:
        raise FleetError(f"file name {name!r} cannot be served over the fleet: letters, digits, . - _ only")
    return name


def robot_key(robot: str, leaf: str) -> str:
    """``superscout/<robot>/<leaf>``; ``robot`` may be ``ALL_ROBOTS`` on the workstation."""
    if robot != ALL_ROBOTS:
        check_robot_id(robot)
    return f"{ROOT}/{robot}/{leaf}"


def file_key(robot: str, kind: str, name: str) -> str:
    if kind not in FILE_KINDS:
        raise FleetError(f"unknown file kind {kind!r}; one of {', '.join(FILE_KINDS)}")
    return robot_key(robot, f"{FILE}/{kind}/{check_file_name(name)}")


def command_key(robot: str, command: str) -> str:
    if not _CHUNK.fullmatch(command):
        raise FleetError(f"command name {command!r}: letters, digits, - and _ only")
    return robot_key(robot, f"{COMMAND}/{command}")


def robot_of(key: str) -> str:
    """The robot id in a key expression under ``superscout/``."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise FleetError(f"{key!r} is not a fleet key (superscout/<robot>/...)")
    return parts[1]
