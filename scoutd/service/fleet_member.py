"""The daemon as a member of the fleet: ``scoutd`` joins when its ``[fleet]`` section names
endpoints, and leaves when it stops.

Owns: starting the robot side of the fleet (``scoutd.fleet.robot.FleetNode``) for the daemon,
the status it publishes (mode, safety, battery, loop health, the running model), the loop
listener that offers safety and monitor events and a 2 Hz live state, handing requests to the
fleet as the run logs them, and the one command offered over the fleet (stop, the daemon's own
stop). Must never: block the loop thread beyond a deque append (the node publishes on a thread
of its own), stop the daemon because the fleet could not start (one log line, the daemon runs
on alone), or offer anything that starts motion.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from scoutd.fleet.config import settings_from_section
from scoutd.fleet.errors import FleetError
from scoutd.fleet.robot import LIVE_PERIOD_S, FleetNode
from scoutd.jobs.events import JobEvent
from scoutd.runtime.loop import ControlLoop, Tick
from scoutd.service.config import FleetSection
from scoutd.service.logfmt import kv

log = logging.getLogger("scoutd.daemon")

#: What a request carries over the fleet: the log's line without its sensor history (kept on
#: the robot, fetched with its recording).
REQUEST_FIELDS = ("id", "kind", "unix_s", "pose", "model", "detail")


def loop_health(loop: ControlLoop | None) -> dict[str, Any] | None:
    """The loop's counters as ``status`` shows them (the socket's status and the fleet's)."""
    if loop is None:
        return None
    stats = loop.stats
    return {
        "ticks": stats.ticks,
        "late_ticks": stats.late_ticks,
        "rate_hz": round(stats.achieved_rate_hz(), 2),
        "link_errors": stats.link_errors,
        "reconnects": stats.reconnects,
        "resends_per_min": loop.resends_per_min(),
        "stale_recovered": stats.stale_recovered,
    }


class FleetTickListener:
    """A loop listener: safety and monitor events go to the fleet at once, the state at 2 Hz.
    Runs on the loop thread, so it only drops values into the node's queues."""

    def __init__(self, node: FleetNode) -> None:
        self.node = node
        self._next_live_s = float("-inf")

    def on_tick(self, tick: Tick) -> None:
        for event in tick.events:
            self.node.offer_event(event.kind, event.detail)
        if tick.host_monotonic_s >= self._next_live_s and tick.state is not None:
            self._next_live_s = tick.host_monotonic_s + LIVE_PERIOD_S
            self.node.offer_live(
                {"index": tick.index, "source": tick.source, "latched": tick.latched, "state": tick.state.to_dict()}
            )


def offer_logged_request(node: FleetNode, event: JobEvent) -> None:
    """A job listener's half: a run's ``request`` event (a request just appended to the log)."""
    if event.kind == "request":
        record = event.detail.get("record") or {}
        node.offer_request({k: record.get(k) for k in REQUEST_FIELDS} | {"status": "open"})


def join_fleet(
    section: FleetSection,
    state_dir: Path,
    status: Callable[[], Mapping[str, Any]],
    stop: Callable[[], str],
    on_failure: Callable[[str], None] | None = None,
) -> FleetNode | None:
    """The started node, or None: no ``[fleet]`` endpoints (no port opened), or the fleet could
    not be joined (one log line, and ``on_failure(why)``; the daemon runs on without it)."""
    if not section.configured:
        return None
    try:
        node = FleetNode(settings_from_section(section), state_dir, status, commands={"stop": stop})
        node.start()
    except FleetError as exc:
        log.error(
            kv(
                event="fleet_failed",
                error=str(exc),
                hint="the daemon runs on without the fleet; under the systemd unit, allow AF_INET and the "
                "fleet's addresses (systemd/README.md, when to loosen it)",
            )
        )
        if on_failure is not None:
            on_failure(str(exc))
        return None
    log.info(kv(event="fleet_joined", robot=node.robot, listen=list(section.listen), connect=list(section.connect)))
    return node
