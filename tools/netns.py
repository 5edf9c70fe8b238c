"""A ``fleet run`` with every robot in its own Linux network namespace, and loss on the real path.

The launcher's hub and each robot get their own network stack and address, joined
by a Linux bridge, so the Zenoh traffic crosses real (virtual) Ethernet links where
the kernel can drop it. Loss comes from nftables (``numgen random``); this kernel
has no netem, so delay stays the application's fault injector's job.

Layout for a tag ``T`` (``fl<4 hex>`` by default, so harnesses never collide) and a
subnet ``S`` (``10.213.0.0/24`` by default):

- namespace ``T-hub``: bridge ``br0`` with the hub address ``S+1`` (10.213.0.1/24);
  the launcher runs here as ``fleet run M --only '' --listen udp/10.213.0.1:7447``,
  so every robot is remote;
- namespace ``T-r<i>`` per robot: ``eth0`` with ``S+10+i`` (10.213.0.<10+i>/24), the
  robot end of a veth pair whose other end, also named ``T-r<i>``, is a port of
  ``br0`` in the hub namespace; agent i runs here and connects to the hub address;
- optionally, named hosts (``hosts=("launcher", "intruder")``): namespace ``T-<name>``
  with ``eth0`` at ``S+2+k`` for the k-th name (10.213.0.2, .3, ... up to .9), wired to
  the bridge like a robot through the port ``T-h<k>``; a launcher, an outside process
  or anything else that should sit on its own address, separate from the hub's
  (then the hub namespace can hold a ``fleet router`` instead of the launcher);
- loss is dropped where packets arrive, by nftables tables ``inet fleetloss``
  (``numgen random mod 1000 < p*1000``): the ``input`` chain of robot i's table
  drops the UDP packets from the hub's port (counters ``seen_in``, ``dropped_in``),
  and chain ``r<i>`` of the hub's table, reached from its ``input`` chain by the
  packets from robot i to the hub port, drops those (``seen_out_r<i>``,
  ``dropped_out_r<i>``). Dropping on the sender's output hook instead would make
  its ``sendto`` fail with EPERM, which no real network does and which makes
  Zenoh close the link.

Every link and bridge lives inside one of these namespaces, none in the caller's,
so deleting the namespaces removes everything; :func:`cleanup` does that for a tag,
after killing (by PID) any process still inside them. Nothing here installs or
probes anything at import time; :func:`available` says whether this machine can
run the harness and, if not, why.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import math
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from runtime.errors import FleetError, MissionError

DEFAULT_SUBNET = "10.213.0.0/24"
DEFAULT_PORT = 7447
HUB_HOST = 1  # host number of the hub in the subnet
HOST0 = 2  # the k-th named host is host HOST0 + k
ROBOT_HOST0 = 10  # robot i is host ROBOT_HOST0 + i
MAX_HOSTS = ROBOT_HOST0 - HOST0
BRIDGE = "br0"
ROBOT_IF = "eth0"
TABLE = "fleetloss"
LOSS_STEPS = 1000  # numgen modulus: loss is set in steps of 0.1 %
CMD_TIMEOUT_S = 15.0
SETTLE_PACKETS = 3  # packets a robot sends after its first tick before loss starts (see NetnsFleet.run)
_TAG = re.compile(r"[a-z][a-z0-9]{1,7}")  # keeps "<tag>-r<i>" within Linux's 15-character link names
_HOST = re.compile(r"[a-z][a-z0-9]{1,11}")  # a namespace name has no length limit; its port is T-h<k>
_RESERVED = re.compile(r"hub|r[0-9]+|h[0-9]+")


def new_tag() -> str:
    """A fresh tag ``fl<4 hex>`` for one harness."""
    return "fl" + secrets.token_hex(2)


# -- running ip and nft -------------------------------------------------------------------

def _run(argv: Sequence[str], what: str, *, stdin: str | None = None, hint: str = "") -> str:
    try:
        proc = subprocess.run(list(argv), input=stdin, capture_output=True, text=True,
                              timeout=CMD_TIMEOUT_S, check=False)
    except FileNotFoundError:
        raise FleetError(f"{what}: {argv[0]} not found{hint}") from None
    except subprocess.TimeoutExpired:
        raise FleetError(f"{what}: {' '.join(argv)} did not finish within {CMD_TIMEOUT_S:g} s") from None
    if proc.returncode != 0:
        err = (proc.stderr or proc.stdout).strip()
        raise FleetError(f"{what}: `{' '.join(argv)}` failed ({err or f'exit {proc.returncode}'}){hint}")
    return proc.stdout


def namespaces(tag: str) -> list[str]:
    """The network namespaces that exist now and belong to ``tag`` (``tag-hub``, ``tag-r<i>``,
    ``tag-<host>``)."""
    out = _run(["ip", "netns", "list"], "listing network namespaces")
    own = re.compile(rf"{re.escape(tag)}-(hub|r[0-9]+|{_HOST.pattern})")
    names = [line.split()[0] for line in out.splitlines() if line.strip()]
    return [n for n in names if own.fullmatch(n)]


def _pids_in(ns: str) -> list[int]:
    try:
        out = _run(["ip", "netns", "pids", ns], f"listing processes in {ns}")
    except FleetError:
        return []
    return [int(p) for p in out.split() if p.isdigit()]


def _kill_pid(pid: int, sig: int = signal.SIGKILL) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def cleanup(tag: str, *, timeout: float = 5.0) -> list[str]:
    """Remove every namespace of ``tag`` and so every bridge and veth in them; idempotent.

    Processes still inside those namespaces are killed by PID first: a namespace
    with a process in it outlives ``ip netns del`` (and keeps its links). Returns
    the names removed.
    """
    _check_tag(tag)
    names = namespaces(tag)
    deadline = time.monotonic() + timeout
    for ns in names:
        while (pids := _pids_in(ns)) and time.monotonic() < deadline:
            for pid in pids:
                _kill_pid(pid)
            time.sleep(0.02)  # the kernel reaps asynchronously; bounded by the deadline
    for ns in names:
        _run(["ip", "netns", "del", ns], f"removing namespace {ns}")
    return names


# -- the address plan -----------------------------------------------------------------

def _check_tag(tag: str) -> str:
    if not isinstance(tag, str) or not _TAG.fullmatch(tag):
        raise MissionError("tag", f"expected 2-8 lowercase letters or digits starting with a letter, got {tag!r}")
    return tag


def _check_hosts(hosts: Sequence[str]) -> tuple[str, ...]:
    if isinstance(hosts, str):
        raise MissionError("hosts", f"expected a list of host names, got the string {hosts!r}")
    names = tuple(hosts)
    if len(names) > MAX_HOSTS:
        raise MissionError("hosts", f"at most {MAX_HOSTS} named hosts fit at hosts {HOST0}..{ROBOT_HOST0 - 1}, "
                                    f"got {len(names)}")
    for k, name in enumerate(names):
        if not isinstance(name, str) or not _HOST.fullmatch(name) or _RESERVED.fullmatch(name):
            raise MissionError(f"hosts[{k}]", "expected 2-12 lowercase letters or digits starting with a letter, "
                                              f"not hub, r<i> or h<i>; got {name!r}")
    if len(set(names)) != len(names):
        raise MissionError("hosts", f"host names must be distinct, got {list(names)}")
    return names


@dataclass(frozen=True)
class AddressPlan:
    """Names and addresses of one harness: hub host 1, named host k host 2+k, robot i host 10+i
    of ``subnet``."""

    tag: str
    subnet: ipaddress.IPv4Network
    n_robots: int
    port: int = DEFAULT_PORT
    hosts: tuple[str, ...] = ()

    @staticmethod
    def make(n_robots: int, tag: str, subnet: str = DEFAULT_SUBNET, port: int = DEFAULT_PORT,
             hosts: Sequence[str] = ()) -> AddressPlan:
        _check_tag(tag)
        names = _check_hosts(hosts)
        if isinstance(n_robots, bool) or not isinstance(n_robots, int) or n_robots < 1:
            raise MissionError("n_robots", f"expected an integer >= 1, got {n_robots!r}")
        try:
            net = ipaddress.IPv4Network(subnet, strict=True)
        except ValueError as exc:
            raise MissionError("subnet", f"expected an IPv4 network like '10.213.0.0/24', got {subnet!r} ({exc})") from None
        if not net.is_private:
            raise MissionError("subnet", f"expected a private network (10/8, 172.16/12, 192.168/16), got {subnet}")
        last_host = ROBOT_HOST0 + n_robots - 1
        if last_host >= net.num_addresses - 1:
            raise MissionError("subnet", f"{subnet} has no room for {n_robots} robots at hosts "
                                         f"{ROBOT_HOST0}..{last_host}")
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port < 32768:
            raise MissionError("port", f"expected a port in 1..32767 (below Linux's ephemeral range), got {port!r}")
        return AddressPlan(tag, net, n_robots, port, names)

    @property
    def hub_ns(self) -> str:
        return f"{self.tag}-hub"

    def robot_ns(self, i: int) -> str:
        self._check_robot(i)
        return f"{self.tag}-r{i}"

    def hub_port(self, i: int) -> str:
        """The hub end of robot i's veth pair (a port of the bridge)."""
        self._check_robot(i)
        return f"{self.tag}-r{i}"

    @property
    def hub_addr(self) -> ipaddress.IPv4Address:
        return self.subnet.network_address + HUB_HOST

    def robot_addr(self, i: int) -> ipaddress.IPv4Address:
        self._check_robot(i)
        return self.subnet.network_address + ROBOT_HOST0 + i

    def host_ns(self, name: str) -> str:
        self._host_index(name)
        return f"{self.tag}-{name}"

    def host_port(self, name: str) -> str:
        """The hub end of host ``name``'s veth pair (a port of the bridge)."""
        return f"{self.tag}-h{self._host_index(name)}"

    def host_addr(self, name: str) -> ipaddress.IPv4Address:
        return self.subnet.network_address + HOST0 + self._host_index(name)

    @property
    def endpoint(self) -> str:
        """The hub's Zenoh endpoint, ``udp/10.213.0.1:7447``."""
        return f"udp/{self.hub_addr}:{self.port}"

    @property
    def all_ns(self) -> list[str]:
        return [self.hub_ns, *(self.host_ns(h) for h in self.hosts), *(self.robot_ns(i) for i in range(self.n_robots))]

    def _host_index(self, name: str) -> int:
        if name not in self.hosts:
            raise MissionError("host", f"host {name!r} does not exist (the harness has "
                                       f"{', '.join(self.hosts) or 'no named hosts'})")
        return self.hosts.index(name)

    def _check_robot(self, i: int) -> None:
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < self.n_robots:
            raise MissionError("robot", f"robot {i!r} does not exist (the harness has {self.n_robots} robots)")


