"""Rejoin time after a pulled cable, per link protocol (udp, tcp, tls), in network namespaces.

    sudo python tools/rejoin.py [--protocols udp,tcp,tls] [--repeats 3] [--cut 3] [--lease-ms 1000]

Builds a tools.netns.NetnsFleet with one robot and a host ``launcher``: a router
(``fleet router``) on the hub's address, an observer client on the launcher's host
and, in the robot's namespace, a client session built as ``fleet agent`` builds its
own (runtime.zenohcfg.client_config with the agent's lease, runtime.security for
``tls``: mutual TLS with ``fleet certs`` certificates). The robot declares its
liveliness token ``fleet/F/alive/0`` and publishes a counter on ``fleet/F/status/0``
every 20 ms. Each repeat pulls the robot's cable for ``--cut`` seconds (longer than
the lease, so the router drops the session; each repeat ``--stagger`` seconds longer)
and plugs it back, and prints, from the
observer's wall clock:

- ``gone``: cable pulled -> the router dropped the robot's token (the lease);
- ``token``: cable plugged -> the token is back (the session re-opened);
- ``data``: cable plugged -> the first counter published after the plug arrived.

One JSON line per repeat, then one line per protocol with the ranges. Needs root;
every namespace is removed and every process killed by PID at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tools import netns  # noqa: E402

FLEET = "rejoin"

ROBOT = r"""
import json, sys, time
from runtime import zenohcfg
from runtime.security import SecuritySpec, apply_client_security
from runtime.transport.zenoh import open_session

cfg = json.loads(sys.argv[1])
if cfg.get("file"):  # fleet agent --zenoh-config FILE: the file, its endpoint replaced
    over = {"connect/endpoints": [cfg["endpoint"]]}
    if cfg["lease_ms"]:
        over["transport/link/tx/lease"] = cfg["lease_ms"]
    config = zenohcfg.config_from_file(cfg["file"], over)
else:
    config = zenohcfg.client_config([cfg["endpoint"]], lease_ms=cfg["lease_ms"] or None)
if cfg.get("certs"):
    config = apply_client_security(config, SecuritySpec.from_dir(cfg["certs"], "robot-0"))
session = open_session(config, timeout=15)
token = session.liveliness().declare_token(f"fleet/{cfg['fleet']}/alive/0")
pub = session.declare_publisher(f"fleet/{cfg['fleet']}/status/0")
print("ready", flush=True)
k = 0
while True:
    pub.put(json.dumps({"k": k, "wall": time.time()}))
    k += 1
    time.sleep(0.02)
"""

OBSERVER = r"""
import json, sys, time
from runtime import zenohcfg
from runtime.security import SecuritySpec, apply_client_security
from runtime.transport.zenoh import open_session

cfg = json.loads(sys.argv[1])
config = zenohcfg.client_config([cfg["endpoint"]], timeout_ms=10000)
if cfg.get("certs"):
    config = apply_client_security(config, SecuritySpec.from_dir(cfg["certs"], "launcher"))
session = open_session(config, timeout=15)

def emit(**kw):
    print(json.dumps({"wall": time.time(), **kw}), flush=True)

def on_alive(sample):
    emit(ev="alive", up=str(sample.kind).endswith("PUT"))

def on_status(sample):
    emit(ev="data", sent=json.loads(bytes(sample.payload.to_bytes()))["wall"])

subs = [session.liveliness().declare_subscriber(f"fleet/{cfg['fleet']}/alive/**", on_alive, history=True),
        session.declare_subscriber(f"fleet/{cfg['fleet']}/status/0", on_status)]
emit(ev="ready")
while True:
    time.sleep(1)
