"""Every transport keeps the same contract (runtime/transport/base.py, docs/transports.md).

The same tests over the in-memory bus, Zenoh clients of a hub, and UDP unicast peers, all on
loopback (no multicast, no scouting, ports the OS picks). Each test gets two transports ``a``
and ``b`` of one network; every wait is on a condition with a timeout, never a bare sleep.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import pytest

from runtime import zenohcfg
from runtime.errors import TransportError
from runtime.transport.base import Transport
from runtime.transport.memory import MemoryBus
from runtime.transport.udp import UdpTransport
from runtime.transport.zenoh import Hub, connect

KINDS = ["memory", "zenoh-client", "udp"]
WAIT_S = 10.0  # generous bounds: a busy machine is slow, never wrong


def _make_pair(kind: str, hub: Callable[[], Hub]) -> tuple[Transport, Transport]:
    if kind == "memory":
        bus = MemoryBus(depth=256)
        return bus.peer(), bus.peer()
    if kind == "zenoh-client":
        endpoint = hub().endpoint
        return (connect(zenohcfg.client_config([endpoint]), depth=256),
                connect(zenohcfg.client_config([endpoint]), depth=256))
    a = UdpTransport(("127.0.0.1", 0), depth=256)
    b = UdpTransport(("127.0.0.1", 0), [a.address], depth=256)
    a.add_peer(b.address)
    return a, b


@pytest.fixture(params=KINDS)
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[Transport, Transport]]:
    a, b = _make_pair(request.param, lambda: request.getfixturevalue("hub"))
    try:
        _until_linked(a, b)
        yield a, b
    finally:
        assert b.close() is True
        assert a.close() is True


def _until(cond: Callable[[], bool], what: str, within: float = WAIT_S) -> None:
    ev = threading.Event()
    deadline = time.monotonic() + within
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {within:g} s")
        ev.wait(0.02)


def _until_linked(a: Transport, b: Transport) -> None:
    """Each sees the other's liveliness: the two are connected."""
    ta, tb = a.declare_alive("conf/link/a"), b.declare_alive("conf/link/b")
    wa, wb = a.watch_alive("conf/link", str), b.watch_alive("conf/link", str)
    assert wa.wait_for(lambda s: "b" in s, WAIT_S)
    assert wb.wait_for(lambda s: "a" in s, WAIT_S)
    for x in (wa, wb, ta, tb):
        x.close()


def _warm(a: Transport, sub, key: str) -> None:  # noqa: ANN001
    """Publish until the subscription hears one (a new subscriber's interest takes a moment to spread)."""
    got: list[bytes] = []

    def heard() -> bool:
        a.publish(key, b"warm-up")
        got.extend(sub.drain())
        return bool(got)

    _until(heard, f"first delivery on {key}")
    ev = threading.Event()
    ev.wait(0.05)
    sub.drain()


def test_a_subscriber_gets_what_is_published_on_its_key_only(pair: tuple[Transport, Transport]) -> None:
    a, b = pair
    x, y = b.subscribe("conf/ps/x"), b.subscribe("conf/ps/y")
    _warm(a, x, "conf/ps/x")
    a.publish("conf/ps/x", b"one")
    got: list[bytes] = []
    _until(lambda: bool(got.extend(x.drain()) or got), "delivery")
    assert got == [b"one"]
    assert y.drain() == []
    assert x.drain() == []  # drained once: nothing twice


def test_one_senders_messages_arrive_in_order(pair: tuple[Transport, Transport]) -> None:
    a, b = pair
    sub = b.subscribe("conf/order")
    _warm(a, sub, "conf/order")
    n = 100
    for k in range(n):
        a.publish("conf/order", k.to_bytes(2, "big"))
    got: list[int] = []
    _until(lambda: bool(got.extend(int.from_bytes(p, "big") for p in sub.drain()) or (got and got[-1] == n - 1)),
           "the last message")
    assert got == sorted(set(got))  # in the order sent, none twice
    assert len(got) >= n // 2  # best effort on loopback still delivers most


