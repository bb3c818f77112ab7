"""No verb destroys data: never over an input, never over a file of another kind, never over an
existing model without --force; Ctrl-C marks an episode interrupted; listing and showing
recordings write nothing and survive a bad file; recovery only when asked."""

from __future__ import annotations

import json

import pytest

from scoutd.runtime.recording import open_recording
from scoutd.runtime.sources import ScriptedSource


def _listing(folder) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _one_error_line(err: str, *needles: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], (needle, err)


@pytest.fixture(scope="module")
def small_demo(tmp_path_factory):
    """Two short episodes (enough steps to train on), in a folder of its own."""
    from scoutd import cli

    out = tmp_path_factory.mktemp("small-demo")
    assert (
        cli.main(
            [
                "demo",
                "--sim",
                "--episodes",
                "2",
                "--episode-time",
                "10",
                "--reset-time",
                "0",
                "--out",
                str(out),
                "--json",
            ]
        )
        == 0
    )
    return next(out.glob("*.mcap"))


# -- train ------------------------------------------------------------------------------


def test_train_refuses_to_write_its_model_over_its_own_input(small_demo, tmp_path, run_cli):
    victim = tmp_path / "victim.mcap"
    victim.write_bytes(small_demo.read_bytes())
    code, _, err = run_cli("train", victim, "--out", victim, "--seeds", "1", "--epochs", "1")
    assert code != 0
    _one_error_line(err, str(victim), "input")
    assert victim.read_bytes() == small_demo.read_bytes()


def test_train_with_the_model_name_forgotten_never_replaces_a_recording(small_demo, tmp_path, run_cli):
    # `scoutctl train --out demos/*.mcap`: the shell makes the first recording the output
    first, second = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for path in (first, second):
        path.write_bytes(small_demo.read_bytes())
    for force in ((), ("--force",)):
        code, _, err = run_cli("train", "--out", first, second, "--seeds", "1", "--epochs", "1", *force)
        assert code != 0
        _one_error_line(err, str(first), "not a model bundle")
        assert first.read_bytes() == small_demo.read_bytes()


def test_train_never_replaces_a_foreign_file_even_named_like_a_model(small_demo, tmp_path, run_cli):
    notes = tmp_path / "wall.pt"
    notes.write_text("lab notebook, not a model")
    code, _, err = run_cli("train", small_demo, "--out", notes, "--seeds", "1", "--epochs", "1", "--force")
    assert code != 0
    _one_error_line(err, str(notes), "not a model bundle")
    assert notes.read_text() == "lab notebook, not a model"


def test_train_replaces_an_existing_model_only_with_force(small_demo, tmp_path, run_cli):
    model = tmp_path / "wall.pt"
    assert run_cli("train", small_demo, "--out", model, "--seeds", "1", "--epochs", "1", "--json")[0] == 0
    first = model.read_bytes()
    code, _, err = run_cli("train", small_demo, "--out", model, "--seeds", "1", "--epochs", "1")
    assert code != 0
    _one_error_line(err, str(model), "--force")
    assert model.read_bytes() == first
    code, out, err = run_cli("train", small_demo, "--out", model, "--seeds", "1", "--epochs", "2", "--force", "--json")
    assert code == 0, err
    assert json.loads(out)["epochs"] == 2 and model.read_bytes() != first


# -- demos import / export / plot -------------------------------------------------------------


def test_demos_export_and_import_refuse_inputs_foreign_files_and_replace_only_with_force(small_demo, tmp_path, run_cli):
    csv = tmp_path / "x.csv"
    assert run_cli("demos", "export", small_demo, "--csv", csv)[0] == 0
    exported = csv.read_bytes()
    code, _, err = run_cli("demos", "export", small_demo, "--csv", csv)
    assert code != 0
    _one_error_line(err, str(csv), "--force")
    assert run_cli("demos", "export", small_demo, "--csv", csv, "--force")[0] == 0 and csv.read_bytes() == exported

    recording = tmp_path / "r.mcap"
    recording.write_bytes(small_demo.read_bytes())
    for argv, victim in (
        (("demos", "export", recording, "--csv", recording), recording),
        (("demos", "export", small_demo, "--csv", recording, "--force"), recording),
        (("demos", "import", csv, "--out", csv, "--force"), csv),
        (("demos", "plot", recording, "--out", recording), recording),
    ):
        before = victim.read_bytes()
        code, _, err = run_cli(*argv)
        assert code != 0, argv
        _one_error_line(err, str(victim))
        assert victim.read_bytes() == before, argv

    imported = tmp_path / "i.mcap"
    assert run_cli("demos", "import", csv, "--out", imported)[0] == 0
    code, _, err = run_cli("demos", "import", csv, "--out", imported)
    assert code != 0
    _one_error_line(err, str(imported), "--force")
    code, _, err = run_cli("demos", "import", csv, "--out", imported, "--force")
    assert code == 0, err
    assert open_recording(imported).message_count > 0 and not list(tmp_path.glob(".*importing"))


