"""In-process transport for the lockstep simulator and for tests.

Delivery is immediate and lossless: a payload published on a key is appended to
every open subscription of that key. Each subscription keeps at most ``depth``
payloads (oldest dropped first), like a bounded network buffer. Liveliness and
queries are immediate too: a query calls the servers' handlers in the caller's thread.

One :class:`MemoryBus` is a network and a transport on it; :meth:`MemoryBus.peer` gives
another transport on the same network (another process, as it were), whose
:meth:`~MemoryBus.close` releases only what that one made.
"""

from __future__ import annotations

import threading
from collections import Counter, defaultdict, deque
from collections.abc import Callable, Hashable
from typing import TypeVar

from runtime.errors import TransportError
from runtime.transport.base import AliveIds, Handler

T = TypeVar("T", bound=Hashable)


class _Network:
    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.subs: dict[str, list[MemorySubscription]] = defaultdict(list)
        self.tokens: Counter[str] = Counter()
        self.watchers: list[MemoryAliveSet] = []  # type: ignore[type-arg]
        self.servers: dict[str, list[_Server]] = defaultdict(list)

    def token_changed(self, key: str) -> None:
        with self.lock:
            watchers = list(self.watchers)
        for w in watchers:
            w._update(key, self.tokens[key] > 0)


class MemorySubscription:
    def __init__(self, bus: MemoryBus, key: str, depth: int, notify: Callable[[], None] | None = None) -> None:
        self.key = key
        self._bus = bus
        self._queue: deque[bytes] = deque(maxlen=depth)
        self._notify = notify

    def _put(self, payload: bytes) -> None:
        self._queue.append(payload)
        if self._notify is not None:
            self._notify()

    def drain(self) -> list[bytes]:
        items = list(self._queue)
        self._queue.clear()
        return items

    def close(self) -> None:
        subs = self._bus._net.subs.get(self.key)
        if subs and self in subs:
            subs.remove(self)


class _Token:
    def __init__(self, net: _Network, key: str) -> None:
        self._net, self.key, self._open = net, key, True
        with net.lock:
            net.tokens[key] += 1
        net.token_changed(key)

    def close(self) -> None:
        if not self._open:
            return
        self._open = False
        with self._net.lock:
            self._net.tokens[self.key] -= 1
            if self._net.tokens[self.key] <= 0:
                del self._net.tokens[self.key]
        self._net.token_changed(self.key)


class _Server:
    def __init__(self, net: _Network, key: str, handler: Handler) -> None:
        self._net, self.key, self.handler = net, key, handler
        with net.lock:
            net.servers[key].append(self)

    def close(self) -> None:
        with self._net.lock:
            servers = self._net.servers.get(self.key, [])
            if self in servers:
                servers.remove(self)


class MemoryAliveSet(AliveIds[T]):
    def __init__(self, net: _Network, key_prefix: str, parse: Callable[[str], T]) -> None:
        super().__init__(key_prefix, parse)
        self._net = net
        with net.lock:
            net.watchers.append(self)
            keys = list(net.tokens)
        for key in keys:  # like Zenoh's history: the tokens already there
            self._update(key, True)

    def _update(self, key: str, present: bool) -> None:
        ident = self.ident(key)
        if ident is not None:
            self.update(lambda ids: ids | {ident} if present else ids - {ident})

    def close(self) -> None:
        with self._net.lock:
            if self in self._net.watchers:
                self._net.watchers.remove(self)
        self.forget_callbacks()


class MemoryBus:
    """A shared in-memory bus; every robot of a simulation holds the same instance (or a :meth:`peer`)."""

    def __init__(self, depth: int = 64, *, _net: _Network | None = None) -> None:
        self.depth = depth
        self._net = _net if _net is not None else _Network()
        self._owned: list[MemorySubscription | _Token | _Server | MemoryAliveSet] = []  # type: ignore[type-arg]
        self._closed = False
        self.published = 0

    def peer(self) -> MemoryBus:
        """Another transport on the same network."""
        return MemoryBus(self.depth, _net=self._net)

    def publish(self, key: str, payload: bytes) -> None:
        if self._closed:
            raise TransportError(f"publish on {key}: the transport is closed")
        self.published += 1
        for sub in self._net.subs.get(key, ()):
            sub._put(payload)

    def declare(self, key: str) -> None:
        pass

    def subscribe(self, key: str, notify: Callable[[], None] | None = None) -> MemorySubscription:
        sub = MemorySubscription(self, key, self.depth, notify)
        self._net.subs[key].append(sub)
        self._owned.append(sub)
        return sub

    def declare_alive(self, key: str) -> _Token:
        token = _Token(self._net, key)
        self._owned.append(token)
        return token

    def watch_alive(self, key_prefix: str, parse: Callable[[str], T] = str) -> MemoryAliveSet[T]:  # type: ignore[assignment]
        watch: MemoryAliveSet[T] = MemoryAliveSet(self._net, key_prefix, parse)
        self._owned.append(watch)
        return watch

    def serve(self, key: str, handler: Handler) -> _Server:
        server = _Server(self._net, key, handler)
        self._owned.append(server)
        return server

    def query(self, key: str, payload: bytes | None = None, timeout: float = 1.0) -> list[bytes]:
        if self._closed:
            return []
        with self._net.lock:
            servers = list(self._net.servers.get(key, ()))
        out = []
        for s in servers:
            try:
                reply = s.handler(payload)
            except Exception:  # a server that fails answers nothing, as over a network
                continue
            if reply is not None:
                out.append(reply)
        return out

    def connected(self) -> bool:
        return not self._closed

    def close(self) -> bool:
        if self._closed:
            return True
        self._closed = True
        owned, self._owned = self._owned, []
        for thing in reversed(owned):
            thing.close()
        return True
