"""The formation metrics a campaign file can ask for (its ``metrics:`` section).

::

    metrics:
      converged_below: 0.05          # [m]: <error>.converged_at, the time after which the
                                     #   error stays below this until the end (empty: never)
      errors: [formation_error]      # which errors (default: centroid, formation, estimation)
      windows:                       # named time windows [t0, t1] [s]: <error>.<name>.peak,
        moving: [30, 57]             #   <error>.<name>.mean and <error>.<name>.final (the
        after_restart: [60, 120]     #   last value in the window) over the ticks in it
      links: faulted                 # read by the runtime (docs/campaigns.md)

Every run of unicycles also gets ``contacts.events``, ``contacts.wall_ticks`` and
``contacts.robot_ticks`` (summary.json ``contacts``), asked for or not.

The errors are those of ``/fleet/metrics``: ||sigma_1d - sigma_1|| (eq. 3),
||sigma_2d - sigma_2|| (eq. 5) and the stacked estimation error ||x~*|| (eq. 10).
A window that holds no tick of a run gives empty cells (None), never 0.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from runtime import schema
from runtime.errors import MissionError
from runtime.runs import load_run

ERRORS = ("centroid_error", "formation_error", "estimation_error")
_WINDOW_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


@dataclass(frozen=True)
class MetricsSpec:
    converged_below: float | None = None
    """[m]; None: no ``converged_at`` column."""
    errors: tuple[str, ...] = ERRORS
    windows: tuple[tuple[str, float, float], ...] = ()
    """(name, t0, t1) [s]."""

    @property
    def empty(self) -> bool:
        return self.converged_below is None and not self.windows


def parse_metrics(sec: schema.Section) -> MetricsSpec:
    """Read the application's fields of a campaign's ``metrics:`` section (then ``sec.done()``)."""
    below = sec.number("converged_below", lo=0.0, lo_open=True) if sec.has("converged_below") else None
    errors = ERRORS
    if sec.has("errors"):
        p = sec.path_of("errors")
        items = schema.sequence(sec.get("errors"), p, min_len=1)
        for k, e in enumerate(items):
            if e not in ERRORS:
                raise schema.fail(schema.join(p, k), "one of " + " | ".join(ERRORS), e)
        errors = tuple(dict.fromkeys(items))
    windows: list[tuple[str, float, float]] = []
    if sec.has("windows"):
        ws = sec.section("windows")
        for name in list(ws.raw):
            wp = ws.path_of(str(name))
            if not isinstance(name, str) or not _WINDOW_NAME.match(name):
                raise schema.fail(wp, "a window name of letters, digits, '_' or '-'", name)
            t0, t1 = schema.vector(ws.get(name), wp, 2)
            if not 0.0 <= t0 < t1:
                raise schema.fail(wp, "a window [t0, t1] with 0 <= t0 < t1 [s]", ws.raw[name])
            windows.append((name, t0, t1))
        ws.done()
        if not windows:
            raise schema.fail(sec.path_of("windows"), "at least one named window [t0, t1]", {})
    sec.done()
    return MetricsSpec(below, errors, tuple(windows))


def _stay_below(t: np.ndarray, y: np.ndarray, level: float) -> float | None:
    """First time after which y stays below level until the end; None if it never does."""
    above = np.flatnonzero(~(y < level))  # NaN counts as not below: unknown is not converged
    if above.size == 0:
        return float(t[0])
    last = int(above[-1])
    return float(t[last + 1]) if last + 1 < t.size else None


def _finite(v: np.ndarray, fn: Any) -> float | None:
    v = v[np.isfinite(v)]
    return float(fn(v)) if v.size else None


CONTACTS = ("events", "wall_ticks", "robot_ticks")
"""Columns ``contacts.<name>`` of every run whose summary.json counts contacts (unicycles)."""


def contact_metrics(run_dir: Path) -> dict[str, Any]:
    """``contacts.events|wall_ticks|robot_ticks`` from the run's summary.json ``contacts``
    (robots/summary.py); empty for a plant without bodies, None where the count is unknown."""
    try:
        c = json.loads((run_dir / "summary.json").read_text()).get("contacts")
    except (OSError, ValueError, AttributeError):
        return {}
    if not isinstance(c, dict):
        return {}
    known = c.get("known") is True
    return {f"contacts.{k}": c.get(k) if known and isinstance(c.get(k), int) else None for k in CONTACTS}


def campaign_metrics(run_dir: Path, spec: MetricsSpec | None) -> dict[str, Any]:
    """The contacts of a unicycle run (:func:`contact_metrics`, whatever the campaign asked),
    ``<error>.converged_at`` [s] and ``<error>.<window>.peak|mean|final`` [m] of one run."""
    out: dict[str, Any] = contact_metrics(run_dir)
    if spec is None or spec.empty:
        return out
    m = load_run(run_dir).channel("/fleet/metrics")
    t = np.asarray(m["t"], dtype=float)
    for name in spec.errors:
        if name not in m:
            raise MissionError(f"metrics.errors: {name}", "not recorded in /fleet/metrics of " + str(run_dir))
        y = np.asarray(m[name], dtype=float)
        if spec.converged_below is not None:
            out[f"{name}.converged_at"] = _stay_below(t, y, spec.converged_below) if t.size else None
        for w, t0, t1 in spec.windows:
            inside = (t >= t0 - 1e-9) & (t <= t1 + 1e-9)
            vals = y[inside]
            out[f"{name}.{w}.peak"] = _finite(vals, np.max)
            out[f"{name}.{w}.mean"] = _finite(vals, np.mean)
            fin = vals[np.isfinite(vals)]
            out[f"{name}.{w}.final"] = float(fin[-1]) if fin.size else None
    return out


def _num(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def summary_metrics(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The formation's columns of every campaign table, from one run's summary.json.

    ``<error>.settled_max`` and ``<error>.peak`` [m] for every entry of ``errors``;
    ``input_peak``; and after a restart ``recovery_time`` [s] (the longest of the
    restarts', None when one never recovered). Read defensively: a missing or
    non-finite value is None.
    """
    out: dict[str, Any] = {}
    errors = summary.get("errors")
    errors = errors if isinstance(errors, Mapping) else {}
    for name, stats in errors.items():
        stats = stats if isinstance(stats, Mapping) else {}
        out[f"{name}.settled_max"] = _num(stats.get("settled_max"))
        out[f"{name}.peak"] = _num(stats.get("peak"))
    inputs = summary.get("inputs")
    out["input_peak"] = _num(inputs.get("peak")) if isinstance(inputs, Mapping) else None
    rec = summary.get("recovery")
    if isinstance(rec, list) and rec:
        times = [_num(r.get("recovery_time")) if isinstance(r, Mapping) else None for r in rec]
        out["recovery_time"] = max(t for t in times if t is not None) if all(t is not None for t in times) else None
    return out
