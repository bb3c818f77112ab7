"""One default place for user data: the XDG data directory, or --state-dir, for every verb."""

from __future__ import annotations

import json
from pathlib import Path

from scoutd.userdata import DataLayout, data_layout, default_state_dir


def test_the_data_directory_follows_xdg_and_can_be_overridden():
    assert default_state_dir({"HOME": "/home/ada"}) == Path("/home/ada/.local/share/superscout")
    assert default_state_dir({"HOME": "/home/ada", "XDG_DATA_HOME": "/data"}) == Path("/data/superscout")
    # the XDG rule: a relative value is ignored
    assert default_state_dir({"HOME": "/home/ada", "XDG_DATA_HOME": "rel"}) == Path("/home/ada/.local/share/superscout")
    assert default_state_dir({"HOME": "/h", "XDG_DATA_HOME": "/data", "SUPERSCOUT_STATE_DIR": "/lab"}) == Path("/lab")
    layout = data_layout("/lab")
    assert (layout.demos, layout.models, layout.requests, layout.figures, layout.quickstart) == (
        Path("/lab/demos"),
        Path("/lab/models"),
        Path("/lab/requests.jsonl"),
        Path("/lab/figures"),
        Path("/lab/quickstart"),
    )


def test_the_daemon_uses_the_same_layout_under_its_state_dir(tmp_path):
    from scoutd.service.config import Config
    from scoutd.service.daemon import Daemon

    config = Config()
    daemon = Daemon(config, install_signals=False)
    assert daemon.data == DataLayout(Path(config.paths.state_dir))


def test_demo_and_demos_list_default_to_the_data_directory(run_cli, user_data_dir, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli("demo", "--sim", "--episodes", "1", "--episode-time", "2", "--reset-time", "0", "--json")
    assert code == 0, err
    path = Path(json.loads(out)["file"])
    assert path.parent == user_data_dir / "demos" and list(tmp_path.iterdir()) == []
    code, out, _ = run_cli("demos", "list")
    assert code == 0 and str(path) in out

    elsewhere = tmp_path.parent / f"{tmp_path.name}-state"
    code, out, err = run_cli(
        "--state-dir",
        elsewhere,
        "demo",
        "--sim",
        "--episodes",
        "1",
        "--episode-time",
        "2",
        "--reset-time",
        "0",
        "--json",
    )
    assert code == 0, err
    assert Path(json.loads(out)["file"]).parent == elsewhere / "demos"
    code, out, _ = run_cli("--state-dir", elsewhere, "requests")
    assert code == 0 and str(elsewhere / "requests.jsonl") in out
