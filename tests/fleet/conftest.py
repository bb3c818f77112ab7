"""Fixtures of the fleet tests: a recorded demonstration with its sidecar and a trained model,
made once with the project's own verbs, and a fleet of three robot processes."""

from __future__ import annotations

import pytest
from fleet_support import Fleet

from scoutd import cli


@pytest.fixture(scope="session")
def artefacts(tmp_path_factory):
    """(recording, its sidecar, model bundle), made with scoutctl demo, filter and train."""
    out = tmp_path_factory.mktemp("fleet-artefacts")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("XDG_DATA_HOME", str(out / "xdg"))
        patch.delenv("SUPERSCOUT_STATE_DIR", raising=False)
        assert (
            cli.main(
                [
                    "demo",
                    "--sim",
                    "--task",
                    "wall-follow-left",
                    "--episodes",
                    "1",
                    "--episode-time",
                    "30",
                    "--reset-time",
                    "1",
                    "--seed",
                    "11",
                    "--out",
                    str(out / "demos"),
                    "--json",
                ]
            )
            == 0
        )
        demo = next((out / "demos").glob("*.mcap"))
        assert cli.main(["filter", str(demo)]) == 0
        model = out / "wall.safetensors"
        assert cli.main(["train", str(demo), "--out", str(model), "--seeds", "1", "--epochs", "30", "--json"]) == 0
    return demo, demo.with_name(demo.name + ".selection.json"), model


@pytest.fixture
def fleet(tmp_path, artefacts):
    made = Fleet(tmp_path, artefacts)
    yield made
    made.close()
