"""What large fleets on one machine need from the hub (docs/benchmarks.md, "200 robots").

At 200 robots on two cores the hub was starved of CPU at the start of the mission for longer
than its sessions' lease; over UDP Zenoh 1.10's listener then waits forever on a session it
dropped and reads nothing from anyone again. These tests pin the two remedies by their
mechanism, with a few clients instead of 200: a hub stalled past the lease serves again, and
the hub asks to be scheduled ahead of the robots. Also: the robots' Zenoh runtime is chosen
where they start, and routers meshed with ``fleet router --connect`` carry a fleet across cells.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import threading
from pathlib import Path

import pytest
import zenoh

from runtime import zenohcfg
from runtime.hubproc import HUB_LEASE_MS, HUB_NICE, HubProcess
from runtime.launcher import RunConfig
from runtime.transport.zenoh import close_session, open_session
from tests.runtime.fleetproc import holds_within

pytestmark = pytest.mark.processes


def _routers(session: zenoh.Session) -> int:
    try:
        return len(session.info.routers_zid())
    except zenoh.ZError:
        return 0


def test_fleet_run_opens_its_hub_on_loopback_tcp() -> None:
    default = {f.name: f.default for f in dataclasses.fields(RunConfig)}["listen"]
    assert default == zenohcfg.LOCAL_HUB_LISTEN
    assert zenohcfg.LOCAL_HUB_LISTEN.startswith("tcp/127.0.0.1:")
    from runtime.cli import _parser

    args = _parser().parse_args(["run", "m.yaml"])
    assert args.listen == zenohcfg.LOCAL_HUB_LISTEN


def test_a_hub_stalled_past_its_lease_serves_its_clients_again(tmp_path: Path) -> None:
    """SIGSTOP of the hub until both clients' sessions have dropped it (their lease ran out), then
    SIGCONT: messages from one client to the other flow again. Over UDP (Zenoh 1.10) nothing
    flows again: the hub's listener waits forever on a session it dropped meanwhile."""
    hub = HubProcess({"listen": [zenohcfg.LOCAL_HUB_LISTEN], "lease_ms": HUB_LEASE_MS}, tmp_path / "hub.log")
    hub.start()
    sessions: list[zenoh.Session] = []
    stop_pub = threading.Event()
    try:
        for _ in range(2):
            sessions.append(open_session(zenohcfg.client_config([hub.endpoint], lease_ms=HUB_LEASE_MS,
                                                                  timeout_ms=10000), timeout=15.0))
        a, b = sessions
        got = threading.Event()
        count = [0]

        def on_sample(_s: zenoh.Sample) -> None:
            count[0] += 1
            got.set()

        sub = b.declare_subscriber("scale/test/k", zenoh.handlers.Callback(on_sample, indirect=False))
        pub = a.declare_publisher("scale/test/k")

        def publish() -> None:
            while not stop_pub.is_set():
                try:
                    pub.put(b"x" * 64)
                except zenoh.ZError:
                    pass
                stop_pub.wait(0.02)

        threading.Thread(target=publish, daemon=True).start()
        assert got.wait(20.0), "no message through the hub before the stall"
        assert hub.pid is not None
        os.kill(hub.pid, signal.SIGSTOP)
        try:
            # Both clients notice the silent hub only once its lease is over: the stall is past it.
            assert holds_within(lambda: _routers(a) == 0 and _routers(b) == 0, 30.0, poll=0.05), \
                "the clients never noticed the stopped hub"
            got.clear()
        finally:
            os.kill(hub.pid, signal.SIGCONT)
        assert got.wait(30.0), "no message through the hub within 30 s after it resumed"
        before = count[0]
        assert holds_within(lambda: count[0] >= before + 20, 30.0, poll=0.05), "the flow did not keep up"
        sub.undeclare()
    finally:
        stop_pub.set()
        for s in sessions:
            close_session(s)
        hub.close()
        hub.kill()


def test_the_hub_asks_to_run_ahead_of_the_robots(tmp_path: Path) -> None:
    log = tmp_path / "hub.log"
    hub = HubProcess({"listen": [zenohcfg.LOCAL_HUB_LISTEN], "lease_ms": HUB_LEASE_MS}, log)
    hub.start()
    try:
        assert hub.pid is not None
        if "could not raise its priority" in log.read_text():
            pytest.skip("this user may not lower a niceness (no CAP_SYS_NICE): the hub says so in its log")
        try:
            group = Path(f"/proc/{hub.pid}/autogroup").read_text()
        except OSError:
            group = ""
        if group.strip():  # autogroup scheduling: the weight is the group's
            assert group.split()[-1] == str(HUB_NICE), group
            # The hub's group is its own: ours keeps its niceness. A process in a task
            # group that is not an autogroup (a cgroup, as on CI) reads an empty file.
            ours = Path("/proc/self/autogroup").read_text().split()
            if ours:
                assert ours[-1] != str(HUB_NICE), ours
            assert os.getsid(hub.pid) != os.getsid(0), "the hub shares our session, so our autogroup"
        else:
            assert os.getpriority(os.PRIO_PROCESS, hub.pid) == HUB_NICE
    finally:
        hub.close()
        hub.kill()


