"""Every scoutctl verb explains itself: --help exits 0 and shows an example."""

from __future__ import annotations

import pytest

from scoutd import cli

VERBS = [name for name in cli.build_parser()._subparsers._group_actions[0].choices]


def test_there_are_verbs():
    assert {"quickstart", "drive", "demo", "demos", "filter", "train", "run", "monitor", "requests",
            "experiment", "status", "watch", "stop", "reset", "stop-robot", "emulator"} <= set(VERBS)


@pytest.mark.parametrize("verb", VERBS)
def test_help_has_an_example(verb, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main([verb, "--help"])
    assert exit_info.value.code == 0
    assert "example" in capsys.readouterr().out.lower()


def test_no_verb_prints_usage(capsys):
    assert cli.main([]) == cli.EXIT_USAGE
    assert "usage" in capsys.readouterr().out.lower()
