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

Figures are drawn on matplotlib ``Figure`` objects with the Agg canvas, so the
global pyplot state and the user's backend are never touched.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Colormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from runtime.runs import Run, load_run

__all__ = ["FIGURES", "make_figures", "plot_run"]

FIGURES = ("paths.png", "estimation_error.png", "task_errors.png", "inputs.png", "formation.png",
           "localization.png")

_AXES = "xyz"
_DPI = 150
_THICK = 2.4
_THIN = 0.9
_MAX_LEGEND = 10
_SNAPSHOTS = 4
_STYLES = ("-", "--", ":")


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
    ax.legend(
        handles=list(handles)[:_MAX_LEGEND],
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


def _paths(data: _Data) -> Figure | None:
    n, N = data.n, data.N
    if not data.states:
        return None
    fig, (ax,) = _figure(9.0, 7.0)
    colors = _colors(len(data.ids))
    per_robot = len(data.ids) <= 6
    handles: list[Any] = []

    for c, i in zip(colors, data.ids, strict=True):
        pos = data.field(data.states[i], "true_position", n)
        if pos is None:
            continue
        (line,) = ax.plot(pos[:, 0], pos[:, 1], color=c, lw=_THICK, solid_capstyle="round",
                          label=f"robot {i}" if per_robot else None)
        ax.plot(pos[0, 0], pos[0, 1], marker="o", color=c, ms=5, ls="none")
        if per_robot:
            handles.append(line)
    if not per_robot:
        handles.append(Line2D([], [], color="C0", lw=_THICK, label=f"true paths ({len(data.ids)} robots)"))
    handles.append(Line2D([], [], color="0.35", marker="o", ms=5, ls="none", label="start"))

    estimate = data.field(data.states.get(data.observer), "estimate", N * n)
    if estimate is not None:
        est = estimate.reshape(-1, N, n)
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
        per_t = [(i, t, per[:, k]) for k, i in enumerate(data.ids[: per.shape[1]])]
    else:
        for i in data.ids:
            e = data.field(data.states[i], "estimation_error")
            if e is not None:
                per_t.append((i, data.states[i]["t"], e))
    if total is None and not per_t:
        return None
    fig, (ax,) = _figure(9.0, 4.8)
    colors = _colors(len(data.ids))
    label_each = len(per_t) <= 8
    for (i, ti, e), c in zip(per_t, colors, strict=False):
        ax.plot(ti, e, color=c, lw=_THIN + 0.3,
                label=rf"$\|x - {{}}^{{{i}}}\hat{{x}}\|$, robot {i}" if label_each else None)
    if not label_each and per_t:
        ax.plot([], [], color="0.5", lw=_THIN, label=r"$\|x - {}^{i}\hat{x}\|$, each robot")
    if total is not None and t is not None:
        ax.plot(t, total, color="k", lw=_THICK, label=r"$\|\tilde{x}^{*}\|$ (stacked, eq. 10)", zorder=3)
    ax.set_ylabel("estimation error [m]")
    ax.set_ylim(bottom=0.0)
    ax.set_title(f"{data.name}: norm of the estimation errors")
    handles, _ = ax.get_legend_handles_labels()
    _legend(ax, handles[-1:] + handles[:-1] if total is not None else handles)
    _finish_time_axes([ax], _t_end(data))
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
    _legend(top)
    if e2 is not None:
        _components(bottom, t, e2, data, lw=1.3)
    bottom.axhline(0.0, color="0.3", lw=0.6)
    bottom.set_ylabel(r"formation error $\tilde{\sigma}_2$ [m]")
    _finish_time_axes([top, bottom], _t_end(data))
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
            lines.append((i, data.states[i]["t"], np.linalg.norm(u, axis=1)))
    if not lines:
        return None
    fig, (ax,) = _figure(9.0, 4.8)
    colors = _colors(len(data.ids))
    label_each = len(lines) <= _MAX_LEGEND
    for (i, t, speed), c in zip(lines, colors, strict=False):
        ax.plot(t, speed, color=c, lw=1.4, label=f"robot {i}" if label_each else None)
    ax.set_ylabel(r"$\|u_i\|$ [m/s]")
    ax.set_ylim(bottom=0.0)
    ax.set_title(f"{data.name}: norm of the velocity inputs")
    _legend(ax)
    _finish_time_axes([ax], _t_end(data))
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
    _legend(ax, handles)
    _finish_time_axes([ax], _t_end(data))
    return fig


def _localization(data: _Data) -> Figure | None:
    """Unicycle runs: true paths against the EKF's estimates in the arena, a laser scan, and
    the localization error of every robot over time."""
    est = {i: data.field(st, "plant.est_pose", 3) for i, st in data.states.items()}
    if not any(v is not None for v in est.values()):
        return None
    from robots.arenas import ARENAS
    from robots.plants.laser import URG04LX

    plant = data.run.mission.get("plant") if isinstance(data.run.mission.get("plant"), dict) else {}
    arena = ARENAS.get(str(plant.get("arena", "")))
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
    if arena is not None:
        for x0, y0, x1, y1 in arena.segments():
            ax.plot([x0, x1], [y0, y1], color="0.25", lw=2.0, solid_capstyle="round")
    colors = _colors(len(data.ids))
    scan_drawn = False
    for c, i in zip(colors, data.ids, strict=True):
        st = data.states[i]
        true = data.field(st, "plant.true_pose", 3)
        e = est[i]
        if true is None or e is None:
            continue
        ax.plot(true[:, 0], true[:, 1], color=c, lw=_THICK, label=f"robot {i} true")
        ax.plot(e[:, 0], e[:, 1], color=c, lw=_THIN, ls="--", label=f"robot {i} EKF")
        t = st["t"]
        ax_err.plot(t, np.hypot(e[:, 0] - true[:, 0], e[:, 1] - true[:, 1]) * 100, color=c, lw=1.2,
                    label=f"robot {i}")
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
                ax.scatter(x + r[ok] * np.cos(th + ang[ok]), y + r[ok] * np.sin(th + ang[ok]), s=4,
                           color=c, alpha=0.6, label=f"laser scan of robot {i} at t = {t[k]:.0f} s")
                scan_drawn = True
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{data.name}: true paths and localization estimates")
    _legend(ax)
    ax_err.set_xlabel("time [s]")
    ax_err.set_ylabel("localization error ||x_EKF - x|| [cm]")
    ax_err.set_title("localization error")
    ax_err.grid(True, alpha=0.3)
    _legend(ax_err)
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
