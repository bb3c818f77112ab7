"""BrowserTeleop on the loop's clock: the stream is the deadman, one seat, refusals."""

from __future__ import annotations

import json

from scoutd.live.teleop import BrowserTeleop
from scoutd.runtime.teleop import TeleopMapping

TWIST = "geometry_msgs/msg/Twist"


def twist(x, z=0.0):
    return json.dumps({"linear": {"x": x}, "angular": {"z": z}}).encode()


def test_silence_for_the_deadman_time_sends_one_zero_then_nothing():
    teleop = BrowserTeleop(allowed=True)
    assert teleop.offer(1, TWIST, "json", twist(0.2))
    first = teleop.poll(10.0, None).command
    assert first.right == first.left > 0
    assert teleop.poll(10.4, None).command == first  # still fresh
    stop = teleop.poll(10.5, None).command
    assert (stop.right, stop.left) == (0, 0)
    assert teleop.poll(10.6, None).command is None  # then the safety layer's timeout governs


def test_speeds_are_clamped_like_a_gamepad_and_bad_messages_refused():
    teleop = BrowserTeleop(allowed=True, mapping=TeleopMapping(max_linear_m_s=0.3))
    teleop.offer(1, TWIST, "json", twist(5.0))
    fast = teleop.poll(0.0, None).command
    teleop.offer(1, TWIST, "json", twist(0.3))
    assert teleop.poll(0.1, None).command == fast
    assert not teleop.offer(1, TWIST, "json", b'{"linear": {"x": "fast"}}')
    assert not teleop.offer(1, "std_msgs/String", "json", twist(0.1))
    # nested past the JSON parser's depth: once a RecursionError in the server's callback
    assert not teleop.offer(1, TWIST, "json", b"[" * 100_000 + b"]" * 100_000)
    assert teleop.refused == 3
    assert teleop.poll(0.2, None).command == fast  # refusals leave the last good stick as it was


def test_one_seat_until_its_holder_leaves():
    teleop = BrowserTeleop(allowed=True)
    refusals = []
    teleop._on_refused = lambda client, reason: refusals.append((client, reason))
    assert teleop.offer(1, TWIST, "json", twist(0.1))
    assert not teleop.offer(2, TWIST, "json", twist(-0.1))
    assert teleop.seat == 1 and "(client 1) holds the driver's seat" in refusals[0][1]
    teleop.release(1)
    assert teleop.offer(2, TWIST, "json", twist(-0.1)) and teleop.seat == 2


def test_off_refuses_everything():
    teleop = BrowserTeleop(allowed=False)
    assert not teleop.offer(1, TWIST, "json", twist(0.1))
    assert teleop.poll(0.0, None).command is None and teleop.seat is None


class Keeper:
    """A shared driver's seat, as the daemon's control socket keeps it."""

    def __init__(self, holder=None) -> None:
        self.holder = holder

    def take_seat_for(self, holder):
        if self.holder not in (None, holder):
            return self.holder
        self.holder = holder
        return None

    def leave_seat_for(self, holder):
        if self.holder == holder:
            self.holder = None


def test_a_shared_seat_held_elsewhere_refuses_the_browser_until_it_is_free():
    keeper = Keeper("client 4 (uid 1000)")
    refusals = []
    teleop = BrowserTeleop(allowed=True, seat_keeper=keeper, on_refused=lambda c, r: refusals.append(r))
    assert not teleop.offer(1, TWIST, "json", twist(0.2))
    assert refusals == ["client 4 (uid 1000) holds the driver's seat"] and teleop.seat is None
    assert teleop.poll(0.0, None).command is None
    keeper.holder = None  # the socket client released it
    assert teleop.offer(1, TWIST, "json", twist(0.2)) and teleop.seat == 1
    assert keeper.holder == "Foxglove viewer (client 1)"
    assert keeper.take_seat_for("client 5") == "Foxglove viewer (client 1)"  # and the other way round
    teleop.release(1)
    assert keeper.holder is None
