"""The paper's figures, drawn from a recorded run.

Reads a run directory with :func:`runtime.runs.load_run` and writes PNG files in
the style of section 7 of Antonelli et al.:

- ``paths.png`` (Fig. 3 and 8): true paths (thick), the whole team's paths as
  estimated by one robot (thin), the desired centroid path and the desired
  formation at a few instants;
- ``estimation_error.png`` (Fig. 4 and 11): the norm of the stacked estimation
  error of eq. (10) (thick) and of each robot's component ``x - ^i x_hat`` (thin);
- ``task_errors.png`` (Fig. 5 and 10): components of the centroid error
  ``sigma_1,d - sigma_1`` (eq. 3) and the formation error ``sigma_2,d - sigma_2``
  (eq. 5);
- ``inputs.png`` (Fig. 6): the norm of each robot's velocity input ``u_i``;
- ``formation.png`` (Fig. 9): desired (thin) and actual (thick) components of
  sigma_2 (eq. 5).

Every time plot leaves a gap where a robot was down (a kill until its restart, or
samples more than one sample time apart: :func:`gapped`) and marks the run's events
(:func:`run_events`): kills, restarts, stalls, blocks and deviations (bias, slip,
map_offset) from ``/faults/events``,
topology switches from the mission's topology schedule, and formation switches and
blends from its formation schedule. ``paths.png`` draws the arena's walls when the
plant has one. Legends name every robot (in columns for large fleets).

Figures are drawn on matplotlib ``Figure`` objects with the Agg canvas, so the
global pyplot state and the user's backend are never touched.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Colormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from runtime.runs import Run, load_run

__all__ = ["FIGURES", "Event", "down_intervals", "gapped", "make_figures", "plot_run", "run_events"]

FIGURES: tuple[str, ...] = ("paths.png", "estimation_error.png", "task_errors.png", "inputs.png", "formation.png",
           "localization.png")

_AXES = "xyz"
_DPI = 150
_THICK = 2.4
_THIN = 0.9
_MAX_LEGEND = 10
_SNAPSHOTS = 4
_STYLES = ("-", "--", ":")
_MAX_ROBOTS_LISTED = 40
"""Legends name every robot up to this many (in columns); beyond, one entry says how colour maps to id."""
_LEGEND_ROWS = 20


# -- reading the run -------------------------------------------------------------


class _Data:
    """The parts of a run that the figures use, with N and n resolved."""

    def __init__(self, run: Run, observer: int | None) -> None:
        self.run = run
        mission = run.mission
        self.name = str(mission.get("name") or run.dir.name)
        self.ids = run.robot_ids()
        self.states = {i: run.channel(f"/robot/{i}/state") for i in self.ids}
        self.reference = run.channel("/fleet/reference") if run.has("/fleet/reference") else None
        self.metrics = run.channel("/fleet/metrics") if run.has("/fleet/metrics") else None
        raw = mission.get("robots")
        robots: dict[str, Any] = raw if isinstance(raw, dict) else {}
        self.n = _int_or(robots.get("dims"), self._infer_dims())
        self.N = _int_or(robots.get("count"), len(self.ids) or self._infer_count())
        if observer is None:
            observer = self.ids[0] if self.ids else 0
        self.observer = observer
        T = mission.get("sample_time")
        self.T = float(T) if isinstance(T, int | float) and not isinstance(T, bool) and T > 0 else None
        self.events = run_events(run)
        self.t_end = _t_end(self)
        self.down = down_intervals(self.events, self.t_end)
        plant = mission.get("plant")
        self.arena = None
        if isinstance(plant, dict) and plant.get("arena") is not None:
            from robots.arenas import ARENAS

            self.arena = ARENAS.get(str(plant.get("arena")))

    def robot_series(self, i: int, t: np.ndarray, y: np.ndarray, state: bool = True
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Robot i's series with breaks where it was down (see :func:`gapped`); ``state``: the
        samples come from its own ``/robot/<i>/state`` records (which may be marked down)."""
        marked = _marked_down(self.states[i]) if state and i in self.states else None
        return gapped(t, y, self.T, self.down.get(i, ()), marked)

    def _infer_dims(self) -> int:
        for state in self.states.values():
            pos = state.get("true_position")
            if pos is not None and pos.ndim == 2:
                return int(pos.shape[1])
        if self.reference is not None:
            s1 = self.reference.get("sigma1_d")
            if s1 is not None and s1.ndim == 2:
                return int(s1.shape[1])
        return 2

    def _infer_count(self) -> int:
        if self.reference is not None:
            d = self.reference.get("desired_positions")
            if d is not None and d.ndim == 2:
                return int(d.shape[1]) // max(self.n, 1)
        return 0

    def field(self, source: dict[str, np.ndarray] | None, name: str, width: int | None = None) -> np.ndarray | None:
        """A recorded field, or None if absent, entirely null or of the wrong width."""
        if source is None:
            return None
        values = source.get(name)
        if values is None or values.dtype == object or values.size == 0 or np.isnan(values).all():
            return None
        if width is not None and (values.ndim != 2 or values.shape[1] != width):
            return None
        return values


