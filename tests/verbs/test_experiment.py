"""The paper's experiment protocol end to end, at a tiny size: every training set trained and
run, Tables 1 and 2 and the targets reported in markdown and JSON, and a trajectory figure."""

from __future__ import annotations

import json

from scoutd.jobs.experiment import SELECTIONS, ExperimentPlan, run_experiment


def test_tiny_wall_following_experiment(tmp_path):
    plan = ExperimentPlan(
        task="wall-follow-left",
        demo_world="straight-wall",
        test_world="straight-wall",
        view="raw",
        sets=1,
        seeds=1,
        episodes=2,
        episode_time_s=30.0,
        epochs=5,
        run_time_s=10.0,
    )
    report = run_experiment(plan, tmp_path).to_json(runs=True)
    runs = report["runs"]
    assert sorted({r["selection"] for r in runs}) == sorted(SELECTIONS) and len(runs) == 3
    assert set(report["table2"]) == set(SELECTIONS)
    for row in report["table2"].values():
        assert row["networks"] == 1 and row["failures"] in (0, 1)
    assert set(report["targets"]) == {
        "filtered_vs_unfiltered_mvd",
        "filtered_vs_hand_filtered_mvd",
        "failures",
        "collisions",
    }
    assert all(isinstance(t["met"], bool) for t in report["targets"].values())
    md = (tmp_path / "report.md").read_text()
    assert "Table 1" in md and "Table 2" in md and "hand filtered" in md
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["plan"]["task"] == "wall-follow-left"
    assert (tmp_path / "trajectories.png").read_bytes()[:4] == b"\x89PNG"
    assert len(list((tmp_path / "models").glob("*.safetensors"))) == 3


def test_quick_wall_following_experiment_from_the_command_line(tmp_path, run_cli):
    code, out, err = run_cli("experiment", "wall-follow", "--quick", "--json", "--out", tmp_path)
    assert code == 0, err
    report = json.loads(out)
    assert report["plan"]["sets"] == 2 and report["plan"]["seeds"] == 2
    t2 = report["table2"]
    # Whatever the targets say, the filtered networks must not be worse than the unfiltered ones.
    assert t2["auto"]["mean_vector_difference"] <= t2["none"]["mean_vector_difference"] * 1.1


def test_tiny_midline_experiment_filters_as_filter_and_train_do(tmp_path):
    # --view auto, as `scoutctl filter` and `train` default to (before, the experiment filtered
    # in the task's single-beam view, "pairs" here, whatever a user's filter would have chosen)
    from scoutd.learning.selection import load_sidecar, select
    from scoutd.runtime.recording import load_demo_arrays

    plan = ExperimentPlan.for_task("midline", quick=True, seeds=1, sets=1)
    plan = ExperimentPlan(**{**plan.__dict__, "episodes": 2, "episode_time_s": 30.0, "epochs": 5, "run_time_s": 10.0})
    report = run_experiment(plan, tmp_path).to_json(runs=True)
    assert report["plan"]["view"] == "auto" and report["plan"]["test_world"] == "hallway"
    (demo_path,) = (tmp_path / "demos").glob("*.mcap")
    users = select(load_demo_arrays([demo_path]))  # what `scoutctl filter` does with it
    scores = report["filter_scores"][0]
    assert (scores["view"], scores["key_sensors"]) == (users.view, users.key_names)
    assert load_sidecar(demo_path).extra["view_choice"] == users.extra["view_choice"]
    assert f"view {users.view}" in (tmp_path / "report.md").read_text()
    assert len(report["runs"]) == 3
