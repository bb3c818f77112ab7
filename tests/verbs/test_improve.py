"""scoutctl experiment improve: the ask-for-help loop end to end at its quick size (every round
trained, run with the person taking over on alerts, its interventions recorded and appended to
the next round's training, the report and a figure per round), where the changed region is,
and one clear error for each kind of bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from scoutd.jobs.improve import GOALS, IMPROVE_WORLDS, ChangedRegion
from sim_backend.world import World


def refuse_the_first_deployment(monkeypatch) -> list[int]:
    """The loop's deployment verdicts, with the first (round 1's) refused and every later one
    deployed; returns the list the verdicts are counted in."""
    from scoutd.jobs import improve

    verdicts: list[int] = []

    def verdict(limit, base_m, error_m):
        verdicts.append(1)
        if len(verdicts) == 1:
            return {"deployed": False, "why": "refused by the test"}
        return {"deployed": True, "why": "no forget limit"}

    monkeypatch.setattr(improve, "deployment", verdict)
    return verdicts


def test_the_changed_region_comes_from_the_world_files():
    base = World.load("straight-wall")
    wall_end = ChangedRegion(World.load("wall-end-round"), base)
    # along the wall it is the training picture; round the free end (x = 5 m) it is not
    assert not wall_end.contains(2.5, -0.6) and not wall_end.contains(2.5, 0.6)
    assert wall_end.contains(5.6, 0.0) and wall_end.contains(4.8, -0.6) and wall_end.contains(4.8, 0.6)
    assert len(wall_end.spans()) == 1
    assert len(ChangedRegion(World.load("room"), base).spans()) == 4  # one per corner
    assert not ChangedRegion(base, base).changed.any()
    narrowing = ChangedRegion(World.load("hallway-narrowing"), base)
    assert narrowing.contains(8.0, -0.1) and not narrowing.contains(3.0, 0.4)


def test_quick_improve_loop_records_and_appends_the_interventions(tmp_path, run_cli):
    out = tmp_path / "improve"
    code, stdout, err = run_cli("experiment", "improve", "--quick", "--rounds", "1", "--json", "--out", out)
    assert code == 0, err
    report = json.loads(stdout)
    assert report == json.loads((out / "report.json").read_text())
    assert report["plan"]["world"] == "wall-end-round" and report["plan"]["rounds"] == 1
    rounds = report["rounds"]
    assert [r["round"] for r in rounds] == [0, 1]
    for row in rounds:
        assert row["runs"] == 1 and len(row["alerts"]["total_per_run"]) == 1
        assert row["alerts"]["changed_region"] <= row["alerts"]["total"] == sum(row["alerts"]["total_per_run"])
        assert {"positional_error_m", "collisions", "network_steps"} <= set(row["changed_region"])
        assert row["original_task"]["positional_error_m"] < 0.3
        assert len(row["original_task"]["positional_error_per_run_m"]) == report["plan"]["original_runs"] == 1
        assert (out / f"round-{row['round']}.png").read_bytes()[:4] == b"\x89PNG"
    # round 0 (the base network) asked for help where the wall ends, and the person's driving was recorded
    first = rounds[0]
    assert first["alerts"]["changed_region"] >= 1 and first["interventions"] >= 1 and first["intervention_steps"] > 0
    assert first["alerts_unanswered"] == first["alerts"]["total"] - first["interventions"]
    recorded = sorted(str(p) for p in (out / "interventions").glob("*.mcap"))
    assert recorded
    # ... and round 1 was trained on the base demonstrations plus those interventions (--append)
    assert rounds[0]["trained_on"] == [rounds[0]["trained_on"][0]]
    assert rounds[1]["trained_on"][0] == rounds[0]["trained_on"][0]
    assert set(rounds[0]["trained_on"][1:] + rounds[1]["trained_on"][1:]) <= set(recorded)
    assert rounds[1]["trained_on"][1:]
    assert rounds[1]["training_steps"] >= rounds[0]["training_steps"] + first["intervention_steps"]
    # the retraining keeps the view round 0 chose from the base demonstrations (--reselect-view: not)
    assert report["plan"]["reselect_view"] is False and rounds[1]["view"] == rounds[0]["view"]
    # ... and its key sensors, which the interventions would otherwise choose again
    assert rounds[1]["key_sensors"] == rounds[0]["key_sensors"]
    # ... and holds out a base demonstration as well as an intervention to choose its seed, so
    # the seed kept is judged on the original task too (round 0 has only the base to hold out)
    assert report["plan"]["validation"] == "apart" and "steps" not in rounds[0]["validation_split"]
    # the base is weighted up to its share only against appended interventions (round 0 has none)
    assert report["plan"]["base_share"] is None and rounds[0]["loss_weighted"] is False
    # one seed at --quick: nothing to check, the seed is kept as trained and the report says why
    assert rounds[1]["seed_check"] == {"kept": 0, "by_validation_loss": 0, "rule": "lowest validation loss"}
    assert "## Seed kept" in (out / "report.md").read_text()
    base_part, appended_part = rounds[1]["validation_split"].split("; ")
    assert "held out" in base_part and "held out" in appended_part and "seed_kept" in rounds[1]
    assert set(report["goals"]) == {name for name, _ in GOALS}
    assert report["goals"]["no_collision_after_three_rounds"]["met"] is None  # one round cannot say
    assert isinstance(report["goals"]["alerts_halved_after_one_round"]["met"], bool)
    md = (out / "report.md").read_text()
    assert "Changed region" in md and "| round |" in md and "## Goals" in md
    # the intervention steps at the base's inputs were judged in the retraining (by default they
    # train with the base's command), and the report says so
    known = rounds[1]["known_inputs"]
    assert rounds[0]["known_inputs"] is None and report["plan"]["known_inputs"] == "base-command"
    assert known["at_known"] == "base-command" and known["radius"] == report["plan"]["known_radius"]
    assert 0 <= known["known_steps"] <= known["appended_steps"]
    assert "## Intervention steps at the base's inputs" in md and "- round 0: no intervention yet" in md
    assert f"- round 1: {known['known_steps']} of {known['appended_steps']} usable intervention steps" in md
    assert "the base already shows" in md and "given the base neighbours' mean command" in md


@pytest.mark.parametrize(
    ("argv", "said"),
    [
        (["--world", "moon"], "--world: invalid choice: 'moon'"),
        (["--rounds", "0"], "--rounds: must be a whole number of at least 1"),
        (["--validation", "half"], "--validation: invalid choice: 'half'"),
        (["--runs", "0"], "--runs: must be a whole number of at least 1"),
        (["--runs", "six"], "--runs: must be a whole number of at least 1"),
        (["--original-runs", "0"], "--original-runs: must be a whole number of at least 1"),
        (["--base-share", "half"], "--base-share: invalid float value: 'half'"),
        (["--seed-check-runs", "-1"], "--seed-check-runs: must be a whole number of at least 0"),
        (["--seed-check-runs", "two"], "--seed-check-runs: must be a whole number of at least 0"),
        (["--region-check-runs", "-1"], "--region-check-runs: must be a whole number of at least 0"),
        (["--known-inputs", "maybe"], "--known-inputs: invalid choice: 'maybe'"),
        (["--known-radius", "wide"], "--known-radius: invalid float value: 'wide'"),
    ],
)
def test_bad_improve_values_give_one_clear_error(argv, said, tmp_path, capsys):
    from scoutd import cli

    with pytest.raises(SystemExit) as exit_info:
        cli.main(["experiment", "improve", "--quick", "--out", str(tmp_path / "x"), *argv])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and said in err and "Traceback" not in err
    assert [line for line in err.splitlines() if "error:" in line] == [err.strip().splitlines()[-1]]
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("share", ["1", "-0.5", "nan"])
def test_a_base_share_outside_0_to_1_is_one_clear_error(share, tmp_path, run_cli):
    code, out, err = run_cli("experiment", "improve", "--quick", "--base-share", share, "--out", tmp_path / "x")
    assert code == 2 and "--base-share: must be a number from 0 (off) up to below 1" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    ("option", "value", "said"),
    [
        *[("--known-radius", v, "--known-radius: must be a number above 0") for v in ("0", "-1", "nan", "inf")],
        *[
            ("--forget-limit", v, "--forget-limit: must be 0 (off) or a number of at least 1")
            for v in ("0.5", "-1", "nan", "inf")
        ],
    ],
)
def test_a_known_radius_or_forget_limit_out_of_range_is_one_clear_error(option, value, said, tmp_path, run_cli):
    code, out, err = run_cli("experiment", "improve", "--quick", option, value, "--out", tmp_path / "x")
    assert code == 2 and said in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and not (tmp_path / "x").exists()


def test_with_warm_start_each_retraining_starts_from_the_network_the_robot_ran(tmp_path, run_cli):
    from scoutd.jobs.improve import ImprovePlan, ImproveRequest
    from scoutd.learning.bundle import load_bundle

    assert ImproveRequest().plan().warm_start is ImprovePlan.warm_start is False  # afresh: it did not win
    out = tmp_path / "improve"
    code, stdout, err = run_cli(
        "experiment", "improve", "--quick", "--rounds", "1", "--warm-start", "--json", "--out", out
    )
    assert code == 0, err
    report = json.loads(stdout)
    assert report["plan"]["warm_start"] is True
    first, second = (load_bundle(out / "models" / f"round-{n}.safetensors") for n in (0, 1))
    assert "started_from" not in first["training"]["settings"]  # round 0 trains afresh
    assert second["training"]["settings"]["started_from"] == {
        "data_sha256": first["training"]["data_sha256"],
        "seed": first["training"]["seed"],
    }
    # it scales by its own set (round 0's weights re-expressed), which holds round 0's hand-overs
    assert not np.allclose(second["normalisation"]["input_std"], first["normalisation"]["input_std"])


def test_a_warm_retraining_the_forget_limit_holds_back_is_retrained_afresh(tmp_path, run_cli, monkeypatch):
    from scoutd.learning.bundle import load_bundle

    verdicts = refuse_the_first_deployment(monkeypatch)
    out = tmp_path / "improve"
    code, stdout, err = run_cli(
        "experiment", "improve", "--quick", "--rounds", "1", "--warm-start", "--json", "--out", out
    )
    assert code == 0, err
    zero, one = json.loads(stdout)["rounds"]
    assert len(verdicts) == 2  # the warm retraining, then the one afresh
    assert zero["warm_fallback"] is None and one["warm_fallback"]["warm_why"] == "refused by the test"
    assert one["deployment"]["deployed"] and one["model"] == one["trained_model"]
    assert "started_from" not in load_bundle(one["model"])["training"]["settings"]  # afresh
    assert "retrained afresh" in (out / "report.md").read_text()


def test_the_known_inputs_rule_is_on_by_default_and_a_parameter_of_the_loop():
    from scoutd.jobs.improve import ImprovePlan, ImproveRequest, RequestError

    assert ImproveRequest().plan().known_inputs == ImprovePlan.known_inputs == "base-command"
    assert ImproveRequest(quick=True).plan().known_inputs == "base-command"
    assert ImproveRequest(known_inputs="keep").plan().known_inputs == "keep"
    assert ImproveRequest().plan().known_radius == ImprovePlan.known_radius == 2.0
    assert ImproveRequest(known_inputs="base-command", known_radius=0.5).plan().known_inputs == "base-command"
    assert ImproveRequest(quick=True, known_inputs="keep", known_radius=2).plan().known_radius == 2.0
    with pytest.raises(RequestError, match="--known-inputs"):
        ImproveRequest(known_inputs="ignore").validate()
    with pytest.raises(RequestError, match="--known-radius"):
        ImproveRequest(known_radius=True).validate()


def test_an_option_of_the_paper_experiments_is_refused_by_improve(tmp_path, run_cli):
    code, out, err = run_cli("experiment", "improve", "--quick", "--seeds", "2", "--out", tmp_path / "x")
    assert code != 0 and "--seeds" in err and "wall-follow and midline" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists()


def test_the_loop_refuses_a_folder_that_already_holds_files(tmp_path, run_cli):
    (tmp_path / "notes.txt").write_text("mine")
    code, out, err = run_cli("experiment", "improve", "--quick", "--out", tmp_path)
    assert code != 0 and str(tmp_path) in err and "new or empty folder" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_a_retraining_that_forgets_the_original_task_is_not_deployed():
    from scoutd.jobs.improve import ImprovePlan, ImproveRequest, deployment

    assert ImproveRequest().plan().forget_limit == ImprovePlan.forget_limit == 1.10
    assert ImproveRequest(forget_limit=0).plan().forget_limit is None  # 0: off
    assert ImproveRequest(forget_limit=1.5).plan().forget_limit == 1.5
    within = deployment(1.10, 0.0106, 0.0111)
    assert within["deployed"] and within["limit_m"] == pytest.approx(0.01166)
    # wall-end-round's round 2 (docs/learning.md §7, eighth pass): every seed 6-11 cm off
    refused = deployment(1.10, 0.0106, 0.0637)
    assert not refused["deployed"]
    assert refused["why"] == "its original-task check error 63.7 mm is above 1.1 x round 0's (11.7 mm)"
    # nothing to judge by: deployed, and it says why
    assert deployment(None, 0.0106, 0.0637)["deployed"] and deployment(1.1, None, 0.0637)["deployed"]
    assert deployment(1.1, 0.0106, None)["why"] == "no original-task check to judge by"


def test_the_first_scored_seed_is_a_parameter_kept_apart_from_the_seed_check():
    from scoutd.jobs.improve import ImprovePlan, ImproveRequest, RequestError

    assert ImproveRequest().plan().first_sim_seed == ImprovePlan.first_sim_seed == 7
    assert ImproveRequest(first_sim_seed=21).plan().first_sim_seed == 21
    assert ImproveRequest(first_sim_seed=104).plan().first_sim_seed == 104  # after the check's 101-103
    with pytest.raises(RequestError, match=r"the scored runs' seeds 92-103 would include the seed check's 101-103"):
        ImproveRequest(first_sim_seed=92)
    ImproveRequest(first_sim_seed=92, seed_check_runs=0)  # no check: nothing to keep apart
    with pytest.raises(RequestError, match="--first-sim-seed"):
        ImproveRequest(first_sim_seed=-1)
    # nor the seeds a round not deployed gathers new hand-overs on (1000 on, 100 a round)
    with pytest.raises(RequestError, match=r"seeds 1000-1399 a round that is not deployed gathers its hand-overs on"):
        ImproveRequest(first_sim_seed=990)
    ImproveRequest(first_sim_seed=988)
    # so many runs from the default first seed that they reach the check's seeds: refused too
    with pytest.raises(RequestError, match=r"--original-runs: the scored runs' seeds 7-106 would include"):
        ImproveRequest(original_runs=100)
    with pytest.raises(RequestError, match=r"--runs: the scored runs' seeds 7-106 would include"):
        ImproveRequest(runs=100)


def test_the_original_task_is_run_twelve_times_a_round_by_default_and_that_is_a_parameter():
    from scoutd.jobs.improve import ImprovePlan, ImproveRequest

    assert ImproveRequest().plan().original_runs == ImprovePlan.original_runs == 12
    assert ImproveRequest(original_runs=3).plan().original_runs == 3
    assert ImproveRequest(quick=True).plan().original_runs == 1
    assert ImproveRequest(quick=True, original_runs=2).plan().original_runs == 2


def test_the_paper_experiments_refuse_the_improve_options(tmp_path, run_cli):
    code, out, err = run_cli("experiment", "wall-follow", "--quick", "--world", "room", "--out", tmp_path / "x")
    assert code != 0 and "--world" in err and "improve" in err
    assert not (tmp_path / "x").exists()
    code, out, err = run_cli("experiment", "midline", "--quick", "--reselect-view", "--out", tmp_path / "x")
    assert code != 0 and "--reselect-view is an option of `scoutctl experiment improve` only" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists()
    code, out, err = run_cli("experiment", "wall-follow", "--quick", "--validation", "apart", "--out", tmp_path / "x")
    assert code != 0 and "--validation is an option of `scoutctl experiment improve` only" in err
    assert not (tmp_path / "x").exists()
    code, out, err = run_cli("experiment", "wall-follow", "--quick", "--base-share", "0.5", "--out", tmp_path / "x")
    assert code != 0 and "--base-share is an option of `scoutctl experiment improve` only" in err
    assert not (tmp_path / "x").exists()
    code, out, err = run_cli("experiment", "wall-follow", "--quick", "--known-inputs", "drop", "--out", tmp_path / "x")
    assert code != 0 and "--known-inputs is an option of `scoutctl experiment improve` only" in err
    assert not (tmp_path / "x").exists()
    code, out, err = run_cli(
        "experiment", "wall-follow", "--quick", "--region-check-runs", "3", "--out", tmp_path / "x"
    )
    assert code != 0 and "--region-check-runs is an option of `scoutctl experiment improve` only" in err
    assert not (tmp_path / "x").exists()
    code, out, err = run_cli("experiment", "midline", "--quick", "--warm-start", "--out", tmp_path / "x")
    assert code != 0 and "--warm-start is an option of `scoutctl experiment improve` only" in err
    code, out, err = run_cli("experiment", "midline", "--quick", "--runs", "6", "--out", tmp_path / "x")
    assert code != 0 and "--runs is an option of `scoutctl experiment improve` only" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists()


def test_runs_per_round_is_a_parameter_that_quick_does_not_override():
    from scoutd.jobs.improve import ImprovePlan, ImproveRequest

    assert ImproveRequest().plan().runs_per_round == ImprovePlan.runs_per_round == 6
    assert ImproveRequest(quick=True).plan().runs_per_round == 1
    assert ImproveRequest(quick=True, runs=4).plan().runs_per_round == 4
    assert ImproveRequest(runs=2).plan().runs_per_round == 2


def test_the_base_share_is_off_by_default_and_a_parameter_of_the_loop():
    from scoutd.jobs.improve import ImprovePlan, ImproveRequest

    assert ImproveRequest().plan().base_share is ImprovePlan.base_share is None
    assert ImproveRequest(quick=True, base_share=0.5).plan().base_share == 0.5
    assert ImproveRequest(base_share=0.3).plan().base_share == 0.3
    assert ImproveRequest(base_share=0).plan().base_share is None


def test_the_seed_check_is_on_by_default_a_parameter_and_off_at_zero():
    from scoutd.jobs.improve import ImprovePlan, ImproveRequest, RequestError

    assert ImproveRequest().plan().seed_check_runs == ImprovePlan.seed_check_runs == 3
    assert ImproveRequest(seed_check_runs=0).plan().seed_check_runs == 0
    assert ImproveRequest(quick=True, seed_check_runs=2).plan().seed_check_runs == 2
    with pytest.raises(RequestError, match="--seed-check-runs"):
        ImproveRequest(seed_check_runs=-1).validate()
    plan = ImprovePlan()
    checked = set(range(plan.seed_check_first_sim_seed, plan.seed_check_first_sim_seed + plan.seed_check_runs))
    scored = set(range(plan.first_sim_seed, plan.first_sim_seed + max(plan.runs_per_round, plan.original_runs)))
    assert not checked & scored  # the check never chooses on the runs the report scores


def _fake_training(val_losses):
    from types import SimpleNamespace

    per_seed = [{"seed": seed, "val_loss": loss} for seed, loss in enumerate(val_losses)]
    result = SimpleNamespace(per_seed=per_seed, best_index=int(np.argmin(val_losses)))
    return SimpleNamespace(trained=result, selection="selection", calibration={"monitor": 1})


def _fake_bundles(monkeypatch):
    """save_bundle records which network each path holds instead of writing it."""
    import scoutd.learning.bundle as bundle

    holds: dict[str, int] = {}
    monkeypatch.setattr(
        bundle, "save_bundle", lambda path, result, selection, calibration, *, network_index: holds.update(
            {str(path): network_index}
        )
    )  # fmt: skip
    return holds


def test_the_seed_kept_is_the_one_that_drives_the_original_task_best_on_the_validation_seeds(monkeypatch, tmp_path):
    from types import SimpleNamespace

    from scoutd.jobs.improve import ImprovePlan, check_seeds, pick_seed

    holds = _fake_bundles(monkeypatch)
    # seed 1 has the lowest validation loss but drives the straight wall worst; seed 2 drives it best
    error_by_network = {0: 0.012, 1: 0.021, 2: 0.009, 3: 0.015}
    asked = []

    def original_task_runs(path, sim_seeds):
        asked.append(list(sim_seeds))
        error = error_by_network[holds[str(path)]]
        return [
            SimpleNamespace(metrics=SimpleNamespace(positional_error_m=error + 0.001 * k))
            for k in range(len(sim_seeds))
        ]

    model = tmp_path / "round-1.safetensors"
    holds[str(model)] = 1  # as the training wrote it: the lowest validation loss's network
    check = check_seeds(ImprovePlan(), _fake_training([0.5, 0.2, 0.4, 0.3]), model, original_task_runs)
    assert check["kept"] == 2 and check["by_validation_loss"] == 1
    assert holds[str(model)] == 2  # the bundle the round runs is rewritten with the kept network
    assert asked == [[101, 102, 103]] * 4 and check["sim_seeds"] == [101, 102, 103]
    assert check["error_m"]["2"] == pytest.approx(0.010)
    assert pick_seed({0: [0.01, 0.03], 1: [0.02, 0.02], 2: [0.05]}) == 0  # lowest mean, the lower seed on a tie
    # off: the lowest validation loss keeps it, and nothing is driven or rewritten
    asked.clear()
    off = check_seeds(ImprovePlan(seed_check_runs=0), _fake_training([0.5, 0.2]), model, original_task_runs)
    assert off["kept"] == 1 and asked == [] and "error_m" not in off


def test_the_region_check_keeps_the_seed_that_asks_least_among_those_within_the_forget_limit(monkeypatch, tmp_path):
    from types import SimpleNamespace

    from scoutd.jobs.improve import ImprovePlan, check_seeds, pick_seed, seed_lines

    holds = _fake_bundles(monkeypatch)
    # seed 0 drives the straight wall best but asks for help in the region every run; seed 2 never
    # asks but forgets the straight wall (above the limit); seed 1 asks once in three, within it
    error_by_network = {0: 0.010, 1: 0.011, 2: 0.030}
    asks_by_network = {0: [1, 2, 1], 1: [0, 1, 0], 2: [0, 0, 0]}
    region_asked = []

    def original_task_runs(path, sim_seeds):
        return [SimpleNamespace(metrics=SimpleNamespace(positional_error_m=error_by_network[holds[str(path)]]))] * len(
            sim_seeds
        )

    def region_check(path, sim_seeds):
        region_asked.append(list(sim_seeds))
        return asks_by_network[holds[str(path)]][: len(sim_seeds)]

    model = tmp_path / "round-1.safetensors"
    holds[str(model)] = 0
    plan = ImprovePlan(region_check_runs=3)
    check = check_seeds(plan, _fake_training([0.1, 0.2, 0.3]), model, original_task_runs, region_check, 0.0117)
    assert check["kept"] == 1 and holds[str(model)] == 1 and check["by_original_task"] == 0
    assert region_asked == [[101, 102, 103]] * 3 and check["region_sim_seeds"] == [101, 102, 103]
    assert check["region_asks"] == {"0": pytest.approx(4 / 3), "1": pytest.approx(1 / 3), "2": 0.0}
    line = seed_lines({"rounds": [{"round": 1, "seed_check": check}]})[0]
    assert "fewest requests for help in the changed region" in line and "0: 1.33, 1: 0.33, 2: 0.00" in line
    assert "limit 0.012" in line and "the original task alone: seed 0" in line
    # no limit: every seed may be kept; none within it: the lowest error alone
    assert pick_seed({0: [0.01], 1: [0.03]}, {0: [1.0], 1: [0.0]}, None) == 1
    assert pick_seed({0: [0.02], 1: [0.03]}, {0: [1.0], 1: [0.0]}, 0.01) == 0
    # a tie in asks goes to the lower error, then the lower seed
    assert pick_seed({0: [0.012], 1: [0.011], 2: [0.011]}, {0: [0.0], 1: [0.0], 2: [0.0]}, 0.02) == 1
    # without the callable (round 0, or the check off) the original task alone chooses
    region_asked.clear()
    alone = check_seeds(plan, _fake_training([0.1, 0.2, 0.3]), model, original_task_runs, None, 0.0117)
    assert alone["kept"] == 0 and region_asked == [] and "region_asks" not in alone


def test_a_loop_with_the_region_check_drives_each_retrained_seed_in_the_test_world(tmp_path):
    from dataclasses import replace

    from scoutd.jobs.improve import ImprovePlan, run_improve

    plan = replace(ImprovePlan(**ImprovePlan.QUICK), rounds=1, seeds=2, epochs=10, region_check_runs=1)
    report = run_improve(plan, tmp_path / "improve")
    first, second = (r["seed_check"] for r in report["rounds"])
    assert "region_asks" not in first  # round 0 knows only the base task
    assert second["region_sim_seeds"] == [101] and set(second["region_asks"]) == {"0", "1"}
    assert all(asks >= 0 for asks in second["region_asks"].values())
    assert second["limit_m"] == pytest.approx(1.10 * first["error_m"][str(first["kept"])])
    assert second["kept"] in (0, 1) and second["by_original_task"] in (0, 1)


def test_a_region_check_run_counts_its_alerts_and_contacts_in_the_changed_region_only():
    from scoutd.jobs.improve import region_asks

    world = World.load("room")
    region = ChangedRegion(world, World.load("straight-wall"))
    assert region.contains(0.6, 0.6) and not region.contains(3.0, 0.6)
    # an alert outside the region (a false alarm on the straight part), one inside, then a contact inside
    truth = [(3.0, 0.6, np.pi), (1.0, 0.6, np.pi), (0.6, 0.6, np.pi), (0.2, 0.6, np.pi), (0.2, 0.6, np.pi)]
    bumper = [False, False, False, True, True]
    alerts = [
        {"kind": "trend", "true_pose": [3.0, 0.6, 0.0], "request_id": "a0"},
        {"kind": "envelope", "true_pose": [0.6, 0.6, 0.0], "request_id": "a1"},
    ]
    run = _fake_run(truth, bumper, [False] * 5, alerts=alerts)
    assert region_asks(run, region) == 2
    assert region_asks(_fake_run(truth[:1], [False], [False]), region) == 0


def test_the_region_check_is_a_parameter_and_its_seeds_are_kept_apart_from_the_scored_runs():
    from scoutd.jobs.improve import ImprovePlan, ImproveRequest, RequestError

    assert ImproveRequest().plan().region_check_runs == ImprovePlan.region_check_runs == 0  # off: it did not win
    assert ImproveRequest(region_check_runs=3).plan().region_check_runs == 3
    assert ImproveRequest(region_check_runs=0).plan().region_check_runs == 0
    with pytest.raises(RequestError, match="--region-check-runs"):
        ImproveRequest(region_check_runs=-1).validate()
    # it chooses among the seeds the seed check drives: without that check it would do nothing
    with pytest.raises(RequestError, match=r"--region-check-runs: chooses among .* --seed-check-runs 0 turns that off"):
        ImproveRequest(region_check_runs=3, seed_check_runs=0).validate()
    ImproveRequest(region_check_runs=0, seed_check_runs=0).validate()
    # five region check runs take seeds 101-105: scored runs from 94 (94-105) would choose on them
    with pytest.raises(RequestError, match=r"seed check's 101-105"):
        ImproveRequest(first_sim_seed=94, region_check_runs=5).validate()
    ImproveRequest(first_sim_seed=89, region_check_runs=5).validate()  # 89-100: apart


def _fake_run(truth, bumper, by_person, alerts=(), interventions=()):
    from types import SimpleNamespace

    from scoutd.jobs.policy_run import Trace

    trace = Trace(truth=list(truth), bumper=list(bumper), by_person=list(by_person), alerts=list(alerts))
    return SimpleNamespace(trace=trace, interventions=tuple(interventions))


def test_the_round_counts_a_contact_and_the_hand_over_that_answered_it():
    from types import SimpleNamespace

    from scoutd.jobs.improve import round_figures, table

    world = World.load("room")
    region = ChangedRegion(world, World.load("straight-wall"))
    # the network drives into the first corner (0.6, 0.6 on the path; the wall at x = 0), the
    # bumper presses, the person is handed the robot back on the path and drives 3 steps
    truth = [(1.0, 0.6, np.pi), (0.6, 0.6, np.pi), (0.2, 0.6, np.pi), (0.2, 0.6, np.pi)]
    truth += [(1.1, 0.6, np.pi), (1.0, 0.6, np.pi), (0.9, 0.6, np.pi)]
    bumper = [False, False, True, True, False, False, False]
    person = [False, False, False, False, True, True, True]
    contact = {"request_id": "c1", "episode": 4, "steps": 3, "after_contact": True}
    alert = {"request_id": "a1", "episode": 3, "steps": 150, "after_contact": False}
    run = _fake_run(
        truth, bumper, person, alerts=[{"kind": "envelope", "true_pose": [1.0, 0.6, 0.0], "request_id": "a1"}],
        interventions=[alert, contact],
    )  # fmt: skip
    metrics = SimpleNamespace(positional_error_m=0.01, mean_vector_difference=0.0, collisions=0, alerts=0, failed=False)
    original = SimpleNamespace(metrics=metrics, trace=SimpleNamespace(alerts=[]))
    row = round_figures(0, [run], [original], region, world)
    assert row["collisions"]["total"] == 1 and row["changed_region"]["collisions"] == 1
    assert row["interventions"] == 2 and row["intervention_steps"] == 153
    assert row["contact_interventions"] == 1 and row["contact_intervention_steps"] == 3
    assert row["alerts_unanswered"] == 0
    row.update(trained_on=["base.mcap"])
    line = table({"rounds": [row]})[-1]
    assert line.startswith("| 0 | 1 | 1.00 +- 0.00 (1) |") and line.endswith("| 153 (0) | 3 (1) |")


def test_every_improve_world_has_the_task_and_a_changed_region():
    base = World.load("straight-wall")
    for name in IMPROVE_WORLDS:
        region = ChangedRegion(World.load(name), base)
        assert 0 < np.mean(region.changed) < 1, name


def _round(errors_m):
    from scoutd.jobs.improve import _spread

    spread = _spread(errors_m)
    return {
        "original_task": {
            "positional_error_m": spread["mean"],
            "positional_error_std_m": spread["std"],
            "positional_error_sem_m": spread["sem"],
            "runs": len(errors_m),
        }
    }


def test_the_original_task_goal_is_judged_on_the_mean_of_several_runs_with_the_ratios_spread():
    from scoutd.jobs.improve import original_task_goal

    # round 0 and three later rounds, three runs each (one 60 s run's error moves by millimetres)
    goal = original_task_goal(
        [
            _round([0.011, 0.015, 0.017]),
            _round([0.014, 0.017, 0.013]),
            _round([0.012, 0.0155, 0.016]),
            _round([0.01, 0.01, 0.01]),
        ]
    )
    assert goal["worst_round"] == 1 and goal["runs_per_round"] == 3
    assert goal["ratio"] == pytest.approx((0.044 / 3) / (0.043 / 3))
    assert 0.05 < goal["ratio_sem"] < 0.3  # the noise of three runs is far wider than 10 %
    assert goal["met"] is True and goal["within_noise"] is True
    worse = original_task_goal([_round([0.010, 0.0101, 0.0099]), _round([0.020, 0.0201, 0.0199])])
    assert worse["met"] is False and worse["within_noise"] is False and worse["ratio"] == pytest.approx(2.0)
    single = original_task_goal([_round([0.011]), _round([0.014])])
    assert single["ratio_sem"] == 0.0 and single["within_noise"] is None and single["met"] is False


def test_the_round_figure_counts_every_runs_alerts_in_its_legend(tmp_path, monkeypatch):
    import scoutd.reports.improve_plots as improve_plots
    from scoutd.jobs.improve import BASE_WORLD
    from scoutd.jobs.policy_run import Trace

    def run(alert_xs):
        xs = np.linspace(1.0, 4.0, 30)
        return Trace(
            truth=[(x, -0.6, 0.0) for x in xs],
            by_person=[False] * 30,
            bumper=[False] * 30,
            alerts=[{"true_pose": [x, -0.6, 0.0]} for x in alert_xs],
        )

    figures = []
    monkeypatch.setattr(improve_plots, "save_png", lambda fig, path: figures.append(fig) or path)
    region = ChangedRegion(World.load("wall-end-round"), World.load(BASE_WORLD))
    # The first run, the one drawn in full, has no alert; the other two have three between them.
    improve_plots.plot_round([run([]), run([2.0]), run([2.5, 3.0])], region, tmp_path / "round.png", title="t")
    labels = [text.get_text() for text in figures[0].axes[0].get_legend().get_texts()]
    assert [label for label in labels if label.startswith("monitor alert")] == ["monitor alert (3 in 3 runs)"]


def test_validation_none_trains_on_every_step_since_the_seed_check_chooses_the_seed(tmp_path, run_cli):
    out = tmp_path / "improve"
    code, stdout, err = run_cli(
        "experiment", "improve", "--quick", "--rounds", "1", "--validation", "none", "--json", "--out", out
    )
    assert code == 0, err
    report = json.loads(stdout)
    assert report["plan"]["validation"] == "none"
    assert [r["validation_split"] for r in report["rounds"]] == ["nothing held out", "nothing held out"]


def test_a_round_not_deployed_gathers_new_hand_overs_instead_of_repeating_the_old(tmp_path, run_cli, monkeypatch):
    """Its scored runs repeat the round before it step for step (same model, same seeds): their
    hand-overs go apart, and runs on new seeds record what the next retraining learns from."""
    refuse_the_first_deployment(monkeypatch)
    out = tmp_path / "improve"
    code, stdout, err = run_cli("experiment", "improve", "--quick", "--rounds", "2", "--json", "--out", out)
    assert code == 0, err
    rounds = json.loads(stdout)["rounds"]
    zero, one, two = rounds
    assert not one["deployment"]["deployed"] and one["model"] == zero["model"]
    # the scored runs repeat round 0's exactly, and are not appended again
    assert one["alerts"] == zero["alerts"] and one["intervention_steps"] == zero["intervention_steps"]
    repeated = sorted((out / "repeated" / "round-1").glob("*.mcap"))
    assert len(repeated) == one["runs"]
    # (by folder: a file's name is its session's second, and two folders can share one)
    assert all(Path(f).parent == out / "interventions" for f in two["trained_on"][1:])
    # ... and the new seeds' hand-overs are: round 2 trains on round 0's and those
    gathered = one["gathered"]
    assert gathered["sim_seeds"] == [1100] and gathered["scored_runs_recorded_in"] == str(out / "repeated" / "round-1")
    assert gathered["interventions"] >= 1 and gathered["intervention_steps"] > 0
    new_files = set(two["trained_on"]) - set(one["trained_on"])
    assert new_files and set(one["trained_on"]) <= set(two["trained_on"])
    assert two["deployment"]["deployed"] and zero.get("gathered") is None and two.get("gathered") is None
    assert "new hand-over(s)" in (out / "report.md").read_text()
