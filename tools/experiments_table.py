"""The table of docs/experiments.md from run directories: steady-state errors per run.

For each run directory: the settled (mean over the last 10 % of the mission) centroid
and formation errors, each robot's estimation error ||x - x_hat_i|| (mean over robots,
and the worst robot), the same against the robots' measured positions (their own
localization: what the paper could measure), the stacked estimation error of eq. 10,
and, for unicycles, the mean localization error.

    python tools/experiments_table.py runs/campaigns/experiment1-unicycle/*/ runs/e2u
    python tools/experiments_table.py --moving runs/campaigns/experiment1-unicycle/*/

With --moving: the errors while the centroid travels the same part of the path at
every speed: from MOVING_FROM metres of path (the first corner of experiment 1's U,
after the straight start) to the end of the path (when the robots come to rest, the
last 10 % of the mission no longer depends on the speed). The table gives the window's
times, which depend on the speed.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from runtime.runs import load_run  # noqa: E402

MOVING_FROM = 1.5  # [m] of path: where experiment 1's first corner begins


def row(run_dir: Path) -> dict[str, float | str]:
    run = load_run(run_dir)
    m = run.channel("/fleet/metrics")
    t = m["t"]
    window = t >= t[-1] - 0.1 * (t[-1] - t[0])
    per_robot = m["estimation_errors"][window]  # (K, N)
    # What the paper could measure: estimates against the robots' own localization (the
    # measured positions), not against a ground truth it did not have.
    ids = run.robot_ids()
    states = {i: run.channel(f"/robot/{i}/state") for i in ids}
    meas = np.stack([states[i]["measured_position"] for i in ids], axis=1)  # (K, N, n)
    vs_meas = []
    for i in ids:
        est = states[i].get("estimate")
        if est is not None and est.ndim == 2 and np.isfinite(est).any():
            e = est.reshape(est.shape[0], len(ids), -1)
            vs_meas.append(np.sqrt(((e - meas) ** 2).sum(axis=(1, 2)))[window])
    loc = []
    for i in run.robot_ids():
        st = run.channel(f"/robot/{i}/state")
        est, true = st.get("plant.est_pose"), st.get("plant.true_pose")
        if est is not None and true is not None and est.ndim == 2:
            loc.append(np.hypot(*(est[:, :2] - true[:, :2]).T)[window[: est.shape[0]]])
    return {
        "run": run.mission.get("name", run_dir.name) + f" [{run_dir.name}]",
        "centroid": float(np.mean(m["centroid_error"][window])),
        "formation": float(np.mean(m["formation_error"][window])),
        "est_robot_mean": float(np.mean(per_robot)),
        "est_robot_max": float(np.max(np.mean(per_robot, axis=0))),
        "stacked": float(np.mean(m["estimation_error"][window])),
        "localization": float(np.mean(np.concatenate(loc))) if loc else float("nan"),
        "est_vs_measured": float(np.mean(np.concatenate(vs_meas))) if vs_meas else float("nan"),
        "peak_input": float(np.nanmax(m["input_norms"])),
    }


def moving_row(run_dir: Path) -> str:
    from robots.mission import parse
    from runtime.missionfile import read_yaml

    run = load_run(run_dir)
    m = run.channel("/fleet/metrics")
    t = m["t"]
    mission = parse(read_yaml(run_dir / "mission.yaml"))
    c = mission.reference.centroid
    end = c.end_time
    s = np.array([c.profile.at(float(v))[0] for v in t])
    w = (s >= MOVING_FROM) & (t <= end)
    return (f"| {run.mission.get('name')} [{run_dir.name}] | {t[w][0]:.1f}-{end:.1f} | "
            f"{100 * m['formation_error'][w].mean():.2f} | "
            f"{100 * m['formation_error'][w].max():.2f} | {100 * m['centroid_error'][w].mean():.2f} | "
            f"{100 * np.nanmean(m['estimation_errors'][w]):.2f} |")


def main(argv: list[str]) -> int:
    if argv and argv[0] == "--moving":
        print("| run | window (path from 1.5 m to its end) [s] | formation mean [cm] | formation max [cm] | centroid mean [cm] | "
              "estimation per robot mean [cm] |")
        print("|---|---|---|---|---|---|")
        for d in argv[1:]:
            print(moving_row(Path(d)))
        return 0
    print("| run | centroid [cm] | formation [cm] | estimation per robot, mean / worst [cm] | "
          "estimation per robot vs localization [cm] | stacked (eq. 10) [cm] | localization [cm] | peak input [m/s] |")
    print("|---|---|---|---|---|---|---|---|")
    for d in argv:
        r = row(Path(d))
        print(f"| {r['run']} | {100 * r['centroid']:.2f} | {100 * r['formation']:.2f} | "
              f"{100 * r['est_robot_mean']:.2f} / {100 * r['est_robot_max']:.2f} | {100 * r['est_vs_measured']:.2f} | "
              f"{100 * r['stacked']:.2f} | "
              f"{100 * r['localization']:.2f} | {r['peak_input']:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
