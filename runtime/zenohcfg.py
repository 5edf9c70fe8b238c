"""Building Zenoh session configurations for the fleet's wiring.

The only wiring the runtime uses (see docs/protocol.md, "Transport"): one hub, a
Zenoh session in ``router`` mode listening on explicit endpoints, and every robot a
``client`` session connecting to it. Multicast scouting is always off unless a user
file asks for it: by default Zenoh scouts on 224.0.0.224:7446 and connects to
whatever answers, which would let two fleets on one network find each other.

Endpoints are Zenoh locators such as ``"udp/127.0.0.1:7447"`` or
``"tcp/10.0.0.5:7447"``. A UDP listener binds a single unicast UDP socket, so a
free port for one is found by binding a UDP socket (:func:`free_udp_port`).
"""

from __future__ import annotations

import json
import socket
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import zenoh

from runtime.errors import MissionError

LOCAL_HUB_LISTEN = "tcp/127.0.0.1:0"
"""Where ``fleet run`` opens its own hub by default: TCP on loopback, a port the OS picks.

Not UDP: Zenoh 1.10's UDP listener reads every client's datagrams on one task and hands each
to its link through a one-slot mailbox, waiting until the link has taken the previous one.
Once the hub has dropped a session (its lease ran out: the hub was stopped, or starved of
CPU on a saturated machine) while that client still sends, the wait never ends and the hub
reads nothing from anyone again: its socket fills and the kernel drops the rest. Over TCP
every client has its own connection, its own reader and flow control; a hub that was stalled
serves its clients again within a second (docs/benchmarks.md, "200 robots")."""

AGENT_ZENOH_RUNTIME = ("(app: (worker_threads: 1), rx: (handover: app), acc: (handover: app), "
                       "tx: (handover: app), net: (handover: app))")
"""A ``ZENOH_RUNTIME`` that hands every Zenoh pool of a process over to one worker thread (3 threads
a session instead of 8). Measured, not adopted: a bare client used 18 % less CPU with it, a robot
no measurably less, and the hub then spent 40 % more (docs/benchmarks.md, "CPU per robot tick").
``FLEET_AGENT_ZENOH_RUNTIME=single`` gives it to the robots ``fleet run`` starts."""

AGENT_RUNTIME_ENV = "FLEET_AGENT_ZENOH_RUNTIME"
"""``single`` for :data:`AGENT_ZENOH_RUNTIME` in the robots, or a ``ZENOH_RUNTIME`` value; unset or
``zenoh-default``: Zenoh's own pools."""


def agent_env(env: Mapping[str, str]) -> dict[str, str]:
    """The environment of a robot process started by ``fleet run``: ``env``, with the robots' Zenoh
    runtime when ``$FLEET_AGENT_ZENOH_RUNTIME`` asks for one.

    A ``ZENOH_RUNTIME`` the user set is kept. Only for the robots: the hub and the launcher keep
    the environment they have (the hub forwards for everyone).
    """
    out = dict(env)
    if "ZENOH_RUNTIME" in out:
        return out
    choice = out.get(AGENT_RUNTIME_ENV, "").strip()
    if choice == "single":
        choice = AGENT_ZENOH_RUNTIME
    if choice and choice != "zenoh-default":
        out["ZENOH_RUNTIME"] = choice  # an empty ZENOH_RUNTIME makes Zenoh panic: leave it unset
    return out


DEFAULT_CONNECT_TIMEOUT_MS = 5000
"""How long a client keeps retrying to reach the hub when opened before it (a start-up race)."""

