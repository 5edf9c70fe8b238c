"""Run a mission with every robot in its own network namespace and nftables loss on the real path.

The launcher runs in a hub namespace (``fleet run M --only ''``), each robot's
agent in its own namespace, connected through a Linux bridge; nftables drops a
fraction of the UDP packets from the hub to each robot (``--loss``, in the
robot's namespace) and, optionally, from each robot to the hub (``--loss-out``,
in the hub's). Prints the run's delivery ratio per link, the tick lateness and
the packets nftables dropped, then removes every namespace. With ``--app-loss``
it also runs the same mission on loopback with plain ``fleet run`` and the same
per-link loss as application faults (``network.loss``, or ``network.links``
overrides), and prints both side by side. Needs root (see docs/netns.md).

    sudo python tools/netns_fleet.py configs/quick.yaml --loss 0.1 --speed 10
    sudo python tools/netns_fleet.py configs/quick.yaml --loss 0.3 --robots 1 --app-loss
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import signal
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout, for tools.netns

from runtime import missionfile, rundir  # noqa: E402
from runtime.errors import FleetError, MissionError  # noqa: E402
from tools import netns  # noqa: E402


def _ids(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated robot ids, got {text!r}") from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="netns_fleet.py", description=__doc__.split("\n\n")[0])
    p.add_argument("mission", type=Path, nargs="?", help="the mission file")
    p.add_argument("--loss", type=float, default=0.0, help="fraction of the hub's packets each robot drops on the way in")
    p.add_argument("--loss-out", type=float, default=0.0, help="fraction of each robot's packets to the hub dropped")
    p.add_argument("--robots", type=_ids, help="comma-separated robots that get the loss (default: all)")
    p.add_argument("--speed", type=float, default=10.0, help="mission seconds per wall second")
    p.add_argument("--out", type=Path, help="output directory (default runs/netns-<mission>-<UTC time>)")
    p.add_argument("--subnet", default=netns.DEFAULT_SUBNET, help="private /24 (or larger) for the hub and robots")
    p.add_argument("--port", type=int, default=netns.DEFAULT_PORT, help="the hub's UDP port")
    p.add_argument("--tag", help="name prefix of namespaces and links (default fl<4 hex>)")
    p.add_argument("--app-loss", action="store_true",
                   help="also run on loopback with application-level loss (network.loss) to compare")
    p.add_argument("--cleanup", metavar="TAG", help="only remove the namespaces left by the harness TAG, then exit")
    return p


def link_loss(p_in: float, p_out: float) -> float:
    """Loss of a link j->i when j drops ``p_out`` on the way to the hub and i drops ``p_in`` from it."""
    return 1.0 - (1.0 - p_in) * (1.0 - p_out)


def _fmt(v: Any, spec: str = ".3f") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def _final_error(summary: dict[str, Any]) -> tuple[float | None, float | None]:
    est = summary.get("errors", {}).get("estimation_error", {})
    return est.get("initial"), est.get("final")


def per_link_loss(loss: dict[int, tuple[float, float]], n: int) -> dict[tuple[int, int], float]:
    """Loss of every link j->i (j != i) on the real path, from each robot's ``(p_in, p_out)``."""
    none = (0.0, 0.0)
    return {(j, i): link_loss(loss.get(i, none)[0], loss.get(j, none)[1])
            for i in range(n) for j in range(n) if i != j}


def app_loss_mission(mission: Path, links: dict[tuple[int, int], float], dest: Path) -> tuple[Path | None, str]:
    """Write ``mission`` with the same per-link loss as application faults (``network.loss``, or
    ``network.links`` overrides when links differ); (None, why) if the mission schema rejects it."""
    raw = missionfile.read_yaml(mission)
    net = raw.setdefault("network", {})
    if not isinstance(net, dict):
        return None, "the mission's network section is not a mapping"
    values = set(links.values())
    if len(values) == 1:
        net["loss"] = values.pop()
    else:
        groups: dict[float, list[list[int]]] = {}
        for (j, i), p in sorted(links.items()):
            if p > 0:  # links without nft loss keep what the mission says, as on the real path
                groups.setdefault(p, []).append([j, i])
        net["links"] = [*net.get("links", []), *({"edges": e, "loss": p} for p, e in sorted(groups.items()))]
    dest.write_text(yaml.safe_dump(raw, sort_keys=False))
    try:
        missionfile.load(dest)
    except MissionError as exc:
        if exc.path.startswith("network"):
            return None, f"this version rejects application-level loss in the mission ({exc})"
        raise
    return dest, ""


