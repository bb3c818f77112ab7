"""scoutctl filter and train on recorded demonstrations: outputs, sidecars, bundles, and every
kind of bad input giving one clear error with no model written."""

from __future__ import annotations

import csv
import hashlib
import json

import numpy as np
import pytest

from scoutd.learning.bundle import load_bundle
from scoutd.learning.selection import load_sidecar, sidecar_path


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_filter_writes_a_sidecar_and_never_touches_the_recording(wall_demo, tmp_path, run_cli):
    before = _sha(wall_demo)
    code, out, err = run_cli("filter", wall_demo, "--json", "--plot", tmp_path / "fig")
    assert code == 0, err
    report = json.loads(out)
    assert _sha(wall_demo) == before
    assert report["key_sensors"] and all(name.startswith("nearest_") for name in report["key_sensors"])
    assert len(report["characteristic_vector"]) == len(report["key_sensors"])
    assert set(report["masks"]) == {"0", "1", "2"} and all(len(m) == 450 for m in report["masks"].values())
    sidecar = load_sidecar(sidecar_path(wall_demo))
    assert sidecar.key_names == report["key_sensors"]
    assert sidecar.distance.shape == sidecar.smoothed.shape == sidecar.slope.shape == sidecar.keep.shape == (1350,)
    assert report["scores"]["precision"] > 0 and report["scores"]["recall"] > 0
    pngs = sorted((tmp_path / "fig").glob("*.png"))
    assert len(pngs) == 2 and all(p.read_bytes()[:4] == b"\x89PNG" for p in pngs)


def test_train_writes_a_safetensors_bundle_that_loads_without_torch(wall_model):
    from safetensors import safe_open

    with safe_open(str(wall_model), framework="numpy") as f:  # any safetensors reader can open it
        tensor_names = f.keys()  # safe_open has keys() but no `in` of its own
        assert "layers.0.weight" in tensor_names and "superscout.bundle" in f.metadata()
    bundle = load_bundle(wall_model)
    assert bundle["layer_sizes"][0] == 8 + len(bundle["key_sensor_indices"]) and bundle["layer_sizes"][-1] == 2
    assert bundle["monitor"]["threshold"] > 0
    assert load_bundle(wall_model)["training"]["data_sha256"]


@pytest.mark.parametrize("selection", ["none", "truth"])
def test_other_training_sets(wall_demo, tmp_path, run_cli, selection):
    model = tmp_path / f"{selection}.pt"
    code, out, err = run_cli(
        "train", wall_demo, "--out", model, "--selection", selection, "--seeds", "1", "--epochs", "5", "--json"
    )
    assert code == 0, err
    summary = json.loads(out)
    assert summary["selection"] == selection and model.exists()


def test_training_is_deterministic_for_a_seed(wall_demo, tmp_path, run_cli):
    weights = []
    for name in ("a", "b"):
        model = tmp_path / f"{name}.pt"
        assert run_cli("train", wall_demo, "--out", model, "--seeds", "1", "--epochs", "3", "--json")[0] == 0
        weights.append(load_bundle(model)["weights"][0]["weight"])
    np.testing.assert_array_equal(weights[0], weights[1])


def _write_csv(path, rows, header=None):
    header = header or (["episode", "t"] + [f"sonar_{i}" for i in range(16)] + ["cmd_right", "cmd_left"])
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return path


def _rows(steps, sonar4, *, episode=0, others=True):
    """CSV rows: sonar 4 follows ``sonar4(step)``; with ``others`` two more sonars read noise,
    the rest never get an echo (255)."""
    rng = np.random.default_rng(0)
    out = []
    for i in range(steps):
        sonar = [255] * 16
        sonar[4] = sonar4(i)
        if others:
            sonar[3] = 40 + int(rng.integers(0, 30))
            sonar[0] = 100 + int(rng.integers(0, 50))
        out.append([episode, i / 10] + sonar + [50, 50])
    return out


def _assert_one_clear_error(code, out, err, model, *words):
    assert code != 0
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1, err
    assert any(w in lines[0] for w in words), lines[0]
    assert not model.exists()


