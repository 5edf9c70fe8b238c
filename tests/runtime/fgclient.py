"""A small client of the Foxglove WebSocket protocol (``foxglove.websocket.v1``, offered with ``foxglove.sdk.v1``) for tests.

Hand-written on a plain socket (RFC 6455: handshake, masked client frames, server frames of
any length, ping answered): it reads ``serverInfo`` and ``advertise``, subscribes, and
decodes binary ``message data`` (opcode 1: subscription id u32, log time u64, payload) and
``time`` (opcode 2). Protobuf payloads are decoded against the schema the server advertised
(a FileDescriptorSet) with :mod:`google.protobuf`, so a message that does not match its
schema fails the test. It can also send a playback control request (binary opcode 3).
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time
from typing import Any

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
"""Offered as the Foxglove app offers them: foxglove-sdk 0.30 accepts a connection only if
it is offered ``foxglove.sdk.v1`` (its revision of the protocol), older servers take ``foxglove.websocket.v1``."""


def message_class(schema_name: str, schema_data: bytes) -> Any:
    """The protobuf message class of ``schema_name`` from a serialized FileDescriptorSet."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def decode_strict(cls: Any, data: bytes) -> Any:
    """Parse ``data`` as ``cls``; raise if it has fields the schema does not know (anywhere)."""
    from google.protobuf import unknown_fields

    msg = cls.FromString(data)

    def check(m: Any, path: str) -> None:
        if len(unknown_fields.UnknownFieldSet(m)):
            raise ValueError(f"{cls.DESCRIPTOR.full_name}{path}: fields unknown to the schema")
        for fd, value in m.ListFields():
            if fd.message_type is None:
                continue
            items = value if fd.is_repeated else [value]
            if fd.message_type.GetOptions().map_entry:
                continue
            for k, item in enumerate(items):
                check(item, f"{path}.{fd.name}[{k}]")

    check(msg, "")
    return msg


class FoxgloveClient:
    def __init__(self, host: str, port: int, timeout: float = 30.0, rcvbuf: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:  # a small receive buffer: a client that stops reading backs up at once
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(timeout)
        self.sock.connect((host, port))
        self.timeout = timeout
        key = base64.b64encode(os.urandom(16)).decode()
        req = (f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
               f"Sec-WebSocket-Protocol: {', '.join(SUBPROTOCOLS)}\r\n\r\n")
        self.sock.sendall(req.encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("the server closed the connection during the handshake")
            head += chunk
        head, _, self.buf = head.partition(b"\r\n\r\n")
        lines = head.decode().split("\r\n")
        if " 101 " not in lines[0]:
            raise ConnectionError(f"no upgrade: {lines[0]}")
        headers = {k.strip().lower(): v.strip() for k, _, v in (ln.partition(":") for ln in lines[1:])}
        self.subprotocol = headers.get("sec-websocket-protocol")
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[int, dict[str, Any]] = {}
        self.subs: dict[int, int] = {}  # subscription id -> channel id
        self.classes: dict[int, Any] = {}
        self.times: list[int] = []
        self.playback_states: list[bytes] = []
        self.texts: list[dict[str, Any]] = []

    # -- frames ------------------------------------------------------------------------

    def _recv_exact(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("the server closed the connection")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def _send(self, opcode: int, payload: bytes) -> None:
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(head + mask + masked)

    def recv_frame(self) -> tuple[int, bytes]:
        """One whole message (continuations joined): (opcode, payload); pings answered."""
        data = b""
        first_op = None
        while True:
            b0, b1 = self._recv_exact(2)
            op, fin = b0 & 0x0F, b0 & 0x80
            n = b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack(">H", self._recv_exact(2))
            elif n == 127:
                (n,) = struct.unpack(">Q", self._recv_exact(8))
            payload = self._recv_exact(n)
            if op == 0x9:  # ping
                self._send(0xA, payload)
                continue
            if op == 0x8:
                raise ConnectionError("the server closed the connection")
            if op != 0:
                first_op = op
            data += payload
            if fin:
                return first_op or op, data

    # -- protocol ----------------------------------------------------------------------

    def send_json(self, obj: dict[str, Any]) -> None:
        self._send(0x1, json.dumps(obj).encode())

    def next_event(self) -> tuple[str, Any]:
        """('text', dict) or ('message', (channel, log_time, payload)) or ('time', ns) or ('binary', raw)."""
        op, payload = self.recv_frame()
        if op == 0x1:
            msg = json.loads(payload)
            if msg.get("op") == "serverInfo":
                self.server_info = msg
            elif msg.get("op") == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
            self.texts.append(msg)
            return "text", msg
        kind = payload[0]
        if kind == 1:
            sub, stamp = struct.unpack_from("<IQ", payload, 1)
            return "message", (self.channels[self.subs[sub]], stamp, payload[13:])
        if kind == 2:
            (stamp,) = struct.unpack_from("<Q", payload, 1)
            self.times.append(stamp)
            return "time", stamp
        if kind == 5:  # playback state
            self.playback_states.append(payload)
        return "binary", payload

    def wait_for(self, predicate: Any, timeout: float, what: str) -> None:
        """Read events until ``predicate(client)`` holds; raise after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not predicate(self):
            if time.monotonic() > deadline:
                raise TimeoutError(f"no {what} within {timeout:g} s")
            self.sock.settimeout(max(0.1, deadline - time.monotonic()))
            try:
                self.next_event()
            except TimeoutError:
                continue

    def topic_channel(self, topic: str) -> dict[str, Any] | None:
        return next((c for c in self.channels.values() if c["topic"] == topic), None)

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for topic in topics:
            ch = self.topic_channel(topic)
            if ch is None:
                raise KeyError(topic)
            sid = len(self.subs) + 1
            self.subs[sid] = ch["id"]
            subs.append({"id": sid, "channelId": ch["id"]})
        self.send_json({"op": "subscribe", "subscriptions": subs})

    def decode(self, channel: dict[str, Any], payload: bytes) -> Any:
        if channel["encoding"] == "json":
            return json.loads(payload)
        cls = self.classes.get(channel["id"])
        if cls is None:
            data = channel["schema"]
            raw = base64.b64decode(data) if channel.get("schemaEncoding") == "protobuf" else data.encode()
            cls = self.classes[channel["id"]] = message_class(channel["schemaName"], raw)
        return decode_strict(cls, payload)

    def playback(self, play: bool, speed: float = 1.0, seek_ns: int | None = None, request_id: str = "r") -> None:
        """A playback control request (binary opcode 3)."""
        rid = request_id.encode()
        body = struct.pack("<BBfBQI", 3, 0 if play else 1, speed, 1 if seek_ns is not None else 0,
                           seek_ns or 0, len(rid)) + rid
        self._send(0x2, body)

    def close(self) -> None:
        try:
            self._send(0x8, b"")
        except OSError:
            pass
        self.sock.close()
