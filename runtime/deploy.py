"""Agents on other hosts: the mission served over Zenoh, and clock offsets.

The launcher answers two queries for its fleet, so a remote host needs nothing
but the package and an endpoint:

- ``fleet/<fleet>/ctl/mission``: the resolved mission as YAML text with its SHA-256;
  an agent started with ``--fleet F`` instead of ``--mission FILE`` fetches it, checks
  the hash (and the one given with ``--mission-sha256``, if any) and runs it;
- ``fleet/<fleet>/ctl/clock``: the launcher's wall clock and the run id; an agent
  measures its own clock's offset with several request-reply rounds and keeps the
  round with the smallest round trip (the offset error is at most half that round trip).

Every query carries a fresh random nonce (``{v, nonce}`` in msgpack as its payload);
the reply is a control message (runtime/envelope.py) of kind ``mission`` or ``clock``
that echoes the nonce and names the run, signed with the fleet key when there is one,
so a recorded reply cannot answer a later query (docs/protocol.md, section 6). The
servers answer on the transport's thread with no blocking work.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgpack

from runtime import auth, envelope, keys
from runtime.envelope import Reject
from runtime.errors import FleetError
from runtime.transport.base import Transport

NONCE_MIN, NONCE_MAX = 16, 64  # bytes a query's nonce may have


def mission_key(fleet: str) -> str:
    return keys.ctl_key(fleet, "mission")


def clock_key(fleet: str) -> str:
    return keys.ctl_key(fleet, "clock")


def hello_key(fleet: str, robot: int | str) -> str:
    """Where robot ``robot`` proves to itself that the router lets it speak as that robot: the
    router's access control lets only robot ``robot``'s identity query it (runtime/security.py)."""
    return keys.ctl_key(fleet, f"hello/{robot}")


def query_payload(nonce: bytes) -> bytes:
    """What a querier sends with a ``ctl/mission`` or ``ctl/clock`` query."""
    return msgpack.packb({"v": envelope.PROTOCOL_VERSION, "nonce": nonce}, use_bin_type=True)


def query_nonce(payload: bytes | None) -> bytes | None:
    """The nonce of a query's payload, or None if it carries no valid one."""
    if payload is None:
        return None
    try:
        m = msgpack.unpackb(payload, raw=False)
    except Exception:
        return None
    if not isinstance(m, dict) or m.get("v") != envelope.PROTOCOL_VERSION:
        return None
    nonce = m.get("nonce")
    return nonce if isinstance(nonce, bytes) and NONCE_MIN <= len(nonce) <= NONCE_MAX else None


def check_reply(payload: bytes, kind: str, fleet: str, nonce: bytes, key: bytes | None = None) -> dict[str, Any]:
    """A reply's fields if it verifies, is of ``kind`` for ``fleet`` and echoes our ``nonce``
    (else ``replay``). Raises :class:`runtime.envelope.Reject`."""
    m = envelope.decode_control(payload, kind, fleet, key)
    if m.get("nonce") != nonce:
        raise Reject("replay", "the reply does not echo our query's nonce")
    return m


class MissionServer:
    """The launcher's query servers: the mission text, its clock and each robot's hello (closed
    with :meth:`close`)."""

    def __init__(self, transport: Transport, fleet: str, mission_yaml: str, key: bytes | None = None,
                 run: int = 0, robots: int = 0) -> None:
        self.sha256 = hashlib.sha256(mission_yaml.encode()).hexdigest()
        self._yaml = mission_yaml
        self._key = key
        self.run = run
        self.served = 0
        self.refused = 0  # queries without a valid nonce: not answered
        self._fleet = fleet
        self._servers = [transport.serve(mission_key(fleet), self._on_mission)]
        try:
            self._servers.append(transport.serve(clock_key(fleet), self._on_clock))
            # Each robot's hello (robots 0 .. robots-1): the router's access control lets only
            # robot i ask hello/i.
            for i in range(robots):
                self._servers.append(transport.serve(hello_key(fleet, i), self._on_hello))
        except BaseException:
            self.close()
            raise

    def mission_reply(self, nonce: bytes) -> bytes:
        return envelope.encode_control("mission", self._fleet, self.run,
                                       {"nonce": nonce, "sha256": self.sha256, "yaml": self._yaml}, self._key)

    def clock_reply(self, nonce: bytes) -> bytes:
        return envelope.encode_control("clock", self._fleet, self.run, {"nonce": nonce, "t_ns": time.time_ns()},
                                       self._key)

    def _answer(self, payload: bytes | None, reply: Callable[[bytes], bytes]) -> bytes | None:
        """``reply(nonce)`` to a query that carries a nonce; a query without one is refused."""
        nonce = query_nonce(payload)
        if nonce is None:
            self.refused += 1
            return None
        return reply(nonce)

    def _on_mission(self, payload: bytes | None) -> bytes | None:
        out = self._answer(payload, self.mission_reply)
        self.served += out is not None
        return out

    def _on_clock(self, payload: bytes | None) -> bytes | None:
        return self._answer(payload, self.clock_reply)

    def _on_hello(self, payload: bytes | None) -> bytes | None:
        return self._answer(payload, lambda nonce: envelope.encode_control(
            "hello", self._fleet, self.run, {"nonce": nonce}, self._key))

    def close(self) -> None:
        servers, self._servers = self._servers, []
        for s in reversed(servers):
            s.close()


