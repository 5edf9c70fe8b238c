"""The Zenoh transport, the hub and liveliness, on loopback with real sessions and processes."""

from __future__ import annotations

import errno
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from runtime import envelope, zenohcfg
from runtime.errors import MissionError, TransportError
from runtime.inbox import Inbox
from runtime.transport.zenoh import (
    AliveWatcher,
    Hub,
    ZenohTransport,
    close_session,
    declare_alive,
    open_session,
    ping_hub,
)
from tests.runtime.fleetproc import holds_within

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[2]


def drained_into(acc: list[bytes], sub) -> list[bytes]:
    acc.extend(sub.drain())
    return acc


def cfg_value(config: zenoh.Config, key: str):
    return json.loads(config.get_json(key))


@pytest.fixture
def clients(hub: Hub) -> Iterator[Callable[..., ZenohTransport]]:
    """Factory of client transports connected to the hub; all closed at teardown."""
    made: list[ZenohTransport] = []

    def make(**kw) -> ZenohTransport:
        tr = ZenohTransport(open_session(zenohcfg.client_config([hub.endpoint])), **kw)
        made.append(tr)
        return tr

    yield make
    for tr in made:
        tr.close()


# --- configs --------------------------------------------------------------------------------


def test_client_config_is_a_scoutless_client_of_the_hub():
    c = zenohcfg.client_config(["udp/127.0.0.1:7000"], timeout_ms=1234, lease_ms=2000)
    assert cfg_value(c, "mode") == "client"
    assert cfg_value(c, "scouting/multicast/enabled") is False
    assert cfg_value(c, "scouting/gossip/enabled") is False
    assert cfg_value(c, "listen/endpoints") == []
    assert cfg_value(c, "connect/endpoints") == ["udp/127.0.0.1:7000"]
    assert cfg_value(c, "connect/timeout_ms") == 1234
    assert cfg_value(c, "transport/link/tx/lease") == 2000


def test_router_config_listens_without_scouting():
    c = zenohcfg.router_config(["udp/127.0.0.1:0"])
    assert cfg_value(c, "mode") == "router"
    assert cfg_value(c, "scouting/multicast/enabled") is False
    assert cfg_value(c, "listen/endpoints") == ["udp/127.0.0.1:0"]


@pytest.mark.parametrize(
    ("bad", "path"),
    [("udp/127.0.0.1:1", "connect"), ([], "connect"), (["127.0.0.1:1"], "connect[0]")],
)
def test_client_config_rejects_bad_endpoints(bad, path):
    with pytest.raises(MissionError) as exc:
        zenohcfg.client_config(bad)
    assert exc.value.path == path


def test_config_from_file_forces_scouting_off_unless_set(tmp_path):
    plain = tmp_path / "plain.json5"
    plain.write_text('{ mode: "client", // a comment\n connect: { endpoints: ["udp/10.0.0.5:7447"] } }')
    c = zenohcfg.config_from_file(plain, {"connect/timeout_ms": 777})
    assert cfg_value(c, "scouting/multicast/enabled") is False
    assert cfg_value(c, "connect/endpoints") == ["udp/10.0.0.5:7447"]
    assert cfg_value(c, "connect/timeout_ms") == 777

    explicit = tmp_path / "scout.json5"
    explicit.write_text('{ mode: "peer", scouting: { multicast: { enabled: true } } }')
    assert cfg_value(zenohcfg.config_from_file(explicit), "scouting/multicast/enabled") is True
    over = zenohcfg.config_from_file(plain, {"scouting/multicast/enabled": True})
    assert cfg_value(over, "scouting/multicast/enabled") is True


def test_config_from_file_errors_name_the_file_or_key(tmp_path):
    with pytest.raises(MissionError, match="does not exist"):
        zenohcfg.config_from_file(tmp_path / "nope.json5", field="network.zenoh")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(MissionError, match="bad.json5"):
        zenohcfg.config_from_file(bad)
    good = tmp_path / "good.json5"
    good.write_text("{}")
    with pytest.raises(MissionError) as exc:
        zenohcfg.config_from_file(good, {"no/such/key": 1}, field="network.zenoh")
    assert exc.value.path == "network.zenoh.no/such/key"


def test_free_ports_are_bindable():
    for kind, port in ((socket.SOCK_DGRAM, zenohcfg.free_udp_port()),
                       (socket.SOCK_STREAM, zenohcfg.free_tcp_port())):
        assert 0 < port < 65536
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", port))


