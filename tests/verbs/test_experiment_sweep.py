"""The demonstrator sweep end to end at its CI size: every row run as an experiment of its own,
the share of repositioning measured from the ground truth and ordered as the rows ask, each
row's figures and goals in sweep.json, sweep.md and the figure; and the options it cannot take
refused in one line before any work."""

from __future__ import annotations

import json
import logging

import pytest

from scoutd.jobs.experiment import SELECTIONS, SWEEP_QUICK, SWEEP_ROWS, UNFILTERED_GOAL_MIN_SHARE, sweep_pool
from scoutd.outputs import is_kind


def _one_error_line(err: str, *needles: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], (needle, err)
    return lines[0]


def test_quick_sweep_reports_every_row_with_its_measured_share(tmp_path, run_cli):
    out = tmp_path / "sweep"
    code, stdout, err = run_cli("experiment", "wall-follow", "--sweep", "--quick", "--json", "--out", out)
    assert code == 0, err
    report = json.loads(stdout)
    assert report["sweep"] == {"which": "wall-follow", "quick": True, "per_row": dict(SWEEP_QUICK), "workers": 2}
    rows = {r["row"]: r for r in report["rows"]}
    assert [r["row"] for r in report["rows"]] == [row.name for row in SWEEP_ROWS]

    # the share rows do what they ask: measured from the labels, in the order asked
    shares = [rows[name]["measured_share"] for name in ("share-10", "share-25", "share-40")]
    assert shares == sorted(shares) and shares[0] < 0.2 and shares[2] > 0.3, shares
    for row in SWEEP_ROWS:
        r = rows[row.name]
        assert r["aimed_share"] == row.aimed_share and 0.0 < r["measured_share"] < 1.0
        assert 0.0 <= r["precision"] <= 1.0 and 0.0 <= r["recall"] <= 1.0
        assert set(r["mvd"]) == set(r["failures"]) == set(r["collisions"]) == set(SELECTIONS)
        assert r["networks"] == dict.fromkeys(SELECTIONS, 1)
        # each set's view and key sensors (the unit its MVD is in), and the unit-free positional error
        row_report = json.loads((out / "rows" / row.name / "report.json").read_text())
        assert r["views"] == [s["view"] for s in row_report["filter_scores"]]
        assert r["key_sensors"] == [s["key_sensors"] for s in row_report["filter_scores"]]
        assert r["positional_error_m"] == {sel: row_report["table2"][sel]["positional_error_m"] for sel in SELECTIONS}
        mvd = r["mvd"]
        if r["failures"] == dict.fromkeys(SELECTIONS, 0):
            assert r["filtered_vs_hand_filtered"] == pytest.approx(mvd["auto"] / mvd["truth"])
            assert r["filtered_vs_unfiltered"] == pytest.approx(mvd["auto"] / mvd["none"])
        goals = r["goals"]
        assert goals["filtered_vs_hand_filtered_mvd"]["target"] == "<= 1.3"
        # filtered/unfiltered is a goal only where a quarter or so of the time is repositioning
        assert ("met" in goals["filtered_vs_unfiltered_mvd"]) == (r["measured_share"] >= UNFILTERED_GOAL_MIN_SHARE)
        assert r["met"] == all(g["met"] for g in goals.values() if "met" in g)
        assert {"failures", "collisions"} <= set(goals)
        assert is_kind(out / "rows" / row.name / "report.json", "report")
    assert "met" not in rows["share-10"]["goals"]["filtered_vs_unfiltered_mvd"]
    assert report["goals"]["every_row"]["met"] == all(r["met"] for r in report["rows"])
    assert report["goals"]["default_person"]["ratio"] == rows["share-25"]["filtered_vs_hand_filtered"]

    assert is_kind(out / "sweep.json", "sweep") and json.loads((out / "sweep.json").read_text())["rows"]
    md = (out / "sweep.md").read_text()
    first_cells = [line.split("|")[1].strip() for line in md.splitlines() if line.startswith("| ")]
    assert first_cells == ["row"] + [row.name for row in SWEEP_ROWS]
    assert "default person" in md and "every row" in md
    for line in md.splitlines():
        if line.startswith("| ") and line.split("|")[1].strip() in rows:
            r = rows[line.split("|")[1].strip()]
            assert line.split("|")[6].strip() == ", ".join(
                f"{v} ({'+'.join(k)})" for v, k in zip(r["views"], r["key_sensors"], strict=True)
            )
            assert line.split("|")[12].strip() == "/".join(
                f"{100 * r['positional_error_m'][sel]:.1f}" for sel in SELECTIONS
            )
    assert (out / "sweep.png").read_bytes()[:4] == b"\x89PNG"

    # a second sweep into the same folder needs --force, and says so before any work
    code, _, err = run_cli("experiment", "wall-follow", "--sweep", "--quick", "--out", out)
    assert code != 0
    _one_error_line(err, "sweep.json", "--force")