def test_csv_with_missing_columns(tmp_path, run_cli):
    bad = _write_csv(tmp_path / "bad.csv", [[0, 0.0, 1, 2]], header=["episode", "t", "sonar_0", "cmd_right"])
    model = tmp_path / "m.pt"
    _assert_one_clear_error(*run_cli("train", bad, "--out", model), model, "sonar_1", "column")


def test_csv_with_nan_readings(tmp_path, run_cli):
    rows = _rows(100, lambda i: 30)
    rows[40][6] = "nan"
    bad = _write_csv(tmp_path / "nan.csv", rows)
    model = tmp_path / "m.pt"
    _assert_one_clear_error(*run_cli("train", bad, "--out", model), model, "NaN", "nan", "not a number")


def test_episode_shorter_than_the_window(tmp_path, run_cli):
    short = _write_csv(tmp_path / "short.csv", _rows(4, lambda i: 30))
    model = tmp_path / "m.pt"
    _assert_one_clear_error(*run_cli("train", short, "--out", model), model, "window", "shorter")


def test_no_key_sensor(tmp_path, run_cli):
    data = _write_csv(tmp_path / "d.csv", _rows(200, lambda i: 30 + (i % 7)))
    model = tmp_path / "m.pt"
    _assert_one_clear_error(*run_cli("train", data, "--out", model, "--key-threshold", "0.0001"), model, "key sensor")


def test_named_key_sensors_are_the_ones_the_filter_keys_on(tmp_path, run_cli):
    data = _write_csv(tmp_path / "d.csv", _rows(300, lambda i: 30 + (i % 7)))
    model = tmp_path / "m.safetensors"
    args = ("train", data, "--out", model, "--view", "raw", "--epochs", "2", "--seeds", "1", "--json")
    code, out, err = run_cli(*args, "--key-sensor", "sonar_4", "--key-sensor", "sonar_3")
    assert code == 0, err
    assert json.loads(out)["key_sensors"] == ["sonar_3", "sonar_4"]
    # a sensor the view does not have is one clear error naming the view's sensors, and no model
    other = tmp_path / "n.safetensors"
    _assert_one_clear_error(
        *run_cli(*args[:3], other, *args[4:], "--key-sensor", "pairs_4"), other, "has no sensor pairs_4", "sonar_0"
    )
    # without the view they belong to, refused before any work
    _assert_one_clear_error(*run_cli("train", data, "--out", other, "--key-sensor", "sonar_4"), other, "--view")


def test_empty_selection(tmp_path, run_cli):
    # The key sensor drifts away from its usual reading for the whole demonstration.
    data = _write_csv(tmp_path / "d.csv", _rows(300, lambda i: 20 + 0.3 * i, others=False))
    model = tmp_path / "m.pt"
    _assert_one_clear_error(
        *run_cli("train", data, "--out", model, "--view", "raw", "--key-sensors", "1", "--tolerance", "0"),
        model,
        "keeps no step",
        "fewer than",
    )


def test_missing_file_and_missing_output_folder(tmp_path, run_cli, wall_demo):
    model = tmp_path / "m.pt"
    _assert_one_clear_error(*run_cli("train", tmp_path / "nope.mcap", "--out", model), model, "nope.mcap")
    deep = tmp_path / "no" / "such" / "m.pt"
    _assert_one_clear_error(*run_cli("train", wall_demo, "--out", deep), deep, "does not exist")


def test_a_base_share_needs_appended_recordings_and_a_share_between_0_and_1(tmp_path, run_cli, wall_demo):
    model = tmp_path / "m.safetensors"
    _assert_one_clear_error(*run_cli("train", wall_demo, "--out", model, "--base-share", "0.5"), model, "--append DIR")
    said = "--base-share: must be a number between 0 and 1"
    for share in ("1.5", "0", "nan"):
        argv = ("train", wall_demo, "--out", model, "--append", tmp_path, "--base-share", share)
        _assert_one_clear_error(*run_cli(*argv), model, said)


