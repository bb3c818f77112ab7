"""From the ``[fleet]`` section to a Zenoh session configuration.

Owns: ``FleetSettings`` (one frozen, checked value the robot side and the workstation side are
built from), reading the credentials file, and ``zenoh_config``: peer mode, explicit endpoints
only (multicast and gossip scouting off, so a robot talks to exactly the peers it was told
about), no shared memory (every byte goes over the link, as between hosts), fast
reconnection, user/password authentication and mutual TLS when configured, and on
a robot with ``operators`` named, Zenoh's own access control (``robot_access_control``): every
authenticated peer may read, only the operators may install a model or run a command.
Must never: open a session or a port (the robot and workstation modules do), or accept a
credentials file other users can read.
"""

from __future__ import annotations

import json
import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from scoutd.fleet import keys
from scoutd.fleet.errors import FleetConfigError, FleetError
from scoutd.fleet.keys import check_robot_id
from scoutd.runtime.recorder import default_robot_id

if TYPE_CHECKING:
    import zenoh

    from scoutd.service.config import FleetSection

#: Reconnection schedule towards ``connect`` endpoints: a peer that comes back is found within
#: the 3 s the partition row (24) allows, without hammering a peer that stays away.
RECONNECT_FIRST_MS = 200
RECONNECT_MAX_MS = 1000

#: The link protocols ``fleet.listen`` and ``fleet.connect`` accept (``scoutd.service.config``):
#: a peer on any of them is a member (it passed the authentication its link asks for).
LINK_PROTOCOLS = ("tcp", "tls", "quic", "udp")
#: What every member may ask a robot for and subscribe to. The robot is a wildcard because the
#: workstation asks all robots at once (``superscout/*/status``); Zenoh allows a message only
#: when a rule's key expression includes the message's whole key, so a query for
#: ``superscout/**`` (which would reach the install and the commands) is refused to everyone.
MEMBER_QUERIES = (keys.STATUS, keys.CATALOG, keys.REQUESTS, f"{keys.FILE}/**")
MEMBER_SUBSCRIPTIONS = (keys.STATUS, keys.EVENT, keys.REQUEST, keys.LIVE)
#: What only ``fleet.operators`` may ask a robot for.
OPERATOR_QUERIES = (keys.INSTALL, f"{keys.COMMAND}/*")


OPERATORS_NEED_CREDENTIALS = (
    "fleet.operators: names who may install models and stop robots, but without credentials no peer "
    "has a name; set fleet.user and fleet.password_file, or TLS (docs/fleet.md)"
)


@dataclass(frozen=True)
class FleetSettings:
    """Who this node is in the fleet and how it reaches the others."""

    robot_id: str
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    user: str = ""
    password_file: str = ""
    tls_root_ca: str = ""
    tls_certificate: str = ""
    tls_private_key: str = ""
    #: User names (user/password) or certificate common names (TLS) allowed to install models
    #: and run commands on a robot; empty: every authenticated peer.
    operators: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        try:
            check_robot_id(self.robot_id)
        except FleetError as exc:
            raise FleetConfigError(f"fleet.robot_id: {exc}") from None
        if bool(self.user) != bool(self.password_file):
            raise FleetConfigError("fleet.user and fleet.password_file: authentication needs both, or neither")
        tls = (self.tls_root_ca, self.tls_certificate, self.tls_private_key)
        if any(tls) and not all(tls):
            raise FleetConfigError(
                "fleet.tls_root_ca, fleet.tls_certificate, fleet.tls_private_key: TLS needs all three, or none"
            )
        if self.operators and not (self.user or any(tls)):
            raise FleetConfigError(OPERATORS_NEED_CREDENTIALS)

    @property
    def authenticated(self) -> bool:
        return bool(self.user)

    @property
    def tls(self) -> bool:
        return bool(self.tls_root_ca)


def settings_from_section(section: FleetSection, *, robot_id: str | None = None) -> FleetSettings:
    """The settings of a loaded ``[fleet]`` section; the robot id defaults to the host name.

    Raises:
        FleetConfigError: the host name is not a usable robot id (set fleet.robot_id).
    """
    name = robot_id or section.robot_id or default_robot_id()
    return FleetSettings(
        robot_id=name,
        listen=tuple(section.listen),
        connect=tuple(section.connect),
        user=section.user,
        password_file=section.password_file,
        tls_root_ca=section.tls_root_ca,
        tls_certificate=section.tls_certificate,
        tls_private_key=section.tls_private_key,
        operators=tuple(section.operators),
    )


def own_password(settings: FleetSettings) -> str:
    """This node's password: the ``user:password`` line for ``settings.user``.

    Raises:
        FleetConfigError: the file is missing, readable by others, or lacks the user.
    """
    path = Path(settings.password_file)
    try:
        mode = path.stat().st_mode
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise FleetConfigError(
            f"fleet.password_file: {path}: cannot be read ({exc.strerror or exc}); "
            "create it with one user:password line per fleet member, mode 0600"
        ) from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise FleetConfigError(
            f"fleet.password_file: {path} can be read by other users (mode {stat.S_IMODE(mode):04o}); chmod 600 {path}"
        )
    for line in lines:
        user, sep, password = line.strip().partition(":")
        if sep and user == settings.user and password:
            return password
    raise FleetConfigError(
        f"fleet.password_file: {path} has no line {settings.user}:PASSWORD for fleet.user = {settings.user!r}; add one"
    )


