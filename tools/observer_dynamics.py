"""Simulate a mission (as ``fleet sim`` does) and print what docs/algorithm.md measures.

    python tools/observer_dynamics.py configs/experiment1.yaml --set network.loss=1.0

Prints, from the recording: each robot's own-estimate error ||x_i - ^i x_i|| at ``--at``
next to (1 - T k_o)^k ||x_i(0) - ^i x_i(0)||, the largest difference between the two
error vectors over the run, and the RMS and peak of the centroid and formation errors
over the whole mission and while the reference moves (from ``--moving-from`` on).
``--set PATH=VALUE`` overrides a mission field as a campaign does (VALUE is YAML).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

from robots.app import FormationApp
from robots.mission import parse
from runtime.campaign import set_path
from runtime.missionfile import read_yaml
from runtime.runs import load_run
from runtime.sim import simulate


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission", type=Path)
    ap.add_argument("--set", action="append", default=[], metavar="PATH=VALUE")
    ap.add_argument("--at", type=float, default=3.0, help="time of the own-estimate errors [s]")
    ap.add_argument("--moving-from", type=float, default=30.0,
                    help="start of the 'while moving' window [s] (the reference must also move)")
    ap.add_argument("--out", type=Path, help="run directory (default: a temporary one)")
    args = ap.parse_args(argv)

    raw = read_yaml(args.mission)
    for item in args.set:
        path, sep, value = item.partition("=")
        if not sep:
            ap.error(f"--set {item!r}: expected PATH=VALUE")
        set_path(raw, path, yaml.safe_load(value))
    mission = parse(raw, str(args.mission))
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = args.out or Path(tmp) / "run"
        simulate(FormationApp(), mission, run_dir, progress=False)
        report(mission, load_run(run_dir), args.at, args.moving_from)
    return 0


def report(mission, run, at: float, moving_from: float) -> None:  # type: ignore[no-untyped-def]
    N, T, ko = mission.n_robots, mission.sample_time, mission.gains.observer
    own, t = [], None
    for i in range(N):
        s = run.channel(f"/robot/{i}/state")
        own.append(np.asarray(s["true_position"]) - np.asarray(s["own_estimate"]))
        t = s["t"]
    e = np.array(own)  # (N, K, n)
    k = np.rint(t / T).astype(int)
    geo = (1.0 - T * ko) ** k[None, :, None] * e[:, :1, :]
    ka = int(np.argmin(np.abs(t - at)))
    norms = np.linalg.norm(e[:, ka], axis=1)
    pred = np.linalg.norm(geo[:, ka], axis=1)
    print(f"own-estimate error at t = {t[ka]:g} s (tick {k[ka]}), per robot [m]: "
          + " ".join(f"{v:.4f}" for v in norms))
    print("(1 - T k_o)^k times the initial one [m]:                 " + " ".join(f"{v:.4f}" for v in pred))
    print(f"max over robots and ticks of |e_ii - (1 - T k_o)^k e_ii(0)|: {np.abs(e - geo).max():.3g} m")
    m = run.channel("/fleet/metrics")
    tm = m["t"]
    speed = np.array([np.linalg.norm(mission.reference.sample(float(x)).ds1d) for x in tm])
    moving = (speed > 0.0) & (tm >= moving_from)
    for name in ("centroid_error", "formation_error"):
        y = np.asarray(m[name])
        line = f"{name}: RMS {np.sqrt(np.mean(y ** 2)):.4g} m, peak {y.max():.4g} m"
        if moving.any():
            ym = y[moving]
            line += (f"; while moving ({tm[moving][0]:g}-{tm[moving][-1]:g} s): RMS "
                     f"{np.sqrt(np.mean(ym ** 2)):.4g} m, peak {ym.max():.4g} m")
        print(line)


if __name__ == "__main__":
    sys.exit(main())
