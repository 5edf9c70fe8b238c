"""``fleet table``: the tables of docs/experiments.md from run directories.

For each run directory, :func:`steady_row` gives the settled (mean over the last 10 %
of the mission) centroid and formation errors, each robot's estimation error
||x - x_hat_i|| (mean over robots, and the worst robot), the same against the robots'
measured positions (their own localization: what the paper could measure), the
stacked estimation error of eq. 10, the mean localization error of unicycles and the
peak input. :func:`moving_row` gives the errors while the centroid travels, from
:data:`MOVING_FROM` metres of path (or ``start`` [s]) to the end of its path.

Robots that were down (killed, not yet restarted) have no records for a while: every
per-robot series is matched to the fleet's ticks by time, and a robot contributes to
a mean only at the ticks it recorded. A value with no sample is NaN (``nan`` in the
table), never 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from runtime.errors import FleetError
from runtime.runs import load_run

STEADY_HEADER = ("| run | centroid [cm] | formation [cm] | estimation per robot, mean / worst [cm] | "
                 "estimation per robot vs localization [cm] | stacked (eq. 10) [cm] | localization [cm] | "
                 "peak input [m/s] |")
MOVING_HEADER = ("| run | window [s] | formation mean [cm] | formation max [cm] | centroid mean [cm] | "
                 "estimation per robot mean [cm] |")
MOVING_FROM = 1.4
"""[m] of path: the moving window starts there (where experiment 1's semicircle begins, after the
straight start), so every speed is measured over the same stretch of the path, to its end."""


def _mean(values: np.ndarray) -> float:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def _max(values: np.ndarray) -> float:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.max()) if v.size else float("nan")


def _on_ticks(t_fleet: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` (rows at times ``t``) placed on the fleet's ticks; NaN rows where none was recorded."""
    values = np.asarray(values, dtype=float)
    out = np.full((t_fleet.size,) + values.shape[1:], np.nan)
    idx = np.searchsorted(t_fleet, t)
    ok = (idx < t_fleet.size) & (np.abs(t_fleet[np.minimum(idx, t_fleet.size - 1)] - t) < 1e-6)
    out[idx[ok]] = values[ok]
    return out


def _metrics(run: Any, run_dir: Path) -> dict[str, np.ndarray]:
    if not run.has("/fleet/metrics"):
        raise FleetError(f"{run_dir}: the recording has no /fleet/metrics (no tick was recorded)")
    m = run.channel("/fleet/metrics")
    if m["t"].size == 0:
        raise FleetError(f"{run_dir}: the recording has no tick")
    return m


def _label(run: Any, run_dir: Path) -> str:
    return f"{run.mission.get('name', run_dir.name)} [{run_dir.name}]"


def steady_row(run_dir: Path) -> dict[str, Any]:
    run = load_run(run_dir)
    m = _metrics(run, run_dir)
    t = m["t"]
    window = t >= t[-1] - 0.1 * (t[-1] - t[0])
    per_robot = np.asarray(m["estimation_errors"], dtype=float)[window]  # (K, N), NaN where down
    ids = run.robot_ids()
    states = {i: run.channel(f"/robot/{i}/state") for i in ids}
    # What the paper could measure: estimates against the robots' own localization (the
    # measured positions), not against a ground truth it did not have.
    meas = np.stack([_on_ticks(t, states[i]["t"], states[i]["measured_position"]) for i in ids], axis=1)
    vs_meas = []
    loc = []
    for i in ids:
        st = states[i]
        est = st.get("estimate")
        if est is not None and est.dtype != object and est.ndim == 2 and np.isfinite(est).any():
            e = _on_ticks(t, st["t"], est).reshape(t.size, len(ids), -1)
            vs_meas.append(np.sqrt(((e - meas) ** 2).sum(axis=(1, 2)))[window])
        ep, tp = st.get("plant.est_pose"), st.get("plant.true_pose")
        if ep is not None and tp is not None and ep.dtype != object and ep.ndim == 2:
            d = np.hypot(*(ep[:, :2] - tp[:, :2]).T)
            loc.append(_on_ticks(t, st["t"], d)[window])
    return {
        "run": _label(run, run_dir),
        "centroid": _mean(m["centroid_error"][window]),
        "formation": _mean(m["formation_error"][window]),
        "est_robot_mean": _mean(per_robot),
        "est_robot_max": _max(np.array([_mean(per_robot[:, k]) for k in range(per_robot.shape[1])])),
        "stacked": _mean(m["estimation_error"][window]),
        "localization": _mean(np.concatenate(loc)) if loc else float("nan"),
        "est_vs_measured": _mean(np.concatenate(vs_meas)) if vs_meas else float("nan"),
        "peak_input": _max(m["input_norms"]),
    }


def moving_row(run_dir: Path, start: float | None = None) -> dict[str, Any]:
    """The errors while the centroid travels: from ``start`` [s], or by default from
    :data:`MOVING_FROM` metres of path, to the end of the path."""
    from robots.mission import parse

    run = load_run(run_dir)
    m = _metrics(run, run_dir)
    t = m["t"]
    c = parse(run.mission, str(run_dir / "mission.yaml")).reference.centroid
    end = c.end_time
    if start is None:
        s_path = np.array([c.profile.at(float(v))[0] for v in t])
        w = (s_path >= MOVING_FROM) & (t <= end)
    else:
        w = (t >= start) & (t <= end)
    return {
        "run": _label(run, run_dir), "path_end": float(end),
        "window_start": float(t[w][0]) if w.any() else float("nan"),
        "formation_mean": _mean(m["formation_error"][w]), "formation_max": _max(m["formation_error"][w]),
        "centroid_mean": _mean(m["centroid_error"][w]),
        "est_robot_mean": _mean(np.asarray(m["estimation_errors"], dtype=float)[w]),
    }


def _cm(v: float) -> str:
    return f"{100 * v:.2f}" if np.isfinite(v) else "nan"


def table(run_dirs: Sequence[Path], *, moving: bool = False, start: float | None = None) -> str:
    """The markdown table of the runs (steady state, or with ``moving`` while the centroid travels)."""
    if moving:
        lines = [MOVING_HEADER, "|---|---|---|---|---|---|"]
        for d in run_dirs:
            r = moving_row(Path(d), start)
            lines.append(f"| {r['run']} | {r['window_start']:.1f}-{r['path_end']:.1f} | {_cm(r['formation_mean'])} | "
                         f"{_cm(r['formation_max'])} | {_cm(r['centroid_mean'])} | {_cm(r['est_robot_mean'])} |")
        return "\n".join(lines) + "\n"
    lines = [STEADY_HEADER, "|---|---|---|---|---|---|---|---|"]
    for d in run_dirs:
        r = steady_row(Path(d))
        peak = f"{r['peak_input']:.3f}" if np.isfinite(r["peak_input"]) else "nan"
        lines.append(f"| {r['run']} | {_cm(r['centroid'])} | {_cm(r['formation'])} | "
                     f"{_cm(r['est_robot_mean'])} / {_cm(r['est_robot_max'])} | {_cm(r['est_vs_measured'])} | "
                     f"{_cm(r['stacked'])} | {_cm(r['localization'])} | {peak} |")
    return "\n".join(lines) + "\n"