# -- loss counters ----------------------------------------------------------------------

@dataclass(frozen=True)
class LossCounters:
    """Packets between one robot and the hub port, seen and dropped by nftables [packets]."""

    seen_in: int = 0
    dropped_in: int = 0
    seen_out: int = 0
    dropped_out: int = 0

    @property
    def dropped(self) -> int:
        return self.dropped_in + self.dropped_out

    def fraction_in(self) -> float | None:
        """Measured fraction of the hub's packets dropped on the way in (None if none seen)."""
        return self.dropped_in / self.seen_in if self.seen_in else None

    def fraction_out(self) -> float | None:
        return self.dropped_out / self.seen_out if self.seen_out else None

    def __sub__(self, other: LossCounters) -> LossCounters:
        return LossCounters(self.seen_in - other.seen_in, self.dropped_in - other.dropped_in,
                            self.seen_out - other.seen_out, self.dropped_out - other.dropped_out)


def _loss_steps(p: float, what: str) -> int:
    if isinstance(p, bool) or not isinstance(p, int | float) or not 0.0 <= p <= 1.0:
        raise MissionError(what, f"expected a loss probability in [0, 1], got {p!r}")
    return round(p * LOSS_STEPS)


# -- the harness ------------------------------------------------------------------------

@dataclass
class NetnsRun:
    """What :meth:`NetnsFleet.run` produced.

    ``counters`` are per robot over the whole run; ``at_loss`` what they were when
    the loss was set, so :meth:`during_loss` counts only the packets that met it.
    """

    run_dir: Path
    exit_code: int
    summary: dict[str, Any]
    counters: dict[int, LossCounters]
    launcher_output: str
    pids: list[int] = field(default_factory=list)
    at_loss: dict[int, LossCounters] = field(default_factory=dict)

    def during_loss(self, robot: int) -> LossCounters:
        """Packets seen and dropped from the moment the loss was set to the end of the run."""
        return self.counters[robot] - self.at_loss.get(robot, LossCounters())


