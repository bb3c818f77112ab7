"""scoutctl run, monitor and requests: the policy drives, the monitor fires on a situation it
never saw and stays quiet on a clean run, alerts stop the robot and become requests, a
hand-over records a tagged intervention that closes its request and feeds retraining."""

from __future__ import annotations

import json

import numpy as np
import pytest

from firmware_proto.framing import Frame, FrameFinder
from firmware_proto.messages import MessageType, decode_command
from scoutd.jobs.policy_run import PolicyRun, RunOptions
from scoutd.learning.bundle import load_bundle, write_bundle
from scoutd.robot import open_robot, sim_url
from scoutd.runtime.loop import ConnectSettings, ControlLoop
from scoutd.runtime.recording import open_recording
from scoutd.runtime.requests import RequestsLog
from scoutd.runtime.safety import SafetyLayer
from sim_backend.world import World


def test_clean_run_follows_the_wall_and_stays_quiet(wall_model, run_cli, tmp_path):
    code, out, err = run_cli(
        "run",
        wall_model,
        "--sim",
        "--duration",
        "40",
        "--json",
        "--requests",
        tmp_path / "req.jsonl",
        "--plot",
        tmp_path / "fig",
    )
    assert code == 0, err
    summary = json.loads(out)
    m = summary["metrics"]
    assert m["alerts"] == 0 and m["collisions"] == 0 and not m["failed"]
    assert m["positional_error_m"] < 0.2 and m["progress_m"] > 3.0
    assert [p.name for p in (tmp_path / "fig").glob("*.png")] == [summary["plot"].split("/")[-1]]
    assert RequestsLog(tmp_path / "req.jsonl").entries() == []


def test_monitor_fires_when_the_wall_ends_and_logs_a_request(wall_model, run_cli, tmp_path):
    requests = tmp_path / "req.jsonl"
    code, out, err = run_cli(
        "run", wall_model, "--sim", "--world", "wall-ends", "--duration", "60", "--json", "--requests", requests
    )
    assert code == 0, err
    summary = json.loads(out)
    assert summary["metrics"]["alerts"] >= 1
    wall_end_x = max(max(x1, x2) for x1, y1, x2, y2 in World.load("wall-ends").walls if abs(y1 - y2) < 1e-9)
    first = summary["alerts"][0]
    assert first["true_pose"][0] > wall_end_x - 1.0  # fired where the wall ends, not before
    # The alert stopped the robot: the metrics cover what the network drove, so a robot held
    # still by its monitor is not counted as failing to make progress.
    assert not summary["metrics"]["failed"] and summary["metrics"]["steps"] < 600
    entries = RequestsLog(requests).open_requests()
    assert len(entries) == summary["metrics"]["alerts"]
    assert entries[0]["model"] == str(wall_model) and len(entries[0]["sensor_history"]) >= 2
    code, out, err = run_cli("requests", "--requests", requests, "--json")
    assert code == 0 and [r["id"] for r in json.loads(out)] == [e["id"] for e in entries]


def test_an_alert_stops_the_robot(wall_model, tmp_path):
    robot = open_robot(sim_url("wall-ends", seed=5, link="run-alert-stop"))
    sent = []
    finder = FrameFinder()
    robot.driver.add_tap(
        lambda d, data, t: (
            sent.extend(decode_command(e) for e in finder.feed(data) if isinstance(e, Frame)) if d == "tx" else None
        )
    )
    try:
        world = World.load("wall-ends")
        robot.sim.robot.place(world.task_start("wall-follow-left"))
        loop = ControlLoop(robot.driver, SafetyLayer(), clock=robot.clock, connect=ConnectSettings(zero_odometry=True))
        run = PolicyRun(
            loop,
            load_bundle(wall_model),
            str(wall_model),
            RunOptions(duration_s=60, on_alert="stop", requests_path=tmp_path / "r.jsonl", task="wall-follow-left"),
            true_pose=robot.true_pose,
        )
        marker = {"vm_at_alert": None}
        original = run._alert

        def alert(tick, verdict, history):
            original(tick, verdict, history)
            if marker["vm_at_alert"] is None:
                marker["vm_at_alert"] = sum(1 for c in sent if c.TYPE == MessageType.VM)

        run._alert = alert
        run.run()
    finally:
        robot.close()
    assert marker["vm_at_alert"] is not None, "the monitor never fired"
    vms = [c for c in sent if c.TYPE == MessageType.VM]
    after = vms[marker["vm_at_alert"] :]
    assert after and all((c.right_wheel, c.left_wheel) == (0, 0) for c in after)


