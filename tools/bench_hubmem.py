"""What the hub's memory does with many clients, and when they or the hub stop running.

    python tools/bench_hubmem.py [--clients 200] [--period 0.3] [--payload 3300] [--seconds 40]
                                 [--stop hub|clients|none] [--stop-at 10] [--stop-for 3]

A hub process of ``fleet run``'s kind (``runtime.hubproc``, loopback TCP, its 2 s lease) and
one child process holding ``--clients`` Zenoh client sessions, each doing a robot's traffic on
the bidirectional line: an estimate of ``--payload`` bytes every period (staggered over half
of it, best effort, congestion control DROP, as ``runtime.transport.zenoh`` publishes),
subscriptions to its two neighbours' estimates (ring channels drained every period, as an
agent does), a status message every 0.25 s to a launcher-like session that subscribes to every
status key, and a liveliness token. One process for all the sessions keeps the harness light:
Zenoh's runtime is shared by the sessions of one process.

At ``--stop-at`` seconds ``--stop`` is SIGSTOPped for ``--stop-for`` seconds (``hub``: the
hub starved; ``clients``: every robot starved at once, so that the hub must hold or drop
what it cannot deliver), then SIGCONTed. Once a second: the hub's resident memory (VmRSS),
its peak (VmHWM) and its CPU time; at the end, a table.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CLK = os.sysconf("SC_CLK_TCK")

CLIENTS = r"""
import sys, time
import zenoh
from runtime import zenohcfg

endpoint, n, period, size, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
shm = sys.argv[6]
fleet = "hubmem"


def config():
    c = zenohcfg.client_config([endpoint], timeout_ms=60000, lease_ms=2000)
    if shm != "runtime":  # the runtime's own client config, or with Zenoh's default shared memory
        c.insert_json5("transport/shared_memory/enabled", "true")
    return c


sessions, subs, ests, stats, tokens = [], [], [], [], []
for i in range(n):
    s = zenoh.open(config())
    sessions.append(s)
    subs.append([s.declare_subscriber(f"fleet/{fleet}/est/{j}", zenoh.handlers.RingChannel(64))
                 for j in (i - 1, i + 1) if 0 <= j < n])
    ests.append(s.declare_publisher(f"fleet/{fleet}/est/{i}", congestion_control=zenoh.CongestionControl.DROP,
                                    reliability=zenoh.Reliability.BEST_EFFORT))
    stats.append(s.declare_publisher(f"fleet/{fleet}/status/{i}", congestion_control=zenoh.CongestionControl.DROP))
    tokens.append(s.liveliness().declare_token(f"fleet/{fleet}/alive/{i}"))
launcher = zenoh.open(config())
status = [launcher.declare_subscriber(f"fleet/{fleet}/status/{i}", zenoh.handlers.RingChannel(8)) for i in range(n)]
print("ready", flush=True)
payload = bytes(size)
t0 = time.time()
k = 0
next_status = t0
while time.time() - t0 < seconds:
    base = t0 + k * period
    for i in range(n):
        due = base + 0.5 * period * i / n
        left = due - time.time()
        if left > 0:
            time.sleep(left)
        for sub in subs[i]:
            while sub.try_recv() is not None:
                pass
        ests[i].put(payload)
    if time.time() >= next_status:
        next_status += 0.25
        for i in range(n):
            stats[i].put(b"\x81\xa1k" + k.to_bytes(4, "little"))
        for sub in status:
            while sub.try_recv() is not None:
                pass
    k += 1
print("done", flush=True)
"""


def proc_mem(pid: int) -> tuple[float, float, float]:
    """(VmRSS, VmHWM, RssShmem: the shared memory mapped and touched) of ``pid`` [MB]."""
    got = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(("VmRSS:", "VmHWM:", "RssShmem:")):
                key, value = line.split(":", 1)
                got[key] = int(value.split()[0]) / 1024
    return tuple(got.get(k, float("nan")) for k in ("VmRSS", "VmHWM", "RssShmem"))  # type: ignore[return-value]


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--clients", type=int, default=200)
    p.add_argument("--period", type=float, default=0.3)
    p.add_argument("--payload", type=int, default=85 + 16 * 200, help="estimate size [B] (85 + 16 N at 2-D)")
    p.add_argument("--seconds", type=float, default=40.0)
    p.add_argument("--stop", choices=("hub", "clients", "none"), default="none")
    p.add_argument("--stop-at", type=float, default=10.0)
    p.add_argument("--stop-for", type=float, default=3.0)
    p.add_argument("--shm", choices=("runtime", "zenoh-default"), default="runtime",
                   help="shared memory of the hub and the clients: as the runtime's configs set it (off), "
                   "or Zenoh's default (on)")
    p.add_argument("--log", type=Path, default=Path("/tmp/bench_hubmem-hub.log"))
    args = p.parse_args(argv)

    from runtime.hubproc import HUB_LEASE_MS, HubProcess

    spec: dict = {"listen": ["tcp/127.0.0.1:0"], "lease_ms": HUB_LEASE_MS}
    if args.shm == "zenoh-default":
        spec["zenoh"] = {"transport/shared_memory/enabled": True}
    hub = HubProcess(spec, args.log)
    hub.start()
    assert hub.pid is not None
    clients = subprocess.Popen([sys.executable, "-c", CLIENTS, hub.endpoint, str(args.clients), repr(args.period),
                                str(args.payload), repr(args.seconds), args.shm], stdout=subprocess.PIPE, text=True,
                               cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, start_new_session=True)
    rows = []
    try:
        assert clients.stdout is not None
        line = clients.stdout.readline()
        if line.strip() != "ready":
            print(f"bench_hubmem: the clients did not start ({line!r})", file=sys.stderr)
            return 1
        t0 = time.monotonic()
        stopped = False
        target = hub.pid if args.stop == "hub" else clients.pid
        rss0 = proc_mem(hub.pid)[0]
        while clients.poll() is None:
            t = time.monotonic() - t0
            if args.stop != "none" and not stopped and t >= args.stop_at:
                os.kill(target, signal.SIGSTOP)
                stopped = True
            if stopped and t >= args.stop_at + args.stop_for:
                os.kill(target, signal.SIGCONT)
                stopped = None  # type: ignore[assignment]
            rss, hwm, shm = proc_mem(hub.pid)
            rows.append((t, rss, hwm, shm, cpu_s(hub.pid)))
            time.sleep(1.0)  # the sampling period
    finally:
        if clients.poll() is None:
            os.kill(clients.pid, signal.SIGCONT)
            clients.kill()
        clients.wait(timeout=10)
        if hub.pid is not None:
            try:
                os.kill(hub.pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        hub.close()
    print(f"{args.clients} clients (shared memory of hub and clients: {args.shm}), period {args.period:g} s, estimate "
          f"{args.payload} B, stop {args.stop}"
          + (f" at {args.stop_at:g} s for {args.stop_for:g} s" if args.stop != "none" else "")
          + f"; hub RSS before the clients {rss0:.0f} MB")
    print("| t s | hub RSS MB | of which shared memory MB | hub peak RSS MB | hub CPU s |")
    print("|---|---|---|---|---|")
    for t, rss, hwm, shm, cpu in rows[:: max(1, len(rows) // 20)] + rows[-1:]:
        print(f"| {t:.0f} | {rss:.0f} | {shm:.0f} | {hwm:.0f} | {cpu:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
