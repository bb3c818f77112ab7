"""Every scoutctl verb explains itself: --help exits 0 and shows an example, every option of
every verb and sub-verb says what it is for, and no default reads "None"."""

from __future__ import annotations

import argparse

import pytest

from scoutd import cli
from scoutd.service import daemon
from scoutd.version import software_version

VERBS = [name for name in cli.build_parser()._subparsers._group_actions[0].choices]


def _parsers(parser: argparse.ArgumentParser, path=()):
    """(command words, parser) for the top parser, every verb and every sub-verb."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


PARSERS = list(_parsers(cli.build_parser()))
VERB_PARSERS = [(words, p) for words, p in PARSERS if words and words != ("emulator",)]


def _ids(items):
    return [" ".join(words) or "scoutctl" for words, _ in items]


def test_there_are_verbs():
    assert {
        "quickstart",
        "drive",
        "demo",
        "demos",
        "filter",
        "train",
        "run",
        "monitor",
        "requests",
        "experiment",
        "status",
        "watch",
        "stop",
        "reset",
        "stop-robot",
        "emulator",
    } <= set(VERBS)


@pytest.mark.parametrize("verb", VERBS)
def test_help_has_an_example(verb, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([verb, "--help"])
    assert exit_info.value.code == 0
    assert "example" in capsys.readouterr().out.lower()


@pytest.mark.parametrize(("words", "parser"), VERB_PARSERS, ids=_ids(VERB_PARSERS))
def test_every_verb_and_sub_verb_has_a_description_or_help_and_an_example(words, parser):
    text = parser.format_help()
    assert "example" in text.lower(), f"scoutctl {' '.join(words)} --help shows no example"
    assert parser.description or parser.epilog, f"scoutctl {' '.join(words)} has no description"


@pytest.mark.parametrize(("words", "parser"), PARSERS, ids=_ids(PARSERS))
def test_every_option_has_help_and_no_default_reads_none(words, parser):
    for action in parser._actions:
        if action.help == argparse.SUPPRESS or isinstance(action, argparse._SubParsersAction):
            continue
        name = "/".join(action.option_strings) or action.dest
        assert action.help, f"scoutctl {' '.join(words)}: {name} has no help"
    assert "default None" not in parser.format_help(), f"scoutctl {' '.join(words)} --help says 'default None'"
    assert "(default: None)" not in parser.format_help()


def test_the_demos_actions_have_their_own_help(capsys):
    for action in ("list", "show", "plot", "export", "import"):
        with pytest.raises(SystemExit):
            cli.main(["demos", action, "--help"])
        out = capsys.readouterr().out
        assert "example" in out.lower() and "positional arguments" in out


def test_no_verb_prints_usage(capsys):
    assert cli.main([]) == cli.EXIT_USAGE
    assert "usage" in capsys.readouterr().out.lower()


@pytest.mark.parametrize("main", [cli.main, daemon.main], ids=["scoutctl", "scoutd"])
def test_version(main, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.split()[-1] == software_version()


@pytest.mark.parametrize(
    "argv",
    [
        ["-v", "--socket", "/tmp/x.sock", "status"],
        ["status", "-v", "--socket", "/tmp/x.sock"],
        ["--socket", "/tmp/x.sock", "status", "-v"],
    ],
)
def test_global_options_are_accepted_before_and_after_the_verb(argv):
    args = cli.build_parser().parse_args(argv)
    assert args.verbose is True and args.socket == "/tmp/x.sock"


def test_global_options_after_a_sub_verb_and_not_reset_by_it():
    args = cli.build_parser().parse_args(["demos", "list", "somewhere", "-v"])
    assert args.verbose is True and args.dir == "somewhere"
    args = cli.build_parser().parse_args(["-v", "--socket", "/tmp/y.sock", "drive", "--sim"])
    assert args.verbose is True and args.socket == "/tmp/y.sock"  # the verb's own copies add no default


def test_stop_and_stop_robot_name_the_robot_the_same_way():
    parser = cli.build_parser()
    assert parser.parse_args(["stop", "--robot", "/dev/scout"]).robot == "/dev/scout"
    assert parser.parse_args(["stop-robot", "--robot", "/dev/scout"]).robot == "/dev/scout"
    assert parser.parse_args(["stop-robot", "--device", "/dev/scout"]).robot == "/dev/scout"  # old spelling
    assert "--device" not in parser._subparsers._group_actions[0].choices["stop-robot"].format_help()


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["run", "m.pt", "--duration", "-5"], "--duration"),
        (["run", "m.pt", "--duration", "nan"], "--duration"),
        (["quickstart", "--episodes", "0"], "--episodes"),
        (["quickstart", "--epochs", "-1"], "--epochs"),
        (["demo", "--episodes", "2.5"], "--episodes"),
        (["demo", "--reset-time", "-1"], "--reset-time"),
        (["drive", "--rate", "0"], "--rate"),
        (["drive", "--rate", "100"], "--rate"),
        (["train", "x.mcap", "--out", "m.pt", "--seeds", "0"], "--seeds"),
        (["filter", "x.mcap", "--smooth-window", "0"], "--smooth-window"),
        (["filter", "x.mcap", "--slope-window", "1"], "--slope-window"),
        (["filter", "x.mcap", "--tolerance", "-0.1"], "--tolerance"),
        (["experiment", "midline", "--sets", "0"], "--sets"),
        (["watch", "--count", "-1"], "--count"),
        # a negative seed failed later, naming the simulator's internal URL
        (["run", "m.pt", "--seed", "-1"], "--seed"),
        (["demo", "--sim", "--seed", "-1"], "--seed"),
        (["quickstart", "--seed", "-1", "--out", "q"], "--seed"),
        (["emulator", "--seed", "-1"], "--seed"),
    ],
)
def test_numeric_options_are_refused_by_the_parser_naming_the_option(argv, option, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert f"argument {option}:" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []  # refused before any work: quickstart made no folder


@pytest.mark.parametrize("argv", [["--world", "hallway"], ["--realtime"]])
def test_a_simulator_option_with_a_real_robot_is_refused_not_ignored(argv, capsys, tmp_path):
    """Found by a user: `run --robot /tmp/s --world hallway --realtime` drove, ignoring both."""
    code = cli.main(
        ["--socket", str(tmp_path / "none.sock"), "drive", "--robot", str(tmp_path / "no-such-port"), *argv]
    )
    err = capsys.readouterr().err
    assert code == cli.EXIT_USAGE and f"{argv[0]}: applies to the emulated robot only (--sim)" in err


def test_a_world_file_that_is_missing_or_not_a_map_says_which(capsys, tmp_path):
    for world, says in [
        (str(tmp_path / "nowhere.json"), "no such file; check the path"),
        (str(tmp_path / "binary.json"), "not a world map (not UTF-8 text)"),
        ("nowhere", "unknown world 'nowhere': give a map file path"),
    ]:
        (tmp_path / "binary.json").write_bytes(b"\x89PNG\xff\xfe")
        code = cli.main(["--socket", str(tmp_path / "none.sock"), "drive", "--sim", "--world", world])
        err = capsys.readouterr().err
        assert code != 0 and says in err and "Traceback" not in err, (world, err)
