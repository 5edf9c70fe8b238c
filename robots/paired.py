"""Paired metrics: one run's tracking errors against a reference run of the same seed.

A fault experiment asks where the faulted fleet sits between two references of the
same seed: its *twin* (no fault) and the fleet with no communication at all. Each
error series is compared tick by tick with the reference's:

- ``excess_ise``: the integrated squared error in excess of the reference's,
  sum_k (y_k^2 - r_k^2) dt_k [m^2 s]; negative when the run does better;
- ``peak_excess``: max_k (y_k - r_k) [m]; negative when the run is better at every tick;
- ``return_time``: from the first tick at which |y - r| exceeds the margin to the
  first tick after which it stays within it until the end [s]; 0 if it never
  exceeds it, None if it has not returned by the end.

A run compared with itself gives exactly 0 for all three. The errors are those of
``/fleet/metrics``: the centroid error ||sigma_1d - sigma_1|| and the formation error
||sigma_2d - sigma_2|| (eq. 3, 5).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from runtime.runs import load_run

PAIRED_ERRORS = ("centroid_error", "formation_error")
PAIRED_STATS = ("excess_ise", "peak_excess", "return_time")
DEFAULT_MARGIN = 0.01
"""[m]: the run is back when its error is within 1 cm of the reference's."""


def paired_metrics(t: np.ndarray, y: np.ndarray, t_ref: np.ndarray, y_ref: np.ndarray,
                   margin: float = DEFAULT_MARGIN) -> dict[str, float | None]:
    """Compare the series ``y(t)`` with ``y_ref(t_ref)`` on their common tick times.

    Raises ValueError if the two runs share fewer than two tick times (another
    sample time or duration is not a paired comparison).
    """
    if not (np.isfinite(margin) and margin >= 0.0):
        raise ValueError(f"margin must be a finite number >= 0, got {margin!r}")
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    t_ref, y_ref = np.asarray(t_ref, dtype=float), np.asarray(y_ref, dtype=float)
    common, ia, ib = np.intersect1d(t, t_ref, assume_unique=True, return_indices=True)
    if common.size < 2:
        raise ValueError(f"the runs share {common.size} tick time(s): not the same mission timing")
    a, b = y[ia], y_ref[ib]
    dt = np.diff(common)
    dt = np.append(dt, dt[-1])
    d = a - b
    excess_ise = float(np.sum((a * a - b * b) * dt))
    peak = float(np.max(d))
    if not (np.isfinite(excess_ise) and np.isfinite(peak)):
        return {"excess_ise": None, "peak_excess": None, "return_time": None}
    outside = np.flatnonzero(np.abs(d) > margin)
    if outside.size == 0:
        back: float | None = 0.0
    elif outside[-1] + 1 >= common.size:
        back = None
    else:
        back = float(common[outside[-1] + 1] - common[outside[0]])
    return {"excess_ise": excess_ise, "peak_excess": peak, "return_time": back}


def compare_runs(run_dir: Path, reference_dir: Path, margin: float | None = None) -> dict[str, Any]:
    """``<error>.<stat>`` for every error of :data:`PAIRED_ERRORS` and stat of :data:`PAIRED_STATS`."""
    m = DEFAULT_MARGIN if margin is None else float(margin)
    run = load_run(run_dir).channel("/fleet/metrics")
    ref = load_run(reference_dir).channel("/fleet/metrics")
    out: dict[str, Any] = {}
    for name in PAIRED_ERRORS:
        for stat, value in paired_metrics(run["t"], run[name], ref["t"], ref[name], m).items():
            out[f"{name}.{stat}"] = value
    return out