# -- filter, run, experiment, quickstart ----------------------------------------------------------


def test_filter_replaces_its_sidecar_but_never_a_foreign_file_in_its_place(small_demo, tmp_path, run_cli):
    demo = tmp_path / "d.mcap"
    demo.write_bytes(small_demo.read_bytes())
    assert run_cli("filter", demo, "--json")[0] == 0
    assert run_cli("filter", demo, "--json")[0] == 0  # a sidecar of ours is regenerated
    sidecar = tmp_path / "d.mcap.selection.json"
    sidecar.write_text('{"my": "own data"}')
    code, _, err = run_cli("filter", demo)
    assert code != 0
    _one_error_line(err, str(sidecar), "not a selection sidecar")
    assert sidecar.read_text() == '{"my": "own data"}'

    sidecar.unlink()
    figures = tmp_path / "fig"
    figures.mkdir()
    (figures / "d-deviation.png").write_text("not a picture")
    code, _, err = run_cli("filter", demo, "--plot", figures)
    assert code != 0
    _one_error_line(err, "d-deviation.png", "not a PNG")
    assert not sidecar.exists(), "nothing is written when an output is refused"


def test_run_checks_its_plot_and_requests_log_before_driving(wall_model, tmp_path, run_cli):
    notes = tmp_path / "fig"
    notes.write_text("my notes")  # --plot names a folder; a file there is never replaced
    code, out, err = run_cli("run", wall_model, "--sim", "--duration", "5", "--plot", notes)
    assert code != 0 and not out
    _one_error_line(err, str(notes), "not a folder")
    assert notes.read_text() == "my notes"

    recording = tmp_path / "r.mcap"
    recording.write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    code, _, err = run_cli("run", wall_model, "--sim", "--duration", "5", "--requests", recording)
    assert code != 0
    _one_error_line(err, str(recording), "not a requests log")
    assert recording.read_bytes() == b"\x89MCAP0\r\n" + b"\0" * 64


def test_experiment_refuses_an_earlier_experiment_without_force_and_any_file(tmp_path, run_cli):
    earlier = tmp_path / "wall"
    earlier.mkdir()
    report = {"plan": {}, "table1": [], "table2": {}, "targets": {}}
    (earlier / "report.json").write_text(json.dumps(report))
    code, _, err = run_cli("experiment", "wall-follow", "--quick", "--out", earlier)
    assert code != 0
    _one_error_line(err, "report.json", "--force")
    assert json.loads((earlier / "report.json").read_text()) == report

    a_file = tmp_path / "notes.txt"
    a_file.write_text("x")
    code, _, err = run_cli("experiment", "wall-follow", "--quick", "--out", a_file, "--force")
    assert code != 0
    _one_error_line(err, str(a_file), "not a folder")


def test_quickstart_refuses_an_earlier_quickstarts_folder_before_any_work(wall_model, tmp_path, run_cli):
    out = tmp_path / "qs"
    out.mkdir()
    (out / "wall-follow-left.safetensors").write_bytes(wall_model.read_bytes())
    before = _listing(tmp_path)
    code, stdout, err = run_cli("quickstart", "--out", out)
    assert code != 0 and "[1/5]" not in stdout
    _one_error_line(err, str(out), "--force")
    assert _listing(tmp_path) == before


# -- interrupted episodes ----------------------------------------------------------------------


