"""An output a verb cannot make is refused before any work, with the option named and what to
do: a file where a folder goes, a folder that does not exist, one the user may not write.
Found by a user's audit: each gave a raw "[Errno 17] File exists" or "[Errno 2]", some only
after the work was done."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

from scoutd.outputs import OutputRefusedError, check_output_folder, check_output_parent
from support import run_as_nobody


def one_line(err: str, *needles: str) -> None:
    lines = [line for line in err.strip().splitlines() if line]
    assert len(lines) == 1 and all(n in lines[0] for n in needles) and "Errno" not in lines[0], err


def test_a_file_where_a_folder_output_goes_is_refused_before_the_robot_moves(tmp_path, run_cli, wall_model):
    in_the_way = tmp_path / "good.mcap"
    in_the_way.write_bytes(b"a file the user keeps")
    for argv, option in [
        (["demo", "--sim", "--episodes", "1", "--episode-time", "1", "--out", in_the_way], "--out"),
        (["run", wall_model, "--sim", "--handover", "scripted", "--record", in_the_way, "--duration", "1"], "--record"),
        (["quickstart", "--out", in_the_way], "--out"),
    ]:
        code, out, err = run_cli(*argv)
        assert code != 0, argv
        one_line(err, f"{option} {in_the_way}: is a file, not a folder")
    assert in_the_way.read_bytes() == b"a file the user keeps"


def test_a_file_output_in_a_folder_that_does_not_exist_is_refused_before_the_work(tmp_path, run_cli, wall_demo):
    missing = tmp_path / "no-such-folder" / "m.safetensors"
    code, out, err = run_cli("train", wall_demo, "--out", missing, "--seeds", "1", "--epochs", "1")
    assert code != 0
    one_line(err, f"--out {missing}: the folder {missing.parent} does not exist; create it first")


def test_folders_the_user_may_not_write_are_refused_without_creating_anything(request):
    if os.geteuid() != 0:
        pytest.fail("this test switches to uid 65534 and so must run as root (as CI does)")
    # pytest's tmp_path sits under a 0700 folder nobody cannot enter: a folder of /tmp instead
    shared = Path(tempfile.mkdtemp(prefix="scout-outputs-", dir="/tmp"))
    request.addfinalizer(lambda: shutil.rmtree(shared))
    os.chmod(shared, 0o755)
    locked = shared / "locked"
    locked.mkdir(mode=0o755)  # root's: nobody may look in, not write

    def attempt() -> dict:
        said = {}
        for name, check in (("folder", check_output_folder), ("parent", check_output_parent)):
            try:
                check(locked / "new" if name == "folder" else locked / "m.safetensors", "--out")
                said[name] = "accepted"
            except OutputRefusedError as exc:
                said[name] = str(exc)
        return said

    said = run_as_nobody(attempt)
    assert f"{locked} is not writable by you" in said["folder"] and f"{locked} is not writable" in said["parent"]
    assert list(locked.iterdir()) == []
    os.chmod(shared, 0o700)
    said = run_as_nobody(attempt)  # now out of reach: the folder nobody may enter is named
    assert "may not be entered by you" in said["parent"] and "not writable by you" in said["folder"]


def test_plot_and_export_into_a_missing_folder_are_one_line(tmp_path, run_cli, wall_demo):
    missing = tmp_path / "no-such-folder"
    for argv, option in [
        (["demos", "plot", wall_demo, "--out", missing / "x.png"], "--out"),
        (["demos", "export", wall_demo, "--csv", missing / "x.csv"], "--csv"),
        (["demos", "export", wall_demo, "--foxglove", missing / "x.mcap"], "--foxglove"),
    ]:
        code, out, err = run_cli(*argv)
        assert code != 0, argv
        one_line(err, f"{option} {missing}", "does not exist; create it first")
    assert not missing.exists()
