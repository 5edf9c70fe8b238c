"""The transport seam: everything the runtime asks of a network (docs/transports.md).

A transport moves opaque byte payloads on exact string keys and offers four services:

- **publish / subscribe**: best effort. Receiving is by draining: a subscription buffers
  what arrives and :meth:`Subscription.drain` hands it over once per tick, so a
  sampled-data loop never blocks and never runs user code on a network thread. A
  subscriber that waits for a message rather than ticking (an agent's wait for the start)
  passes ``notify``, called after each payload is buffered, to wake up on.
  Payloads of one sender on one key arrive in the order they were sent (or not at all).
- **liveliness**: :meth:`Transport.declare_alive` holds a token under a key while the
  process lives; :meth:`Transport.watch_alive` follows the set of tokens under a prefix
  (it also sees its own process's tokens). A token vanishes when closed, when its
  transport closes, or when the process is gone (within the transport's lease).
- **queries**: :meth:`Transport.serve` answers queries on a key with a :data:`Handler`;
  :meth:`Transport.query` asks every server of a key and returns their replies.
- **closing**: :meth:`Transport.close` releases everything it made (subscriptions,
  tokens, servers, sessions), is idempotent, never raises and never blocks for long.

Callbacks (a :data:`Handler`, an :meth:`AliveSet.on_change` callback) may run on the
transport's own thread: they must return at once and never block. Faults are a wrapper
around any transport (``runtime.faults``).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from typing import Generic, Protocol, TypeVar

T = TypeVar("T", bound=Hashable)
T_co = TypeVar("T_co", bound=Hashable, covariant=True)

Handler = Callable[[bytes | None], bytes | None]
"""A query server: the query's payload (None if it carried none) -> the reply's payload, or None
to leave the query unanswered. Runs on the transport's thread: it must not block."""


class Subscription(Protocol):
    key: str

    def drain(self) -> list[bytes]:
        """Return every payload received since the last call, oldest first. Never blocks."""
        ...

    def close(self) -> None: ...


class Closable(Protocol):
    """A liveliness token or a query server: it lasts until closed (or its transport closes)."""

    def close(self) -> None: ...


class AliveSet(Protocol[T_co]):
    """The ids whose liveliness token ``<key_prefix>/<id>`` is alive, kept up to date by the transport."""

    key_prefix: str
    changes: int
    """How many times the set changed (a token appeared or vanished)."""

    def alive(self) -> frozenset[T_co]:
        """The ids alive right now. Never blocks."""
        ...

    def wait_for(self, predicate: Callable[[frozenset[T_co]], bool], timeout: float) -> bool:
        """Block (a thread, not the event loop) until ``predicate(alive set)`` holds; False after ``timeout`` [s]."""
        ...

    def on_change(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` after every change (on the transport's thread: it must not block;
        ``loop.call_soon_threadsafe(event.set)`` is the usual one)."""
        ...

    def close(self) -> None: ...


class PubSub(Protocol):
    """The part of a transport a robot's host uses each tick (a fault layer wraps just this)."""

    def publish(self, key: str, payload: bytes) -> None:
        """Send ``payload`` on ``key``, best effort. Never blocks for long."""
        ...

    def declare(self, key: str) -> None:
        """Prepare to publish on ``key`` (optional): a transport may set up routes ahead of time."""
        ...

    def subscribe(self, key: str) -> Subscription:
        """Start buffering payloads published on ``key`` (an exact key, no wildcards)."""
        ...

    def close(self) -> object:
        """Release everything. Idempotent, never raises."""
        ...


class Transport(PubSub, Protocol):

    def subscribe(self, key: str, notify: Callable[[], None] | None = None) -> Subscription:
        """Start buffering payloads published on ``key`` (an exact key, no wildcards); with ``notify``,
        call ``notify()`` after each one is buffered (on the transport's thread: it must not block;
        :func:`runtime.clock.threadsafe_set` is the usual one)."""
        ...

    def declare_alive(self, key: str) -> Closable:
        """Hold the liveliness token ``key`` until it is closed."""
        ...

    def watch_alive(self, key_prefix: str, parse: Callable[[str], T]) -> AliveSet[T]:
        """Follow the tokens ``<key_prefix>/<id>``; ``parse`` turns ``<id>`` into an id (ValueError: ignored)."""
        ...

    def serve(self, key: str, handler: Handler) -> Closable:
        """Answer queries on ``key`` with ``handler`` until closed."""
        ...

    def query(self, key: str, payload: bytes | None = None, timeout: float = 1.0) -> list[bytes]:
        """Ask every server of ``key``; their replies within ``timeout`` [s]. Blocks the calling thread
        (from asyncio, run it with ``asyncio.to_thread``); never raises for want of an answer."""
        ...

    def connected(self) -> bool:
        """Does this transport reach its network right now (for a client: its router)?"""
        ...

    def close(self) -> bool:
        """Release everything; True if it all closed cleanly in time. Idempotent, never raises."""
        ...


class AliveIds(Generic[T]):
    """What every transport's :class:`AliveSet` shares: the ids under ``key_prefix``, a condition
    to wait on and the change callbacks. A transport feeds it with :meth:`update`."""

    def __init__(self, key_prefix: str, parse: Callable[[str], T]) -> None:
        self.key_prefix = key_prefix.rstrip("/")
        self._parse = parse
        self._cond = threading.Condition()
        self._alive: frozenset[T] = frozenset()
        self._callbacks: list[Callable[[], None]] = []
        self.changes = 0

    def ident(self, key: str) -> T | None:
        """The id of token ``key`` (``<key_prefix>/<id>``), or None for a key not of this set."""
        head, _, rest = key.rpartition("/")
        if head != self.key_prefix:
            return None
        try:
            return self._parse(rest)
        except ValueError:
            return None

    def update(self, change: Callable[[frozenset[T]], frozenset[T]]) -> None:
        """Replace the set by ``change(set)``; on a change, wake the waiters and call the callbacks."""
        with self._cond:
            new = change(self._alive)
            if new == self._alive:
                return
            self._alive = new
            self.changes += 1
            self._cond.notify_all()
            callbacks = list(self._callbacks)
        for cb in callbacks:
            cb()

    def alive(self) -> frozenset[T]:
        """The ids alive right now."""
        with self._cond:
            return self._alive

    def wait_for(self, predicate: Callable[[frozenset[T]], bool], timeout: float) -> bool:
        """Block until ``predicate(alive set)`` holds; False after ``timeout`` [s]."""
        with self._cond:
            return self._cond.wait_for(lambda: predicate(self._alive), timeout)

    def on_change(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` after every change (on the transport's thread: it must not block)."""
        with self._cond:
            self._callbacks.append(callback)

    def forget_callbacks(self) -> None:
        """No more calls to the callbacks (the set is being closed)."""
        with self._cond:
            self._callbacks.clear()
