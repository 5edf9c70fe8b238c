"""Watch a running ``fleet run`` hub from outside: what it knows and what its sockets drop.

Once a second, from the run directory's ``pids.json`` (the hub's pid and endpoint):

- the hub process's CPU time (utime + stime of all its threads, /proc/<pid>/stat) [s], and
  how long its threads waited, runnable, for a CPU (/proc/<pid>/task/*/schedstat) [s];
- for a UDP hub, its listening socket's receive queue and kernel ``drops`` counter
  (/proc/net/udp: datagrams the kernel threw away because the socket buffer was full);
  for a TCP hub, the sum of the receive queues of its accepted connections;
- through a client of the hub: the round trip of a ping (the hub's own queryable) and how
  many estimates of robots 0-9 arrived in the last interval (a subscription to them).
  Zenoh's admin space is *not* queried during the run: in Zenoh 1.10 an admin-space query
  that lists subscribers holds the routing tables' read lock while it replies, and a
  declaration arriving meanwhile wedges the whole router (eclipse-zenoh/zenoh#2619).

One line per sample (t, hub cpu, ping ms, estimates seen, rx queue, drops),
so a failing run shows *when* the hub stopped knowing its robots and why.

    python tools/bench_hubwatch.py RUN_DIR --fleet FLEET [--every 1] [--for 120]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CLK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK


def run_delay_s(pid: int) -> float:
    """Time the process's threads spent runnable but waiting for a CPU, summed [s] (schedstat)."""
    total = 0
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            try:
                total += int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[1])
            except (OSError, IndexError, ValueError):
                pass
    except OSError:
        pass
    return total * 1e-9


def socket_inodes(pid: int) -> set[int]:
    out = set()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                out.add(int(link[8:-1]))
    except OSError:
        pass
    return out


def sockets(pid: int, proto: str) -> list[dict[str, int]]:
    """The process's sockets of ``proto`` (udp or tcp) from /proc/net: local port, rx queue, drops."""
    inodes = socket_inodes(pid)
    rows = []
    for name in (proto, proto + "6"):
        try:
            lines = Path(f"/proc/net/{name}").read_text().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            f = ln.split()
            if int(f[9]) not in inodes:
                continue
            rx = int(f[4].split(":")[1], 16)
            rows.append({"port": int(f[1].split(":")[1], 16), "rx_queue": rx,
                         "drops": int(f[12]) if proto == "udp" else 0, "state": int(f[3], 16)})
    return rows


def dump_stacks(pid: int, path: Path) -> None:
    import subprocess

    lines = []
    for tid in sorted(os.listdir(f"/proc/{pid}/task"), key=int):
        try:
            comm = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            wchan = Path(f"/proc/{pid}/task/{tid}/wchan").read_text().strip()
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        lines.append(f"{tid} {comm} state={stat[0]} wchan={wchan} cpu={(int(stat[11]) + int(stat[12])) / CLK:.2f}s")
    gdb = subprocess.run(["gdb", "-p", str(pid), "-batch", "-ex", "thread apply all bt 25"],
                         capture_output=True, text=True, timeout=60)
    path.write_text("\n".join(lines) + "\n\n" + gdb.stdout + gdb.stderr[-2000:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--every", type=float, default=1.0)
    ap.add_argument("--for", dest="duration", type=float, default=300.0)
    ap.add_argument("--stacks", type=Path, help="when two pings in a row go unanswered, write the hub's "
                    "thread stacks (gdb) and kernel wait channels here")
    args = ap.parse_args(argv)
    import zenoh

    from runtime import zenohcfg
    from runtime.transport.zenoh import close_session, open_session, ping_hub

    t0 = time.monotonic()
    pids = None
    while time.monotonic() - t0 < args.duration:
        try:
            pids = json.loads((args.run_dir / "pids.json").read_text())
            if pids.get("hub_pid"):
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.2)
    if not pids:
        print("no pids.json", file=sys.stderr)
        return 1
    endpoint, hub_pid = pids["hub"], int(pids["hub_pid"])
    proto = endpoint.split("/", 1)[0]
    session = open_session(zenohcfg.client_config([endpoint], timeout_ms=10000), timeout=15.0)
    seen = [0]
    silent = 0

    def count(_sample: zenoh.Sample) -> None:
        seen[0] += 1

    subs = [session.declare_subscriber(f"fleet/{args.fleet}/est/{i}", zenoh.handlers.Callback(count, indirect=False))
            for i in range(10)]
    print("t_s hub_cpu_s hub_wait_s ping_ms est_0_9 rx_queue drops loadavg", flush=True)
    try:
        while time.monotonic() - t0 < args.duration:
            c = cpu_s(hub_pid)
            if c is None:
                break
            socks = sockets(hub_pid, proto)
            rx = sum(s["rx_queue"] for s in socks)
            drops = sum(s["drops"] for s in socks)
            t1 = time.monotonic()
            zid = ping_hub(session, timeout=min(2.0, args.every))
            ping = f"{1e3 * (time.monotonic() - t1):.1f}" if zid else "none"
            n, seen[0] = seen[0], 0
            load = Path("/proc/loadavg").read_text().split()[0]
            print(f"{time.monotonic() - t0:.1f} {c:.2f} {run_delay_s(hub_pid):.2f} {ping} {n} {rx} {drops} {load}",
                  flush=True)
            silent = 0 if zid else silent + 1
            if silent == 2 and args.stacks is not None:  # the hub wedged: where are its threads?
                dump_stacks(hub_pid, args.stacks)
            time.sleep(max(0.0, args.every - (time.monotonic() - t1)))
    finally:
        for sub in subs:
            sub.undeclare()
        close_session(session)
    return 0


if __name__ == "__main__":
    sys.exit(main())