def test_handover_records_an_intervention_that_closes_the_request_and_retrains(
    wall_model, wall_demo, run_cli, tmp_path
):
    requests, record = tmp_path / "req.jsonl", tmp_path / "interventions"
    code, out, err = run_cli(
        "run",
        wall_model,
        "--sim",
        "--world",
        "wall-ends",
        "--duration",
        "60",
        "--json",
        "--requests",
        requests,
        "--handover",
        "scripted",
        "--handover-time",
        "8",
        "--record",
        record,
    )
    assert code == 0, err
    summary = json.loads(out)
    assert summary["interventions"], summary
    files = list(record.glob("*.mcap"))
    rec = open_recording(files[0])
    episodes = list(rec.episodes.values())
    assert episodes and "intervention" in episodes[0].tags
    closed = [e for e in RequestsLog(requests).entries() if e["status"] == "closed"]
    assert {e["id"] for e in closed} == {i["request_id"] for i in summary["interventions"]}

    base = tmp_path / "base.pt"
    appended = tmp_path / "appended.pt"
    assert (
        run_cli("train", wall_demo, "--out", base, "--seeds", "1", "--epochs", "3", "--selection", "none", "--json")[0]
        == 0
    )
    code, out, err = run_cli(
        "train",
        wall_demo,
        "--append",
        record,
        "--out",
        appended,
        "--seeds",
        "1",
        "--epochs",
        "3",
        "--selection",
        "none",
        "--json",
    )
    assert code == 0, err
    grown = json.loads(out)
    assert str(files[0]) in grown["files"]
    assert grown["train_steps"] + grown["val_steps"] > 1350


def test_a_bundle_with_nan_weights_is_refused(wall_model, run_cli, tmp_path):
    bundle = load_bundle(wall_model)
    bundle["weights"][-1]["bias"] = np.full_like(bundle["weights"][-1]["bias"], np.nan)
    broken = write_bundle(tmp_path / "nan.safetensors", bundle)
    code, out, err = run_cli("run", broken, "--sim", "--duration", "10")
    assert code != 0 and "nan.safetensors" in err and "non-finite" in err


def test_a_model_whose_output_overflows_stops_the_robot_with_one_clear_error(wall_model, run_cli, tmp_path):
    bundle = load_bundle(wall_model)
    # Finite weights whose products overflow to infinity: only the running policy can see it.
    bundle["weights"][-1]["weight"] = np.full_like(bundle["weights"][-1]["weight"], 1e308)
    broken = write_bundle(tmp_path / "overflow.safetensors", bundle)
    code, out, err = run_cli("run", broken, "--sim", "--duration", "10")
    assert code != 0
    lines = err.strip().splitlines()
    assert "non-finite" in lines[-1] and "stopped" in lines[-1]


def test_a_torn_model_is_refused_before_the_robot_is_touched(wall_model, run_cli, tmp_path):
    torn = tmp_path / "torn.pt"
    torn.write_bytes(wall_model.read_bytes()[:500])
    code, out, err = run_cli("run", torn, "--robot", "/dev/definitely-not-a-robot")
    assert code != 0
    assert "torn.pt" in err and "definitely-not-a-robot" not in err  # failed on the bundle, never opened the port


def test_the_handover_gamepad_is_the_one_device_names(wall_model, run_cli, tmp_path):
    """Found by a user: the error said "pass its path", but run had only a hidden --device that
    nothing read."""
    missing = tmp_path / "no-such-event-device"
    code, out, err = run_cli(
        "run", wall_model, "--sim", "--handover", "gamepad", "--device", missing, "--duration", "1"
    )
    assert code != 0 and f"no gamepad at {missing}" in err
    code, out, err = run_cli("run", wall_model, "--sim", "--device", missing, "--duration", "1")
    assert code != 0 and "--device: names the gamepad of --handover gamepad" in err


def test_monitor_verb_replays_a_recording(wall_model, wall_demo, run_cli):
    code, out, err = run_cli("monitor", wall_demo, "--model", wall_model, "--json")
    assert code == 0, err
    alerts = json.loads(out)
    assert isinstance(alerts, list)
    for a in alerts:
        assert a["kind"] in ("degrading", "out_of_range", "envelope") and a["distance"] >= 0


