"""What ``scoutctl train`` hands to a running scoutd: every option the verb was given, so the
daemon trains with the settings the user asked for (it used to carry only a few, and a
``--tolerance`` or ``--key-sensor`` was dropped without a word)."""

from __future__ import annotations

from pathlib import Path

from scoutd.cli import _socket_message, build_parser
from scoutd.jobs.learning import TrainRequest
from scoutd.verbs.helpers import request_from_args


def test_the_message_carries_the_filters_options_and_append_and_the_daemon_takes_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = [
        "train", "demos/a.mcap", "--out", "m.safetensors", "--view", "nearest", "--key-sensor", "nearest_4",
        "--tolerance", "0.5", "--slope-window", "30", "--method", "paper", "--append", "interventions",
        "--base-share", "0.5", "--seeds", "2",
    ]  # fmt: skip
    args = build_parser().parse_args(argv)
    message = _socket_message(args)
    assert message["key_sensor_names"] == ["nearest_4"] and message["view"] == "nearest"
    assert message["tolerance"] == 0.5 and message["slope_window"] == 30 and message["method"] == "paper"
    assert message["base_share"] == 0.5 and message["seeds"] == 2
    # paths as the daemon must read them: absolute, whatever its working directory
    assert message["append"] == str(tmp_path / "interventions")
    assert message["files"] == [str(tmp_path / "demos" / "a.mcap")]
    # the daemon builds the same request from it as the verb would run here
    received = TrainRequest.from_json(message, only=TrainRequest.SOCKET_FIELDS)
    local = request_from_args(
        TrainRequest,
        args,
        files=(str(Path("demos/a.mcap").resolve()),),
        out=str(Path("m.safetensors").resolve()),
        key_sensor_names=("nearest_4",),
        append=str(Path("interventions").resolve()),
    )
    assert received == local
    assert received.selection_params() == local.selection_params()


def test_options_the_message_cannot_carry_are_named_when_a_job_is_handed_over(tmp_path, monkeypatch):
    """Found by a user: --record, --plot, --rate and --handover keyboard were dropped without a
    word when run went to the daemon. They are named (none of the train options are: all go)."""
    from scoutd.cli import _options_not_sent

    monkeypatch.chdir(tmp_path)
    parser = build_parser()
    run = parser.parse_args(
        ["run", "m.safetensors", "--duration", "2", "--rate", "5", "--record", "r.mcap", "--plot", "figs",
         "--handover", "keyboard"]
    )  # fmt: skip
    unsent = _options_not_sent(run, _socket_message(run))
    assert "--rate 5.0" in unsent and "--record r.mcap" in unsent and "--plot figs" in unsent
    assert any(u.startswith("--handover keyboard") for u in unsent)
    assert not any(u.startswith("--duration") for u in unsent)  # that one is sent
    plain = parser.parse_args(["run", "m.safetensors"])
    assert _options_not_sent(plain, _socket_message(plain)) == []
    demo = parser.parse_args(["demo", "--episodes", "2", "--out", "mine"])
    assert _options_not_sent(demo, _socket_message(demo)) == ["--out mine"]
    train = parser.parse_args(["train", "a.mcap", "--out", "m.safetensors", "--view", "nearest", "--seeds", "2"])
    assert _options_not_sent(train, _socket_message(train)) == []