_RETRY = {"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 2}

OPEN_TIMEOUT_MS = 2000
"""Bound on one connection handshake. Zenoh's default (10 s) is also how long a client that
lost its hub waits on a handshake sent into the void before it tries again: with it, a hub
replaced on the same endpoint is found again within about this long."""


def _set(config: zenoh.Config, key: str, value: Any, *, field: str = "") -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise MissionError(field or key, f"invalid Zenoh setting {key} = {value!r}: {exc}") from None


def _get(config: zenoh.Config, key: str) -> Any:
    # get_json returns the value serialised as a JSON string.
    return json.loads(config.get_json(key))


def _endpoints(endpoints: Sequence[str], what: str) -> list[str]:
    if isinstance(endpoints, str):
        raise MissionError(what, f"expected a list of endpoints, got the string {endpoints!r}")
    out = []
    for i, ep in enumerate(endpoints):
        if not isinstance(ep, str) or "/" not in ep:
            raise MissionError(f"{what}[{i}]", f"expected an endpoint like 'udp/127.0.0.1:7447', got {ep!r}")
        out.append(ep)
    return out


def _no_scouting(config: zenoh.Config) -> None:
    _set(config, "scouting/multicast/enabled", False)


def _no_shared_memory(config: zenoh.Config) -> None:
    """No shared memory between the processes of one machine (docs/benchmarks.md, "Memory of the hub
    at 200 robots").

    Zenoh 1.x has it on by default, with an implicit optimisation: a session that puts a message
    larger than 3072 B over a transport to a process on the same machine allocates a 16 MiB
    shared-memory pool for it, and the receiver maps it. From 187 robots on (a 2-D estimate is
    85 + 16 N bytes) every robot did so, and the hub mapped every robot's pool: 16 MiB a robot,
    3.9 GB at 200. The runtime never asks for shared memory; a copy of a few kilobytes is
    nothing next to that.
    """
    _set(config, "transport/shared_memory/enabled", False)


def client_config(
    connect: Sequence[str],
    *,
    timeout_ms: int = DEFAULT_CONNECT_TIMEOUT_MS,
    lease_ms: int | None = None,
) -> zenoh.Config:
    """A robot's session: a client of the hub at ``connect``, reachable only through it.

    Parameters
    ----------
    connect: hub endpoints, e.g. ``["udp/127.0.0.1:7447"]``.
    timeout_ms: how long ``zenoh.open`` keeps retrying the connection [ms]; opening
        fails after it (``exit_on_failure``), so a missing hub is an error, not a hang.
    lease_ms: session lease [ms]; the hub declares this client dead (and drops its
        liveliness tokens) that long after it stops hearing from it. Zenoh's default
        is 10000. Over UDP a killed process is noticed only through the lease.
    """
    eps = _endpoints(connect, "connect")
    if not eps:
        raise MissionError("connect", "a client needs at least one hub endpoint")
    c = zenoh.Config()
    _set(c, "mode", "client")
    _no_scouting(c)
    _no_shared_memory(c)
    _set(c, "scouting/gossip/enabled", False)
    _set(c, "listen/endpoints", [])
    _set(c, "connect/endpoints", eps)
    _set(c, "connect/timeout_ms", int(timeout_ms))
    _set(c, "connect/exit_on_failure", True)
    _set(c, "connect/retry", _RETRY)
    _set(c, "transport/unicast/open_timeout", OPEN_TIMEOUT_MS)
    if lease_ms is not None:
        _set(c, "transport/link/tx/lease", int(lease_ms))
    return c


def router_config(listen: Sequence[str], *, admin: bool = True, connect: Sequence[str] = ()) -> zenoh.Config:
    """The hub's session: a router listening on ``listen`` (port 0 lets the OS choose).

    ``admin`` enables Zenoh's read-only admin space, which is how the hub learns the
    port the OS picked (``@/<zid>/router`` lists its locators).
    ``connect``: other routers to mesh with (the router of each cell or host lists the
    others, or some of them: Zenoh routes between routers by link state, over several hops
    if need be). A router keeps trying to reach one that is not up yet, and reconnects to one
    that comes back.
    """
    eps = _endpoints(listen, "listen")
    if not eps:
        raise MissionError("listen", "a hub needs at least one listen endpoint")
    peers = _endpoints(connect, "connect")
    c = zenoh.Config()
    _set(c, "mode", "router")
    _no_scouting(c)
    _no_shared_memory(c)
    _set(c, "listen/endpoints", eps)
    _set(c, "connect/endpoints", peers)
    if peers:
        _set(c, "connect/retry", _RETRY)
    if admin:
        _set(c, "adminspace/enabled", True)
        _set(c, "adminspace/permissions", {"read": True, "write": False})
    return c


def config_from_file(
    path: str | Path, overrides: Mapping[str, Any] | None = None, *, field: str = ""
) -> zenoh.Config:
    """Load a Zenoh JSON5 configuration file, then apply ``overrides``.

    ``overrides`` maps Zenoh config paths (``"connect/endpoints"``) to JSON values.
    Multicast scouting is switched off unless the file or the overrides set
    ``scouting/multicast/enabled`` themselves. Errors raise
    :class:`~runtime.errors.MissionError` with ``field`` (where the file was named)
    as the path.
    """
    p = Path(path)
    if not p.is_file():
        raise MissionError(field, f"Zenoh config file {str(p)!r} does not exist")
    try:
        c = zenoh.Config.from_file(str(p))
    except zenoh.ZError as exc:
        raise MissionError(field, f"Zenoh config file {str(p)!r} is invalid: {exc}") from None
    for key, value in (overrides or {}).items():
        _set(c, key, value, field=f"{field}.{key}" if field else key)
    if _get(c, "scouting/multicast/enabled") is None:
        _no_scouting(c)
    return c


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that was free a moment ago (for tests; racy by nature)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that was free a moment ago (for tests; racy by nature)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]