def test_the_run_reports_the_intervention_while_a_person_has_control(wall_model, tmp_path):
    from scoutd.runtime.demo import RecordingListener
    from scoutd.runtime.recorder import Recorder
    from scoutd.runtime.sources import ScriptedSource
    from sim_backend.demonstrators import make_demonstrator
    from sim_backend.world import Pose

    robot = open_robot(sim_url("wall-ends", seed=6, link="run-handover-mode"))
    try:
        world = World.load("wall-ends")
        robot.sim.robot.place(world.task_start("wall-follow-left"))
        loop = ControlLoop(robot.driver, SafetyLayer(), clock=robot.clock, connect=ConnectSettings(zero_odometry=True))
        person = ScriptedSource(
            lambda n: make_demonstrator("wall-follow-left", world, 9 + n), lambda: Pose(*robot.true_pose())
        )
        listener = RecordingListener(Recorder(tmp_path / "i.mcap", {}, clock=robot.clock.now))
        loop.add_listener(listener)
        run = PolicyRun(
            loop,
            load_bundle(wall_model),
            str(wall_model),
            RunOptions(
                duration_s=50,
                on_alert="stop",
                requests_path=tmp_path / "r.jsonl",
                handover=person,
                handover_time_s=3.0,
                recorder_listener=listener,
                task="wall-follow-left",
            ),
            true_pose=robot.true_pose,
        )
        modes = []
        loop.add_listener(type("M", (), {"on_tick": lambda self, t: modes.append(run.in_handover)})())
        run.run()
    finally:
        robot.close()
    assert run.interventions and any(modes) and not all(modes)
    assert run.in_handover is False  # over once the run has ended


def test_an_old_torch_bundle_still_runs_and_says_how_to_convert_it(wall_model, run_cli, tmp_path):
    import torch

    bundle = load_bundle(wall_model)
    old = {k: v for k, v in bundle.items() if k != "file_format"}
    old["weights"] = [{k: torch.from_numpy(v) for k, v in layer.items()} for layer in old["weights"]]
    old["normalisation"] = {k: torch.from_numpy(v) for k, v in old["normalisation"].items()}
    for key in ("input_low", "input_high", "characteristic_vector"):
        old[key] = torch.from_numpy(old[key])
    torch.save(old, tmp_path / "old.pt")
    code, out, err = run_cli("run", tmp_path / "old.pt", "--sim", "--duration", "3")
    assert code == 0, err
    hint = [line for line in err.splitlines() if "old torch-format bundle" in line]
    assert len(hint) == 1 and f"scoutctl model convert {tmp_path / 'old.pt'}" in hint[0]


def test_the_monitor_does_not_stop_the_person_it_handed_over_to(wall_model, tmp_path):
    # Round the end of a wall the network's sensor picture is new, and so is the person's: an
    # alert raised while they drive used to stop them where they took over, so the recorded
    # intervention showed nothing but a robot standing still.
    from scoutd.jobs.common import RobotChoice
    from scoutd.jobs.policy_run import RunRequest, run_policy
    from scoutd.userdata import DataLayout

    result = run_policy(
        RunRequest(
            model=str(wall_model),
            duration=45,
            handover="scripted",
            handover_time=10,
            requests=str(tmp_path / "r.jsonl"),
            record=str(tmp_path / "interventions"),
        ),
        RobotChoice(sim=True, world="wall-end-round", seed=7),
        data=DataLayout(tmp_path),
    )
    trace = result.trace
    by_person = np.asarray(trace.by_person)
    assert by_person.any(), "the run never handed over: the test needs an alert"
    t = np.asarray(trace.t)
    for alert in trace.alerts:
        assert not by_person[np.searchsorted(t, alert["t"])], f"alert while the person drove: {alert['description']}"
    xy = np.asarray(trace.truth)[:, :2]
    edges = np.flatnonzero(np.diff(np.concatenate(([0], by_person.astype(np.int8), [0]))))
    for first, stop in zip(edges[::2], edges[1::2], strict=True):
        assert np.hypot(*(xy[stop - 1] - xy[first])) > 0.3, "the person did not move the robot after the hand-over"


def test_retraining_with_append_passes_over_a_run_that_never_handed_over(wall_model, wall_demo, run_cli, tmp_path):
    # A clean run with --handover still leaves its intervention file (the safety events, no
    # episode); `train --append` on the folder refused it: "no usable steps".
    record = tmp_path / "interventions"
    code, out, err = run_cli(
        "run", wall_model, "--sim", "--duration", "5", "--json", "--requests", tmp_path / "r.jsonl",
        "--handover", "scripted", "--record", record,
    )  # fmt: skip
    assert code == 0, err
    assert not json.loads(out)["interventions"]
    (quiet,) = record.glob("*.mcap")
    assert not open_recording(quiet).episodes
    code, out, err = run_cli(
        "train", wall_demo, "--append", record, "--out", tmp_path / "m.safetensors", "--seeds", "1", "--epochs", "3",
        "--json",
    )  # fmt: skip
    assert code == 0, err
    assert json.loads(out)["files"] == [str(wall_demo)]


