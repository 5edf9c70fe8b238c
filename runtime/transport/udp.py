"""A second transport: plain UDP unicast between a fixed set of peers (no router, no discovery).

Each :class:`UdpTransport` binds one UDP socket (e.g. ``127.0.0.1:0``) and is told the
addresses of its peers; every message goes to every peer as one datagram (a full mesh of
unicast links), and to the transport's own subscribers. There is no multicast and no
scouting: a peer is known because it was named. It implements the whole
:class:`runtime.transport.base.Transport` (docs/transports.md):

- publish/subscribe: best effort; a datagram carries the sender's id and a sequence number
  per key, and a receiver drops one older than the newest it has from that sender on that
  key, so one sender's messages arrive in order or not at all;
- liveliness: the held tokens are announced to every peer every ``lease / 4`` and withdrawn
  at once when closed; a peer's tokens vanish after ``lease`` without an announcement;
- queries: a query goes to every peer, each answers with one datagram listing its servers'
  replies (possibly none), and :meth:`UdpTransport.query` returns when every peer it heard
  from within the lease has answered, or at the timeout.

A payload must fit one datagram (:data:`MAX_PAYLOAD`): estimates and control messages do;
``fleet run``'s recording fetch (256 KiB chunks) does not, so ``fleet run`` stays on Zenoh.
One receive thread and one announcement thread per transport; they only touch queues, sets
and events, and run the query handlers (which must not block).
"""

from __future__ import annotations

import secrets
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Hashable, Iterable
from typing import Any, TypeVar

import msgpack

from runtime.errors import TransportError
from runtime.transport.base import AliveIds, Handler

T = TypeVar("T", bound=Hashable)

MAX_PAYLOAD = 60_000
"""Largest payload [bytes]: one UDP datagram with room for the header."""

DEFAULT_DEPTH = 64
DEFAULT_LEASE_S = 2.0

_PUB, _ALIVE, _GONE, _QUERY, _REPLY = "p", "a", "g", "q", "r"

Address = tuple[str, int]


class UdpSubscription:
    def __init__(self, owner: UdpTransport, key: str, depth: int, notify: Callable[[], None] | None = None) -> None:
        self.key = key
        self._owner = owner
        self._queue: deque[bytes] = deque(maxlen=depth)
        self._notify = notify

    def _put(self, payload: bytes) -> None:
        self._queue.append(payload)  # deque appends are atomic: the receive thread never waits
        if self._notify is not None:
            self._notify()

    def drain(self) -> list[bytes]:
        out = []
        while self._queue:
            out.append(self._queue.popleft())
        return out

    def close(self) -> None:
        self._owner._drop_sub(self)


class _Closer:
    def __init__(self, close: Callable[[], None]) -> None:
        self._close: Callable[[], None] | None = close

    def close(self) -> None:
        fn, self._close = self._close, None
        if fn is not None:
            fn()


class UdpAliveSet(AliveIds[T]):
    """The ids of the tokens ``<key_prefix>/<id>`` held here or announced by a peer within the lease."""

    def __init__(self, owner: UdpTransport, key_prefix: str, parse: Callable[[str], T]) -> None:
        super().__init__(key_prefix, parse)
        self._owner = owner

    def _refresh(self, keys: Iterable[str]) -> None:
        new = frozenset(i for i in map(self.ident, keys) if i is not None)
        self.update(lambda _: new)

    def close(self) -> None:
        self.forget_callbacks()
        self._owner._drop_watch(self)


class _Pending:
    def __init__(self, waiting: set[Address]) -> None:
        self.waiting = waiting
        self.replies: list[bytes] = []
        self.done = threading.Event()
        if not waiting:
            self.done.set()


