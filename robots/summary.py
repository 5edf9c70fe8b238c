"""The formation part of ``summary.json``: settled and final errors, input peaks, convergence times."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from robots.mission import Mission
from runtime.runs import load_run

ERRORS = ("centroid_error", "formation_error", "estimation_error")
CONVERGED_BELOW = 0.01  # [m]: "converged" means staying below 1 cm from then on


def settle_window(duration: float) -> float:
    """Length of the final window over which 'settled' values are taken: the last 10 % [s]."""
    return 0.1 * duration


def time_to_stay_below(t: np.ndarray, y: np.ndarray, level: float) -> float | None:
    """First time after which y stays below level until the end (None if it never does)."""
    above = np.nonzero(~(y < level))[0]
    if above.size == 0:
        return float(t[0])
    last = above[-1]
    return float(t[last + 1]) if last + 1 < t.size else None


def _nan(fn: Any, y: np.ndarray) -> float:
    """``fn`` (np.nanmax, np.nanmean) of y; NaN, without a warning, when no value is known."""
    return float(fn(y)) if np.isfinite(y).any() else float("nan")


def fmt(value: float) -> str:
    """A headline number: 'unknown' for NaN, never a made-up 0."""
    return "unknown" if value is None or not np.isfinite(value) else f"{value:.3g}"


def error_stats(t: np.ndarray, y: np.ndarray, duration: float) -> dict[str, Any]:
    window = t >= t[-1] - settle_window(duration)
    return {
        "initial": float(y[0]),
        "peak": _nan(np.nanmax, y),
        "final": float(y[-1]),
        "settled_mean": _nan(np.nanmean, y[window]),
        "settled_max": _nan(np.nanmax, y[window]),
        "time_below_1cm": time_to_stay_below(t, y, CONVERGED_BELOW),
    }


def recovery(run_dir: Path, t: np.ndarray, err: np.ndarray) -> list[dict[str, Any]]:
    """For each restart after a kill: how long the fleet's estimation error took to return below
    its level just before the kill (None if it never did)."""
    from runtime.runs import read_messages

    path = run_dir / "run.mcap"
    events = [m for _, _, m in read_messages(path, topics=["/faults/events"])]
    out: list[dict[str, Any]] = []
    killed: dict[int, float] = {}
    for ev in events:
        if ev["kind"] == "kill":
            killed[ev["robot"]] = ev["t"]
        elif ev["kind"] == "restart" and ev["robot"] in killed:
            t_kill, t_back = killed.pop(ev["robot"]), ev["t"]
            before = t < t_kill - 1e-9
            pre = float(err[before][-1]) if before.any() else float("nan")
            after = np.nonzero((t >= t_back) & (err <= pre))[0]
            at = float(t[after[0]]) if after.size else None
            # The restarted robot's real first tick: recovery is timed from it, and the part of the
            # recovery that was the restart itself (process start, resume) is reported apart.
            ticks = [m["t"] for _, _, m in read_messages(path, topics=[f"/robot/{ev['robot']}/state"])
                     if m["t"] >= t_back - 1e-9]
            first = float(ticks[0]) if ticks else None
            out.append({"robot": ev["robot"], "killed_at": t_kill, "restarted_at": t_back,
                        "first_tick_at": first, "restart_delay": None if first is None else first - t_back,
                        "recovery_after_first_tick": None if at is None or first is None else max(0.0, at - first),
                        "pre_fault_error": pre, "recovered_at": at,
                        "recovery_time": None if at is None else at - t_back,
                        "peak_after_restart": float(np.nanmax(err[t >= t_back])) if (t >= t_back).any() else None})
    return out


def summarize(mission: Mission, run_dir: Path) -> dict[str, Any]:
    m = load_run(run_dir).channel("/fleet/metrics")
    t = m["t"]
    out: dict[str, Any] = {"errors": {k: error_stats(t, m[k], mission.duration) for k in ERRORS}}
    norms = m["input_norms"]
    per_robot = np.array([_nan(np.nanmax, norms[:, i]) for i in range(norms.shape[1])])
    out["inputs"] = {
        "peak": _nan(np.nanmax, per_robot),
        "peak_per_robot": [float(v) for v in per_robot],
        "law": mission.law.kind,
        "bound": mission.max_speed,
        "bound_exceeded_ticks": (int(np.sum(np.nanmax(norms, axis=1) > mission.max_speed + 1e-12))
                                 if mission.max_speed is not None else None),
    }
    if any(f.kind == "restart" for f in mission.robot_faults.faults):
        out["recovery"] = recovery(run_dir, t, m["estimation_error"])
    settled = {k: out["errors"][k]["settled_max"] for k in ERRORS}
    out["headline"] = [
        "settled (max over last 10%): centroid {} m, formation {} m, estimation {} m".format(
            fmt(settled["centroid_error"]), fmt(settled["formation_error"]), fmt(settled["estimation_error"])),
        "final: centroid {} m, formation {} m, estimation {} m; peak input {} m/s".format(
            fmt(out["errors"]["centroid_error"]["final"]), fmt(out["errors"]["formation_error"]["final"]),
            fmt(out["errors"]["estimation_error"]["final"]), fmt(out["inputs"]["peak"])),
    ]
    return out