def test_the_robots_zenoh_runtime_is_chosen_where_they_start_and_a_users_choice_is_kept() -> None:
    base = {"PATH": os.environ.get("PATH", "")}
    assert "ZENOH_RUNTIME" not in zenohcfg.agent_env(base)  # measured, not adopted: Zenoh's pools
    assert zenohcfg.agent_env({**base, zenohcfg.AGENT_RUNTIME_ENV: "single"})["ZENOH_RUNTIME"] \
        == zenohcfg.AGENT_ZENOH_RUNTIME
    assert zenohcfg.agent_env({**base, "ZENOH_RUNTIME": "(app: (worker_threads: 3))"})["ZENOH_RUNTIME"] \
        == "(app: (worker_threads: 3))"
    assert "ZENOH_RUNTIME" not in zenohcfg.agent_env({**base, zenohcfg.AGENT_RUNTIME_ENV: "zenoh-default"})
    assert "ZENOH_RUNTIME" not in os.environ or zenohcfg.agent_env(os.environ)["ZENOH_RUNTIME"] \
        == os.environ["ZENOH_RUNTIME"]


def test_the_robots_zenoh_runtime_takes_fewer_threads_and_still_carries_messages(tmp_path: Path) -> None:
    """A client process with the single-pool runtime: fewer threads than with Zenoh's pools, and a
    message it publishes comes back to it through the hub."""
    import subprocess
    import sys

    hub = HubProcess({"listen": [zenohcfg.LOCAL_HUB_LISTEN], "lease_ms": HUB_LEASE_MS}, tmp_path / "hub.log")
    hub.start()
    code = (
        "import os, sys, threading, zenoh\n"
        "from runtime import zenohcfg\n"
        "from runtime.transport.zenoh import open_session, close_session\n"
        "s = open_session(zenohcfg.client_config([sys.argv[1]], timeout_ms=10000), timeout=15.0)\n"
        "got = threading.Event()\n"
        "sub = s.declare_subscriber('scale/rt', zenoh.handlers.Callback(lambda _x: got.set(), indirect=False))\n"
        "pub = s.declare_publisher('scale/rt')\n"
        "while not got.is_set():\n"
        "    pub.put(b'x')\n"
        "    if got.wait(0.05): break\n"
        "print(len(os.listdir('/proc/self/task')), flush=True)\n"
        "close_session(s)\n"
    )
    root = Path(__file__).resolve().parents[2]
    try:
        threads = {}
        plain = {k: v for k, v in os.environ.items() if k not in ("ZENOH_RUNTIME", zenohcfg.AGENT_RUNTIME_ENV)}
        for name, env in (("fleet", zenohcfg.agent_env({**plain, zenohcfg.AGENT_RUNTIME_ENV: "single"})),
                          ("zenoh", zenohcfg.agent_env(plain))):
            out = subprocess.run([sys.executable, "-c", code, hub.endpoint], env=env, cwd=root,
                                 capture_output=True, text=True, timeout=60)
            assert out.returncode == 0, out.stderr[-2000:]
            threads[name] = int(out.stdout.split()[0])
        assert threads["fleet"] < threads["zenoh"], threads
    finally:
        hub.close()
        hub.kill()


def test_meshed_routers_carry_a_fleet_across_cells_and_a_dead_router_cuts_only_its_cell() -> None:
    """Three `fleet router` processes meshed over loopback TCP (B connects to A, C to A and B), one
    client in each cell: what a client of one cell publishes reaches the clients of the others;
    after kill -9 of C's router, A's and B's clients still exchange, and C's client hears nothing."""
    from tests.runtime.fleetproc import Proc

    ports = [zenohcfg.free_tcp_port() for _ in range(3)]
    eps = [f"tcp/127.0.0.1:{p}" for p in ports]
    connect = [[], [eps[0]], [eps[0], eps[1]]]
    routers = [Proc(["router", "--listen", eps[i], *sum((["--connect", c] for c in connect[i]), [])])
               for i in range(3)]
    sessions: list[zenoh.Session] = []
    try:
        for r in routers:  # the router says so on stdout once a client of it got its answer
            assert holds_within(lambda r=r: any("listening on" in ln for ln in r.out), 60.0, poll=0.05), r.err
        for ep in eps:
            sessions.append(open_session(zenohcfg.client_config([ep], timeout_ms=10000, lease_ms=HUB_LEASE_MS),
                                         timeout=15.0))
        heard: list[set[str]] = [set(), set(), set()]
        lock = threading.Lock()

        def listener(i: int):
            def on(sample: zenoh.Sample) -> None:
                with lock:
                    heard[i].add(sample.payload.to_bytes().decode())
            return on

        subs = [s.declare_subscriber("scale/mesh/*", zenoh.handlers.Callback(listener(i), indirect=False))
                for i, s in enumerate(sessions)]
        pubs = [s.declare_publisher(f"scale/mesh/{i}") for i, s in enumerate(sessions)]

        def all_hear(senders: list[int], receivers: list[int], tag: str) -> bool:
            for i in senders:
                pubs[i].put(f"{tag}{i}".encode())
            with lock:
                return all(f"{tag}{i}" in heard[j] for i in senders for j in receivers if j != i)

        assert holds_within(lambda: all_hear([0, 1, 2], [0, 1, 2], "a"), 30.0, poll=0.1), heard
        routers[2].kill()  # kill -9 of cell C's router (by its process group)
        assert holds_within(lambda: all_hear([0, 1], [0, 1], "b"), 30.0, poll=0.1), heard
        with lock:
            assert not {"b0", "b1"} & heard[2], "a client of the dead router's cell still hears the fleet"
        assert all(r.popen.poll() is None for r in routers[:2]), "the other routers must live on"
        for s in subs:
            s.undeclare()
    finally:
        for s in sessions:
            close_session(s, timeout=1.0)
        for r in routers:
            r.kill()