@pytest.mark.parametrize("option", ["--seeds", "--sets"])
def test_sweep_refuses_a_size_of_its_own_in_one_line(option, tmp_path, run_cli):
    out = tmp_path / "sweep"
    code, stdout, err = run_cli("experiment", "midline", "--sweep", option, "2", "--out", out)
    assert code != 0 and stdout == ""
    line = _one_error_line(err, option, "--sweep", "2 sets x 2 seeds")
    assert "drop" in line
    assert not out.exists()


def test_sweep_refuses_a_folder_holding_something_else(tmp_path, run_cli):
    out = tmp_path / "sweep"
    out.mkdir()
    (out / "sweep.json").write_text('{"notes": 1}')
    code, _, err = run_cli("experiment", "wall-follow", "--sweep", "--quick", "--out", out, "--force")
    assert code != 0
    _one_error_line(err, "sweep.json", "not a demonstrator-sweep report")
    assert (out / "sweep.json").read_text() == '{"notes": 1}'


def test_a_sweep_workers_log_records_are_handled_by_the_starting_process(caplog):
    """A row's runtime log lines (a monitor alert is a warning) go through the handlers and the
    level of the process that runs the sweep, as in one experiment: a spawned worker starts with
    logging unconfigured, and its warnings used to bypass them (unformatted on standard error) and
    its info lines were lost under -v."""
    alerts = logging.getLogger("scoutd.jobs.policy_run")
    with caplog.at_level(logging.INFO), sweep_pool(1) as pool:
        pool.submit(alerts.warning, "event=demonstration_request kind=degrading").result()
        pool.submit(alerts.info, "a line for -v").result()
        pool.submit(alerts.debug, "below the level").result()
    assert [(r.name, r.levelno, r.getMessage()) for r in caplog.records] == [
        ("scoutd.jobs.policy_run", logging.WARNING, "event=demonstration_request kind=degrading"),
        ("scoutd.jobs.policy_run", logging.INFO, "a line for -v"),
    ]


def test_rows_runs_only_the_rows_named_and_says_the_default_person_was_not_run(tmp_path, run_cli):
    out = tmp_path / "sweep"
    code, stdout, err = run_cli(
        "experiment", "midline", "--sweep", "--quick", "--rows", "share-40", "--json", "--out", out
    )
    assert code == 0, err
    report = json.loads(stdout)
    assert [r["row"] for r in report["rows"]] == ["share-40"]
    assert [p.name for p in (out / "rows").iterdir()] == ["share-40"]
    assert report["goals"]["default_person"] is None
    assert report["goals"]["every_row"]["met"] == report["rows"][0]["met"]
    md = (out / "sweep.md").read_text()
    assert "row share-25 not run (--rows)" in md
    assert [line.split("|")[1].strip() for line in md.splitlines() if line.startswith("| ")] == ["row", "share-40"]


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (("--sweep", "--rows", "share-40,share-50"), ("--rows", "'share-50'", "share-10, share-25")),
        (("--rows", "share-40"), ("--rows", "add --sweep")),
    ],
)
def test_rows_refuses_an_unknown_row_or_no_sweep_in_one_line(args, needles, tmp_path, run_cli):
    out = tmp_path / "sweep"
    code, stdout, err = run_cli("experiment", "midline", *args, "--out", out)
    assert code != 0 and stdout == ""
    _one_error_line(err, *needles)
    assert not out.exists()


def test_rows_is_refused_by_improve(tmp_path, run_cli):
    code, _, err = run_cli("experiment", "improve", "--rows", "share-40", "--out", tmp_path / "improve")
    assert code != 0
    _one_error_line(err, "--rows", "experiment wall-follow and midline")
