"""The Foxglove live view: the standard channels served over WebSocket while the loop runs.

Owns: ``LiveView``, a control-loop listener and a foxglove-sdk WebSocket server (subprotocol
``foxglove.sdk.v1``). The loop's thread only appends each immutable ``Tick`` (and the
monitor's reading, taken there because the monitor changes on that thread) to a bounded queue;
a publisher thread turns ticks into messages (``scoutd.live.channels``), encodes them and hands
them to the SDK, whose own threads do the network work. Only the channels some viewer has
subscribed to are encoded (the SDK's ``has_sinks``, asked again whenever a viewer subscribes or
leaves), so with no viewer a tick costs the loop an append and the publisher a trail update,
and nothing is encoded or sent. When the publisher falls behind, the oldest tick is dropped
and counted (``stats.dropped_ticks``); the SDK in turn drops the oldest message for a viewer
that stops reading (``message_backlog_size``), so a slow or vanished viewer can never delay a
tick. The publisher is woken once per ``LIVE_BATCH_S`` of ticks rather than on every tick (and
at once for a tick that carries a safety event): each wake-up of the publisher and of the
SDK's sender costs more than the messages it sends (bench/live_cost.py), and every tick is
still published, with its own time, at most about a tenth of a second late. Also owns relaying
client-published velocity messages to
``BrowserTeleop`` and re-sending the static world scene to each new subscriber.

Must never: block or do encoding or network work on the loop's thread, queue without bound,
bind anywhere but the configured address (127.0.0.1 unless asked), or command the robot
(teleop is a command source, and goes through the safety layer like any other).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import foxglove
from foxglove import Channel, Context, Schema
from foxglove.websocket import Capability, ChannelView, Client, ClientChannel, ServerListener, WebSocketServer

from firmware_proto.errors import ScoutError
from scoutd.live.channels import (
    CHANNELS,
    SIM_ONLY_TOPICS,
    TOPIC_LOG,
    TOPIC_MONITOR,
    TOPIC_WORLD,
    MonitorReading,
    StandardChannels,
    StepEvent,
    WorldScene,
    monitor_reading,
)
from scoutd.live.teleop import BrowserTeleop
from scoutd.runtime.loop import Tick
from scoutd.runtime.teleop import TeleopMapping

log = logging.getLogger("scoutd.live")

DEFAULT_ADDRESS = "127.0.0.1"
DEFAULT_PORT = 8765
#: Ticks waiting for the publisher: 5 s at 10 Hz. The publisher needs well under a millisecond
#: per tick, so this fills only when the machine is starved, and then old ticks are worthless.
DEFAULT_QUEUE_TICKS = 50
#: Messages the SDK buffers per viewer before it drops the oldest (about 5 s of every channel).
DEFAULT_VIEWER_BACKLOG = 512
#: The rate a viewer is sent the moving channels at (scan, frames, pose, wheels, monitor), at
#: most; events go out on every tick, and the trails take in every tick's pose. A viewer's eye
#: needs no more (the sonar ring itself refreshes once in 0.96 s), recordings keep every step,
#: and at the loop's 10 Hz the view cost 6 % more CPU per tick against 5 % allowed
#: (bench/live_cost.py). ``[live] rate_hz`` sets it.
DEFAULT_RATE_HZ = 5.0
#: The path trails go every 3rd step sent (1.7 Hz at 5 Hz): they were most of the bytes and of
#: the view's CPU (bench/live_cost.py), and a trail moving at 2 Hz reads the same.
LIVE_TRAIL_EVERY_STEPS = 3
#: The bumper goes when it changes and otherwise every 5th step sent (1 Hz at 5 Hz): it is the
#: same on almost every tick, and one message fewer a step is one frame fewer for the SDK to
#: send (bench/live_cost.py). Recordings keep it on every step.
LIVE_BUMPER_EVERY_STEPS = 5
#: The publisher wakes when the oldest waiting tick is this old (two ticks at 10 Hz), or at once
#: for a tick with a safety event. Waking it and the SDK's sender once per tick cost more than
#: encoding and sending the messages (about 30 and 25 us a wake-up, against 4 us a message); two
#: ticks a wake-up cut the view's CPU per tick by about a third (bench/live_cost.py), and a
#: viewer sees each tick at most this much plus a tick late, each with its own time.
LIVE_BATCH_S = 0.08


class LiveViewError(ScoutError):
    """The live view cannot start: the message names the address and what to do."""


@dataclass
class LiveStats:
    ticks_queued: int = 0
    #: Ticks the publisher took from the queue; of them, the ticks sent whole (at ``rate_hz``).
    ticks_published: int = 0
    ticks_sent: int = 0
    #: Times the loop (or a subscription change) woke the publisher.
    wakeups: int = 0
    #: Messages encoded and handed to the SDK, by topic (only channels a viewer subscribed to).
    messages_published: Counter[str] = field(default_factory=Counter)
    dropped_ticks: int = 0
    publish_errors: int = 0


class _Listener(ServerListener):
    """foxglove-sdk server callbacks (run on the SDK's threads): teleop and late subscribers."""

    def __init__(self, view: LiveView) -> None:
        self._view = view
        self._client_channels: dict[tuple[int, int], ClientChannel] = {}

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        if channel.topic == TOPIC_WORLD:
            self._view._scene_wanted.set()
        self._view._subscriptions_changed()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:  # also on disconnect
        self._view._subscriptions_changed()

    def on_client_advertise(self, client: Client, channel: ClientChannel) -> None:
        self._client_channels[(client.id, channel.id)] = channel

    def on_client_unadvertise(self, client: Client, client_channel_id: int) -> None:
        self._client_channels.pop((client.id, client_channel_id), None)
        if not any(key[0] == client.id for key in self._client_channels):
            self._view.teleop.release(client.id)

    def on_message_data(self, client: Client, client_channel_id: int, data: bytes) -> None:
        channel = self._client_channels.get((client.id, client_channel_id))
        schema = channel.schema_name if channel is not None else ""
        encoding = channel.encoding if channel is not None else ""
        self._view.teleop.offer(client.id, schema, encoding, bytes(data))


class LiveView:
    """Serve the robot live to Foxglove (or Lichtblick) at ``ws://address:port``.

    Use as a loop listener: ``view.start()``, ``loop.add_listener(view)``; the loop's
    ``shutdown`` calls ``stop``. ``view.teleop`` is the browser's command source
    (``loop.set_source(view.teleop)``); it refuses everything unless ``allow_teleop``.
    ``world`` (simulation) is drawn as a static scene and ``true_pose()`` (simulation: the
    emulator's ground truth, read on the loop's thread) drives ``base_link_true`` when the
    source does not annotate it; ``monitor`` (an ``OnlineMonitor``, or
    set later with ``set_monitor``) adds the monitor's plots. ``port`` 0 picks a free port
    (see ``view.port``). ``seat_keeper`` (the daemon's control socket) shares the driver's
    seat with drivers outside the view (``BrowserTeleop``).
    """

    def __init__(
        self,
        address: str = DEFAULT_ADDRESS,
        port: int = DEFAULT_PORT,
        allow_teleop: bool = False,
        *,
        world: WorldScene | None = None,
        true_pose: Callable[[], Sequence[float] | None] | None = None,
        monitor=None,
        teleop_mapping: TeleopMapping | None = None,
        queue_ticks: int = DEFAULT_QUEUE_TICKS,
        viewer_backlog: int = DEFAULT_VIEWER_BACKLOG,
        batch_s: float = LIVE_BATCH_S,
        rate_hz: float = DEFAULT_RATE_HZ,
        name: str = "scoutd",
        seat_keeper=None,
    ) -> None:
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ValueError(f"live view port must be 0..65535, got {port!r}")
        if not (isinstance(queue_ticks, int) and queue_ticks >= 1):
            raise ValueError(f"queue_ticks must be a whole number >= 1, got {queue_ticks!r}")
        if not (isinstance(batch_s, int | float) and 0.0 <= batch_s <= 1.0):
            raise ValueError(f"batch_s must be 0..1 s, got {batch_s!r}")
        self.batch_s = float(batch_s)
        if not (isinstance(rate_hz, int | float) and 0.1 <= rate_hz <= 100.0):
            raise ValueError(f"rate_hz must be 0.1..100 Hz, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        #: A tick is sent whole once this long after the last one sent (a tenth early is on time:
        #: the loop's ticks jitter around their period).
        self._send_every_s = 0.9 / self.rate_hz
        self._last_sent_s: float | None = None
        self.address = address
        self.requested_port = port
        self.allow_teleop = bool(allow_teleop)
        self.world = world
        self._true_pose = true_pose
        #: Simulation: ground truth and the world exist, so their channels are advertised.
        self.simulated = world is not None or true_pose is not None
        self.name = name
        self.viewer_backlog = viewer_backlog
        self._monitor = monitor
        self.stats = LiveStats()
        self.teleop = BrowserTeleop(
            allowed=self.allow_teleop, mapping=teleop_mapping, on_refused=self._teleop_refused, seat_keeper=seat_keeper
        )
        self._queue: deque = deque(maxlen=queue_ticks)
        # The publisher's doorbell: a C-level queue put is the cheapest wake-up the loop's thread
        # can give (a third of an Event's); at most one ring waits at a time (``_rung``).
        self._doorbell: queue.SimpleQueue[None] = queue.SimpleQueue()
        self._rung = False
        #: When the first tick not yet rung for was queued (the loop's thread only).
        self._batch_start_s: float | None = None
        self._scene_wanted = threading.Event()
        self._stopping = threading.Event()
        self._context = Context()
        self._channels: dict[str, Channel] = {}
        self._server: WebSocketServer | None = None
        #: Topics some viewer subscribes to, as the publisher last saw them (read by the loop).
        self._subscribed: frozenset[str] = frozenset()
        self._thread: threading.Thread | None = None
        self._mapper = StandardChannels(trail_every=LIVE_TRAIL_EVERY_STEPS, bumper_every=LIVE_BUMPER_EVERY_STEPS)
        self._anchor: tuple[float, int] | None = None
        self._stopped = False

    # -- lifetime --------------------------------------------------------------------------
    def start(self) -> LiveView:
        """Open the channels and the server. Raises ``LiveViewError`` when it cannot listen."""
        for topic, spec in CHANNELS.items():
            if topic in SIM_ONLY_TOPICS and not self.simulated:
                continue
            self._channels[topic] = Channel(
                topic,
                message_encoding=spec.message_encoding,
                context=self._context,
                schema=Schema(name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data),
            )
        try:
            self._server = foxglove.start_server(
                name=self.name,
                host=self.address,
                port=self.requested_port,
                context=self._context,
                capabilities=[Capability.ClientPublish],
                supported_encodings=["json"],
                server_listener=_Listener(self),
                message_backlog_size=self.viewer_backlog,
            )
        except Exception as exc:  # the SDK raises its own RuntimeError for bind failures
            for channel in self._channels.values():
                channel.close()
            if "assign requested address" in str(exc) or "not available" in str(exc).lower():
                what = (
                    f"{self.address} is no address of this machine; give one of its own (127.0.0.1 for this "
                    "machine only, 0.0.0.0 for every interface) in [live] address or --live ADDR:PORT"
                )
            else:
                what = "choose another port ([live] port or --live ADDR:PORT) or stop what uses it"
            raise LiveViewError(
                f"cannot serve the live view on {self.address}:{self.requested_port} ({exc}); {what}; under the "
                "systemd unit, allow AF_INET and the address first (systemd/README.md, when to loosen it)"
            ) from exc
        self._thread = threading.Thread(target=self._publish_loop, name="scoutd-live", daemon=True)
        self._thread.start()
        log.info("event=live_view address=%s port=%s teleop=%s", self.address, self.port, self.allow_teleop)
        return self

    @property
    def port(self) -> int:
        return self._server.port if self._server is not None else self.requested_port

    @property
    def url(self) -> str:
        return f"ws://{self.address}:{self.port}"

    def set_monitor(self, monitor) -> None:
        """Plot this ``OnlineMonitor`` (None: none) from the next tick on."""
        self._monitor = monitor

    def stop(self) -> None:
        """Publish what is queued, then close the server. Idempotent."""
        if self._stopped:
            return
        self._stopped = True
        self._stopping.set()
        self._doorbell.put(None)
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._server is not None:
            self._server.stop()
        for channel in self._channels.values():
            channel.close()

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()

    # -- the loop's thread: a few appends, nothing else -------------------------------------
    def on_tick(self, tick: Tick) -> None:
        # The monitor must be read here (it changes on this thread), but only if it is watched.
        watched = self._monitor is not None and TOPIC_MONITOR in self._subscribed
        reading = monitor_reading(self._monitor) if watched else None
        true_pose = tick.annotations.get("true_pose")
        if true_pose is None and self._true_pose is not None:
            true_pose = self._true_pose()
        if len(self._queue) == self._queue.maxlen:
            self.stats.dropped_ticks += 1
        self._queue.append((tick, reading, true_pose))
        self.stats.ticks_queued += 1
        if self._batch_start_s is None:
            self._batch_start_s = tick.host_monotonic_s
        if tick.events or tick.host_monotonic_s - self._batch_start_s >= self.batch_s:
            self._batch_start_s = None
            self._ring()

    def _ring(self) -> None:
        if not self._rung:
            self._rung = True
            self.stats.wakeups += 1
            self._doorbell.put(None)

    # -- the publisher thread ----------------------------------------------------------------
    def _subscriptions_changed(self) -> None:
        # The publisher asks the SDK which channels have sinks on each wake; this wake makes a
        # new subscriber's channels count at once, even with no tick waiting.
        self._ring()

    def _subscribed_topics(self) -> frozenset[str]:
        return frozenset(topic for topic, channel in self._channels.items() if channel.has_sinks())

    def _publish_loop(self) -> None:
        while True:
            self._doorbell.get()
            self._rung = False  # before draining: a tick queued from here on rings again
            if self._scene_wanted.is_set():
                self._scene_wanted.clear()
                self._publish_scene()
            # Asked on every wake (a dozen has_sinks calls, every LIVE_BATCH_S), never only
            # when the SDK said a subscription changed: its callback can come before the sink is
            # in place, and a publisher that asked then missed the channel until the next change
            # (a viewer got no /odom/path in a fresh-clone CI run).
            self._subscribed = subscribed = self._subscribed_topics()
            while self._queue:
                tick, reading, true_pose = self._queue.popleft()
                try:
                    self._publish_tick(tick, reading, true_pose, subscribed)
                except Exception as exc:  # a bad tick must not end the view; say so once per kind
                    self.stats.publish_errors += 1
                    if self.stats.publish_errors == 1:
                        log.error("event=live_publish_error error=%r", f"{type(exc).__name__}: {exc}")
            if self._stopping.is_set():
                return

    def _unix_ns(self, host_monotonic_s: float) -> int:
        if self._anchor is None:
            self._anchor = (host_monotonic_s, time.time_ns())
        start_s, start_ns = self._anchor
        return start_ns + round((host_monotonic_s - start_s) * 1e9)

    def _publish_tick(self, tick: Tick, reading: MonitorReading | None, true_pose, subscribed: frozenset[str]) -> None:
        time_ns = self._unix_ns(tick.host_monotonic_s)
        events = [StepEvent(e.kind, e.detail) for e in tick.events]
        last = self._last_sent_s
        if last is not None and tick.host_monotonic_s - last < self._send_every_s:
            # between two sent ticks: the trails take its pose and its events go out, no more
            self._mapper.follow(tick.state, true_pose)
            messages = StandardChannels.log_messages(time_ns, events) if TOPIC_LOG in subscribed else []
            self._log_all(messages)
            self.stats.ticks_published += 1
            return
        self._last_sent_s = tick.host_monotonic_s
        messages = self._mapper.step(
            time_ns,
            tick.state,
            command=tick.command,
            source=tick.source,
            latched=tick.latched,
            true_pose=true_pose,
            events=events,
            monitor=reading,
            topics=subscribed,
        )
        self._log_all(messages)
        self.stats.ticks_published += 1
        self.stats.ticks_sent += 1

    def _log_all(self, messages) -> None:
        for message in messages:
            self._channels[message.topic].log(message.data, log_time=message.log_time_ns)
            self.stats.messages_published[message.topic] += 1

    def _publish_scene(self) -> None:
        if self.world is None:
            return
        message = StandardChannels.scene(time.time_ns(), self.world)
        self._channels[TOPIC_WORLD].log(message.data, log_time=message.log_time_ns)
        self.stats.messages_published[TOPIC_WORLD] += 1

    def _teleop_refused(self, client_id: int, reason: str) -> None:
        # On the server's thread: straight to the log channel, never through the tick queue.
        channel = self._channels[TOPIC_LOG]
        if not channel.has_sinks():
            return
        for message in StandardChannels.log_messages(
            time.time_ns(), [StepEvent("teleop_refused", {"reason": f"client {client_id}: {reason}"})]
        ):
            channel.log(message.data, log_time=message.log_time_ns)
