"""Campaign figures show the spread honestly: zero on linear axes, every run drawn."""

from __future__ import annotations

from typing import Any

import numpy as np

from robots.campaign_plots import campaign_figures


def _rows() -> list[dict[str, Any]]:
    rows = []
    for loss in (0.0, 0.1, 0.2):
        for seed in (1, 2, 3):
            v = 1.0 + 0.001 * loss + 0.0001 * seed  # a 0.1 % change: not a trend
            rows.append({"label": f"loss={loss},seed={seed}", "status": "ok", "series": "", "sweep_value": loss,
                         "formation_error.settled_max": v, "formation_error.peak": 2 * v,
                         "formation_error.converged_at": None if seed == 3 else 5.0 + seed,
                         "formation_error.late.peak": v, "formation_error.late.mean": v,
                         "formation_error.late.final": v,
                         "net.links": "0->1 1->2", "net.links_loss": loss + 0.01 * seed,
                         "net.links_configured_loss": loss})
    rows.append({**rows[0], "label": "broken", "status": "failed", "formation_error.settled_max": None})
    return rows


def _runs(ax: Any) -> np.ndarray:
    (dots,) = [c for c in ax.collections if c.get_gid() == "runs"]
    return np.asarray(dots.get_offsets())


def test_linear_axes_include_zero_and_every_run_is_a_dot() -> None:
    figs = campaign_figures(_rows(), "network.loss")
    settled, peak = figs["formation_error.png"].get_axes()
    for ax in (settled, peak):
        assert ax.get_yscale() == "linear"
        lo, hi = ax.get_ylim()
        assert lo <= 0.0  # the 0.1 % spread is drawn against the size of the values
        assert hi >= 1.0
    dots = _runs(settled)
    assert dots.shape == (9, 2)  # the nine runs that finished, not the failed one
    np.testing.assert_allclose(sorted(dots[:, 1]), sorted(r["formation_error.settled_max"] for r in _rows()[:9]))


def test_chosen_metrics_and_link_loss_have_figures() -> None:
    figs = campaign_figures(_rows(), "network.loss")
    assert {"chosen_formation_error.png", "link_loss.png"} <= set(figs)
    conv, peak, mean = figs["chosen_formation_error.png"].get_axes()
    assert _runs(conv).shape == (6, 2)  # seed 3 never went below: no dot, and the title says so
    assert "3 run(s) without a value" in conv.get_title()
    assert conv.get_ylim()[0] <= 0.0
    (ax,) = figs["link_loss.png"].get_axes()
    assert ax.get_ylim() == (0.0, 1.0)
    assert _runs(ax).shape == (9, 2)
    configured = [ln for ln in ax.get_lines() if ln.get_label() == "configured"]
    np.testing.assert_allclose(configured[0].get_ydata(), [0.0, 0.1, 0.2])


def test_values_spanning_decades_use_a_log_axis() -> None:
    rows = [{"status": "ok", "series": "", "sweep_value": x, "formation_error.settled_max": 10.0 ** -x,
             "formation_error.peak": 1.0} for x in range(5)]
    settled, peak = campaign_figures(rows, "x")["formation_error.png"].get_axes()
    assert settled.get_yscale() == "log"
    assert peak.get_ylim()[0] <= 0.0
