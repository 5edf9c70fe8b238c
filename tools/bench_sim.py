"""Benchmarks of one robot's whole tick and of ``fleet sim`` wall time.

Two tables:

1. per-robot tick cost against N (n = 3, 2 in-neighbours): the robot's step
   (``FormationRobot.tick``: reference sample, input estimate, observer, plant,
   record) and the host's step around it (decoding two neighbour envelopes,
   picking fresh ones, ticking, encoding the estimate);
2. ``fleet sim`` wall time (start-up excluded), best and median of a few runs, for
   experiment 1, the 100-robot mission and experiment 1 with unicycles (laser,
   EKF, avoidance), with the real-time factor.

    python tools/bench_sim.py            # both tables, as Markdown
    python tools/bench_sim.py --ticks-only
"""

from __future__ import annotations

import argparse
import copy
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robots.agent import FormationRobot  # noqa: E402
from robots.app import FormationApp  # noqa: E402
from robots.mission import parse  # noqa: E402
from runtime import envelope  # noqa: E402
from runtime.app import TickInput  # noqa: E402
from runtime.host import RobotHost  # noqa: E402
from runtime.sim import simulate  # noqa: E402
from runtime.transport.memory import MemoryBus  # noqa: E402


def tick_mission(n_robots: int, law: str = "unsaturated") -> dict:
    ctl: dict = {"law": law}
    if law == "scaled":
        ctl["max_speed"] = 2.0
    return {
        # The tick benchmark records nothing: the bound on a run's recording does not apply.
        "name": f"bench{n_robots}", "allow_large": True, "robots": {"count": n_robots, "dims": 3,
                                               "initial": {"kind": "grid", "spacing": 0.3}},
        "sample_time": 0.3, "duration": 100.0,
        "gains": {"observer": 0.6, "centroid": 0.5, "formation": 0.5}, "control": ctl,
        "centroid": {"path": {"waypoints": [[0, 0, 1], [5, 0, 1], [5, 5, 1]], "corner_radius": 0.5},
                     "speed": {"cruise": 0.05, "accel": 0.01}},
        "formation": [{"at": 0, "shape": {"kind": "circle", "radius": min(0.05 * n_robots, 2.0)}, "heading": "path"}],
        "topology": [{"at": 0, "preset": "bidirectional_line"}],
    }


def _per_call(fn, calls: int, repeat: int) -> tuple[float, float]:
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - t0) / calls)
    a = np.array(samples) * 1e6
    return float(np.median(a)), float(np.percentile(a, 90))


def bench_ticks(sizes: Sequence[int], repeat: int) -> list[tuple]:
    rows = []
    for n in sizes:
        for law in ("unsaturated", "scaled"):
            m = parse(tick_mission(n, law))
            robot = FormationRobot(m, n // 2)
            rng = np.random.default_rng(0)
            nbrs = {j: rng.normal(size=(n, 3)) for j in (n // 2 - 1, n // 2 + 1)}
            t = [10.0]

            def step(robot=robot, nbrs=nbrs, t=t) -> None:
                t[0] += 0.3
                robot.tick(TickInput(t[0], nbrs))

            tick = _per_call(step, max(1, 2000 // n), repeat)
            # The host decodes what its two in-neighbours sent; the messages are encoded once
            # beforehand (their cost is the senders'), one per call with increasing ticks so that
            # each is accepted as new, and with an unbounded max_age so that each is used.
            hm = parse({**tick_mission(n, law), "network": {"max_age": 1e9}})
            bus = MemoryBus()
            host = RobotHost(hm, FormationRobot(hm, n // 2), bus, 1)
            calls = max(1, 2000 // n)
            payloads = {j: [envelope.encode(hm.fleet, j, 1, c, 0.3 * c, nbrs[j], tick=c)
                            for c in range(1, calls * repeat + 2)] for j in nbrs}
            k = [0]

            def host_step(host=host, bus=bus, payloads=payloads, k=k, fleet=hm.fleet) -> None:
                k[0] += 1
                tk = 10.0 + 0.3 * k[0]
                for j, p in payloads.items():
                    bus.publish(f"fleet/{fleet}/est/{j}", p[k[0] - 1])
                out = host.step(tk)
                host.publish(tk + 0.3, out, sent=tk)
                assert len(host.last_ages) == 2

            hs = _per_call(host_step, calls, repeat)
            rows.append((n, law, *tick, *hs))
    return rows


def bench_sim(missions: Sequence[tuple[str, dict]], repeat: int = 1) -> list[tuple]:
    """Per mission: the best and the median wall time of ``repeat`` runs."""
    rows = []
    app = FormationApp()
    for label, raw in missions:
        m = parse(copy.deepcopy(raw))
        walls = []
        for _ in range(repeat):
            with tempfile.TemporaryDirectory() as d:
                t0 = time.perf_counter()
                simulate(app, m, Path(d) / "run", progress=False, summarize=False)
                walls.append(time.perf_counter() - t0)
        best, med = min(walls), float(np.median(walls))
        rows.append((label, m.n_robots, m.duration, m.n_ticks, m.record.estimates, best, med,
                     m.duration / best, m.duration / med))
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5, 50, 200, 1000])
    ap.add_argument("--repeat", type=int, default=30)
    ap.add_argument("--ticks-only", action="store_true")
    ap.add_argument("--sim-repeat", type=int, default=3, help="runs of each mission (default 3)")
    args = ap.parse_args(argv)

    print("Per-robot tick, n = 3, 2 in-neighbours (us, median / p90)\n")
    print("| N | law | robot tick | host step (decode + tick + encode) |")
    print("|---|---|---|---|")
    for n, law, tm, t90, hm, h90 in bench_ticks(args.sizes, args.repeat):
        print(f"| {n} | {law} | {tm:.1f} / {t90:.1f} | {hm:.1f} / {h90:.1f} |")
    if args.ticks_only:
        return 0
    exp1 = yaml.safe_load((ROOT / "configs/experiment1.yaml").read_text())
    f100 = yaml.safe_load((ROOT / "configs/fleet100.yaml").read_text())
    uni = yaml.safe_load((ROOT / "configs/experiment1_unicycle.yaml").read_text())
    unis = yaml.safe_load((ROOT / "configs/experiment1_unicycle_saturated.yaml").read_text())
    print(f"\nfleet sim wall time (start-up excluded, recording included; best / median of "
          f"{args.sim_repeat})\n")
    print("| mission | N | mission time | ticks | record.estimates | wall | faster than real time |")
    print("|---|---|---|---|---|---|---|")
    for label, n, dur, ticks, rec, best, med, rt, rt_med in bench_sim([
        ("experiment1", exp1), ("fleet100", f100),
        ("fleet100 (estimates: all)", {**f100, "record": {"estimates": "all"}}),
        ("experiment1_unicycle", uni),
        ("experiment1_unicycle_saturated", unis),
    ], args.sim_repeat):
        print(f"| {label} | {n} | {dur:g} s | {ticks} | {rec} | {best:.2f} / {med:.2f} s "
              f"| {rt:.0f}x / {rt_med:.0f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