def _get(transport: Transport, key: str, timeout: float, nonce: bytes) -> list[bytes]:
    return transport.query(key, query_payload(nonce), timeout)


def fetch_mission(transport: Transport, fleet: str, *, sha256: str | None = None, key: bytes | None = None,
                  timeout: float = 30.0) -> tuple[str, str]:
    """(YAML text, its SHA-256) of fleet ``fleet``'s mission, retried until ``timeout`` [s]."""
    deadline = time.monotonic() + timeout
    problem = "no launcher answered"
    while time.monotonic() < deadline:
        nonce = auth.new_nonce()
        for payload in _get(transport, mission_key(fleet), min(2.0, max(0.1, deadline - time.monotonic())), nonce):
            try:
                m = check_reply(payload, "mission", fleet, nonce, key)
            except Reject as rej:
                problem = {"auth": "a reply did not verify (wrong or missing fleet key?)",
                           "replay": "a reply did not echo the query's nonce (a replayed reply?)"}.get(
                    rej.reason, f"a reply was rejected ({rej})")
                continue
            text = m.get("yaml")
            digest = hashlib.sha256(text.encode()).hexdigest() if isinstance(text, str) else None
            if not isinstance(text, str) or digest is None or digest != m.get("sha256"):
                problem = "a reply's mission does not match its hash"
                continue
            if sha256 is not None and digest != sha256.lower():
                raise FleetError(f"fleet {fleet}: the launcher's mission has SHA-256 {digest}, "
                                 f"not the expected {sha256}")
            return text, digest
        time.sleep(0.2)
    raise FleetError(f"fleet {fleet}: cannot fetch the mission from {mission_key(fleet)} within "
                     f"{timeout:g} s ({problem})")


def identity_allowed(transport: Transport, fleet: str, robot: int, *, key: bytes | None = None,
                     timeout: float = 2.0, rounds: int = 3) -> bool:
    """True when the launcher answers robot ``robot``'s ``ctl/hello/<robot>`` query (up to
    ``rounds`` tries of ``timeout`` [s]). Only robot ``robot``'s identity may make that query
    under the router's access control, so with the launcher answering ``ctl/clock`` (which
    every identity may query) no answer here means the router denied this identity."""
    for _ in range(rounds):
        nonce = auth.new_nonce()
        for payload in _get(transport, hello_key(fleet, robot), timeout, nonce):
            try:
                check_reply(payload, "hello", fleet, nonce, key)
            except Reject:
                continue
            return True
    return False


@dataclass(frozen=True)
class ClockOffset:
    offset_s: float
    """The launcher's clock minus ours [s]: add it to our time to get the launcher's."""
    rtt_s: float
    """Round trip of the best round [s]; the offset is known to within half of it."""
    rounds: int
    run: int | None = None
    """The run id the launcher named in the best round's reply."""
    rejected: int = 0
    """Replies that did not verify, were not for us, or did not echo the round's nonce."""


def measure_clock_offset(transport: Transport, fleet: str, *, rounds: int = 8, key: bytes | None = None,
                         timeout: float = 2.0) -> ClockOffset | None:
    """NTP-style estimate over ``rounds`` request-reply exchanges; None if no valid reply came."""
    best: tuple[float, float, int] | None = None
    got = rejected = 0
    for _ in range(rounds):
        nonce = auth.new_nonce()
        t1 = time.time_ns()
        replies = _get(transport, clock_key(fleet), timeout, nonce)
        t2 = time.time_ns()
        for payload in replies:
            try:
                m = check_reply(payload, "clock", fleet, nonce, key)
                if isinstance(m.get("t_ns"), bool) or not isinstance(m.get("t_ns"), int):
                    raise Reject("malformed", "t_ns is not an integer")
            except Reject:
                rejected += 1
                continue
            got += 1
            rtt = (t2 - t1) * 1e-9
            offset = (m["t_ns"] - (t1 + t2) / 2) * 1e-9
            if best is None or rtt < best[1]:
                best = (offset, rtt, m["run"])
            break
    return None if best is None else ClockOffset(best[0], best[1], got, best[2], rejected)
