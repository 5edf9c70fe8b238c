"""Measure how `fleet run` rides through a frozen hub, a stopped launcher and a killed launcher.

    python tools/reliability.py [--repeat 3] [--freeze 10] [--speed 3]

Each case runs experiment 1 as real processes on loopback and prints one row per run:

- ``hub``: SIGSTOP of the hub process for --freeze s, then SIGCONT. "back" is the wall time
  from the freeze to the first tick after which every robot again uses every in-neighbour in
  force (read from the robots' own recordings).
- ``launcher``: SIGSTOP of the launcher for --freeze s (what Ctrl-Z does). "back" as above
  (0 when no tick lost an estimate).
- ``kill9-running`` / ``kill9-start``: kill -9 of the launcher once every robot ticks, or
  right after it listed its robots; "stopped" is the time until every robot process and the
  hub are gone.

Results go in docs/reliability.md.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from runtime.runs import read_messages  # noqa: E402


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False


def _ticks(path: Path) -> list[dict]:
    try:
        return [m for _t, _s, m in read_messages(path)]
    except Exception:
        return []


def _wait(cond, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _mission(tmp: Path, duration: float) -> Path:
    raw = yaml.safe_load((ROOT / "configs" / "experiment1.yaml").read_text())
    raw.update({"duration": duration, "name": "reliability"})
    p = tmp / "reliability.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


def _launch(mission: Path, out: Path, speed: float) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "runtime", "run", str(mission), "--speed", f"{speed:g}",
                             "--out", str(out), "--no-progress"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True)


def _pids(out: Path) -> dict:
    return json.loads((out / "pids.json").read_text()) if (out / "pids.json").is_file() else {}


def freeze(case: str, tmp: Path, freeze_s: float, speed: float) -> dict:
    out = tmp / f"{case}-{time.monotonic_ns()}"
    mission = _mission(tmp, 120.0)
    p = _launch(mission, out, speed)
    try:
        _wait(lambda: all(len(_ticks(out / "robots" / f"robot-{i}.mcap")) >= 10 for i in range(5)), 120)
        pids = _pids(out)
        target = pids["hub_pid"] if case == "hub" else p.pid
        t_freeze = time.time()
        os.kill(target, signal.SIGSTOP)
        time.sleep(freeze_s)  # the fault itself
        try:
            os.kill(target, signal.SIGCONT)
        except ProcessLookupError:  # the launcher replaced the frozen hub meanwhile
            pass
        code = p.wait(timeout=600)
    finally:
        if p.poll() is None:
            p.kill()
    summary = json.loads((out / "summary.json").read_text())
    t0 = summary["timing"]["start_unix_ns"] * 1e-9
    period = 0.3 / speed
    last_bad = None
    lost = 0
    for i in range(5):
        for m in _ticks(out / "robots" / f"robot-{i}.mcap"):
            wall = t0 + m["k"] * period
            if wall >= t_freeze and m["missing"]:
                lost += 1
                last_bad = wall if last_bad is None else max(last_bad, wall)
    back = 0.0 if last_bad is None else last_bad + period - t_freeze
    return {"case": case, "freeze_s": freeze_s, "ticks_without_estimate": lost, "back_s": back, "exit": code,
            "last_line": p.stdout.read().decode(errors="replace").strip().splitlines()[-1] if p.stdout else ""}


def kill9(case: str, tmp: Path, speed: float) -> dict:
    out = tmp / f"{case}-{time.monotonic_ns()}"
    p = _launch(_mission(tmp, 600.0), out, speed)
    try:
        _wait(lambda: len(_pids(out).get("robots", {})) >= (5 if case == "kill9-running" else 1), 120)
        if case == "kill9-running":
            _wait(lambda: all(len(_ticks(out / "robots" / f"robot-{i}.mcap")) >= 3 for i in range(5)), 120)
        info = _pids(out)
        procs = [*info["robots"].values(), info["hub_pid"]]
        os.kill(p.pid, signal.SIGKILL)
        t = time.monotonic()
        _wait(lambda: not any(_alive(q) for q in procs), 60)
        stopped = time.monotonic() - t
        left = [q for q in procs if _alive(q)]
    finally:
        for q in _pids(out).get("all", []) + [_pids(out).get("hub_pid") or 0]:
            if q:
                try:
                    os.kill(q, signal.SIGKILL)
                except ProcessLookupError:
                    pass
    return {"case": case, "robots": len(info["robots"]), "stopped_s": stopped, "left_running": len(left)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--freeze", type=float, default=10.0)
    ap.add_argument("--speed", type=float, default=3.0)
    ap.add_argument("--cases", default="hub,launcher,kill9-running,kill9-start")
    a = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for case in a.cases.split(","):
            for _ in range(a.repeat):
                row = freeze(case, tmp, a.freeze, a.speed) if case in ("hub", "launcher") else kill9(case, tmp, a.speed)
                rows.append(row)
                print(json.dumps(row), flush=True)
    print()
    print(f"{'case':<15} {'runs':>4}  {'figure':<28} {'min':>7} {'median':>7} {'max':>7}  exit codes")
    for case in a.cases.split(","):
        rs = [r for r in rows if r["case"] == case]
        key = "back_s" if case in ("hub", "launcher") else "stopped_s"
        v = sorted(r[key] for r in rs)
        label = f"fleet back after {a.freeze:g} s freeze [s]" if key == "back_s" else "every robot stopped [s]"
        codes = ",".join(str(r.get("exit", "-")) for r in rs)
        print(f"{case:<15} {len(rs):>4}  {label:<28} {v[0]:>7.2f} {v[len(v) // 2]:>7.2f} {v[-1]:>7.2f}  {codes}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