def run_loopback(mission: Path, out: Path, speed: float) -> dict[str, Any]:
    """Plain ``fleet run`` on loopback; every process it started is killed by PID if we are cut short."""
    out.mkdir(parents=True, exist_ok=True)
    with (out.parent / f"{out.name}.log").open("wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "runtime", "run", str(mission), "--out", str(out),
                                 "--speed", repr(speed), "--no-progress"], stdin=subprocess.DEVNULL,
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        proc.wait()
    except BaseException:
        _kill(proc.pid)
        pids = out / "pids.json"
        if pids.is_file():
            for pid in json.loads(pids.read_text()).get("robots", {}).values():
                _kill(int(pid))
        proc.wait(timeout=10)
        raise
    summary = out / "summary.json"
    return json.loads(summary.read_text()) if summary.is_file() else {}


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def report(mission_name: str, real: netns.NetnsRun, links: dict[tuple[int, int], float],
           app: dict[str, Any] | None) -> list[str]:
    s = real.summary
    lines = [f"{mission_name}: real path exit {real.exit_code}; delivery ratio per link (accepted / expected):"]
    header = f"  {'link':>7}  {'nft loss':>8}  {'real':>6}"
    if app is not None:
        header += f"  {'app':>6}"
    lines.append(header)
    app_links = (app or {}).get("links", {})
    for name, link in s.get("links", {}).items():
        j, i = (int(v) for v in name.split("->"))
        row = f"  {name:>7}  {links.get((j, i), 0.0):>8.3f}  {_fmt(link.get('delivery_ratio')):>6}"
        if app is not None:
            row += f"  {_fmt(app_links.get(name, {}).get('delivery_ratio')):>6}"
        lines.append(row)
    late = s.get("fleet", {}).get("lateness_ms") or {}
    lines.append(f"  tick lateness p50 {_fmt(late.get('p50'), '.2f')} ms, p99 {_fmt(late.get('p99'), '.2f')} ms")
    e0, e1 = _final_error(s)
    lines.append(f"  estimation error: initial {_fmt(e0, '.3g')} m, final {_fmt(e1, '.3g')} m")
    lines.append("  nftables, packets from / to the hub port while the loss was on (dropped / seen):")
    for i in sorted(real.counters):
        c = real.during_loss(i)
        fi, fo = c.fraction_in(), c.fraction_out()
        lines.append(f"    robot {i}: in {c.dropped_in}/{c.seen_in} ({_fmt(None if fi is None else 100 * fi, '.1f')} %), "
                     f"out {c.dropped_out}/{c.seen_out} ({_fmt(None if fo is None else 100 * fo, '.1f')} %)")
    if app is not None:
        _ae0, ae1 = _final_error(app)
        late = app.get("fleet", {}).get("lateness_ms") or {}
        lines.append(f"  loopback with the same loss as application faults: delivery min "
                     f"{_fmt(app.get('fleet', {}).get('delivery_ratio_min'))}, tick lateness p99 "
                     f"{_fmt(late.get('p99'), '.2f')} ms, final estimation error {_fmt(ae1, '.3g')} m")
    return lines


def _interrupt(signum: int, _frame: object) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second one must not cut the cleanup short
    raise KeyboardInterrupt  # so SIGTERM, too, unwinds through the harness's cleanup


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        if args.cleanup:
            removed = netns.cleanup(args.cleanup)
            print(f"removed {len(removed)} namespaces: {' '.join(removed) or '-'}")
            return 0
        if args.mission is None:
            print("netns_fleet: error: give a MISSION (or --cleanup TAG)", file=sys.stderr)
            return 2
        why = netns.available()
        if why is not None:
            print(f"netns_fleet: cannot run here: {why}", file=sys.stderr)
            return 2
        _app, m = missionfile.load(args.mission)
        robots = args.robots if args.robots is not None else tuple(range(m.n_robots))
        for i in robots:
            if not 0 <= i < m.n_robots:
                raise MissionError("--robots", f"robot {i} does not exist (robots.count is {m.n_robots})")
        loss = {i: (args.loss, args.loss_out) for i in robots}
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
        out = args.out or Path("runs") / f"netns-{m.name}-{stamp}"
        out.mkdir(parents=True, exist_ok=True)
        with netns.NetnsFleet(m.n_robots, tag=args.tag, subnet=args.subnet, port=args.port) as h:
            print(f"netns harness {h.tag}: hub {h.plan.endpoint} in {h.hub_ns}, robots "
                  f"{h.plan.robot_addr(0)}..{h.plan.robot_addr(m.n_robots - 1)}; nft loss in {args.loss:g}, "
                  f"out {args.loss_out:g} on robots {','.join(map(str, robots)) or '-'}", flush=True)
            real = h.run(args.mission, out / "netns", speed=args.speed, loss={i: p for i, p in loss.items()
                                                                              if p != (0.0, 0.0)})
        print(real.launcher_output.rstrip(), flush=True)
        app = None
        links = per_link_loss(loss, m.n_robots)
        if args.app_loss:
            path, why = app_loss_mission(args.mission, links, out / f"{m.name}-app-loss.yaml")
            if path is None:
                print(f"netns_fleet: skipping the loopback comparison: {why}", flush=True)
            else:
                app = run_loopback(path, out / "app", args.speed)
        for line in report(m.name, real, links, app):
            print(line)
        rundir.write_json(out / "comparison.json", {
            "mission": m.name, "loss": {str(i): list(p) for i, p in loss.items()},
            "real": {"links": real.summary.get("links", {}), "fleet": real.summary.get("fleet", {}),
                     "nft": {str(i): asdict(c) for i, c in real.counters.items()},
                     "nft_during_loss": {str(i): asdict(real.during_loss(i)) for i in real.counters}},
            "app": None if app is None else {"links": app.get("links", {}),
                                             "fleet": app.get("fleet", {})},
        })
        print(f"output: {out}")
        return real.exit_code
    except FleetError as exc:
        print(f"netns_fleet: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("netns_fleet: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