def test_model_show_lists_the_monitor_rules_the_alerts_are_named_by(wall_model, run_cli):
    code, out, err = run_cli("model", "show", wall_model)
    assert code == 0, err
    [line] = [line for line in out.splitlines() if line.strip().startswith("monitor rules")]
    assert "degrading" in line and "out_of_range" in line and "envelope (every input, margin 4," in line


def _straight_driver(wall_model, path):
    """The wall model with its last layer set to drive straight ahead at 0.2 m/s whatever it sees,
    and no monitor: a network that runs into the first wall ahead (a forced contact)."""
    bundle = load_bundle(wall_model)
    norm = bundle["normalisation"]
    last = bundle["weights"][-1]
    last["weight"] = np.zeros_like(last["weight"])
    last["bias"] = (np.full(2, 79.0) - np.asarray(norm["output_mean"])) / np.asarray(norm["output_std"])
    bundle["monitor"] = {}
    return write_bundle(path, bundle)


def test_a_contact_latches_the_robot_stopped_in_scoutctl_run_even_with_a_hand_over(wall_model, run_cli, tmp_path):
    # `scoutctl run` keeps the safety layer as it is: no one lifts the robot, nothing re-arms it
    model = _straight_driver(wall_model, tmp_path / "straight.safetensors")
    code, out, err = run_cli(
        "run", model, "--sim", "--world", "room", "--duration", "25", "--json", "--handover", "scripted",
        "--handover-time", "5", "--requests", tmp_path / "req.jsonl", "--record", tmp_path / "interventions",
    )  # fmt: skip
    assert code == 0, err
    summary = json.loads(out)
    assert summary["metrics"]["collisions"] == 1 and "bumper_latched" in summary["events"]
    assert summary["interventions"] == [] and RequestsLog(tmp_path / "req.jsonl").entries() == []


def test_with_lift_clear_a_contact_is_a_request_the_scripted_person_answers(wall_model, tmp_path):
    from scoutd.jobs.common import RobotChoice
    from scoutd.jobs.policy_run import RunRequest, run_policy
    from scoutd.userdata import DataLayout

    model = _straight_driver(wall_model, tmp_path / "straight.safetensors")
    requests, record = tmp_path / "req.jsonl", tmp_path / "interventions"
    result = run_policy(
        RunRequest(
            model=str(model), duration=25, handover="scripted", handover_time=5, requests=str(requests),
            record=str(record), lift_clear=True,
        ),
        RobotChoice(sim=True, world="room", seed=3),
        data=DataLayout(tmp_path / "data"),
    )  # fmt: skip
    trace = result.trace
    presses = np.flatnonzero(trace.presses())
    assert result.metrics.collisions >= 1 and len(presses) == result.metrics.collisions
    contacts = [i for i in result.interventions if i["after_contact"]]
    assert len(contacts) == len(presses) and all(i["steps"] > 0 for i in contacts)
    # the person lifted the robot back onto the ideal path, behind the contact, and drove from there
    world = World.load("room")
    first = presses[0]
    lifted = next(k for k in range(first, len(trace.truth)) if trace.by_person[k])
    x, y, _ = trace.truth[lifted]
    assert world.distance_to_ideal_path("wall-follow-left", x, y) < 0.05
    assert np.hypot(x - trace.truth[first][0], y - trace.truth[first][1]) > 0.3
    driven = [p for p, person in zip(trace.truth, trace.by_person, strict=True) if person]
    assert np.hypot(driven[-1][0] - driven[0][0], driven[-1][1] - driven[0][1]) > 0.3
    # each contact is a request, closed by its intervention episode (tagged as after a contact)
    entries = RequestsLog(requests).entries()
    assert [e["kind"] for e in entries] == ["contact"] * len(presses)
    assert all(e["status"] == "closed" for e in entries)
    assert {e["id"] for e in entries} == {i["request_id"] for i in contacts}
    episodes = list(open_recording(next(record.glob("*.mcap"))).episodes.values())
    assert len(episodes) == len(contacts) and all("after:contact" in e.tags for e in episodes)


def test_lift_clear_needs_the_scripted_person():
    import pytest

    from scoutd.jobs.policy_run import RunRequest
    from scoutd.jobs.request import RequestError

    with pytest.raises(RequestError, match="needs handover scripted, not gamepad"):
        RunRequest(model="m.safetensors", handover="gamepad", lift_clear=True).validate()