# --- hub ------------------------------------------------------------------------------------


def test_hub_reports_the_port_the_os_chose(hub):
    assert hub.endpoint.startswith("udp/127.0.0.1:")
    port = int(hub.endpoint.rsplit(":", 1)[1])
    assert port > 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s, \
            pytest.raises(OSError, match=os.strerror(errno.EADDRINUSE)):
        s.bind(("127.0.0.1", port))  # the hub holds it


def test_client_answers_hub_ping(hub, clients):
    tr = clients()
    assert ping_hub(tr.session, timeout=2.0) == hub.zid


def test_client_opened_before_the_hub_connects_when_it_appears():
    port = zenohcfg.free_udp_port()
    ep = f"udp/127.0.0.1:{port}"
    opened: list[object] = []

    def connect() -> None:
        try:
            opened.append(open_session(zenohcfg.client_config([ep], timeout_ms=5000), timeout=8))
        except TransportError as exc:
            opened.append(exc)

    th = threading.Thread(target=connect)
    th.start()
    time.sleep(0.1)  # let the client make its first, failing attempt
    late = Hub([ep])
    try:
        th.join(8)
        assert not th.is_alive()
        assert isinstance(opened[0], zenoh.Session), opened
        assert ping_hub(opened[0], timeout=2.0) == late.zid
    finally:
        if opened and isinstance(opened[0], zenoh.Session):
            close_session(opened[0])
        late.close()


def test_open_without_a_hub_fails_within_its_timeout():
    ep = f"udp/127.0.0.1:{zenohcfg.free_udp_port()}"
    t0 = time.monotonic()
    with pytest.raises(TransportError, match=ep):
        open_session(zenohcfg.client_config([ep], timeout_ms=300), timeout=5)
    assert time.monotonic() - t0 < 3.0


# --- publish / subscribe --------------------------------------------------------------------


def test_messages_between_two_clients_arrive_in_order_without_loss(clients):
    a, b = clients(), clients(depth=512)
    key = "fleet/x/est/0"
    sub = b.subscribe(key)
    assert a.wait_matched(key, 2.0)
    sent = [i.to_bytes(4, "little") + bytes(96) for i in range(200)]
    got: list[bytes] = []
    for p in sent:
        a.publish(key, p)
        time.sleep(0.0005)  # a modest rate: about 1 kHz
        got += sub.drain()
    assert holds_within(lambda: len(drained_into(got, sub)) >= 200, 5.0)
    assert got == sent
    assert a.published == 200


def test_wait_matched_sees_a_subscriber_arrive(clients):
    a, b = clients(), clients()
    key = "fleet/x/est/7"
    t0 = time.monotonic()
    assert not a.wait_matched(key, 0.1)
    assert time.monotonic() - t0 < 1.0
    b.subscribe(key)
    assert a.wait_matched(key, 2.0)


def test_drain_never_blocks_when_empty(clients):
    tr = clients()
    sub = tr.subscribe("fleet/x/est/9")
    t0 = time.perf_counter()
    results = [sub.drain() for _ in range(1000)]
    assert time.perf_counter() - t0 < 0.5
    assert all(r == [] for r in results)


def test_a_slow_reader_keeps_the_newest_depth_messages(clients):
    a, b = clients(), clients(depth=8)
    key = "fleet/x/est/1"
    sub, probe = b.subscribe(key), b.subscribe(key)
    assert a.wait_matched(key, 2.0)
    for i in range(50):
        a.publish(key, bytes([i]))
    # Both subscriptions are fed by the same dispatch: once the probe holds the last
    # message, so does the ring under test.
    seen: list[bytes] = []
    assert holds_within(lambda: bytes([49]) in drained_into(seen, probe), 5.0)
    assert sub.drain() == [bytes([i]) for i in range(42, 50)]
    assert sub.drain() == []