"""


def _events(log: Path) -> list[dict[str, Any]]:
    try:
        lines = log.read_text().splitlines()
    except OSError:
        return []
    return [json.loads(line) for line in lines if line.startswith("{")]


def _wait(cond: Any, timeout: float, what: str, procs: list[subprocess.Popen[bytes]], logs: Path) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        for p in procs:
            if p.poll() is not None:
                raise SystemExit(f"rejoin: a process exited ({p.returncode}) while waiting for {what}; "
                                 f"logs in {logs}")
        if time.monotonic() > deadline:
            raise SystemExit(f"rejoin: timed out after {timeout:g} s waiting for {what}; logs in {logs}")
        time.sleep(0.01)


def measure(protocol: str, repeats: int, cut: float, lease_ms: int, work: Path,
            file: str | None = None, stagger: float = 0.0) -> list[dict[str, float]]:
    env = {"PYTHONPATH": str(ROOT)}
    logs = work / protocol
    logs.mkdir(parents=True, exist_ok=True)
    out: list[dict[str, float]] = []
    with netns.NetnsFleet(1, hosts=("launcher",), subnet="10.217.0.0/24") as h:
        addr, port = h.plan.hub_addr, h.plan.port
        endpoint = f"{'udp' if protocol == 'udp' else 'tcp'}/{addr}:{port}"
        certs = None
        router_args = ["--listen", endpoint]
        if protocol == "tls":
            certs = str(work / "certs")
            if not (work / "certs" / "ca.pem").is_file():
                subprocess.run([sys.executable, "-m", "runtime", "certs", "--out", certs, "--robots", "1",
                                "--host", str(addr)], check=True, capture_output=True, env={**os.environ, **env})
            endpoint = f"tls/{addr}:{port}"
            router_args = ["--listen", endpoint, "--tls-ca", f"{certs}/ca.pem", "--tls-cert",
                           f"{certs}/router.pem", "--tls-key", f"{certs}/router.key", "--mtls"]
        router = h.spawn(h.hub_ns, [sys.executable, "-m", "runtime", "router", *router_args],
                         logs / "router.log", env=env)
        ready = netns.udp_bound if protocol == "udp" else netns.tcp_listening
        _wait(lambda: ready(router.pid, addr, port), 30, "the router", [router], logs)
        cfg = json.dumps({"endpoint": endpoint, "fleet": FLEET, "lease_ms": lease_ms, "certs": certs, "file": file})
        obs_log = logs / "observer.log"
        obs = h.spawn(h.host_ns("launcher"), [sys.executable, "-c", OBSERVER, cfg], obs_log, env=env)
        _wait(lambda: any(e["ev"] == "ready" for e in _events(obs_log)), 30, "the observer", [router, obs], logs)
        robot = h.spawn(h.robot_ns(0), [sys.executable, "-c", ROBOT, cfg], logs / "robot.log", env=env)
        procs = [router, obs, robot]

        def alive() -> bool | None:
            ev = [e for e in _events(obs_log) if e["ev"] == "alive"]
            return ev[-1]["up"] if ev else None

        _wait(lambda: alive() is True, 30, "the robot's token", procs, logs)
        for rep in range(repeats):
            time.sleep(1.0)  # a steady second of traffic before the cut
            t_cut = time.time()
            h.link(0, up=False)
            _wait(lambda: alive() is False, cut + 15, "the router to drop the token", procs, logs)
            t_gone = time.time()
            while time.time() < t_cut + cut + rep * stagger:
                time.sleep(0.01)
            t_up = time.time()
            h.link(0, up=True)

            def back(t_up: float = t_up) -> bool:
                evs = _events(obs_log)
                return (any(e["ev"] == "alive" and e["up"] and e["wall"] > t_up for e in evs)
                        and any(e["ev"] == "data" and e["sent"] > t_up for e in evs))

            _wait(back, 60, "the robot to rejoin", procs, logs)
            evs = _events(obs_log)
            gone = next(e["wall"] for e in evs if e["ev"] == "alive" and not e["up"] and e["wall"] > t_cut)
            token = next(e["wall"] for e in evs if e["ev"] == "alive" and e["up"] and e["wall"] > t_up)
            data = next(e["wall"] for e in evs if e["ev"] == "data" and e["sent"] > t_up)
            row = {"protocol": protocol, "gone": round(gone - t_cut, 3), "token": round(token - t_up, 3),
                   "data": round(data - t_up, 3)}
            assert t_gone >= gone
            print(json.dumps(row), flush=True)
            out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--protocols", default="udp,tcp,tls")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cut", type=float, default=3.0, help="seconds the cable stays pulled (default 3)")
    ap.add_argument("--stagger", type=float, default=0.7,
                    help="each repeat's cut is this much longer than the previous one's (default 0.7 s), so "
                         "the plug falls at another point of the client's reconnection cycle")
    ap.add_argument("--lease-ms", type=int, default=1000, help="the robot's session lease (default 1000; 0: Zenoh's default, 10 s)")
    ap.add_argument("--zenoh-config", default=None,
                    help="the robot's session from this JSON5 file (as fleet agent --zenoh-config), its "
                         "endpoint replaced; default: the session fleet agent --connect builds")
    args = ap.parse_args(argv)
    why = netns.available()
    if why is not None:
        print(f"rejoin: cannot run: {why}", file=sys.stderr)
        return 2
    rows: dict[str, list[dict[str, float]]] = {}
    with tempfile.TemporaryDirectory(prefix="rejoin-") as tmp:
        for p in args.protocols.split(","):
            rows[p] = measure(p, args.repeats, args.cut, args.lease_ms, Path(tmp),
                              str(Path(args.zenoh_config).resolve()) if args.zenoh_config else None,
                              args.stagger)
    for p, rs in rows.items():
        def span(k: str, rs: list[dict[str, float]] = rs) -> str:
            vs = [r[k] for r in rs]
            return f"{min(vs):.2f}-{max(vs):.2f} s"
        lease = (f"lease {args.lease_ms} ms" if args.lease_ms else
                 "the file's lease" if args.zenoh_config else "Zenoh's default lease (10 s)")
        print(f"{p}: {lease}, cut {args.cut:g} s (+{args.stagger:g} s per repeat), "
              f"{len(rs)} repeats: token dropped "
              f"{span('gone')} after the cut; after the plug, token back {span('token')}, "
              f"data back {span('data')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