def _int_or(value: Any, fallback: int) -> int:
    if isinstance(value, int) and not isinstance(value, bool) and value > 0:
        return value
    return fallback


# -- events and dead intervals ---------------------------------------------------------


@dataclass(frozen=True)
class Event:
    """Something that happened in a run, drawn on every time plot.

    kind: ``kill`` | ``restart`` | ``stall`` | ``block`` | ``bias`` | ``slip`` |
    ``map_offset`` | ``topology`` | ``formation`` (and any other kind recorded on
    ``/faults/events``); t: when [s]; end: when an interval event (a stall, a block, a
    deviation, a formation blend) ends [s], else None; robot:
    the robot concerned, None for the whole fleet; label: what the legend says.
    """

    kind: str
    t: float
    end: float | None = None
    robot: int | None = None
    label: str = ""


# Marker styles: (colour, line style); intervals are drawn as bands of the colour.
_EVENT_STYLE = {
    "kill": ("tab:red", "-"),
    "restart": ("tab:green", "-"),
    "stall": ("tab:orange", "-"),
    "block": ("tab:brown", "-"),
    "bias": ("tab:olive", "-"),
    "slip": ("tab:cyan", "-"),
    "map_offset": ("tab:pink", "-"),
    "topology": ("0.45", ":"),
    "formation": ("tab:purple", "--"),
}
_EVENT_NAMES = {
    "kill": "robot killed",
    "restart": "robot restarted",
    "stall": "robot stalled",
    "block": "robot blocked",
    "bias": "robot biased",
    "slip": "robot slipping",
    "map_offset": "robot on a shifted map",
    "topology": "topology switch",
    "formation": "formation switch / blend",
}
_TIME_EPS = 1e-9
_WINDOWED = ("stall", "block", "bias", "slip", "map_offset")
"""Faults that last a while: drawn as a band to their ``<kind>_end`` event (or their window's end)."""


def _schedule_events(mission: Any) -> list[Event]:
    """Topology switches and formation switches/blends of a parsed mission."""
    out: list[Event] = []
    topo = getattr(mission, "topology", None)
    for t in list(getattr(topo, "times", ()))[1:]:
        out.append(Event("topology", float(t), label=f"topology switch at {float(t):g} s"))
    ref = getattr(mission, "reference", None)
    form = getattr(ref, "formation", None)
    for e in list(getattr(form, "entries", ()))[1:]:
        at, blend = float(e.at), float(getattr(e, "blend", 0.0))
        out.append(Event("formation", at, at + blend if blend > 0 else None,
                         label=f"formation {getattr(e, 'kind', '')} from {at:g} s".strip()))
    return out


def _raw_schedule_events(raw: Mapping[str, Any]) -> list[Event]:
    """The same from an unparsed mission mapping (a mission the app cannot load any more)."""
    out: list[Event] = []
    for key, kind in (("topology", "topology"), ("formation", "formation")):
        entries = raw.get(key)
        if not isinstance(entries, list):
            continue
        for e in entries[1:]:
            at = e.get("at") if isinstance(e, dict) else None
            if isinstance(at, int | float) and not isinstance(at, bool) and math.isfinite(at):
                blend = e.get("blend", 0)
                end = float(at) + float(blend) if isinstance(blend, int | float) and blend > 0 else None
                out.append(Event(kind, float(at), end, label=f"{kind} switch at {float(at):g} s"))
    return out


