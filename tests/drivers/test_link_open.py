"""Opening a port that is not one: a regular file or /dev/null is named as "not a serial
device" with where the robot's port usually is, never pyserial's ioctl text."""

from __future__ import annotations

import os

import pytest

from drivers.link import SerialLink
from firmware_proto.errors import LinkError
from scoutd import cli


@pytest.fixture
def regular_file(tmp_path):
    path = tmp_path / "not-a-port"
    path.write_bytes(b"hello")
    return str(path)


@pytest.mark.parametrize("which", ["regular file", "/dev/null"])
def test_a_path_that_is_not_a_serial_device_says_so(which, regular_file):
    path = regular_file if which == "regular file" else os.devnull
    with pytest.raises(LinkError) as caught:
        SerialLink.open(path)
    message = str(caught.value)
    assert message.startswith(f"{path} is not a serial device")
    assert "/dev/scout" in message and "scoutctl emulator" in message
    assert "ioctl" not in message and "configure port" not in message


def test_scoutctl_gives_one_line(regular_file, capsys):
    assert cli.main(["stop-robot", "--robot", regular_file]) == cli.EXIT_FAILURE
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "is not a serial device" in err


def test_a_pseudo_terminal_still_opens():
    controller, device = os.openpty()
    try:
        link = SerialLink.open(os.ttyname(device))
        link.close()
    finally:
        os.close(controller)
        os.close(device)