def test_ctrl_c_during_demo_marks_the_episode_interrupted_and_train_can_leave_it_out(tmp_path, run_cli, monkeypatch):
    poll = ScriptedSource.poll
    calls = {"n": 0}

    def poll_then_ctrl_c(self, now_s, state):
        calls["n"] += 1
        if calls["n"] > 300 + 150:  # episode 0 whole (30 s at 10 Hz), then half of episode 1
            raise KeyboardInterrupt
        return poll(self, now_s, state)

    monkeypatch.setattr(ScriptedSource, "poll", poll_then_ctrl_c)
    code, _, err = run_cli(
        "demo", "--sim", "--episodes", "3", "--episode-time", "30", "--reset-time", "0", "--out", tmp_path
    )
    monkeypatch.undo()
    assert code == 130
    [path] = tmp_path.glob("*.mcap")
    assert str(path) in err and "episode 1" in err and "interrupted" in err
    assert [e.status for e in open_recording(path).episodes.values()] == ["complete", "interrupted"]

    code, out, _ = run_cli("demos", "show", path)
    assert code == 0 and "(1 interrupted)" in out and "episode 1: interrupted" in out
    code, out, _ = run_cli("demos", "list", tmp_path)
    assert code == 0 and "2 episodes (1 interrupted)" in out

    steps = {}
    for name, extra in (("all", ()), ("complete", ("--exclude-interrupted",))):
        code, out, err = run_cli(
            "train",
            path,
            "--out",
            tmp_path / f"{name}.pt",
            "--selection",
            "none",
            "--seeds",
            "1",
            "--epochs",
            "1",
            "--json",
            *extra,
        )
        assert code == 0, err
        summary = json.loads(out)
        steps[name] = summary["train_steps"] + summary["val_steps"]
    assert steps["all"] > steps["complete"] > 0
    assert summary["excluded_interrupted_episodes"] == 1


# -- list, show, recover ----------------------------------------------------------------------


def test_demos_list_names_a_bad_file_and_lists_the_good_ones(small_demo, tmp_path, run_cli):
    good = tmp_path / "good.mcap"
    good.write_bytes(small_demo.read_bytes())
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a recording")
    code, out, err = run_cli("demos", "list", tmp_path)
    assert code == 0
    assert str(good) in out and str(bad) not in out
    _one_error_line(err, str(bad), "not a readable MCAP")
    assert run_cli("demos", "list", tmp_path, "--strict")[0] == 1

    code, out, _ = run_cli("demos", "list", tmp_path, "--json")
    listing = json.loads(out)
    assert code == 0 and [r["path"] for r in listing["recordings"]] == [str(good)]
    assert listing["recordings"][0]["episodes"] == 2 and listing["recordings"][0]["steps"] == 200
    assert [u["path"] for u in listing["unreadable"]] == [str(bad)]


def test_read_only_verbs_leave_a_torn_file_alone_and_recover_writes_the_copy(small_demo, tmp_path, run_cli):
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(small_demo.read_bytes()[:-2000])
    (tmp_path / "csv").mkdir()
    before = _listing(tmp_path)
    code, out, _ = run_cli("demos", "show", torn)
    assert code == 0 and "torn at byte" in out and "steps readable" in out and "demos recover" in out
    assert run_cli("demos", "show", torn, "--json")[0] == 0
    assert run_cli("demos", "list", tmp_path)[0] == 0
    assert _listing(tmp_path) == before, "a read-only verb wrote something"

    code, out, _ = run_cli("demos", "recover", torn)
    copy = tmp_path / "torn.recovered.mcap"
    assert code == 0 and str(copy) in out
    assert torn.read_bytes() == before[torn.relative_to(tmp_path)]
    assert not open_recording(copy).torn
    code, _, err = run_cli("demos", "recover", small_demo)
    assert code != 0
    _one_error_line(err, "nothing to recover")


def test_training_on_a_torn_file_recovers_it_and_says_so(small_demo, tmp_path, run_cli):
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(small_demo.read_bytes()[:-2000])
    code, out, err = run_cli("train", torn, "--out", tmp_path / "m.pt", "--seeds", "1", "--epochs", "1")
    assert code == 0, err
    copy = tmp_path / "torn.recovered.mcap"
    assert copy.exists() and f"{torn} was torn" in out and str(copy) in out


def test_recover_and_train_never_replace_a_recording_at_the_copys_name(small_demo, tmp_path, run_cli):
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(small_demo.read_bytes()[:-2000])
    copy = tmp_path / "torn.recovered.mcap"
    copy.write_bytes(small_demo.read_bytes())  # a real recording someone named so
    before = _listing(tmp_path)
    for argv in (
        ("demos", "recover", torn),
        ("train", torn, "--out", tmp_path / "m.pt", "--seeds", "1", "--epochs", "1"),
    ):
        code, out, err = run_cli(*argv)
        assert code != 0, argv
        _one_error_line(err, str(copy), "not a recovered copy of", "recorded session", "move or rename it")
        assert _listing(tmp_path) == before, argv

    copy.unlink()
    assert run_cli("demos", "recover", torn)[0] == 0
    code, out, err = run_cli("demos", "recover", torn)  # its own copy is rewritten
    assert code == 0 and str(copy) in out, err
    code, out, err = run_cli("train", torn, "--out", tmp_path / "m.pt", "--seeds", "1", "--epochs", "1")
    assert code == 0 and str(copy) in out, err


