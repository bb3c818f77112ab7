"""An emulated robot of the fleet in its own process: a FleetNode on a state directory, driven
by JSON lines on stdin (one reply line each on stdout).

Run as ``python tests/fleet/robot_process.py SETTINGS_JSON STATE_DIR``. Commands:
``{"op": "request"}`` logs a demonstration request (as the runtime does) and offers it;
``{"op": "alert"}`` offers a monitor alert; ``{"op": "record", "source": PATH, "name": NAME}``
finishes a new recording in demos/ (as the recorder's rename would); ``{"op": "next_run"}``
loads every installed model as the next ``scoutctl run`` would and steps its policy once;
``{"op": "state"}`` reports requests, models, stop commands received and queue drops;
``{"op": "quit"}`` leaves the fleet.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from scoutd.durable import atomic_write
from scoutd.fleet.config import FleetSettings
from scoutd.fleet.robot import FleetNode
from scoutd.learning.bundle import (
    check_bundle_against_robot,
    load_bundle,
    policy_from_bundle,
)
from scoutd.runtime.requests import RequestsLog
from scoutd.userdata import DataLayout


def main() -> None:
    settings = FleetSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(sys.argv[1]).items()})
    layout = DataLayout(Path(sys.argv[2]))
    requests = RequestsLog(layout.requests)
    stops: list[int] = []

    def status() -> dict:
        return {"mode": "idle", "safety": "ok", "battery_v": 12.6, "loop": {"late_ticks": 0}, "model_path": None}

    def stop() -> str:
        stops.append(1)
        return "stopped"

    node = FleetNode(settings, layout.root, status, commands={"stop": stop}).start()
    print(json.dumps({"ready": settings.robot_id}), flush=True)
    for line in sys.stdin:
        command = json.loads(line)
        op = command["op"]
        reply: dict = {"op": op}
        if op == "request":
            request_id = requests.open_request(
                kind="monitor-alert",
                host_monotonic_s=0.0,
                pose=[0.0, 0.0, 0.0],
                sensor_history=[],
                model="wall.safetensors",
            )
            node.offer_request(next(r for r in requests.entries() if r["id"] == request_id))
            reply["id"] = request_id
        elif op == "alert":
            node.offer_event("monitor-alert", {"n": command.get("n", 0)})
        elif op == "record":
            target = layout.demos / command["name"]
            layout.demos.mkdir(parents=True, exist_ok=True)
            data = Path(command["source"]).read_bytes()
            atomic_write(target, lambda out, data=data: out.write(data))
        elif op == "next_run":
            runs = {}
            for path in sorted(layout.models.glob("*.safetensors")):
                bundle = load_bundle(path)
                check_bundle_against_robot(bundle, str(path))
                wheels = policy_from_bundle(bundle).step(np.full(16, 40.0), 0.0)
                runs[path.name] = [float(w) for w in wheels]
            reply["runs"] = runs
        elif op == "state":
            reply.update(
                requests=[r["id"] for r in requests.entries()],
                models=sorted(p.name for p in layout.models.glob("*")) if layout.models.is_dir() else [],
                stops=len(stops),
                dropped=node.dropped,
                error=repr(node.error) if node.error else None,
            )
        elif op == "quit":
            node.close()
            print(json.dumps(reply), flush=True)
            return
        print(json.dumps(reply), flush=True)


if __name__ == "__main__":
    main()