def _check_readable(key: str, value: str) -> None:
    if not os.access(value, os.R_OK):
        raise FleetConfigError(f"fleet.{key}: {value} cannot be read; check the path and its permissions")


def robot_access_control(settings: FleetSettings) -> dict:
    """Zenoh's ``access_control`` section for a robot whose installs and commands only
    ``settings.operators`` may use; everything else is refused by default.

    User names are known to a robot only for links the workstation opened (Zenoh's user/password
    check runs on the listening side), certificate common names on every TLS link.
    """
    robot = settings.robot_id
    member_rules = ["member-queries", "member-subscriptions", "robot-sends"]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "member-queries",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["query"],
                "key_exprs": [keys.robot_key(keys.ALL_ROBOTS, leaf) for leaf in MEMBER_QUERIES],
            },
            {
                "id": "member-subscriptions",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["declare_subscriber"],
                "key_exprs": [keys.robot_key(keys.ALL_ROBOTS, leaf) for leaf in MEMBER_SUBSCRIPTIONS],
            },
            {
                "id": "robot-sends",
                "permission": "allow",
                "flows": ["egress"],
                "messages": ["put", "reply", "declare_queryable"],
                "key_exprs": [keys.robot_key(robot, "**")],
            },
            {
                "id": "operator-queries",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["query"],
                "key_exprs": [keys.robot_key(keys.ALL_ROBOTS, leaf) for leaf in OPERATOR_QUERIES],
            },
        ],
        "subjects": [
            {"id": "members", "link_protocols": list(LINK_PROTOCOLS)},
            {"id": "operators-by-user", "usernames": list(settings.operators)},
            {"id": "operators-by-certificate", "cert_common_names": list(settings.operators)},
        ],
        "policies": [
            {"id": "members-read", "rules": member_rules, "subjects": ["members"]},
            {
                "id": "operators-install-and-command",
                "rules": ["operator-queries"],
                "subjects": ["operators-by-user", "operators-by-certificate"],
            },
        ],
    }


def zenoh_config(settings: FleetSettings, *, robot: bool = False) -> zenoh.Config:
    """A peer-mode Zenoh configuration for ``settings``; a ``robot`` with ``operators`` named
    enforces them with Zenoh's access control.

    Raises:
        FleetConfigError: a credentials or certificate file cannot be used.
    """
    import zenoh

    config = zenoh.Config()

    def put(key: str, value) -> None:
        config.insert_json5(key, json.dumps(value))

    put("mode", "peer")
    put("listen/endpoints", list(settings.listen))
    put("connect/endpoints", list(settings.connect))
    put("connect/timeout_ms", -1)  # keep trying a peer that is down; never give up
    put("connect/exit_on_failure", False)  # a robot starts with the workstation away
    put(
        "connect/retry",
        {"period_init_ms": RECONNECT_FIRST_MS, "period_max_ms": RECONNECT_MAX_MS, "period_increase_factor": 2},
    )
    put("scouting/multicast/enabled", False)
    put("scouting/gossip/enabled", False)
    # Robots and the workstation are different hosts, so Zenoh's same-host shortcut (large
    # payloads handed over in a shared-memory pool under /dev/shm) never helps a real fleet; on
    # one host it costs each session a 16 MiB pool whose pages a fresh robot first touches while
    # answering its first chunks (the slow first pull bench/fleet_scale.py saw), and it would
    # let a bench on loopback measure a path no fleet takes. Every byte goes over the link.
    put("transport/shared_memory/enabled", False)
    if settings.authenticated:
        put(
            "transport/auth/usrpwd",
            {"user": settings.user, "password": own_password(settings), "dictionary_file": settings.password_file},
        )
    if settings.tls:
        for key in ("tls_root_ca", "tls_certificate", "tls_private_key"):
            _check_readable(key, getattr(settings, key))
        put(
            "transport/link/tls",
            {
                "root_ca_certificate": settings.tls_root_ca,
                "listen_certificate": settings.tls_certificate,
                "listen_private_key": settings.tls_private_key,
                "connect_certificate": settings.tls_certificate,
                "connect_private_key": settings.tls_private_key,
                "enable_mtls": True,  # a peer without a certificate of the fleet's CA cannot link
            },
        )
    if robot and settings.operators:
        put("access_control", robot_access_control(settings))
    return config


def open_session(settings: FleetSettings, *, robot: bool = False) -> zenoh.Session:
    """Open the Zenoh session (this is where ports open); ``robot`` as in ``zenoh_config``.

    Raises:
        FleetError: Zenoh refused (an endpoint in use, a bad certificate): one sentence.
    """
    import zenoh

    config = zenoh_config(settings, robot=robot)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise FleetError(
            f"cannot join the fleet as {settings.robot_id} (listen {list(settings.listen)}, "
            f"connect {list(settings.connect)}): {exc}; check the [fleet] endpoints and files"
        ) from None