def run_events(run: Run) -> list[Event]:
    """The events of a run, in time order: the robot faults recorded on ``/faults/events``
    (a stall, block or deviation lasts until its ``<kind>_end`` event, else its fault's
    ``duration`` from the mission), the topology switches and the formation switches and
    blends of the mission's schedules."""
    out: list[Event] = []
    raw = run.mission if isinstance(run.mission, dict) else {}
    durations: dict[tuple[str, int], list[tuple[float, float]]] = {}
    faults = raw.get("faults")
    for f in faults if isinstance(faults, list) else []:
        if isinstance(f, dict) and f.get("kind") in _WINDOWED:
            try:
                durations.setdefault((str(f["kind"]), int(f["robot"])), []).append(
                    (float(f["at"]), float(f.get("duration", 0.0))))
            except (KeyError, TypeError, ValueError):
                continue
    if run.has("/faults/events"):
        ev = run.channel("/faults/events")
        kinds, robots = ev.get("kind"), ev.get("robot")
        details = ev.get("detail")
        recorded: list[Event] = []
        for k in range(ev["t"].size):
            kind = str(kinds[k]) if kinds is not None else "event"
            if kind == "clock_offset":
                continue  # a property of a robot's clock, not a moment of the run
            t = float(ev["t"][k])
            robot = None
            if robots is not None:
                r = robots[k]
                robot = int(r) if r is not None and np.isfinite(float(r)) else None
            if kind.endswith("_end") and kind[:-4] in _WINDOWED:  # closes the band of its start
                start = next((i for i in range(len(recorded) - 1, -1, -1) if recorded[i].kind == kind[:-4]
                              and recorded[i].robot == robot and recorded[i].t <= t + _TIME_EPS), None)
                if start is not None:
                    recorded[start] = dataclasses.replace(recorded[start], end=t)
                    continue
            end = None
            for at, dur in durations.get((kind, robot if robot is not None else -1), []):
                if at - _TIME_EPS <= t < at + dur:
                    end = at + dur
                    break
            detail = str(details[k]) if details is not None and details[k] is not None else kind
            recorded.append(Event(kind, t, end, robot, f"{detail} at {t:g} s"))
        out += recorded
    try:
        from robots.mission import parse

        out += _schedule_events(parse(raw, str(run.dir / "mission.yaml")))
    except Exception:  # an old or partial mission.yaml: read the schedules as written
        out += _raw_schedule_events(raw)
    return sorted(out, key=lambda e: (e.t, e.kind))


def down_intervals(events: Sequence[Event], t_end: float) -> dict[int, list[tuple[float, float]]]:
    """Robot id -> the [kill, restart) intervals in which it was down (to ``t_end`` if never back)."""
    out: dict[int, list[tuple[float, float]]] = {}
    since: dict[int, float] = {}
    for e in sorted(events, key=lambda e: e.t):
        if e.robot is None:
            continue
        if e.kind == "kill" and e.robot not in since:
            since[e.robot] = e.t
        elif e.kind == "restart" and e.robot in since:
            out.setdefault(e.robot, []).append((since.pop(e.robot), e.t))
    for robot, t0 in since.items():
        out.setdefault(robot, []).append((t0, max(t_end, t0)))
    return out