class UdpTransport:
    """The :class:`~runtime.transport.base.Transport` over one UDP socket and a fixed list of peers.

    Parameters
    ----------
    listen: the address to bind, e.g. ``("127.0.0.1", 0)``; :attr:`address` is the one bound.
    peers: the other transports' addresses (more can be added with :meth:`add_peer`).
    lease: a peer's liveliness tokens vanish this long [s] after its last announcement.
    depth: payloads buffered per subscription between drains (oldest dropped first).
    """

    def __init__(self, listen: Address = ("127.0.0.1", 0), peers: Iterable[Address] = (), *,
                 lease: float = DEFAULT_LEASE_S, depth: int = DEFAULT_DEPTH) -> None:
        if depth < 1 or not lease > 0:
            raise TransportError(f"udp transport: depth must be >= 1 and lease > 0, got {depth}, {lease:g}")
        self.depth, self.lease = depth, lease
        self.id = secrets.token_hex(8)
        self._lock = threading.Lock()
        self._peers: set[Address] = set()
        self._subs: dict[str, list[UdpSubscription]] = {}
        self._seq: dict[str, int] = {}
        self._last_seq: dict[tuple[str, str], int] = {}  # (sender id, key) -> newest seq delivered
        self._tokens: dict[str, int] = {}  # own tokens (key -> count)
        self._remote: dict[Address, tuple[float, frozenset[str]]] = {}  # peer -> (heard at, its tokens)
        self._heard: dict[Address, float] = {}
        self._watches: list[UdpAliveSet[Any]] = []
        self._servers: dict[str, list[Handler]] = {}
        self._queries: dict[str, _Pending] = {}
        self._closed = threading.Event()
        self.published = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind(listen)
        except OSError as exc:
            self._sock.close()
            raise TransportError(f"udp transport: cannot bind {listen[0]}:{listen[1]}: {exc.strerror}") from None
        self._sock.settimeout(0.1)
        self.address: Address = self._sock.getsockname()[:2]
        for peer in peers:
            self.add_peer(peer)
        self._threads = [threading.Thread(target=self._receive, name="udp-receive", daemon=True),
                         threading.Thread(target=self._announce, name="udp-announce", daemon=True)]
        for th in self._threads:
            th.start()
        self._send([_ALIVE, []])  # heard at once, not at the first announcement

    # -- wiring ------------------------------------------------------------------------------------
    def add_peer(self, address: Address) -> None:
        addr = (address[0], int(address[1]))
        if addr != self.address:
            with self._lock:
                self._peers.add(addr)

    def _send(self, msg: list[Any], to: Iterable[Address] | None = None) -> None:
        data = msgpack.packb(msg, use_bin_type=True)
        with self._lock:
            targets = list(self._peers) if to is None else list(to)
        for addr in targets:
            try:
                self._sock.sendto(data, addr)
            except OSError:  # a full buffer or a closed socket: best effort
                pass

    # -- publish / subscribe -----------------------------------------------------------------------
    def publish(self, key: str, payload: bytes) -> None:
        if self._closed.is_set():
            raise TransportError(f"publish on {key}: the transport is closed")
        if len(payload) > MAX_PAYLOAD:
            raise TransportError(f"publish on {key}: {len(payload)} bytes, more than one datagram ({MAX_PAYLOAD})")
        with self._lock:
            seq = self._seq[key] = self._seq.get(key, 0) + 1
        self.published += 1
        self._deliver(self.id, key, seq, bytes(payload))
        self._send([_PUB, self.id, key, seq, payload])

    def declare(self, key: str) -> None:
        pass

    def subscribe(self, key: str, notify: Callable[[], None] | None = None) -> UdpSubscription:
        if self._closed.is_set():
            raise TransportError(f"subscribe to {key}: the transport is closed")
        sub = UdpSubscription(self, key, self.depth, notify)
        with self._lock:
            self._subs.setdefault(key, []).append(sub)
        return sub

    def _drop_sub(self, sub: UdpSubscription) -> None:
        with self._lock:
            subs = self._subs.get(sub.key, [])
            if sub in subs:
                subs.remove(sub)

    def _deliver(self, sender: str, key: str, seq: int, payload: bytes) -> None:
        with self._lock:
            last = self._last_seq.get((sender, key), 0)
            if seq <= last:
                return  # older than what this sender already delivered on this key: out of order
            self._last_seq[(sender, key)] = seq
            subs = list(self._subs.get(key, ()))
        for sub in subs:
            sub._put(payload)

    # -- liveliness --------------------------------------------------------------------------------
    def declare_alive(self, key: str) -> _Closer:
        if self._closed.is_set():
            raise TransportError(f"declare {key}: the transport is closed")
        with self._lock:
            self._tokens[key] = self._tokens.get(key, 0) + 1
        self._send([_ALIVE, sorted(self._tokens)])
        self._refresh_watches()

        def withdraw() -> None:
            with self._lock:
                self._tokens[key] -= 1
                if self._tokens[key] <= 0:
                    del self._tokens[key]
                tokens = sorted(self._tokens)
            if not self._closed.is_set():
                self._send([_ALIVE, tokens])
            self._refresh_watches()

        return _Closer(withdraw)

    def watch_alive(self, key_prefix: str, parse: Callable[[str], T] = str) -> UdpAliveSet[T]:  # type: ignore[assignment]
        if self._closed.is_set():
            raise TransportError(f"watch {key_prefix}: the transport is closed")
        watch: UdpAliveSet[T] = UdpAliveSet(self, key_prefix, parse)
        with self._lock:
            self._watches.append(watch)
        self._refresh_watches()
        return watch

    def _drop_watch(self, watch: UdpAliveSet[Any]) -> None:
        with self._lock:
            if watch in self._watches:
                self._watches.remove(watch)

    def _alive_keys(self) -> set[str]:
        now = time.monotonic()
        with self._lock:
            keys = set(self._tokens)
            for heard, tokens in self._remote.values():
                if now - heard <= self.lease:
                    keys |= tokens
            return keys

    def _refresh_watches(self) -> None:
        keys = self._alive_keys()
        with self._lock:
            watches = list(self._watches)
        for w in watches:
            w._refresh(keys)

    def _announce(self) -> None:
        while not self._closed.wait(self.lease / 4):
            with self._lock:
                tokens = sorted(self._tokens)
            self._send([_ALIVE, tokens])
            self._refresh_watches()  # expires the tokens of peers gone silent

    # -- queries -----------------------------------------------------------------------------------
    def serve(self, key: str, handler: Handler) -> _Closer:
        if self._closed.is_set():
            raise TransportError(f"serve {key}: the transport is closed")
        with self._lock:
            self._servers.setdefault(key, []).append(handler)

        def withdraw() -> None:
            with self._lock:
                handlers = self._servers.get(key, [])
                if handler in handlers:
                    handlers.remove(handler)

        return _Closer(withdraw)

    def _answer(self, key: str, payload: bytes | None) -> list[bytes]:
        with self._lock:
            handlers = list(self._servers.get(key, ()))
        out = []
        for h in handlers:
            try:
                reply = h(payload)
            except Exception:  # a failing server answers nothing
                continue
            if reply is not None:
                out.append(reply)
        return out

    def query(self, key: str, payload: bytes | None = None, timeout: float = 1.0) -> list[bytes]:
        if self._closed.is_set():
            return []
        now = time.monotonic()
        with self._lock:
            live = {p for p in self._peers if now - self._heard.get(p, -1e9) <= self.lease}
        qid = secrets.token_hex(8)
        pending = _Pending(live)
        with self._lock:
            self._queries[qid] = pending
        try:
            self._send([_QUERY, qid, key, payload], to=live)
            pending.done.wait(timeout)
        finally:
            with self._lock:
                self._queries.pop(qid, None)
        return self._answer(key, payload) + list(pending.replies)

    # -- receiving ---------------------------------------------------------------------------------
    def _receive(self) -> None:
        while not self._closed.is_set():
            try:
                data, addr = self._sock.recvfrom(65_535)
            except TimeoutError:
                continue
            except OSError:
                return
            try:
                self._handle(data, (addr[0], addr[1]))
            except Exception:  # a malformed datagram: ignored
                continue

    def _handle(self, data: bytes, addr: Address) -> None:
        msg = msgpack.unpackb(data, raw=False)
        kind = msg[0]
        with self._lock:
            if addr not in self._peers:
                return  # only named peers are heard
            self._heard[addr] = time.monotonic()
        if kind == _PUB:
            _, sender, key, seq, payload = msg
            self._deliver(str(sender), str(key), int(seq), bytes(payload))
        elif kind == _ALIVE:
            with self._lock:
                self._remote[addr] = (time.monotonic(), frozenset(str(k) for k in msg[1]))
            self._refresh_watches()
        elif kind == _GONE:
            with self._lock:
                self._remote.pop(addr, None)
                self._heard.pop(addr, None)  # not waited for by queries any more
            self._refresh_watches()
        elif kind == _QUERY:
            _, qid, key, payload = msg
            self._send([_REPLY, qid, self._answer(str(key), payload)], to=[addr])
        elif kind == _REPLY:
            _, qid, replies = msg
            with self._lock:
                pending = self._queries.get(qid)
                if pending is None or addr not in pending.waiting:
                    return
                pending.waiting.discard(addr)
                pending.replies.extend(bytes(r) for r in replies)
                if not pending.waiting:
                    pending.done.set()

    def connected(self) -> bool:
        """True while some peer was heard within the lease (or there is no peer to hear)."""
        if self._closed.is_set():
            return False
        now = time.monotonic()
        with self._lock:
            return not self._peers or any(now - t <= self.lease for t in self._heard.values())

    def close(self, timeout: float = 1.0) -> bool:
        """Withdraw every token (peers see them go at once), stop the threads, close the socket."""
        if self._closed.is_set():
            return True
        self._send([_GONE])
        self._closed.set()
        for th in self._threads:
            th.join(timeout)
        self._sock.close()
        with self._lock:
            self._subs.clear()
            self._tokens.clear()
            self._servers.clear()
            watches, self._watches = list(self._watches), []
        for w in watches:
            w._refresh(())
        return not any(th.is_alive() for th in self._threads)

    def __enter__(self) -> UdpTransport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