@pytest.fixture(scope="module")
def midline_demo(tmp_path_factory):
    from scoutd import cli

    out = tmp_path_factory.mktemp("midline-demo")
    code = cli.main(
        [
            "demo",
            "--sim",
            "--task",
            "midline",
            "--episodes",
            "2",
            "--episode-time",
            "20",
            "--reset-time",
            "1",
            "--seed",
            "3",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert code == 0
    return next(out.glob("*.mcap"))


def test_filter_chooses_the_view_from_the_data_per_file_and_an_explicit_view_wins(
    midline_demo, wall_demo, tmp_path, run_cli
):
    midline, wall = tmp_path / midline_demo.name, tmp_path / wall_demo.name
    midline.write_bytes(midline_demo.read_bytes())
    wall.write_bytes(wall_demo.read_bytes())
    code, out, err = run_cli("filter", midline, wall, "--json")
    assert code == 0, err
    by_file = {entry["file"]: entry for entry in json.loads(out)}
    assert load_sidecar(sidecar_path(midline)).view == "opposite" and by_file[str(midline)]["view"] == "opposite"
    choice = by_file[str(midline)]["view_choice"]
    assert choice["reason"] and choice["scored_view"] == "pairs" and choice["runner_up"] != "pairs"  # why, against what
    assert load_sidecar(sidecar_path(wall)).view == "nearest"  # each file gets the view its own data calls for

    code, out, err = run_cli("filter", midline, "--view", "raw")
    assert code == 0, err
    assert load_sidecar(sidecar_path(midline)).view == "raw"


def test_filter_says_when_it_replaces_a_sidecar(midline_demo, tmp_path, run_cli):
    midline = tmp_path / midline_demo.name
    midline.write_bytes(midline_demo.read_bytes())
    code, out, err = run_cli("filter", midline)
    assert code == 0, err
    assert "replaced" not in out and f"sidecar: {sidecar_path(midline)}" in out
    code, out, err = run_cli("filter", midline, "--view", "raw")
    assert code == 0, err
    line = next(line for line in out.splitlines() if "replaced" in line)
    assert f"replaced {sidecar_path(midline)} (previous: view opposite, key sensors " in line
    sidecar_path(midline).write_text("{not json")  # not ours: never replaced
    code, out, err = run_cli("filter", midline, "--json")
    assert code != 0 and "not a selection sidecar of ours" in err
    assert sidecar_path(midline).read_text() == "{not json"


def test_a_failed_filter_leaves_every_sidecar_as_it_was_with_one_line(wall_demo, tmp_path, run_cli):
    """Found by a user audit: a random-bytes second file, or a --plot folder that cannot be
    made, came after the first sidecar had been replaced (the second with a raw Errno)."""
    demo = tmp_path / wall_demo.name
    demo.write_bytes(wall_demo.read_bytes())
    code, _, err = run_cli("filter", demo)
    assert code == 0, err
    before = _sha(sidecar_path(demo))
    noise = tmp_path / "rand.mcap"
    noise.write_bytes(np.random.default_rng(3).bytes(5000))
    for argv, named in (
        ((demo, noise, "--method", "paper"), f"{noise}: not a readable MCAP recording"),
        ((demo, "--method", "paper", "--plot", "/sys/kernel/x"), "/sys/kernel/x: cannot make this folder"),
    ):
        code, out, err = run_cli("filter", *argv)
        assert code == 1 and out == ""
        assert len(err.strip().splitlines()) == 1 and named in err and "Errno" not in err, err
        assert _sha(sidecar_path(demo)) == before
    assert not sidecar_path(noise).exists()


def test_train_chooses_one_view_from_all_its_files_and_reports_why(midline_demo, tmp_path, run_cli):
    code, out, err = run_cli(
        "train", midline_demo, "--out", tmp_path / "mid.safetensors", "--seeds", "1", "--epochs", "1", "--json"
    )
    assert code == 0, err
    summary = json.loads(out)
    assert summary["view"] == "opposite" and summary["view_choice"]["reason"]


def test_train_reports_how_many_steps_came_from_each_robot(tmp_path, run_cli, monkeypatch):
    import socket

    recordings = []
    for host, seed in (("scout-1.lab.example", "5"), ("scout-2", "6")):
        monkeypatch.setattr(socket, "gethostname", lambda host=host: host)
        out = tmp_path / host
        demo = ("demo", "--sim", "--task", "wall-follow-left", "--episodes", "1", "--episode-time", "30")
        code, _, err = run_cli(*demo, "--reset-time", "1", "--seed", seed, "--out", out, "--json")
        assert code == 0, err
        recordings.append(next(out.glob("*.mcap")))
    train = ("train", *recordings, "--seeds", "1", "--epochs", "2")
    code, out, err = run_cli(*train, "--out", tmp_path / "both.safetensors", "--json")
    assert code == 0, err
    summary = json.loads(out)
    by_robot = summary["steps_by_robot"]
    assert list(by_robot) == ["scout-1", "scout-2"]  # each recording names the robot it was made on
    assert all(row["steps"] > 0 for row in by_robot.values())
    assert sum(row["train_steps"] for row in by_robot.values()) == summary["train_steps"]
    code, out, err = run_cli(*train, "--out", tmp_path / "again.safetensors")
    assert code == 0, err
    line = next(line for line in out.splitlines() if line.startswith("steps by robot: "))
    for robot, row in by_robot.items():
        assert f"{robot} {row['steps']} ({row['train_steps']} trained)" in line


def test_with_append_the_key_sensors_are_the_files_given_unless_choose_from_all(tmp_path, run_cli):
    """The taught task's demonstrations choose the key sensor; appended recordings in which
    another sensor is steadier (an intervention somewhere else) do not take it over, unless
    asked (--choose-from all)."""
    from scoutd.runtime.recording import import_csv

    rng = np.random.default_rng(1)
    base = _write_csv(tmp_path / "base.csv", _rows(300, lambda i: 30 + (i % 7)))
    appended = tmp_path / "interventions"
    appended.mkdir()
    rows = []
    for i in range(900):
        sonar = [255] * 16
        sonar[3], sonar[4], sonar[0] = 50 + i % 2, 20 + int(rng.integers(0, 60)), 100 + int(rng.integers(0, 50))
        rows.append([0, i / 10] + sonar + [50, 50])
    import_csv(_write_csv(tmp_path / "there.csv", rows), appended / "intervention-20261215-120000.mcap")
    args = ("train", base, "--append", appended, "--view", "raw", "--epochs", "1", "--seeds", "1", "--json")
    code, out, err = run_cli(*args, "--out", tmp_path / "files.safetensors")
    assert code == 0, err
    summary = json.loads(out)
    assert summary["key_sensors"] == ["sonar_4"]
    assert summary["chosen_from"].startswith("view raw and key sensors sonar_4 chosen from the 1 file(s) given")
    code, out, err = run_cli(*args, "--out", tmp_path / "all.safetensors", "--choose-from", "all")
    assert code == 0, err
    summary = json.loads(out)
    assert summary["key_sensors"] == ["sonar_3"] and summary["chosen_from"] is None
    # a named key sensor is the one used, whatever --choose-from says
    code, out, err = run_cli(*args, "--out", tmp_path / "named.safetensors", "--key-sensor", "sonar_0")
    assert code == 0, err
    assert json.loads(out)["key_sensors"] == ["sonar_0"]
    # any other value is refused, on the command line and on the daemon's socket alike
    from scoutd.jobs.learning import TrainRequest
    from scoutd.jobs.request import RequestError

    with pytest.raises(RequestError, match="--choose-from: must be one of files, all, got 'some'"):
        TrainRequest.from_json({"out": "m.safetensors", "choose_from": "some"}, only=TrainRequest.SOCKET_FIELDS)
    # and "all" means nothing without appended recordings: one clear error, no model
    lone = tmp_path / "lone.safetensors"
    _assert_one_clear_error(
        *run_cli("train", base, "--out", lone, "--choose-from", "all"), lone, "--choose-from", "give --append DIR"
    )