def test_a_contact_while_the_person_drives_ends_that_hand_over_and_is_answered_in_turn(wall_model, tmp_path):
    from scoutd.jobs.common import own_loop
    from scoutd.jobs.policy_run import PolicyRunJob, RunRequest
    from scoutd.runtime.loop import SourceOutput
    from scoutd.runtime.safety import WheelCommand
    from sim_backend.demonstrators import lift_clear
    from sim_backend.world import Pose

    class StraightPerson:
        """A person who drives straight ahead at 0.2 m/s: into the wall ahead of every corner."""

        def poll(self, now_s, state):
            return SourceOutput(command=WheelCommand(79, 79, "human"))

    model = _straight_driver(wall_model, tmp_path / "straight.safetensors")
    world = World.load("room")
    robot = open_robot(sim_url("room", seed=3, link="run-person-contact"))
    try:
        robot.sim.robot.place(world.task_start("wall-follow-left"))
        job = PolicyRunJob(
            RunRequest(model=str(model), duration=30, handover="scripted", handover_time=10, lift_clear=True),
            own_loop(robot, 10.0),
            bundle=load_bundle(model),
            robot_url="sim",
            simulated=True,
            requests_path=tmp_path / "req.jsonl",
            interventions_dir=tmp_path / "interventions",
            handover_source=StraightPerson(),
            true_pose=robot.true_pose,
            lift_clear=lambda contact: robot.sim.robot.place(lift_clear(world, "wall-follow-left", Pose(*contact))),
        )
        result = job.run(world)
    finally:
        robot.close()
    presses = np.flatnonzero(result.trace.presses())
    by_person = np.asarray(result.trace.by_person)
    # the network's contact, then the person's own, each lifted clear and handed over again
    assert not by_person[presses[0]] and by_person[presses[1:]].all() and len(presses) >= 2
    # (a contact in the run's last moments may go unanswered: the run ends first)
    assert len(presses) - 1 <= len(result.interventions) <= len(presses)
    assert all(i["after_contact"] for i in result.interventions)
    # a person who ran into the wall 0.9 m ahead did not drive out the 10 s hand-over
    assert all(0 < i["steps"] < 100 for i in result.interventions)


def test_run_options_that_would_be_ignored_or_fail_late_are_refused_first(wall_model, run_cli, tmp_path):
    """Found by a user: --record without --handover was ignored, a --page-command that does
    not exist failed only at the first alert, --robot '' drove the simulator."""
    for argv, says in [
        (["--record", tmp_path / "rec"], "--record: applies to a hand-over; give --handover too"),
        (["--handover-time", "5"], "--handover-time: applies to a hand-over"),
        (["--page-command", "no-such-pager --now"], "--page-command: no-such-pager: no such program"),
        (["--page-command", "'unbalanced"], "--page-command: does not split into words"),
    ]:
        code, out, err = run_cli("run", wall_model, "--sim", "--duration", "1", *argv)
        assert code != 0 and says in err, (argv, err)
    code, out, err = run_cli("run", wall_model, "--robot", "", "--duration", "1")
    assert code != 0 and "--robot: is empty" in err


def test_a_torch_that_is_installed_but_broken_is_one_line(monkeypatch):
    import builtins

    from scoutd.jobs.common import require_torch
    from scoutd.learning.errors import LearningError

    real_import = builtins.__import__

    def broken(name, *args, **kwargs):
        if name == "torch":
            raise OSError("libtorch_cpu.so: cannot open shared object file")
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(__import__("sys").modules, "torch", raising=False)
    monkeypatch.setattr(builtins, "__import__", broken)
    with pytest.raises(LearningError, match="installed but does not import .*libtorch_cpu.so.*reinstall"):
        require_torch("scoutctl train")


def test_requests_lists_the_request_logged_after_a_torn_line_and_says_what_it_skipped(run_cli, tmp_path):
    requests = tmp_path / "r.jsonl"
    log = RequestsLog(requests)
    first = log.open_request(kind="novelty", host_monotonic_s=1.0, pose=None, sensor_history=[], model="m")
    requests.write_bytes(requests.read_bytes() + requests.read_bytes()[:30])  # torn by a crash
    second = log.open_request(kind="novelty", host_monotonic_s=2.0, pose=None, sensor_history=[], model="m")
    code, out, err = run_cli("requests", "--requests", requests)
    assert code == 0
    assert out.startswith("2 open request(s)") and first in out and second in out
    assert err.strip().splitlines() == [
        f"scoutctl requests: {requests}: skipped 1 unreadable line (line 2: torn by a crash mid-append, "
        "or not a request record), left in place; every other line was read"
    ]
    code, out, err = run_cli("requests", "--requests", requests, "--json")
    assert [r["id"] for r in json.loads(out)] == [first, second] and "skipped 1 unreadable line" in err
