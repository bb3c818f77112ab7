"""The monitor-replay job: a recording fed through a trained model's on-line monitor, as if
the model were driving, and where it would have alerted.

Owns: ``MonitorReplayRequest``, ``replay_recording`` and ``MonitorReplayResult``. Must never:
print, write anything, or move a robot.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from scoutd.jobs.events import Listeners
from scoutd.jobs.request import JobRequest, RequestError


@dataclass(frozen=True)
class MonitorReplayRequest(JobRequest):
    file: str
    model: str

    def validate(self) -> None:
        if not self.file:
            raise RequestError("file", "give the recording (.mcap) to replay")
        if not self.model:
            raise RequestError("--model", "give the model bundle whose monitor to replay it through")


@dataclass(frozen=True)
class MonitorReplayResult:
    alerts: tuple[dict, ...]
    steps: int

    def to_json(self) -> dict[str, Any]:
        return {"alerts": list(self.alerts), "steps": self.steps}


def replay_recording(request: MonitorReplayRequest, listeners: Listeners | None = None) -> MonitorReplayResult:
    """Raises BundleError (no calibration, another robot) or RecordingError, the file named.
    ``listeners`` get a "notice" for an old torch-format bundle."""
    from scoutd.jobs.policy_run import load_checked_bundle
    from scoutd.learning.errors import BundleError
    from scoutd.learning.monitor import OnlineMonitor, replay
    from scoutd.runtime.recording import load_demo_arrays

    bundle = load_checked_bundle(request.model, listeners)
    calibration = bundle.get("monitor") or {}
    if not calibration:
        raise BundleError(f"{request.model}: has no monitor calibration; retrain with this version")
    demo = load_demo_arrays([request.file])
    alerts = []
    for eid, part in demo.episode_slices():
        monitor = OnlineMonitor.from_calibration(calibration)
        for v in replay(monitor, demo.sonar_in[part], demo.t[part]):
            pose = demo.pose[part][v.step].tolist() if demo.pose is not None else None
            alerts.append(
                {
                    "episode": eid,
                    "step": v.step,
                    "t": v.t,
                    "kind": v.kind,
                    "distance": v.distance,
                    "slope": v.slope,
                    "threshold": v.threshold,
                    "pose": pose,
                    "inputs_out": list(v.inputs_out),
                    "values_out": list(v.values_out),
                    "low_out": list(v.low_out),
                    "high_out": list(v.high_out),
                    "description": v.describe(),
                }
            )
    return MonitorReplayResult(tuple(alerts), demo.steps)
