"""``fleet plot --animate``: an animation of a run for slides and papers.

Drawn from the run's JSON channels (as the figures are): every robot's path so far and its
body (an arrow along its heading for unicycles), the desired formation now (the polygon of
the desired positions), the communication graph in force (grey) and the edges whose
estimate was used at that tick (coloured by the sender), the arena's walls when the plant
has an arena, and the mission time. Writes MP4 when ffmpeg is on the PATH (matplotlib's
FFMpegWriter), a GIF otherwise (PillowWriter). 2-D missions only; 3-D runs draw x and y.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from runtime.errors import FleetError
from runtime.runs import read_messages

MAX_FRAMES = 200


def animation_frames(n_ticks: int, every: int | None) -> list[int]:
    """The ticks drawn: every ``every``-th (default: about MAX_FRAMES frames), the last always."""
    if every is None:
        every = max(1, math.ceil(n_ticks / MAX_FRAMES))
    if every < 1:
        raise FleetError(f"--every: must be >= 1, got {every}")
    ticks = list(range(0, n_ticks, every))
    if ticks and ticks[-1] != n_ticks - 1:
        ticks.append(n_ticks - 1)
    return ticks


def _load(run_dir: Path) -> dict[str, Any]:
    import yaml

    raw = yaml.safe_load((run_dir / "mission.yaml").read_text()) if (run_dir / "mission.yaml").is_file() else {}
    pos: dict[int, dict[float, list[float]]] = {}
    heading: dict[int, dict[float, float | None]] = {}
    ref: dict[float, list[float]] = {}
    topo: dict[float, dict[str, Any]] = {}
    for topic, t, msg in read_messages(run_dir / "run.mcap"):
        t = round(t, 9)
        if topic.endswith("/state") and topic.startswith("/robot/"):
            i = int(topic.split("/")[2])
            pos.setdefault(i, {})[t] = msg["true_position"]
            heading.setdefault(i, {})[t] = msg.get("heading")
        elif topic == "/fleet/reference":
            ref[t] = msg["desired_positions"]
        elif topic == "/fleet/topology":
            topo[t] = msg
    times = sorted(ref)
    if not times:
        raise FleetError(f"{run_dir / 'run.mcap'}: no /fleet/reference message: nothing to animate")
    return {"raw": raw, "pos": pos, "heading": heading, "ref": ref, "topo": topo, "times": times}


def animate(run_dir: Path, out: Path, fps: float = 10.0, every: int | None = None) -> tuple[Path, int]:
    """Write the animation of ``run_dir`` to ``out`` (suffix replaced by .mp4 or .gif);
    return the file written and its number of frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FFMpegWriter, PillowWriter

    if not (fps > 0):
        raise FleetError(f"--fps: must be > 0, got {fps:g}")
    data = _load(run_dir)
    times = data["times"]
    ticks = animation_frames(len(times), every)
    n = 1 + max(data["pos"], default=-1)
    colors = plt.get_cmap("tab10")
    arena = None
    plant = data["raw"].get("plant") or {}
    if isinstance(plant, dict) and plant.get("arena"):
        from robots.arenas import ARENAS

        arena = ARENAS.get(str(plant["arena"]))
    # bounds: everything that will be drawn
    pts = [np.asarray(p, dtype=float)[:2] for d in data["pos"].values() for p in d.values() if p is not None]
    pts += [np.asarray(v, dtype=float).reshape(-1, len(pts[0]) if pts else 2)[:, :2] for v in data["ref"].values()]
    allp = np.vstack([np.atleast_2d(p) for p in pts])
    allp = allp[np.isfinite(allp).all(axis=1)]
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    if arena is not None:
        x0, y0, x1, y1 = arena.bounds()
        lo, hi = np.minimum(lo, [x0, y0]), np.maximum(hi, [x1, y1])
    pad = 0.05 * float(max(hi - lo)) + 0.05
    fig, ax = plt.subplots(figsize=(6.4, 6.4 * min(1.6, max(0.5, (hi[1] - lo[1] + 2 * pad) / (hi[0] - lo[0] + 2 * pad)))))
    ax.set_aspect("equal")
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if arena is not None:
        for x0, y0, x1, y1 in arena.segments():
            ax.plot([x0, x1], [y0, y1], color="0.25", lw=2.0)
    scale = 0.03 * float(max(hi - lo) + 2 * pad)
    paths = [ax.plot([], [], color=colors(i % 10), lw=1.2, alpha=0.8)[0] for i in range(n)]
    bodies = [ax.plot([], [], "o", color=colors(i % 10), ms=7, zorder=5)[0] for i in range(n)]
    arrows: list[Any] = [None] * n
    desired = ax.plot([], [], "--", color="0.3", lw=1.0, label="desired formation")[0]
    desired_pts = ax.plot([], [], "x", color="0.3", ms=6)[0]
    force = ax.plot([], [], color="0.6", lw=0.8, alpha=0.7, label="graph in force")[0]
    used = ax.plot([], [], color="tab:green", lw=1.6, alpha=0.9, label="estimate used")[0]
    title = ax.set_title("")
    ax.legend(loc="upper left", fontsize=8)
    pos_arr: dict[int, tuple[list[float], np.ndarray]] = {}
    for i, d in data["pos"].items():
        ts = sorted(d)
        pos_arr[i] = (ts, np.array([np.asarray(d[t], dtype=float)[:2] for t in ts]))

    def upto(i: int, t: float) -> np.ndarray:
        ts, arr = pos_arr.get(i, ([], np.zeros((0, 2))))
        k = int(np.searchsorted(ts, t + 1e-9))
        return arr[:k]

    def draw(k: int) -> list[Any]:
        t = times[k]
        now = np.full((n, 2), np.nan)
        for i in range(n):
            p = upto(i, t)
            paths[i].set_data(p[:, 0], p[:, 1]) if len(p) else paths[i].set_data([], [])
            if len(p):
                now[i] = p[-1]
                bodies[i].set_data([p[-1, 0]], [p[-1, 1]])
            if arrows[i] is not None:
                arrows[i].remove()
                arrows[i] = None
            th = data["heading"].get(i, {}).get(t)
            if th is not None and np.isfinite(now[i]).all():
                arrows[i] = ax.arrow(now[i, 0], now[i, 1], 1.2 * scale * math.cos(th), 1.2 * scale * math.sin(th),
                                     width=0.15 * scale, color=colors(i % 10), length_includes_head=True, zorder=6)
        d = np.asarray(data["ref"][t], dtype=float).reshape(n, -1)[:, :2]
        ring = np.vstack([d, d[:1]])
        desired.set_data(ring[:, 0], ring[:, 1])
        desired_pts.set_data(d[:, 0], d[:, 1])
        topo = data["topo"].get(t, {"edges": [], "used": []})

        def segs(edges: list[list[int]]) -> tuple[list[float], list[float]]:
            xs: list[float] = []
            ys: list[float] = []
            for j, i in edges:
                if np.isfinite(now[j]).all() and np.isfinite(now[i]).all():
                    xs += [now[j, 0], now[i, 0], np.nan]
                    ys += [now[j, 1], now[i, 1], np.nan]
            return xs, ys

        force.set_data(*segs(topo.get("edges", [])))
        used.set_data(*segs(topo.get("used", [])))
        title.set_text(f"{data['raw'].get('name', run_dir.name)}   t = {t:6.1f} s")
        return [*paths, *bodies, desired, desired_pts, force, used, title]

    mp4 = shutil.which("ffmpeg") is not None and FFMpegWriter.isAvailable()
    target = out.with_suffix(".mp4" if mp4 else ".gif")
    target.parent.mkdir(parents=True, exist_ok=True)
    rate: Any = fps  # frames per second (a float is fine for both writers)
    writer = FFMpegWriter(fps=rate, bitrate=1800) if mp4 else PillowWriter(fps=rate)
    try:
        with writer.saving(fig, str(target), dpi=100):
            for k in ticks:
                draw(k)
                writer.grab_frame()
    except OSError as exc:
        raise FleetError(f"{target}: cannot write the animation ({exc.strerror or exc})") from None
    finally:
        plt.close(fig)
    return target, len(ticks)
