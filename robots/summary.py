"""The formation part of ``summary.json``: settled and final errors, input peaks, convergence
times, and (unicycle plants) the contacts of the bodies with walls and with each other."""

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


def contacts(mission: Mission, run_dir: Path) -> dict[str, Any] | None:
    """What held the unicycles' bodies back, from each robot's per-tick ``plant.contact``
    (None for a plant without bodies).

    A contact tick is a record whose step touched a wall, an obstacle or a robot; an event
    is a robot's contact tick whose previous record had none (a robot pressed against a
    wall for 10 s is one event of about 33 ticks). ``known`` is False when the recording
    holds no contact field (then every count is None: unknown, not zero).
    """
    if mission.plant.model != "unicycle":
        return None
    from runtime.runs import read_messages

    n = mission.n_robots
    topics = {f"/robot/{i}/state": i for i in range(n)}
    wall = [0] * n
    robot = [0] * n
    ticks = [0] * n
    events = [0] * n
    first: list[float | None] = [None] * n
    pairs: set[tuple[int, int]] = set()
    prev = [False] * n
    seen = 0
    for topic, _t, msg in read_messages(run_dir / "run.mcap", topics=list(topics)):
        c = (msg.get("plant") or {}).get("contact")
        if c is None:
            continue
        seen += 1
        i = topics[topic]
        on = bool(c.get("wall")) or bool(c.get("robots"))
        wall[i] += bool(c.get("wall"))
        robot[i] += bool(c.get("robots"))
        for j in c.get("robots") or ():
            pairs.add((min(i, int(j)), max(i, int(j))))
        if on:
            ticks[i] += 1
            if not prev[i]:
                events[i] += 1
                if first[i] is None:
                    first[i] = float(msg["t"])
        prev[i] = on
    if seen == 0:
        return {"known": False, "events": None, "ticks": None, "wall_ticks": None,
                "robot_ticks": None, "robots": None, "pairs": None, "first_at": None,
                "per_robot": None}
    firsts = [f for f in first if f is not None]
    return {
        "known": True,
        "events": sum(events),
        "ticks": sum(ticks),
        "wall_ticks": sum(wall),
        "robot_ticks": sum(robot),
        "robots": [i for i in range(n) if ticks[i]],
        "pairs": [list(p) for p in sorted(pairs)],
        "first_at": min(firsts) if firsts else None,
        "per_robot": [{"robot": i, "events": events[i], "ticks": ticks[i], "wall_ticks": wall[i],
                       "robot_ticks": robot[i], "first_at": first[i]} for i in range(n)],
    }


def contact_line(c: dict[str, Any]) -> str:
    """The headline line of :func:`contacts`."""
    if not c["known"]:
        return "contacts: unknown (the recording has no contact field)"
    if c["events"] == 0:
        return "contacts: none (no body was held back by a wall, an obstacle or another robot)"
    return ("contacts: {} (robots {}; {} robot-ticks held by walls or obstacles, {} by another robot; "
            "first at {:g} s): commands drove bodies into walls or robots").format(
        c["events"], c["robots"], c["wall_ticks"], c["robot_ticks"], c["first_at"])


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
    touched = contacts(mission, run_dir)
    if touched is not None:
        out["contacts"] = touched
        out["headline"].append(contact_line(touched))
    return out