def test_a_notified_subscription_is_told_after_each_payload_is_buffered(pair: tuple[Transport, Transport]) -> None:
    """``subscribe(key, notify)``: one call per payload, each after its payload is there to drain, so
    a waiter that drains, then waits for the next call, never misses one."""
    a, b = pair
    lock = threading.Lock()
    counts = {"calls": 0, "drained": 0, "short": 0}
    got: list[bytes] = []

    def notify() -> None:
        with lock:
            counts["calls"] += 1
            items = sub.drain()
            got.extend(items)
            counts["drained"] += len(items)
            counts["short"] += counts["drained"] < counts["calls"]  # called before its payload was there

    with lock:
        sub = b.subscribe("conf/notify", notify=notify)
    _until(lambda: bool(a.publish("conf/notify", b"warm-up")) or bool(got), "first notified delivery")
    for k in range(5):
        a.publish("conf/notify", bytes([k]))
    _until(lambda: bytes([4]) in got, "the last message")
    with lock:
        assert counts["short"] == 0
        assert counts["calls"] == counts["drained"] == len(got)
        mine = [p for p in got if p != b"warm-up"]
        assert mine == sorted(mine)
        assert mine[-1] == bytes([4])


def test_liveliness_tokens_appear_and_disappear(pair: tuple[Transport, Transport]) -> None:
    a, b = pair
    watch = b.watch_alive("conf/alive", int)
    changed = threading.Event()
    watch.on_change(changed.set)
    token = a.declare_alive("conf/alive/3")
    a.declare_alive("conf/other/4")  # another prefix: not seen
    assert watch.wait_for(lambda s: s == {3}, WAIT_S)
    assert changed.wait(WAIT_S)
    changes = watch.changes
    token.close()
    assert watch.wait_for(lambda s: not s, WAIT_S)
    assert watch.changes > changes
    a.declare_alive("conf/alive/5")
    a.declare_alive("conf/alive/not-a-number")  # parse rejects it: ignored
    assert watch.wait_for(lambda s: s == {5}, WAIT_S)
    own = b.declare_alive("conf/alive/6")  # a watch sees its own transport's tokens too
    assert watch.wait_for(lambda s: s == {5, 6}, WAIT_S)
    own.close()
    assert watch.wait_for(lambda s: s == {5}, WAIT_S)


def test_a_query_gets_the_reply_of_every_server(pair: tuple[Transport, Transport]) -> None:
    a, b = pair
    a.serve("conf/q", lambda p: b"a:" + (p or b""))
    b.serve("conf/q", lambda p: b"b:" + (p or b""))
    a.serve("conf/q", lambda p: None)  # declines: no reply

    def fails(p: bytes | None) -> bytes | None:
        raise RuntimeError("a broken server answers nothing")

    a.serve("conf/q", fails)
    replies: list[bytes] = []

    def both() -> bool:
        replies[:] = b.query("conf/q", b"hi", timeout=2.0)
        return len(replies) >= 2

    _until(both, "both replies")
    assert sorted(replies) == [b"a:hi", b"b:hi"]
    assert sorted(b.query("conf/q", None, timeout=2.0)) == [b"a:", b"b:"]
    assert b.query("conf/nobody", b"x", timeout=0.3) == []


def test_close_releases_everything(pair: tuple[Transport, Transport]) -> None:
    a, b = pair
    sub = a.subscribe("conf/c/in")
    a.declare_alive("conf/c/alive/1")
    a.serve("conf/c/q", lambda p: b"here")
    watch = b.watch_alive("conf/c/alive", int)
    assert watch.wait_for(lambda s: s == {1}, WAIT_S)
    _until(lambda: b.query("conf/c/q", None, timeout=1.0) == [b"here"], "the server")
    assert a.connected()
    assert a.close() is True
    assert a.close() is True  # idempotent
    assert not a.connected()
    assert watch.wait_for(lambda s: not s, WAIT_S)  # its token went with it
    assert b.query("conf/c/q", None, timeout=0.5) == []  # its server too
    b.publish("conf/c/in", b"late")
    assert sub.drain() == []
    with pytest.raises(TransportError):
        a.publish("conf/c/in", b"after close")
    b.publish("conf/c/other", b"fine")  # b itself is still usable