def gapped(t: np.ndarray, y: np.ndarray, sample_time: float | None = None,
           down: Sequence[tuple[float, float]] = (), marked: np.ndarray | None = None
           ) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` ready to draw with a break (a NaN) wherever the series has a hole.

    A hole is a step between consecutive samples longer than 1.5 sample times (the
    median step if ``sample_time`` is None), a sample inside one of the ``down``
    intervals ``[t0, t1)``, or a sample whose ``marked`` flag is set (recorded as
    down). Samples in a hole become NaN and a NaN row is inserted between samples
    further apart than a sample time, so matplotlib never joins them with a line.
    """
    t = np.asarray(t, dtype=float)
    y = np.array(y, dtype=float, copy=True)
    if t.size == 0:
        return t, y
    hole = np.zeros(t.size, dtype=bool)
    for t0, t1 in down:
        hole |= (t >= t0 - _TIME_EPS) & (t < t1 - _TIME_EPS)
    if marked is not None:
        hole |= np.asarray(marked, dtype=bool)[: t.size]
    y[hole] = np.nan
    if t.size < 2:
        return t, y
    step = np.diff(t)
    if sample_time is None or not (sample_time > 0):
        positive = step[step > 0]
        sample_time = float(np.median(positive)) if positive.size else 0.0
    if sample_time <= 0:
        return t, y
    jumps = np.flatnonzero(step > 1.5 * sample_time)
    if jumps.size == 0:
        return t, y
    t_mid = 0.5 * (t[jumps] + t[jumps + 1])
    nan_row = np.full((jumps.size,) + y.shape[1:], np.nan)
    return np.insert(t, jumps + 1, t_mid), np.insert(y, jumps + 1, nan_row, axis=0)


def _marked_down(state: Mapping[str, np.ndarray]) -> np.ndarray | None:
    flag = state.get("down")
    if flag is None:
        return None
    if flag.dtype == object:
        return np.array([bool(v) for v in flag])
    return np.nan_to_num(flag.astype(float)) != 0


# -- drawing helpers -----------------------------------------------------------------


def _colors(count: int) -> list[Any]:
    if count <= 10:
        return [f"C{k}" for k in range(count)]
    import matplotlib as mpl

    cmap: Colormap = mpl.colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.95, count)]


def _figure(width: float, height: float, rows: int = 1) -> tuple[Figure, list[Any]]:
    fig = Figure(figsize=(width, height), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, list(axes)


def _data_shape(ax: Any) -> tuple[float, float]:
    """(width, height) of what an axes holds, in data units (at least 1 mm each)."""
    (x0, y0), (x1, y1) = ax.dataLim.get_points()
    return max(float(x1 - x0), 1e-3), max(float(y1 - y0), 1e-3)


def _map_size(w: float, h: float, legend: float = 2.8) -> tuple[float, float]:
    """Figure size [in] for a map of w x h data units drawn to scale with a legend on its
    right: wider for long arenas (a corridor), and no taller than the map needs."""
    width = 13.0 if w > 3.0 * h else 9.0
    return width, min(8.0, max(3.6, (width - legend) * h / w + 1.4))


def _legend(ax: Any, handles: Sequence[Any] | None = None, **kwargs: Any) -> None:
    """A legend outside the axes, on the right, so it never hides data."""
    if handles is None:
        handles, _ = ax.get_legend_handles_labels()
    if not handles:
        return
    handles = list(handles)
    ax.legend(
        handles=handles,
        ncols=max(1, math.ceil(len(handles) / _LEGEND_ROWS)),
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        borderaxespad=0.0,
        fontsize="small",
        frameon=False,
        **kwargs,
    )


def _finish_time_axes(axes: Sequence[Any], t_end: float) -> None:
    for ax in axes:
        ax.grid(True, alpha=0.3)
        if t_end > 0:
            ax.set_xlim(0.0, t_end)
    axes[-1].set_xlabel("time [s]")


def _mark_events(ax: Any, data: _Data) -> list[Any]:
    """Draw the run's events on a time axes (a vertical line at each, a band over its
    duration); return one legend handle per kind drawn. Each marker's gid is
    ``event:<kind>:<t>``."""
    kinds: list[str] = []
    for e in data.events:
        color, ls = _EVENT_STYLE.get(e.kind, ("0.3", "-."))
        gid = f"event:{e.kind}:{e.t:g}"
        ax.axvline(e.t, color=color, ls=ls, lw=1.0, alpha=0.8, zorder=1, gid=gid)
        if e.end is not None and e.end > e.t:
            ax.axvspan(e.t, e.end, color=color, alpha=0.12, lw=0, zorder=0, gid=gid + ":span")
        if e.robot is not None:  # which robot: a short tag at the top of the marker
            ax.annotate(f"{e.kind} {e.robot}", (e.t, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(2, -2), textcoords="offset points", ha="left", va="top", rotation=90,
                        fontsize="x-small", color=color, gid=gid + ":tag")
        if e.kind not in kinds:
            kinds.append(e.kind)
    for robot, spans in data.down.items():
        for t0, t1 in spans:
            ax.axvspan(t0, t1, color="tab:red", alpha=0.06, lw=0, zorder=0, gid=f"down:{robot}:{t0:g}")
    return [Line2D([], [], color=_EVENT_STYLE.get(k, ("0.3", "-."))[0], ls=_EVENT_STYLE.get(k, ("0.3", "-."))[1],
                   lw=1.0, label=_EVENT_NAMES.get(k, k)) for k in kinds]


def _robot_handles(data: _Data, colors: Sequence[Any], lw: float, what: str = "robot {}") -> list[Any]:
    """One legend entry per robot (every robot, up to _MAX_ROBOTS_LISTED), else one summary entry."""
    if len(data.ids) <= _MAX_ROBOTS_LISTED:
        return [Line2D([], [], color=c, lw=lw, label=what.format(i)) for c, i in zip(colors, data.ids, strict=False)]
    return [Line2D([], [], color=colors[0], lw=lw,
                   label=f"robots {data.ids[0]}–{data.ids[-1]} (colour by id, viridis)")]


def _t_end(data: _Data) -> float:
    ends = [float(np.nanmax(s["t"])) for s in data.states.values() if s["t"].size]
    for source in (data.reference, data.metrics):
        if source is not None and source["t"].size:
            ends.append(float(np.nanmax(source["t"])))
    return max(ends, default=0.0)


def _component_labels(ids: Sequence[int], n: int) -> list[str]:
    """Names of the components of sigma_2 (eq. 5): ``x1-x0``, ``y1-y0``, ``x2-x1``, ..."""
    labels = []
    for k in range(len(ids) - 1):
        for a in range(n):
            axis = _AXES[a] if a < len(_AXES) else f"q{a}"
            labels.append(f"{axis}{ids[k + 1]}\u2212{axis}{ids[k]}")
    return labels


# -- the figures -----------------------------------------------------------------------


def _draw_arena(ax: Any, data: _Data) -> list[Any]:
    """The arena's walls (the true ones, not a robot's map); the legend handle, if drawn."""
    if data.arena is None:
        return []
    for x0, y0, x1, y1 in data.arena.segments():
        ax.plot([x0, x1], [y0, y1], color="0.25", lw=2.0, solid_capstyle="round", gid="arena")
    return [Line2D([], [], color="0.25", lw=2.0, label=f"arena {data.arena.name} (walls)")]


def _paths(data: _Data) -> Figure | None:
    n, N = data.n, data.N
    if not data.states:
        return None
    fig, (ax,) = _figure(9.0, 7.0)
    colors = _colors(len(data.ids))
    handles: list[Any] = _draw_arena(ax, data)

    for c, i in zip(colors, data.ids, strict=True):
        pos = data.field(data.states[i], "true_position", n)
        if pos is None:
            continue
        _, pos = data.robot_series(i, data.states[i]["t"], pos)
        ax.plot(pos[:, 0], pos[:, 1], color=c, lw=_THICK, solid_capstyle="round", label=f"robot {i}")
        first = np.flatnonzero(np.isfinite(pos).all(axis=1))
        if first.size:
            ax.plot(pos[first[0], 0], pos[first[0], 1], marker="o", color=c, ms=5, ls="none")
    handles += _robot_handles(data, colors, _THICK)
    handles.append(Line2D([], [], color="0.35", marker="o", ms=5, ls="none", label="start"))

    estimate = data.field(data.states.get(data.observer), "estimate", N * n)
    if estimate is not None:
        _, flat = data.robot_series(data.observer, data.states[data.observer]["t"], estimate)
        est = flat.reshape(-1, N, n)
        for j in range(N):
            c = colors[j] if j < len(colors) else "0.5"
            ax.plot(est[:, j, 0], est[:, j, 1], color=c, lw=_THIN, alpha=0.9, ls="-")
        handles.append(Line2D([], [], color="0.35", lw=_THIN, label=f"estimated by robot {data.observer}"))

    ref = data.reference
    sigma1 = data.field(ref, "sigma1_d", n)
    if sigma1 is not None:
        (line,) = ax.plot(sigma1[:, 0], sigma1[:, 1], color="k", lw=1.3, ls="--", label="desired centroid")
        handles.append(line)

    desired = data.field(ref, "desired_positions", N * n)
    if desired is not None and ref is not None:
        t_ref = ref["t"]
        valid = np.flatnonzero(~np.isnan(desired).any(axis=1))
        picks = valid[np.linspace(0, valid.size - 1, _SNAPSHOTS).round().astype(int)] if valid.size else []
        shape = desired.reshape(-1, N, n)
        for k in dict.fromkeys(int(p) for p in picks):
            snap = shape[k]
            ax.plot(snap[:, 0], snap[:, 1], color="0.25", lw=1.0, marker="o", ms=6, mfc="white",
                    mec="0.15", mew=1.2, zorder=4)
            centre = snap.mean(axis=0)
            ax.annotate(f"t = {t_ref[k]:.0f} s", centre[:2], xytext=(0, -10), textcoords="offset points",
                        ha="center", va="top", fontsize="small", color="0.15", zorder=5,
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8})
        if len(picks):
            handles.append(Line2D([], [], color="0.25", lw=1.0, marker="o", ms=6, mfc="white", mec="0.15",
                                  label="desired formation"))

    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    projection = " (x\u2013y projection)" if n > 2 else ""
    ax.set_title(f"{data.name}: robot paths{projection}")
    _legend(ax, handles)
    fig.set_size_inches(*_map_size(*_data_shape(ax)))
    return fig


def _estimation_error(data: _Data) -> Figure | None:
    metrics = data.metrics
    total = data.field(metrics, "estimation_error")
    per = data.field(metrics, "estimation_errors", data.N)
    t = metrics["t"] if metrics is not None else None
    per_t: list[tuple[int, np.ndarray, np.ndarray]] = []
    if per is not None and t is not None:
        per_t = [(i, *data.robot_series(i, t, per[:, k], state=False)) for k, i in enumerate(data.ids[: per.shape[1]])]
    else:
        for i in data.ids:
            e = data.field(data.states[i], "estimation_error")
            if e is not None:
                per_t.append((i, *data.robot_series(i, data.states[i]["t"], e)))
    if total is None and not per_t:
        return None
    fig, (ax,) = _figure(9.0, 4.8)
    colors = _colors(len(data.ids))
    color_of = dict(zip(data.ids, colors, strict=True))
    for i, ti, e in per_t:
        ax.plot(ti, e, color=color_of.get(i, "0.5"), lw=_THIN + 0.3, label=f"robot {i}")
    handles: list[Any] = []
    if total is not None and t is not None:
        ax.plot(t, total, color="k", lw=_THICK, zorder=3)
        handles.append(Line2D([], [], color="k", lw=_THICK, label=r"$\|\tilde{x}^{*}\|$ (stacked, eq. 10)"))
    if per_t:
        handles.append(Line2D([], [], color="none", label=r"$\|x - {}^{i}\hat{x}\|$ of robot i:"))
        handles += _robot_handles(data, colors, _THIN + 0.3)
    ax.set_ylabel("estimation error [m]")
    ax.set_ylim(bottom=0.0)
    ax.set_title(f"{data.name}: norm of the estimation errors")
    _legend(ax, handles + _mark_events(ax, data))
    _finish_time_axes([ax], data.t_end)
    return fig


def _task_errors(data: _Data) -> Figure | None:
    metrics = data.metrics
    n, N = data.n, data.N
    e1 = data.field(metrics, "centroid_error_vec", n)
    e2 = data.field(metrics, "formation_error_vec", (N - 1) * n)
    if metrics is None or (e1 is None and e2 is None):
        return None
    t = metrics["t"]
    fig, (top, bottom) = _figure(9.0, 7.0, rows=2)
    if e1 is not None:
        for a in range(n):
            top.plot(t, e1[:, a], lw=1.6, color=f"C{a}", label=f"{_AXES[a] if a < 3 else a}")
    top.axhline(0.0, color="0.3", lw=0.6)
    top.set_ylabel(r"centroid error $\tilde{\sigma}_1$ [m]")
    top.set_title(f"{data.name}: task function errors")
    ev = _mark_events(top, data)
    handles, _ = top.get_legend_handles_labels()
    _legend(top, handles + ev)
    if e2 is not None:
        _components(bottom, t, e2, data, lw=1.3)
    _mark_events(bottom, data)
    bottom.axhline(0.0, color="0.3", lw=0.6)
    bottom.set_ylabel(r"formation error $\tilde{\sigma}_2$ [m]")
    _finish_time_axes([top, bottom], data.t_end)
    return fig


def _components(ax: Any, t: np.ndarray, values: np.ndarray, data: _Data, lw: float,
                label: bool = True) -> None:
    """One line per component of a sigma_2-shaped array: colour by robot pair, style by axis."""
    n = data.n
    labels = _component_labels(_pair_ids(data), n)
    colors = _colors(values.shape[1] // n)
    label_each = label and values.shape[1] <= _MAX_LEGEND
    for j in range(values.shape[1]):
        k, a = divmod(j, n)
        ax.plot(t, values[:, j], color=colors[k], lw=lw, ls=_STYLES[a % 3],
                label=labels[j] if label_each else None)
    if label and not label_each:
        for a in range(min(n, 3)):
            ax.plot([], [], color="0.3", lw=lw, ls=_STYLES[a], label=f"{_AXES[a]} components")
    if label:
        _legend(ax)


def _pair_ids(data: _Data) -> list[int]:
    """Robot ids in the order of sigma_2 (eq. 5); 0..N-1 if the recorded ids do not match N."""
    return data.ids if len(data.ids) == data.N else list(range(data.N))


def _inputs(data: _Data) -> Figure | None:
    lines = []
    for i in data.ids:
        u = data.field(data.states[i], "u", data.n)
        if u is not None:
            lines.append((i, *data.robot_series(i, data.states[i]["t"], np.linalg.norm(u, axis=1))))
    if not lines:
        return None
    fig, (ax,) = _figure(9.0, 4.8)
    colors = _colors(len(data.ids))
    color_of = dict(zip(data.ids, colors, strict=True))
    for i, t, speed in lines:
        ax.plot(t, speed, color=color_of[i], lw=1.4, label=f"robot {i}")
    ax.set_ylabel(r"$\|u_i\|$ [m/s]")
    ax.set_ylim(bottom=0.0)
    ax.set_title(f"{data.name}: norm of the velocity inputs")
    _legend(ax, _robot_handles(data, colors, 1.4) + _mark_events(ax, data))
    _finish_time_axes([ax], data.t_end)
    return fig


def _formation(data: _Data) -> Figure | None:
    width = (data.N - 1) * data.n
    desired = data.field(data.reference, "sigma2_d", width)
    actual = data.field(data.metrics, "sigma2", width)
    if desired is None and actual is None:
        return None
    fig, (ax,) = _figure(9.0, 5.2)
    colors = _colors(width // data.n)
    if actual is not None and data.metrics is not None:
        _components(ax, data.metrics["t"], actual, data, lw=_THICK, label=False)
    if desired is not None and data.reference is not None:
        t = data.reference["t"]
        _components(ax, t, desired, data, lw=_THIN, label=False)
    handles: list[Any] = [
        Line2D([], [], color="0.2", lw=_THIN, label=r"desired $\sigma_{2,d}$ (thin)"),
        Line2D([], [], color="0.2", lw=_THICK, label=r"actual $\sigma_2$ (thick)"),
    ]
    labels = _component_labels(_pair_ids(data), data.n)
    if width <= _MAX_LEGEND - 2:
        handles += [Line2D([], [], color=colors[j // data.n], lw=1.6, ls=_STYLES[j % data.n % 3],
                           label=labels[j]) for j in range(width)]
    else:
        handles += [Line2D([], [], color="0.3", lw=1.6, ls=_STYLES[a], label=f"{_AXES[a]} components")
                    for a in range(min(data.n, 3))]
    ax.set_ylabel(r"formation task $\sigma_2$ [m]")
    ax.set_title(f"{data.name}: desired and actual formation task function")
    _legend(ax, handles + _mark_events(ax, data))
    _finish_time_axes([ax], data.t_end)
    return fig


def _localization(data: _Data) -> Figure | None:
    """Unicycle runs: true paths against the EKF's estimates in the arena, a laser scan, and
    the localization error of every robot over time."""
    est = {i: data.field(st, "plant.est_pose", 3) for i, st in data.states.items()}
    if not any(v is not None for v in est.values()):
        return None
    from robots.plants.laser import URG04LX

    arena = data.arena
    aspect = 1.0
    if arena is not None:
        x0, y0, x1, y1 = arena.bounds()
        aspect = (x1 - x0) / max(y1 - y0, 1e-3)
    if aspect > 2.5:
        # A long arena (a corridor): the map across the top, the errors below it.
        map_w, map_h = _map_size(aspect, 1.0)
        fig = Figure(figsize=(map_w, map_h + 3.6), dpi=_DPI, layout="constrained")
        FigureCanvasAgg(fig)
        ax, ax_err = fig.subplots(2, 1, gridspec_kw={"height_ratios": [map_h, 3.6]})
    else:
        fig = Figure(figsize=(14.0, 6.0), dpi=_DPI, layout="constrained")
        FigureCanvasAgg(fig)
        ax, ax_err = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.3, 1.0]})
    map_handles = _draw_arena(ax, data)
    colors = _colors(len(data.ids))
    scan_drawn = False
    for c, i in zip(colors, data.ids, strict=True):
        st = data.states[i]
        true = data.field(st, "plant.true_pose", 3)
        e = est[i]
        if true is None or e is None:
            continue
        t = st["t"]
        _, true_g = data.robot_series(i, t, true)
        _, e_g = data.robot_series(i, t, e)
        ax.plot(true_g[:, 0], true_g[:, 1], color=c, lw=_THICK)
        ax.plot(e_g[:, 0], e_g[:, 1], color=c, lw=_THIN, ls="--")
        t_g, err = data.robot_series(i, t, np.hypot(e[:, 0] - true[:, 0], e[:, 1] - true[:, 1]) * 100)
        ax_err.plot(t_g, err, color=c, lw=1.2, label=f"robot {i}")
        scans = st.get("plant.scan")
        if not scan_drawn and scans is not None and scans.dtype != object and scans.ndim == 2:
            rows = np.flatnonzero(np.isfinite(scans).any(axis=1))
            if rows.size:
                k = int(rows[rows.size // 2])
                step = max(1, round(URG04LX.n_beams / scans.shape[1]))
                ang = URG04LX.angles[::step][: scans.shape[1]]
                r = scans[k]
                # The pose the scan was taken from (older runs: the pose of the record).
                at = data.field(st, "plant.scan_pose", 3)
                x, y, th = at[k] if at is not None and np.isfinite(at[k]).all() else true[k]
                ok = np.isfinite(r)
                sc = ax.scatter(x + r[ok] * np.cos(th + ang[ok]), y + r[ok] * np.sin(th + ang[ok]), s=4,
                                color=c, alpha=0.6, label=f"laser scan of robot {i} at t = {t[k]:.0f} s")
                map_handles.append(sc)
                scan_drawn = True
    map_handles += [Line2D([], [], color="0.3", lw=_THICK, label="true path"),
                    Line2D([], [], color="0.3", lw=_THIN, ls="--", label="EKF estimate")]
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{data.name}: true paths and localization estimates")
    _legend(ax, map_handles + _robot_handles(data, colors, _THICK))
    ax_err.set_xlabel("time [s]")
    ax_err.set_ylabel("localization error ||x_EKF - x|| [cm]")
    ax_err.set_title("localization error")
    ax_err.grid(True, alpha=0.3)
    _legend(ax_err, _robot_handles(data, colors, 1.2) + _mark_events(ax_err, data))
    if data.t_end > 0:
        ax_err.set_xlim(0.0, data.t_end)
    return fig


_DRAWERS = {
    "paths.png": _paths,
    "estimation_error.png": _estimation_error,
    "task_errors.png": _task_errors,
    "inputs.png": _inputs,
    "formation.png": _formation,
    "localization.png": _localization,
}


def _paths_3d(data: _Data) -> Figure | None:
    """``paths3d.png``, for n = 3 only: true paths (thick), the desired centroid path
    (dashed) and the desired formation at a few instants in a 3D view, beside the
    x-z and y-z projections (``paths.png`` is the x-y projection)."""
    if data.n != 3 or not data.states:
        return None
    n, N = data.n, data.N
    fig = Figure(figsize=(13.0, 5.0), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    side = [fig.add_subplot(1, 3, 2), fig.add_subplot(1, 3, 3)]
    views = ((0, 2), (1, 2))
    colors = _colors(len(data.ids))
    handles: list[Any] = []
    for c, i in zip(colors, data.ids, strict=True):
        pos = data.field(data.states[i], "true_position", n)
        if pos is None:
            continue
        (line,) = ax3.plot(pos[:, 0], pos[:, 1], pos[:, 2], color=c, lw=_THICK * 0.7, label=f"robot {i}")
        for ax, (a, b) in zip(side, views, strict=True):
            ax.plot(pos[:, a], pos[:, b], color=c, lw=_THICK * 0.7)
            ax.plot(pos[0, a], pos[0, b], marker="o", color=c, ms=4, ls="none")
        if len(handles) < _MAX_LEGEND - 2:
            handles.append(line)
    sigma1 = data.field(data.reference, "sigma1_d", n)
    if sigma1 is not None:
        (line,) = ax3.plot(sigma1[:, 0], sigma1[:, 1], sigma1[:, 2], color="k", lw=1.2, ls="--",
                           label="desired centroid")
        for ax, (a, b) in zip(side, views, strict=True):
            ax.plot(sigma1[:, a], sigma1[:, b], color="k", lw=1.2, ls="--")
        handles.append(line)
    desired = data.field(data.reference, "desired_positions", N * n)
    if desired is not None:
        valid = np.flatnonzero(~np.isnan(desired).any(axis=1))
        shape = desired.reshape(-1, N, n)
        picks = valid[np.linspace(0, valid.size - 1, _SNAPSHOTS).round().astype(int)] if valid.size else []
        for k in dict.fromkeys(int(p) for p in picks):
            snap = shape[k]
            ax3.plot(snap[:, 0], snap[:, 1], snap[:, 2], color="0.25", lw=0.8, marker="o", ms=4, mfc="white")
            for ax, (a, b) in zip(side, views, strict=True):
                ax.plot(snap[:, a], snap[:, b], color="0.25", lw=0.8, marker="o", ms=4, mfc="white")
        handles.append(Line2D([], [], color="0.25", lw=0.8, marker="o", ms=4, mfc="white", label="desired formation"))
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    for ax, (a, b) in zip(side, views, strict=True):
        ax.set_xlabel(f"{_AXES[a]} [m]")
        ax.set_ylabel(f"{_AXES[b]} [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{data.name}: robot paths in 3D and their x-z, y-z projections")
    _legend(side[-1], handles)
    return fig


FIGURES = (*FIGURES, "paths3d.png")
_DRAWERS["paths3d.png"] = _paths_3d


def make_figures(run: Run | str | os.PathLike[str], *, observer: int | None = None) -> dict[str, Figure]:
    """The paper's figures of a run as matplotlib figures, keyed by file name.

    Parameters
    ----------
    run : Run or str or Path
        A loaded run or its directory.
    observer : int, optional
        The robot whose estimate of the team is drawn in ``paths.png`` (the lowest
        id by default).

    Returns
    -------
    dict[str, Figure]
        In the order of :data:`FIGURES`; a figure whose data were not recorded is
        left out.
    """
    data = _Data(run if isinstance(run, Run) else load_run(run), observer)
    figures = {}
    for name in FIGURES:
        fig = _DRAWERS[name](data)
        if fig is not None:
            figures[name] = fig
    return figures


def plot_run(
    run_dir: str | os.PathLike[str],
    out_dir: str | os.PathLike[str] | None = None,
    *,
    observer: int | None = None,
) -> list[Path]:
    """Write the paper's figures of a recorded run as PNG files.

    Parameters
    ----------
    run_dir : str or Path
        A run directory (``run.mcap``, optionally ``mission.yaml``).
    out_dir : str or Path, optional
        Where to write the files; ``<run_dir>/figures`` by default.
    observer : int, optional
        See :func:`make_figures`.

    Returns
    -------
    list of Path
        The files written, in the order of :data:`FIGURES`; a figure whose data
        were not recorded is skipped.
    """
    run = load_run(run_dir)
    out = Path(out_dir) if out_dir is not None else run.dir / "figures"
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, fig in make_figures(run, observer=observer).items():
        path = out / name
        fig.savefig(path, dpi=_DPI)
        fig.clear()
        written.append(path)
    return written
