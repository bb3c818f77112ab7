"""Defaults appear once, in the request types: every option of a verb that is a field of its
request has that field's default, so --help shows the request's default."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from scoutd import cli
from scoutd.jobs.common import RobotChoice
from scoutd.jobs.demo import DemoRequest
from scoutd.jobs.drive import DriveRequest
from scoutd.jobs.experiment import ExperimentPlan, ExperimentRequest
from scoutd.jobs.learning import FilterRequest, TrainRequest
from scoutd.jobs.monitor_replay import MonitorReplayRequest
from scoutd.jobs.policy_run import RunRequest
from scoutd.jobs.quickstart import QuickstartRequest

VERBS = {
    "filter": (FilterRequest,),
    "train": (TrainRequest,),
    "experiment": (ExperimentRequest,),
    "quickstart": (QuickstartRequest,),
    "monitor": (MonitorReplayRequest,),
    "drive": (DriveRequest, RobotChoice),
    "demo": (DemoRequest, RobotChoice),
    "run": (RunRequest, RobotChoice),
}


def _verb_parser(name: str) -> argparse.ArgumentParser:
    return cli.build_parser()._subparsers._group_actions[0].choices[name]


def _has_default(cls, name: str) -> bool:
    f = cls.__dataclass_fields__[name]
    return f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING


@pytest.mark.parametrize("verb", sorted(VERBS))
def test_each_option_defaults_to_its_request_field(verb):
    checked = 0
    for action in _verb_parser(verb)._actions:
        for cls in VERBS[verb]:
            if (
                action.dest in cls.__dataclass_fields__
                and action.option_strings
                and not action.required
                and _has_default(cls, action.dest)
            ):
                # --world of the task verbs defaults to the task's world (RobotChoice.world_for)
                if action.dest == "world" and verb == "drive":
                    continue
                assert action.default == cls.default(action.dest), f"scoutctl {verb} {action.option_strings[0]}"
                checked += 1
                break
    assert checked or verb == "monitor"


def test_the_experiment_help_shows_the_plans_defaults():
    text = " ".join(_verb_parser("experiment").format_help().split())
    for name in ("seeds", "sets"):
        assert f"default {ExperimentPlan.default(name)}, {ExperimentPlan.QUICK[name]} with --quick" in text