def test_import_and_foxglove_export_force_replace_only_their_own_files_and_drop_the_stale_sidecar(
    small_demo, tmp_path, run_cli
):
    csv = tmp_path / "x.csv"
    assert run_cli("demos", "export", small_demo, "--csv", csv)[0] == 0
    recorded = tmp_path / "good.mcap"
    recorded.write_bytes(small_demo.read_bytes())
    assert run_cli("filter", recorded, "--json")[0] == 0
    imported, exported = tmp_path / "imported.mcap", tmp_path / "exported.mcap"
    assert run_cli("demos", "import", csv, "--out", imported)[0] == 0
    assert run_cli("demos", "export", small_demo, "--foxglove", exported)[0] == 0

    # --force never replaces what the verb did not write itself, nor touches its sidecar
    for argv, victim, what in (
        (("demos", "import", csv, "--out", recorded, "--force"), recorded, "a recorded session"),
        (("demos", "import", csv, "--out", exported, "--force"), exported, "a Foxglove export"),
        (("demos", "export", small_demo, "--foxglove", recorded, "--force"), recorded, "a recorded session"),
        (("demos", "export", small_demo, "--foxglove", imported, "--force"), imported, "an imported recording"),
    ):
        before = _listing(tmp_path)
        code, _, err = run_cli(*argv)
        assert code != 0, argv
        _one_error_line(err, str(victim), f"(it is {what}", "another name")
        assert _listing(tmp_path) == before, argv

    # its own earlier output is replaced with --force, and the sidecar computed from it goes
    for argv, target in (
        (("demos", "import", csv, "--out", imported, "--force"), imported),
        (("demos", "export", small_demo, "--foxglove", exported, "--force"), exported),
    ):
        assert run_cli("filter", target, "--json")[0] == 0
        sidecar = tmp_path / f"{target.name}.selection.json"
        assert sidecar.exists()
        code, _, err = run_cli(*argv)
        assert code == 0, err
        assert not sidecar.exists(), argv
        assert open_recording(target).message_count > 0
    assert (tmp_path / "good.mcap.selection.json").exists()


def test_train_uses_each_recording_once_and_says_what_it_left_out(small_demo, tmp_path, run_cli):
    demos = tmp_path / "demos"
    demos.mkdir()
    torn = demos / "t.mcap"
    torn.write_bytes(small_demo.read_bytes()[:-2000])
    assert run_cli("demos", "recover", torn)[0] == 0
    copy = demos / "t.recovered.mcap"

    def train(*files):
        code, out, err = run_cli(
            "train", *files, "--out", tmp_path / "m.pt", "--force", "--selection", "none", "--seeds", "1",
            "--epochs", "1", "--json",
        )  # fmt: skip
        assert code == 0, err
        summary = json.loads(out)
        return summary["train_steps"] + summary["val_steps"], summary, err

    alone, _, err = train(torn)
    assert not err
    # `train demos/*.mcap` after a first run: the torn file and its copy are one recording
    steps, summary, err = train(*sorted(demos.glob("*.mcap")))
    assert steps == alone and summary["files"] == [str(torn)]
    _one_error_line(err, "note", str(copy), f"recovered copy of {torn}", "trained on once")
    assert summary["duplicate_files"] == [err.strip().removeprefix("scoutctl train: note: ")]

    # the same file given twice, or its content under another name: once
    once, _, _ = train(small_demo)
    twin = tmp_path / "twin.mcap"
    twin.write_bytes(small_demo.read_bytes())
    steps, summary, err = train(small_demo, small_demo, twin)
    assert steps == once and summary["files"] == [str(small_demo)]
    notes = err.splitlines()
    assert len(notes) == 2 and "Traceback" not in err
    assert f"{small_demo}: the same file as {small_demo}, given twice" in notes[0]
    assert f"{twin}: the same content as {small_demo}" in notes[1]


def test_demos_show_names_only_a_real_recovered_copy_as_the_torn_files_copy(small_demo, tmp_path, run_cli):
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(small_demo.read_bytes()[:-2000])
    copy = tmp_path / "torn.recovered.mcap"
    copy.write_bytes(small_demo.read_bytes())  # a recording that only has the copy's name
    code, out, _ = run_cli("demos", "show", torn, "--json")
    assert code == 0 and json.loads(out)["recovered_path"] is None
    copy.unlink()
    assert run_cli("demos", "recover", torn)[0] == 0
    code, out, _ = run_cli("demos", "show", torn, "--json")
    assert code == 0 and json.loads(out)["recovered_path"] == str(copy)
