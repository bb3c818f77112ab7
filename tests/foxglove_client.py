"""A small Foxglove WebSocket client for the tests (subprotocol foxglove.sdk.v1, written on the
`websockets` package), and a protobuf wire reader for the messages it receives."""

from __future__ import annotations

import json
import socket
import struct
import time
from contextlib import ExitStack

from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
_MESSAGE_DATA = 0x01


class FoxgloveClient:
    """Connects, records the advertised channels, subscribes, reads message data."""

    def __init__(self, url: str, *, max_queue: int | None = 1024, receive_buffer: int | None = None) -> None:
        sock = None
        if receive_buffer is not None:  # a small window, so a client that stops reading fills it soon
            host, port = url.removeprefix("ws://").split(":")
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
            sock.connect((host, int(port)))
        # Entered as a context manager, the connection's own way to be opened and closed (websockets
        # 17.1 warns on a bare connect()); close() leaves it.
        self._exit = ExitStack()
        self.ws = self._exit.enter_context(
            connect(url, subprotocols=[SUBPROTOCOL], max_queue=max_queue, open_timeout=10, sock=sock)
        )
        self.channels: dict[str, dict] = {}
        self.server_info: dict | None = None
        self.statuses: list[dict] = []
        self._subscriptions: dict[int, str] = {}
        self._next_id = 1

    def close(self) -> None:
        self._exit.close()

    def _handle_text(self, text: str) -> None:
        op = json.loads(text)
        if op["op"] == "serverInfo":
            self.server_info = op
        elif op["op"] == "advertise":
            for channel in op["channels"]:
                self.channels[channel["topic"]] = channel
        elif op["op"] == "status":
            self.statuses.append(op)

    def wait_for_channels(self, topics, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not set(topics) <= set(self.channels):
            remaining = deadline - time.monotonic()
            assert remaining > 0, f"not advertised: {set(topics) - set(self.channels)}"
            frame = self.ws.recv(timeout=remaining)
            if isinstance(frame, str):
                self._handle_text(frame)

    def subscribe(self, *topics: str) -> None:
        subscriptions = []
        for topic in topics:
            sub_id = self._next_id
            self._next_id += 1
            self._subscriptions[sub_id] = topic
            subscriptions.append({"id": sub_id, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def messages(self, timeout_s: float = 10.0):
        """Yield (topic, log_time_ns, payload bytes) until ``timeout_s`` has passed."""
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                frame = self.ws.recv(timeout=remaining)
            except TimeoutError:
                return
            if isinstance(frame, str):
                self._handle_text(frame)
                continue
            if frame[0] != _MESSAGE_DATA:
                continue
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            yield self._subscriptions[sub_id], log_time, bytes(frame[13:])

    def first(self, topic: str, timeout_s: float = 10.0, where=lambda payload: True) -> tuple[int, bytes]:
        for got, log_time, payload in self.messages(timeout_s):
            if got == topic and where(payload):
                return log_time, payload
        raise AssertionError(f"no message on {topic} within {timeout_s} s")

    # -- client publish -------------------------------------------------------------------
    def advertise(self, channel_id: int, topic: str, schema_name: str, encoding: str = "json") -> None:
        self.ws.send(
            json.dumps(
                {
                    "op": "advertise",
                    "channels": [{"id": channel_id, "topic": topic, "encoding": encoding, "schemaName": schema_name}],
                }
            )
        )

    def unadvertise(self, channel_id: int) -> None:
        self.ws.send(json.dumps({"op": "unadvertise", "channelIds": [channel_id]}))

    def publish(self, channel_id: int, payload: bytes) -> None:
        self.ws.send(struct.pack("<BI", _MESSAGE_DATA, channel_id) + payload)

    def publish_twist(self, channel_id: int, linear_x: float, angular_z: float) -> None:
        self.publish(
            channel_id,
            json.dumps(
                {"linear": {"x": linear_x, "y": 0, "z": 0}, "angular": {"x": 0, "y": 0, "z": angular_z}}
            ).encode(),
        )


# -- protobuf wire format (enough to read foxglove messages without the protobuf package) ---


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return value, pos


def fields(data: bytes) -> dict[int, list]:
    """field number -> raw values (ints for varints, bytes for length-delimited, floats for
    fixed64 doubles, as protobuf's foxglove schemas use only doubles)."""
    out: dict[int, list] = {}
    pos = 0
    while pos < len(data):
        key, pos = _varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(data, pos)
        elif wire == 1:
            value = struct.unpack_from("<d", data, pos)[0]
            pos += 8
        elif wire == 2:
            length, pos = _varint(data, pos)
            value = data[pos : pos + length]
            pos += length
        elif wire == 5:
            value = struct.unpack_from("<f", data, pos)[0]
            pos += 4
        else:
            raise ValueError(f"wire type {wire}")
        out.setdefault(number, []).append(value)
    return out


def packed_doubles(data: bytes) -> list[float]:
    return list(struct.unpack(f"<{len(data) // 8}d", data))


def double(message: dict[int, list], number: int) -> float:
    return message.get(number, [0.0])[-1]
