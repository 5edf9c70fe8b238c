"""Figures of a campaign: the formation errors against the swept parameter, spread over seeds.

``fleet campaign`` hands the application one row per case (see
``runtime.campaign.build_rows``); this module draws, per error metric, the
mean over seeds as a line and the min-max spread as a band (error bars when
the swept values are categories such as case labels):

- ``centroid_error.png``: ``||sigma_1,d - sigma_1||`` (eq. 3), settled max over the
  last 10 % of the mission and peak;
- ``formation_error.png``: ``||sigma_2,d - sigma_2||`` (eq. 5), likewise;
- ``estimation_error.png``: ``||x~*||``, the stacked estimation error of eq. (10);
- ``paired_<error>.png`` (campaigns with references): the integrated squared error in
  excess of the first reference's (the twin of the same seed), for the cases and for
  every other reference (e.g. no communication), and the peak excess of the cases.

- ``chosen_<error>.png`` (campaigns whose ``metrics:`` names a threshold or time
  windows): the time the error stays below the threshold from, and its peak and mean
  in each window;
- ``link_loss.png`` (runs with faulted links): the loss measured on the campaign's
  links (``metrics.links``, the faulted ones by default) against the configured loss.

Rows with a different ``series`` (the overrides other than the sweep and the seed)
are drawn as separate lines. Every run is drawn as a dot besides the mean and the
min-max spread, so a handful of seeds is seen as a handful; linear value axes always
include zero (a 0.1 % difference looks like one), and a log axis is used only when
the values span more than a factor of 30. Figures use matplotlib ``Figure`` objects
with the Agg canvas, so the global pyplot state is never touched.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["ERROR_TITLES", "campaign_figures", "plot_campaign"]

ERROR_TITLES = {
    "centroid_error": r"centroid error $\|\sigma_{1,d}-\sigma_1\|$ (eq. 3)",
    "formation_error": r"formation error $\|\sigma_{2,d}-\sigma_2\|$ (eq. 5)",
    "estimation_error": r"estimation error $\|\tilde{x}^*\|$ (eq. 10)",
}
_DPI = 150
_LOG_SPAN = 30.0  # use a log axis when the values span more than this factor


def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    v = float(value)
    return v if math.isfinite(v) else None


class _Axis:
    """The x positions of the swept values: numeric when every value is a number, else categories."""

    def __init__(self, values: Sequence[Any]) -> None:
        nums = [_num(v) for v in values]
        self.numeric = bool(values) and all(n is not None for n in nums)
        self.order: list[Any] = []
        for v in values:
            if self.key(v) not in [self.key(o) for o in self.order]:
                self.order.append(v)
        if self.numeric:
            self.order.sort(key=lambda v: float(v))

    @staticmethod
    def key(v: Any) -> str:
        return repr(v)

    def position(self, v: Any) -> float:
        if self.numeric:
            return float(v)
        return float([self.key(o) for o in self.order].index(self.key(v)))

    def decorate(self, ax: Any, label: str) -> None:
        ax.set_xlabel(label)
        if not self.numeric:
            ax.set_xticks(range(len(self.order)))
            ax.set_xticklabels([str(v) for v in self.order], rotation=30 if len(self.order) > 4 else 0,
                               ha="right" if len(self.order) > 4 else "center", fontsize="small")


def _groups(rows: Sequence[Mapping[str, Any]], metric: str, axis: _Axis
            ) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]]:
    """series -> (x, mean, min, max, every value at each x) over the ok rows where ``metric`` is defined."""
    acc: dict[str, dict[str, list[float]]] = {}
    xs: dict[str, dict[str, Any]] = {}
    for r in rows:
        v = _num(r.get(metric))
        if r.get("status") != "ok" or v is None:
            continue
        s = str(r.get("series") or "")
        k = axis.key(r.get("sweep_value"))
        acc.setdefault(s, {}).setdefault(k, []).append(v)
        xs.setdefault(s, {})[k] = r.get("sweep_value")
    out = {}
    for s, per in acc.items():
        keys = sorted(per, key=lambda k: axis.position(xs[s][k]))
        x = np.array([axis.position(xs[s][k]) for k in keys])
        vals = [np.array(per[k]) for k in keys]
        out[s] = (x, np.array([v.mean() for v in vals]), np.array([v.min() for v in vals]),
                  np.array([v.max() for v in vals]), vals)
    return out


def _draw(ax: Any, groups: Mapping[str, tuple[Any, ...]], axis: _Axis, *,
          spread: bool = True, log_ok: bool = True) -> None:
    n = max(len(groups), 1)
    for k, (series, (x, mean, lo, hi, vals)) in enumerate(sorted(groups.items())):
        color = f"C{k % 10}"
        label = series or None
        dx = 0.0 if axis.numeric else (k - (n - 1) / 2) * min(0.6 / n, 0.15)
        if axis.numeric:
            ax.plot(x, mean, "o-", color=color, lw=1.8, ms=4, label=label)
            if spread:
                ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0)
        elif not spread:
            ax.plot(x, mean, "o", color=color, ms=5, label=label)
        else:
            ax.errorbar(x + dx, mean, yerr=np.maximum(np.vstack([mean - lo, hi - mean]), 0.0), fmt="o", color=color,
                        capsize=3, ms=5, label=label)
        # Every run, so that the spread over seeds is seen for what it is.
        px = np.concatenate([np.full(v.size, xi + dx) for xi, v in zip(x, vals, strict=True)])
        py = np.concatenate(vals)
        ax.scatter(px, py, s=9, color=color, alpha=0.55, edgecolors="none", zorder=3, gid="runs")
    values = np.concatenate([np.concatenate([g[2], g[3]]) for g in groups.values()]) if groups else np.array([])
    positive = values[values > 0]
    if (log_ok and positive.size and positive.size == values.size
            and positive.max() / positive.min() > _LOG_SPAN):
        ax.set_yscale("log")
    else:
        _include_zero(ax, values)
    ax.grid(True, alpha=0.3)


def _include_zero(ax: Any, values: np.ndarray) -> None:
    """A linear value axis that shows zero (with 5 % headroom), so that the size of a
    difference is read against the size of the values."""
    finite = values[np.isfinite(values)] if values.size else values
    lo = min(0.0, float(finite.min())) if finite.size else 0.0
    hi = max(0.0, float(finite.max())) if finite.size else 1.0
    pad = 0.05 * (hi - lo) if hi > lo else 1.0
    ax.set_ylim(lo - (pad if lo < 0 else 0.0), hi + pad)


def _figure(cols: int) -> tuple[Figure, list[Any]]:
    fig = Figure(figsize=(5.0 * cols, 3.8), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, list(fig.subplots(1, cols, squeeze=False)[0])


def _footer(rows: Sequence[Mapping[str, Any]], axis: _Axis) -> str:
    failed = sum(r.get("status") != "ok" for r in rows)
    how = ("line: mean over seeds, band: min-max, dots: each run" if axis.numeric
           else "marker: mean over seeds, bar: min-max, dots: each run")
    return f"{len(rows)} runs" + (f", {failed} failed (not drawn)" if failed else "") + "; " + how


def _legend(fig: Figure, axes: Sequence[Any]) -> Figure:
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        axes[-1].legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                        fontsize="small", frameon=False)
    return fig


def plot_campaign(rows: Sequence[Mapping[str, Any]], out_dir: Path, sweep: str | None) -> list[Path]:
    """Write the campaign figures (:func:`campaign_figures`) as PNG files; return their paths.

    Parameters
    ----------
    rows:
        One mapping per case with ``status`` (``ok`` | ``failed``), ``sweep_value``,
        ``series`` and the metrics ``<error>.settled_max`` [m], ``<error>.peak`` [m]
        and, with references, ``<reference>.<error>.excess_ise`` [m^2 s] and
        ``<reference>.<error>.peak_excess`` [m] (None where undefined).
    out_dir:
        Directory for the PNG files (created).
    sweep:
        Name of the swept parameter (x axis label); None when nothing is swept.
    """
    out_dir = Path(out_dir)
    written = []
    for name, fig in campaign_figures(rows, sweep).items():
        path = out_dir / name
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
        fig.clear()
        written.append(path)
    return written


def campaign_figures(rows: Sequence[Mapping[str, Any]], sweep: str | None) -> dict[str, Figure]:
    """The campaign figures, keyed by file name (see the module's docstring)."""
    axis = _Axis([r.get("sweep_value") for r in rows])
    xlabel = sweep or "all runs"
    columns = list(rows[0]) if rows else []
    errors = [k[: -len(".settled_max")] for k in columns if k.endswith(".settled_max")]
    figures: dict[str, Figure] = {}
    for name in errors:
        fig, axes = _figure(2)
        for ax, stat, what in zip(axes, ("settled_max", "peak"),
                                  ("settled max (last 10 % of the mission)", "peak"), strict=True):
            _draw(ax, _groups(rows, f"{name}.{stat}", axis), axis)
            axis.decorate(ax, xlabel)
            ax.set_ylabel(f"{what} [m]")
        fig.suptitle(f"{ERROR_TITLES.get(name, name)}\n{_footer(rows, axis)}", fontsize="medium")
        figures[f"{name}.png"] = _legend(fig, axes)

    for name in ERROR_TITLES:
        panels = [(f"{name}.converged_at", "stays below the threshold from [s]")] if f"{name}.converged_at" in columns else []
        prefix = f"{name}."
        for k in columns:
            if k.startswith(prefix) and k.endswith(".peak") and k.count(".") == 2:
                window = k[len(prefix): -len(".peak")]
                panels.append((k, f"peak in window {window} [m]"))
                panels.append((f"{prefix}{window}.mean", f"mean in window {window} [m]"))
        if not panels:
            continue
        fig, axes = _figure(len(panels))
        for ax, (key, label) in zip(axes, panels, strict=True):
            _draw(ax, _groups(rows, key, axis), axis, log_ok=not key.endswith("converged_at"))
            axis.decorate(ax, xlabel)
            ax.set_ylabel(label)
            undefined = sum(r.get("status") == "ok" and _num(r.get(key)) is None for r in rows)
            if undefined:
                ax.set_title(f"{undefined} run(s) without a value (never below / no tick)", fontsize="small")
        fig.suptitle(f"{ERROR_TITLES.get(name, name)}: the campaign's metrics\n{_footer(rows, axis)}",
                     fontsize="medium")
        figures[f"chosen_{name}.png"] = _legend(fig, axes)

    if any(_num(r.get("net.links_loss")) is not None for r in rows):
        fig, axes = _figure(1)
        ax = axes[0]
        _draw(ax, _groups(rows, "net.links_loss", axis), axis, log_ok=False)
        conf = _groups(rows, "net.links_configured_loss", axis)
        for x, mean, *_ in conf.values():
            ax.plot(x, mean, ls="--", color="k", lw=1.0, marker="_", ms=12, label="configured")
        ax.set_ylim(0.0, 1.0)
        axis.decorate(ax, xlabel)
        links = sorted({str(r.get("net.links")) for r in rows if r.get("net.links")})
        ax.set_ylabel("loss measured on the links")
        fig.suptitle(f"message loss on links {', '.join(links)}\n{_footer(rows, axis)}", fontsize="medium")
        figures["link_loss.png"] = _legend(fig, axes)

    figures.update(_paired_figures(rows, axis, xlabel))
    return figures


def _references(rows: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[str]]:
    """(reference names in campaign order, paired error names) from the rows' columns."""
    refs: list[str] = []
    errors: list[str] = []
    suffix = ".excess_ise"
    for k in (rows[0] if rows else {}):
        if not k.endswith(suffix):
            continue
        ref, _, err = k[: -len(suffix)].partition(".")
        if ref not in refs:
            refs.append(ref)
        if err not in errors:
            errors.append(err)
    return refs, errors


def _paired_figures(rows: Sequence[Mapping[str, Any]], axis: _Axis, xlabel: str) -> dict[str, Figure]:
    refs, errors = _references(rows)
    if not refs:
        return {}
    base = refs[0]
    figures = {}
    for err in errors:
        fig, axes = _figure(2)
        key = f"{base}.{err}.excess_ise"
        groups = {f"{s or 'cases'}": g for s, g in _groups(rows, key, axis).items()}
        # An excess over the first reference minus the excess over another is that
        # reference's own excess over the first (integrals add): its line, per seed.
        for ref in refs[1:]:
            derived = []
            for r in rows:
                a, b = _num(r.get(key)), _num(r.get(f"{ref}.{err}.excess_ise"))
                derived.append({**r, "_ref": None if a is None or b is None else a - b})
            for s, g in _groups(derived, "_ref", axis).items():
                groups[f"{ref}" + (f" ({s})" if s else "")] = g
        _draw(axes[0], groups, axis, log_ok=False)
        axes[0].axhline(0.0, color="k", lw=1.0, ls="--", label=f"{base} (0 by definition)")
        axes[0].set_ylabel(f"integrated squared error in excess of {base} [m² s]")
        _draw(axes[1], _groups(rows, f"{base}.{err}.peak_excess", axis), axis, log_ok=False)
        axes[1].axhline(0.0, color="k", lw=1.0, ls="--")
        axes[1].set_ylabel(f"peak excess over {base} [m]")
        for ax in axes:
            axis.decorate(ax, xlabel)
        fig.suptitle(f"{ERROR_TITLES.get(err, err)}, paired with {base} of the same seed\n"
                     f"{_footer(rows, axis)}", fontsize="medium")
        figures[f"paired_{err}.png"] = _legend(fig, axes)
    return figures
