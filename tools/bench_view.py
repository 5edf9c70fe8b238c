"""Tick lateness of fleet run without the view, with it, and with a viewer that stops reading.

    python tools/bench_view.py [--mission configs/experiment1.yaml] [--duration 60] [--speed 10]
                               [--reps 2] [--robots N] [--out /tmp/bench_view] [--compare TREE]

For each condition and repetition it runs ``fleet run`` on loopback and reads the robots' tick
lateness from summary.json (``fleet.lateness_ms``: p50, p99, max over every robot's ticks)
and, with ``--view``, the launcher's line ``view: N frames served, M dropped``:

- ``none``: no view;
- ``reading``: ``--view`` and a Foxglove WebSocket client subscribed to every channel, reading all;
- ``stuck``: ``--view`` and a client (16 KiB receive buffer) subscribed to every channel that
  does not read while the fleet runs (its socket buffers fill; the server's per-client backlog
  drops that client's oldest messages); after the run it reads what it was still sent.

With ``--nice N [N ...]`` this tree's ``reading`` and ``stuck`` run once for each ``--view-nice N``.
With ``--compare TREE`` (another checkout of the project, e.g. ``git archive main | tar -x -C TREE``)
each repetition also runs ``reading`` and ``stuck`` with that tree's code, right after this
tree's (paired: the same load on the machine, as near as it gets). Each run has the tree it
runs first on ``PYTHONPATH``.

Prints a markdown table (docs/benchmarks.md, section "Live view").
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.runtime.fgclient import FoxgloveClient  # noqa: E402


def _client(port: int, read: bool, stop: threading.Event, stats: dict[str, int]) -> None:
    c = FoxgloveClient("127.0.0.1", port, timeout=120, rcvbuf=None if read else 16384)
    stats["messages"] = 0
    try:
        _follow(c, read, stop, stats)
    except (ConnectionError, TimeoutError, OSError):
        pass  # the server closed before the client subscribed: what it read is counted
    finally:
        c.close()


def _follow(c: FoxgloveClient, read: bool, stop: threading.Event, stats: dict[str, int]) -> None:
    c.wait_for(lambda cl: cl.topic_channel("/scene/robots") is not None, 120, "the scene")
    end = time.monotonic() + 1.0  # the rest of the first frame's channels
    c.wait_for(lambda cl: time.monotonic() > end, 5, "the first frame's channels")
    c.subscribe(sorted(ch["topic"] for ch in c.channels.values()))
    if not read:
        stop.wait()  # subscribed, and not reading again while the fleet runs
    c.sock.settimeout(0.5)  # reading (stuck: after the run, what the server still had for it)
    while read and not stop.is_set() or not read:
        try:
            kind, _ = c.next_event()
        except TimeoutError:
            if read:
                continue
            break
        except (ConnectionError, OSError):
            break
        stats["messages"] = stats.get("messages", 0) + (kind == "message")


def run_once(mission: Path, out: Path, speed: float, mode: str, tree: Path = ROOT,
             nice: int | None = None) -> dict[str, Any]:
    args = [sys.executable, "-m", "runtime", "run", str(mission), "--out", str(out), "--speed", str(speed),
            "--no-progress"]
    if mode != "none":
        args += ["--view", "0"]
    if nice is not None:
        args += ["--view-nice", str(nice)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    proc = subprocess.Popen(args, cwd=tree, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    stop = threading.Event()
    stats: dict[str, int] = {}
    th = None
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)
        m = re.search(r"view: ws://127\.0\.0\.1:(\d+)", line)
        if m and th is None:
            th = threading.Thread(target=_client, args=(int(m.group(1)), mode == "reading", stop, stats), daemon=True)
            th.start()
    code = proc.wait()
    stop.set()
    if th is not None:
        th.join(timeout=10)
    summary = json.loads((out / "summary.json").read_text())
    late = summary["fleet"]["lateness_ms"]
    served = next((ln.strip() for ln in lines if "frames served" in ln), "")
    tag = "this" if tree == ROOT else tree.name
    return {"mode": mode, "code": tag if nice is None else f"{tag}, --view-nice {nice}", "exit": code, "p50": late["p50"], "p99": late["p99"], "max": late["max"],
            "view": served.removeprefix("view: "), "client_messages": stats.get("messages")}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mission", type=Path, default=ROOT / "configs" / "experiment1.yaml")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--speed", type=float, default=10.0)
    p.add_argument("--reps", type=int, default=2)
    p.add_argument("--robots", type=int, help="override robots.count (missions with generated initial positions)")
    p.add_argument("--out", type=Path, default=Path("/tmp/bench_view"))
    p.add_argument("--compare", type=Path, metavar="TREE", help="also run the view modes with this tree's code")
    p.add_argument("--nice", type=int, nargs="+", metavar="N",
                   help="run this tree's view modes once for each --view-nice N (default: once, its default)")
    args = p.parse_args()
    raw = yaml.safe_load(args.mission.read_text())
    raw.update({"duration": args.duration, "name": "bench-view"})
    if args.robots:
        raw["robots"]["count"] = args.robots
    args.out.mkdir(parents=True, exist_ok=True)
    mission = args.out / "bench-view.yaml"
    mission.write_text(yaml.safe_dump(raw))
    trees = [ROOT] + ([args.compare.resolve()] if args.compare else [])
    variants = [(ROOT, nice) for nice in (args.nice or [None])] + [(tree, None) for tree in trees[1:]]
    runs = [("none", ROOT, None)] + [(mode, tree, nice) for mode in ("reading", "stuck") for tree, nice in variants]
    rows = []
    for rep in range(args.reps):
        for mode, tree, nice in runs:
            tag = ("" if tree == ROOT else f"-{tree.name}") + ("" if nice is None else f"-nice{nice}")
            r = run_once(mission, args.out / f"{mode}{tag}-{rep}", args.speed, mode, tree, nice)
            r["rep"] = rep + 1
            rows.append(r)
            print(json.dumps(r), file=sys.stderr, flush=True)
    print(f"{raw['robots']['count']} robots, T = {raw['sample_time']} s, {args.duration:g} s at {args.speed:g}x "
          f"(tick period {1e3 * raw['sample_time'] / args.speed:.0f} ms)\n")
    many = bool(args.compare or args.nice)
    code = "code | " if many else ""
    print(f"| view | {code}rep | exit | lateness p50 [ms] | p99 [ms] | max [ms] | the launcher's line `view:` | "
          "messages read by the client |")
    print("| --- | " + ("--- | " if many else "") + "--- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        c = f"{r['code'] if r['mode'] != 'none' else '-'} | " if many else ""
        print(f"| {r['mode']} | {c}{r['rep']} | {r['exit']} | {r['p50']:.2f} | {r['p99']:.2f} | {r['max']:.2f} | "
              f"{r['view'] or '-'} | {r['client_messages'] if r['client_messages'] is not None else '-'} |")


if __name__ == "__main__":
    main()