def test_two_fleets_do_not_mix(clients):
    a, b = clients(), clients()
    sub_a, sub_b = b.subscribe("fleet/a/est/0"), b.subscribe("fleet/b/est/0")
    assert a.wait_matched("fleet/a/est/0", 2.0)
    assert a.wait_matched("fleet/b/est/0", 2.0)
    for i in range(20):
        a.publish("fleet/a/est/0", b"a%d" % i)
        a.publish("fleet/b/est/0", b"b%d" % i)
    got_a: list[bytes] = []
    got_b: list[bytes] = []

    def both() -> bool:
        got_a.extend(sub_a.drain())
        got_b.extend(sub_b.drain())
        return len(got_a) >= 20 and len(got_b) >= 20

    assert holds_within(both, 5.0)
    assert got_a == [b"a%d" % i for i in range(20)]
    assert got_b == [b"b%d" % i for i in range(20)]


def test_wildcard_keys_are_refused(clients):
    tr = clients()
    with pytest.raises(TransportError, match="wildcards"):
        tr.subscribe("fleet/x/est/*")
    with pytest.raises(TransportError, match="wildcards"):
        tr.publish("fleet/**", b"")


def test_close_is_bounded_idempotent_and_final(hub):
    tr = ZenohTransport(open_session(zenohcfg.client_config([hub.endpoint])), close_timeout=2.0)
    sub = tr.subscribe("fleet/x/est/2")
    tr.publish("fleet/x/est/2", b"x")
    t0 = time.monotonic()
    assert tr.close() is True
    assert time.monotonic() - t0 < 2.5
    assert tr.close() is True
    assert tr.session.is_closed()
    assert sub.drain() == []
    with pytest.raises(TransportError, match="closed"):
        tr.publish("fleet/x/est/3", b"x")


def test_close_session_gives_up_after_its_timeout():
    gate = threading.Event()

    class Stuck:
        def close(self) -> None:
            gate.wait(5)

    t0 = time.monotonic()
    assert close_session(Stuck(), timeout=0.2) is False  # type: ignore[arg-type]
    assert time.monotonic() - t0 < 1.0
    gate.set()


# --- liveliness -----------------------------------------------------------------------------


def test_watcher_sees_tokens_appear_and_disappear(clients):
    robot, launcher = clients(), clients()
    # Tokens live as long as a reference to them does.
    tokens = [declare_alive(robot.session, "fleet/x/alive/0")]
    watcher = AliveWatcher(launcher.session, "fleet/x/alive", parse=int)
    try:
        assert watcher.wait_alive([0], 2.0)  # declared before the watcher: history
        late = declare_alive(robot.session, "fleet/x/alive/1")
        tokens.append(declare_alive(robot.session, "fleet/other/alive/2"))  # another fleet
        t0 = time.monotonic()
        assert watcher.wait_alive([0, 1], 2.0)
        assert time.monotonic() - t0 < 1.0
        assert watcher.alive() == {0, 1}
        late.undeclare()
        assert watcher.wait_gone([1], 2.0)
        assert watcher.alive() == {0}
        robot.close()  # closing the session withdraws its remaining tokens
        assert watcher.wait_gone([0], 2.0)
        assert not watcher.wait_alive([5], 0.05)
    finally:
        watcher.close()


# --- another OS process ---------------------------------------------------------------------

CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from runtime import envelope, zenohcfg
    from runtime.transport.zenoh import ZenohTransport, declare_alive, open_session

    ep, fleet = sys.argv[1], sys.argv[2]
    tr = ZenohTransport(open_session(zenohcfg.client_config([ep], lease_ms=1000)))
    token = declare_alive(tr.session, f"fleet/{fleet}/alive/1")
    x = np.arange(6.0).reshape(3, 2)
    deadline = time.monotonic() + 20  # never outlive the test by long
    seq = 0
    while time.monotonic() < deadline:
        tr.publish(f"fleet/{fleet}/est/1", envelope.encode(fleet, 1, 42, seq, 0.01 * seq, x + seq, tick=seq))
        seq += 1
        time.sleep(0.005)
    """
)


def test_messages_from_another_process_arrive_and_its_death_is_noticed(hub, clients):
    tr = clients()
    sub = tr.subscribe("fleet/px/est/1")
    watcher = AliveWatcher(tr.session, "fleet/px/alive", parse=int)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    child = subprocess.Popen([sys.executable, "-c", CHILD, hub.endpoint, "px"], env=env)
    try:
        assert watcher.wait_alive([1], 10.0)
        inbox = Inbox(fleet="px", n_senders=3, shape=(3, 2))

        def enough() -> bool:
            for p in sub.drain():
                inbox.offer(p, expected_src=1)
            return inbox.accepted >= 20

        assert holds_within(enough, 10.0)
        assert inbox.rejected.total() == 0
        last = inbox.latest[1]
        assert last.inc == 42
        np.testing.assert_array_equal(last.data, np.arange(6.0).reshape(3, 2) + last.seq)
        assert child.poll() is None
        os.kill(child.pid, signal.SIGKILL)
        child.wait(5)
        # A killed UDP client says nothing: the hub notices through its 1 s lease.
        t0 = time.monotonic()
        assert watcher.wait_gone([1], 5.0)
        assert time.monotonic() - t0 < 4.0
    finally:
        if child.poll() is None:
            os.kill(child.pid, signal.SIGKILL)
            child.wait(5)
        watcher.close()


def test_envelope_survives_the_wire(clients):
    a, b = clients(), clients()
    key = "fleet/w/est/0"
    sub = b.subscribe(key)
    assert a.wait_matched(key, 2.0)
    x = np.random.default_rng(0).normal(size=(100, 3))
    a.publish(key, envelope.encode("w", 0, 7, 3, 1.5, x))
    got: list[bytes] = []
    assert holds_within(lambda: len(drained_into(got, sub)) > 0, 5.0)
    env = envelope.decode(got[0], fleet="w", n_senders=1, shape=(100, 3))
    np.testing.assert_array_equal(env.data, x)
    assert (env.seq, env.inc, env.t) == (3, 7, 1.5)


def test_protocol_doc_example_is_what_the_encoder_writes():
    doc = (ROOT / "docs" / "protocol.md").read_text()
    block = doc.split("<!-- example-envelope:", 1)[1].split("```", 2)[1]
    written = bytes.fromhex(block)
    x = np.array([[0.5, -1.0], [2.0, 0.25]])
    assert written == envelope.encode("demo", 1, 1234567890123, 7, 2.1, x, sent=1.8, tick=21,
                                      run=0x0123456789ABCDEF)
    assert f"produces these {len(written)} bytes" in doc
    env = envelope.decode(written, fleet="demo", n_senders=3, shape=(2, 2))
    np.testing.assert_array_equal(env.data, x)
    for reason in envelope.REJECT_REASONS:
        assert f"| `{reason}` |" in doc


FORGETFUL = textwrap.dedent(
    """
    from runtime import zenohcfg
    from runtime.transport.zenoh import AliveWatcher, Hub, ZenohTransport, declare_alive, open_session

    hub = Hub()
    hub.wait_ready()
    tr = ZenohTransport(open_session(zenohcfg.client_config([hub.endpoint])))
    watcher = AliveWatcher(tr.session, "fleet/q/alive", parse=int)
    token = declare_alive(tr.session, "fleet/q/alive/0")
    assert watcher.wait_alive([0], 5.0)
    tr.subscribe("fleet/q/est/1")
    tr.wait_matched("fleet/q/est/2", 0.05)
    print("done", flush=True)
    # exits without closing anything
    """
)


def test_a_process_that_forgets_to_close_still_exits():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    child = subprocess.Popen([sys.executable, "-c", FORGETFUL], env=env, stdout=subprocess.PIPE,
                             text=True)
    try:
        out, _ = child.communicate(timeout=15)
        assert out.strip() == "done"
        assert child.returncode == 0
    finally:
        if child.poll() is None:
            os.kill(child.pid, signal.SIGKILL)
            child.wait(5)


@pytest.mark.parametrize("name", ["router.json5", "robot.json5", "router-mtls.json5", "robot-mtls.json5"])
def test_shipped_host_configs_load(name):
    from runtime import zenohcfg

    config = zenohcfg.config_from_file(ROOT / "configs" / "hosts" / name)
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False


def test_an_unreachable_hub_is_explained_without_rust_source_locations() -> None:
    from runtime.transport.zenoh import _explain

    raw = ("Unable to connect to any of [Single(udp/127.0.0.1:9)]. Timeout! at "
           "/root/.cargo/git/checkouts/zenoh-9c599d5ef3e0480e/cc83980/zenoh/src/net/runtime/orchestrator.rs:388.")
    text = _explain(raw)
    assert ".rs:" not in text
    assert "TLS hub needs tls/ endpoints" in text
    assert text.startswith("Unable to connect to any of [Single(udp/127.0.0.1:9)]. Timeout!")