class NetnsFleet:
    """Namespaces, bridge, veths and loss tables for ``n_robots`` robots; a context manager.

    ``__enter__`` first removes leftovers of the same tag, then builds the layout
    described in the module docstring; ``__exit__`` kills every process started
    with :meth:`spawn` (by PID) and removes every namespace, also after an error
    and also when ``__enter__`` failed half-way.

    Parameters
    ----------
    n_robots: robots 0 .. n_robots-1, one namespace each.
    tag: prefix of every name (default: a fresh ``fl<4 hex>``).
    subnet: private IPv4 network for the hub (host 1) and robots (hosts 10+i).
    port: the hub's UDP port; the loss rules match it.
    hosts: names of extra hosts, each in its own namespace ``<tag>-<name>`` at host
        2, 3, ... of ``subnet`` (e.g. ``("launcher",)``: the launcher off the hub).
    """

    def __init__(self, n_robots: int, *, tag: str | None = None, subnet: str = DEFAULT_SUBNET,
                 port: int = DEFAULT_PORT, hosts: Sequence[str] = ()) -> None:
        self.plan = AddressPlan.make(n_robots, tag if tag is not None else new_tag(), subnet, port, hosts)
        self._fresh_tag = tag is None
        self.procs: list[subprocess.Popen[bytes]] = []
        self._loss: dict[int, tuple[float, float]] = {}

    @property
    def tag(self) -> str:
        return self.plan.tag

    @property
    def hub_ns(self) -> str:
        return self.plan.hub_ns

    def robot_ns(self, i: int) -> str:
        return self.plan.robot_ns(i)

    def host_ns(self, name: str) -> str:
        return self.plan.host_ns(name)

    # -- lifecycle ------------------------------------------------------------------------
    def __enter__(self) -> NetnsFleet:
        if self._fresh_tag:
            # A generated tag must not be another live harness's: cleanup would tear that one down.
            for _ in range(100):
                if not namespaces(self.tag):
                    break
                self.plan = dataclasses.replace(self.plan, tag=new_tag())
        try:
            cleanup(self.tag)
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Kill every process started here, then remove every namespace of the tag."""
        self.kill_all()
        cleanup(self.tag)

    def _build(self) -> None:
        p = self.plan
        hub = p.hub_ns
        prefix = p.subnet.prefixlen
        _run(["ip", "netns", "add", hub], f"creating namespace {hub}")
        _run(["ip", "-n", hub, "link", "set", "lo", "up"], f"bringing lo up in {hub}")
        _run(["ip", "-n", hub, "link", "add", BRIDGE, "type", "bridge"], f"creating bridge {BRIDGE} in {hub}",
             hint=" (is the kernel's bridge module available? try `modprobe bridge`)")
        _run(["ip", "-n", hub, "addr", "add", f"{p.hub_addr}/{prefix}", "dev", BRIDGE],
             f"addressing {BRIDGE} in {hub}")
        _run(["ip", "-n", hub, "link", "set", BRIDGE, "up"], f"bringing {BRIDGE} up in {hub}")
        for name in p.hosts:
            self._add_station(p.host_ns(name), p.host_port(name), p.host_addr(name), f"host {name}")
        for i in range(p.n_robots):
            ns = p.robot_ns(i)
            self._add_station(ns, p.hub_port(i), p.robot_addr(i), f"robot {i}")
            self._nft(ns, self._robot_table())
        self._nft(hub, self._hub_table())
        for i in range(p.n_robots):
            self.set_loss(i, 0.0, 0.0)

    def _add_station(self, ns: str, port: str, addr: ipaddress.IPv4Address, what: str) -> None:
        """Namespace ``ns`` with ``eth0`` at ``addr``, cabled to the bridge through ``port``."""
        hub, prefix = self.plan.hub_ns, self.plan.subnet.prefixlen
        _run(["ip", "netns", "add", ns], f"creating namespace {ns}")
        _run(["ip", "-n", ns, "link", "set", "lo", "up"], f"bringing lo up in {ns}")
        # Created directly inside the two namespaces: nothing ever appears in the caller's.
        _run(["ip", "link", "add", port, "netns", hub, "type", "veth", "peer", "name", ROBOT_IF,
              "netns", ns], f"creating the veth pair of {what}",
             hint=" (is the kernel's veth module available?)")
        _run(["ip", "-n", hub, "link", "set", port, "master", BRIDGE, "up"],
             f"attaching {port} to {BRIDGE} in {hub}")
        _run(["ip", "-n", ns, "addr", "add", f"{addr}/{prefix}", "dev", ROBOT_IF],
             f"addressing {ROBOT_IF} in {ns}")
        _run(["ip", "-n", ns, "link", "set", ROBOT_IF, "up"], f"bringing {ROBOT_IF} up in {ns}")

    # -- commands in namespaces -----------------------------------------------------------
    @staticmethod
    def exec_argv(ns: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside namespace ``ns`` (``ip netns exec`` execs it: same PID)."""
        return ["ip", "netns", "exec", ns, *argv]

    def spawn(self, ns: str, argv: Sequence[str], log: Path | None = None,
              env: Mapping[str, str] | None = None, cwd: str | Path | None = None) -> subprocess.Popen[bytes]:
        """Start ``argv`` in ``ns`` in its own session (working directory ``cwd``), output to ``log``;
        killed by :meth:`close`."""
        if ns not in self.plan.all_ns:
            raise MissionError("ns", f"{ns!r} is not a namespace of this harness ({', '.join(self.plan.all_ns)})")
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        if log is None:
            proc = subprocess.Popen(self.exec_argv(ns, argv), stdin=subprocess.DEVNULL,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                    start_new_session=True, env=full_env, cwd=cwd)
        else:
            with open(log, "wb") as f:
                proc = subprocess.Popen(self.exec_argv(ns, argv), stdin=subprocess.DEVNULL, stdout=f,
                                        stderr=subprocess.STDOUT, start_new_session=True, env=full_env,
                                        cwd=cwd)
        self.procs.append(proc)
        return proc

    def kill_all(self, *, grace: float = 0.0, procs: Sequence[subprocess.Popen[bytes]] | None = None) -> None:
        """Stop every process started here (or only ``procs``): SIGTERM and ``grace`` seconds,
        then SIGKILL, by PID."""
        alive = [p for p in (self.procs if procs is None else procs) if p.poll() is None]
        if grace > 0:
            for p in alive:
                _kill_pid(p.pid, signal.SIGTERM)
            deadline = time.monotonic() + grace
            for p in alive:
                try:
                    p.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        for p in alive:
            if p.poll() is None:
                _kill_pid(p.pid)
        for p in alive:
            try:
                p.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                pass

    # -- loss and links -------------------------------------------------------------------
    def _nft(self, ns: str, script: str) -> str:
        return _run(self.exec_argv(ns, ["nft", "-f", "-"]), f"loading nftables rules in {ns}", stdin=script,
                    hint=" (does the kernel have nf_tables with numgen?)")

    def _robot_table(self) -> str:
        return (f"table inet {TABLE} {{\n  counter seen_in {{}}\n  counter dropped_in {{}}\n"
                "  chain input { type filter hook input priority 0; policy accept; }\n}\n")

    def _hub_table(self) -> str:
        p = self.plan
        lines = [f"table inet {TABLE} {{"]
        for i in range(p.n_robots):
            lines += [f"  counter seen_out_r{i} {{}}", f"  counter dropped_out_r{i} {{}}", f"  chain r{i} {{}}"]
        lines.append("  chain input {")
        lines.append("    type filter hook input priority 0; policy accept;")
        lines += [f"    ip saddr {p.robot_addr(i)} udp dport {p.port} jump r{i}" for i in range(p.n_robots)]
        lines += ["  }", "}"]
        return "\n".join(lines) + "\n"

    def loss_rules(self, robot: int, p_in: float, p_out: float = 0.0) -> tuple[str, str]:
        """The nft scripts :meth:`set_loss` loads: ``(robot namespace, hub namespace)``.

        Both directions are dropped where the packets arrive (input hooks): a packet
        dropped on the sender's own output hook makes its ``sendto`` fail with EPERM,
        which no real network does and which makes Zenoh close the link. Each script
        is one atomic nft transaction.
        """
        n_in, n_out = _loss_steps(p_in, "p_in"), _loss_steps(p_out, "p_out")
        hub, port, addr = self.plan.hub_addr, self.plan.port, self.plan.robot_addr(robot)
        match_in = f"ip saddr {hub} udp sport {port}"
        rob = [f"flush chain inet {TABLE} input",
               f'add rule inet {TABLE} input {match_in} counter name "seen_in"']
        if n_in:
            rob.append(f"add rule inet {TABLE} input {match_in} numgen random mod {LOSS_STEPS} < {n_in} "
                       'counter name "dropped_in" drop')
        chain = f"r{robot}"  # reached only by packets from this robot to the hub port
        hub_lines = [f"flush chain inet {TABLE} {chain}",
                     f'add rule inet {TABLE} {chain} ip saddr {addr} counter name "seen_out_{chain}"']
        if n_out:
            hub_lines.append(f"add rule inet {TABLE} {chain} ip saddr {addr} numgen random mod {LOSS_STEPS} "
                             f'< {n_out} counter name "dropped_out_{chain}" drop')
        return "\n".join(rob) + "\n", "\n".join(hub_lines) + "\n"

    def set_loss(self, robot: int, p_in: float, p_out: float = 0.0) -> None:
        """Drop fractions ``p_in`` of the hub's UDP packets to ``robot`` and ``p_out`` of its packets
        to the hub (each in steps of 0.1 %). Counters keep counting across calls."""
        in_script, out_script = self.loss_rules(robot, p_in, p_out)
        self._nft(self.plan.robot_ns(robot), in_script)
        self._nft(self.hub_ns, out_script)
        self._loss[robot] = (float(p_in), float(p_out))

    def loss(self, robot: int) -> tuple[float, float]:
        """The ``(p_in, p_out)`` in force for ``robot``."""
        self.plan._check_robot(robot)
        return self._loss.get(robot, (0.0, 0.0))

    def _read_counters(self, ns: str) -> dict[str, int]:
        out = _run(self.exec_argv(ns, ["nft", "-j", "list", "counters", "table", "inet", TABLE]),
                   f"reading nftables counters in {ns}")
        got: dict[str, int] = {}
        for item in json.loads(out).get("nftables", []):
            c = item.get("counter")
            if isinstance(c, dict) and isinstance(c.get("name"), str):
                got[c["name"]] = int(c.get("packets", 0))
        return got

    def counters(self, robot: int) -> LossCounters:
        """nftables' counts of packets between ``robot`` and the hub port, since the harness began."""
        rob = self._read_counters(self.plan.robot_ns(robot))
        hub = self._read_counters(self.hub_ns)
        return LossCounters(seen_in=rob.get("seen_in", 0), dropped_in=rob.get("dropped_in", 0),
                            seen_out=hub.get(f"seen_out_r{robot}", 0),
                            dropped_out=hub.get(f"dropped_out_r{robot}", 0))

    def dropped_packets(self, robot: int) -> int:
        """Packets dropped by the loss rules of ``robot``, both directions."""
        return self.counters(robot).dropped

    def link(self, robot: int, up: bool) -> None:
        """Plug (``up``) or unplug robot's cable: its veth end at the bridge goes up or down."""
        self._set_port(self.plan.hub_port(robot), up, f"robot {robot}")

    def link_up(self, robot: int) -> bool:
        return self._port_up(self.plan.hub_port(robot), f"robot {robot}")

    def host_link(self, name: str, up: bool) -> None:
        """Plug or unplug named host ``name``'s cable, like :meth:`link` for a robot."""
        self._set_port(self.plan.host_port(name), up, f"host {name}")

    def host_link_up(self, name: str) -> bool:
        return self._port_up(self.plan.host_port(name), f"host {name}")

    def _set_port(self, port: str, up: bool, what: str) -> None:
        _run(["ip", "-n", self.hub_ns, "link", "set", port, "up" if up else "down"],
             f"setting {what}'s link {'up' if up else 'down'}")

    def _port_up(self, port: str, what: str) -> bool:
        out = _run(["ip", "-n", self.hub_ns, "-j", "link", "show", port], f"reading {what}'s link")
        return "UP" in json.loads(out)[0].get("flags", [])

    # -- a whole run --------------------------------------------------------------------------
    def run(self, mission: str | Path, out: str | Path, *, speed: float = 1.0,
            loss: Mapping[int, tuple[float, float]] | None = None, alive_timeout: float = 60.0,
            timeout: float | None = None, lease_ms: int = 2000) -> NetnsRun:
        """Run ``mission`` with the launcher in the hub namespace and agent i in robot i's.

        ``loss`` maps robots to ``(p_in, p_out)``, set once every robot has recorded
        its first tick and sent at least :data:`SETTLE_PACKETS` more packets to the
        hub. Zenoh's set-up messages travel over the same unreliable UDP link with no
        retransmission, and a publisher is declared at its first publication: a robot
        whose publisher set-up reply is lost believes nobody subscribes and never
        sends an estimate. Loss starting after that falls on the mission's traffic
        only, from the first few ticks on.
        ``timeout`` bounds the whole run [s] (default: the mission's wall time plus
        ``alive_timeout`` plus 30 s); past it every process of the run is killed and
        :class:`FleetError` raised. ``lease_ms`` is each agent's Zenoh lease [ms] (as
        ``fleet run`` gives its local agents). Output goes to ``out`` (the run
        directory, with ``logs/launcher.log`` and ``logs/robot-<i>.log``); the result
        holds the summary the launcher wrote and the nft counters.
        """
        from runtime import missionfile

        mission = Path(mission).resolve()
        out = Path(out).resolve()
        if isinstance(speed, bool) or not isinstance(speed, int | float) or not (math.isfinite(speed) and speed > 0):
            raise MissionError("speed", f"expected a number > 0 (mission seconds per wall second), got {speed!r}")
        _app, m = missionfile.load(mission)
        if m.n_robots != self.plan.n_robots:
            raise MissionError("robots.count", f"the mission has {m.n_robots} robots, the harness "
                                               f"{self.plan.n_robots}")
        for robot, (p_in, p_out) in (loss or {}).items():
            self.plan._check_robot(robot)
            _loss_steps(p_in, "p_in")
            _loss_steps(p_out, "p_out")
        logs = out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        launcher_log = logs / "launcher.log"
        wall = m.duration / speed
        deadline = time.monotonic() + (timeout if timeout is not None else wall + alive_timeout + 30.0)
        start = len(self.procs)
        launcher = self.spawn(self.hub_ns, [
            sys.executable, "-m", "runtime", "run", str(mission), "--only", "", "--listen", self.plan.endpoint,
            "--out", str(out), "--speed", repr(float(speed)), "--no-progress",
            "--alive-timeout", repr(float(alive_timeout))], launcher_log)
        try:
            hub_addr, port = self.plan.hub_addr, self.plan.port
            self._wait(lambda: udp_bound(launcher.pid, hub_addr, port), launcher, deadline, launcher_log,
                       f"the hub to listen on {self.plan.endpoint}")
            for i in range(m.n_robots):
                self.spawn(self.plan.robot_ns(i), [
                    sys.executable, "-m", "runtime", "agent", "--mission", str(out / "mission.yaml"),
                    "--id", str(i), "--connect", self.plan.endpoint, "--out", str(out),
                    "--lease-ms", str(lease_ms)], logs / f"robot-{i}.log")
            self._wait(lambda: " robots alive (" in _read(launcher_log), launcher, deadline, launcher_log,
                       "every robot to be alive")
            at_loss: dict[int, LossCounters] = {}
            if loss:
                self._wait_publishing(out, launcher, deadline, launcher_log)
                at_loss = {i: self.counters(i) for i in range(self.plan.n_robots)}
            for robot, (p_in, p_out) in (loss or {}).items():
                self.set_loss(robot, p_in, p_out)
            try:
                code = launcher.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                raise FleetError(f"netns run: the launcher did not finish within the time limit; "
                                 f"log {launcher_log}:\n{_tail(launcher_log)}") from None
            agents = self.procs[start + 1:]
            agent_deadline = time.monotonic() + 10.0
            for a in agents:
                try:
                    a.wait(timeout=max(0.0, agent_deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        except BaseException:
            self.kill_all(grace=2.0, procs=self.procs[start:])
            raise
        pids = [p.pid for p in self.procs[start:]]
        self.kill_all(procs=self.procs[start:])
        summary_file = out / "summary.json"
        summary = json.loads(summary_file.read_text()) if summary_file.is_file() else {}
        counters = {i: self.counters(i) for i in range(self.plan.n_robots)}
        return NetnsRun(out, code, summary, counters, _read(launcher_log), pids, at_loss)

    def _wait_publishing(self, out: Path, launcher: subprocess.Popen[bytes], deadline: float,
                         log: Path) -> None:
        """Until every robot recorded a tick (so it published once) and sent more packets since."""
        n = self.plan.n_robots
        recs = [out / "robots" / f"robot-{i}.mcap" for i in range(n)]
        size0 = [_size(r) for r in recs]
        after: dict[int, int] = {}  # robot -> packets it had sent when its first tick showed

        def ready() -> bool:
            hub = self._read_counters(self.hub_ns)
            for i in range(n):
                if i not in after and _size(recs[i]) > size0[i]:
                    after[i] = hub.get(f"seen_out_r{i}", 0)
            return len(after) == n and all(hub.get(f"seen_out_r{i}", 0) >= after[i] + SETTLE_PACKETS
                                           for i in range(n))

        self._wait(ready, launcher, deadline, log, "every robot to publish its first estimates")

    @staticmethod
    def _wait(cond: Any, proc: subprocess.Popen[bytes], deadline: float, log: Path, what: str) -> None:
        def logs() -> str:
            robots = sorted(log.parent.glob("robot-*.log"))
            return "\n".join([f"{log}:\n{_tail(log)}", *(f"{r}:\n{_tail(r, 3)}" for r in robots)])

        while not cond():
            if proc.poll() is not None:
                raise FleetError(f"netns run: the launcher exited ({proc.returncode}) before {what}; {logs()}")
            if time.monotonic() > deadline:
                raise FleetError(f"netns run: timed out waiting for {what}; {logs()}")
            try:
                proc.wait(timeout=0.05)  # the poll interval, and returns at once if the launcher dies
            except subprocess.TimeoutExpired:
                pass


def udp_bound(pid: int, addr: ipaddress.IPv4Address, port: int) -> bool:
    """True once a UDP socket is bound to ``addr:port`` in the network namespace of process ``pid``.

    ``/proc/<pid>/net/udp`` lists the sockets of that process's namespace, so the
    harness sees the hub's listener without entering the namespace.
    """
    return _socket_listed(pid, "udp", addr, port, None)


def tcp_listening(pid: int, addr: ipaddress.IPv4Address, port: int) -> bool:
    """True once a TCP socket listens on ``addr:port`` in the network namespace of process ``pid``
    (a ``tls/`` or ``tcp/`` Zenoh listener), read like :func:`udp_bound` from ``/proc/<pid>/net/tcp``."""
    return _socket_listed(pid, "tcp", addr, port, "0A")  # 0A: TCP_LISTEN


def _socket_listed(pid: int, proto: str, addr: ipaddress.IPv4Address, port: int, state: str | None) -> bool:
    want = f"{int.from_bytes(addr.packed, 'little'):08X}:{port:04X}"
    try:
        with open(f"/proc/{pid}/net/{proto}") as f:
            rows = [line.split() for line in list(f)[1:]]
    except OSError:
        return False
    return any(len(r) > 3 and r[1] == want and (state is None or r[3] == state) for r in rows)


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return -1


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def _tail(path: Path, lines: int = 15) -> str:
    return "\n".join("    " + ln for ln in _read(path).splitlines()[-lines:])


# -- can this machine run it? -------------------------------------------------------------

def available() -> str | None:
    """None when the harness can run here, else the reason it cannot.

    Checks root, ``ip`` and ``nft``, then builds a one-robot layout under a
    throw-away tag (namespaces, bridge, veth, an nftables table with a numgen
    rule) and removes it.
    """
    if not sys.platform.startswith("linux"):
        return f"network namespaces need Linux (this is {sys.platform})"
    if os.geteuid() != 0:
        return f"network namespaces and nftables need root (running as uid {os.geteuid()})"
    if shutil.which("ip") is None:
        return "`ip` is missing: apt-get install iproute2"
    if shutil.which("nft") is None:
        return "`nft` is missing: apt-get install nftables"
    probe = "fp" + secrets.token_hex(2)
    try:
        with NetnsFleet(1, tag=probe, subnet="10.254.254.0/24") as h:
            h.set_loss(0, 0.5, 0.5)
            h.counters(0)
    except FleetError as exc:
        try:
            cleanup(probe)
        except FleetError:
            pass
        return f"cannot build the namespace harness here: {exc}"
    return None
