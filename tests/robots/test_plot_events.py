"""Figures of a run with a kill, a restart, a stall and schedule switches: gaps and event
markers, tested on the arrays handed to matplotlib (robots.plots)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from robots.app import FormationApp
from robots.mission import parse
from robots.plots import Event, down_intervals, gapped, make_figures, run_events
from runtime.runs import load_run
from runtime.sim import simulate
from tests.conftest import CONFIGS

KILL, RESTART, STALL = 4.8, 9.0, 11.1
TOPO_SWITCH, FORM_AT, FORM_BLEND = 6.0, 7.5, 2.0


def _mission() -> dict[str, Any]:
    raw = yaml.safe_load((CONFIGS / "quick.yaml").read_text())
    raw["name"] = "events"
    raw["formation"].append({"at": FORM_AT, "blend": FORM_BLEND, "shape": {"kind": "line", "spacing": 0.3},
                             "heading": 0})
    raw["topology"].append({"at": TOPO_SWITCH, "preset": "complete"})
    raw["faults"] = [{"at": KILL, "kind": "kill", "robot": 2}, {"at": RESTART, "kind": "restart", "robot": 2},
                     {"at": STALL, "kind": "stall", "robot": 1, "duration": 0.9}]
    return raw


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("events") / "run"
    simulate(FormationApp(), parse(copy.deepcopy(_mission())), out, progress=False)
    return out


@pytest.fixture(scope="module")
def figures(run_dir: Path) -> dict[str, Any]:
    return make_figures(run_dir)


def _robot_line(ax: Any, color: str) -> Any:
    lines = [ln for ln in ax.get_lines() if ln.get_color() == color and len(ln.get_xdata()) > 2
             and not (ln.get_gid() or "").startswith(("event", "arena"))]
    assert len(lines) == 1, [ln.get_gid() for ln in lines]
    return lines[0]


def _assert_gap(t: np.ndarray, y: np.ndarray, t0: float, t1: float) -> None:
    """No finite sample in (t0, t1), a NaN between the last sample before and the first after,
    and samples on both sides."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    inside = (t > t0 + 1e-9) & (t < t1 - 1e-9)
    assert inside.any(), "the break is drawn inside the dead interval"
    assert not np.isfinite(y[inside]).any()
    assert np.isfinite(y[t < t0 - 1e-9]).any()
    assert np.isfinite(y[t >= t1 - 1e-9]).any()


def test_gapped_inserts_a_break_between_samples_more_than_a_sample_time_apart() -> None:
    t = np.array([0.0, 0.3, 0.6, 3.0, 3.3])
    y = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    tg, yg = gapped(t, y, 0.3)
    assert tg.shape == (6,)
    assert yg.shape == (6,)
    assert np.isnan(yg[3])
    assert 0.6 < tg[3] < 3.0
    np.testing.assert_array_equal(yg[np.isfinite(yg)], y)
    # Regular samples are left alone; 2-D series get a NaN row.
    t2, y2 = gapped(np.arange(5) * 0.3, np.ones((5, 2)), 0.3)
    assert t2.size == 5
    assert np.isfinite(y2).all()
    _, y3 = gapped(t, np.ones((5, 2)), 0.3)
    assert y3.shape == (6, 2)
    assert np.isnan(y3[3]).all()
    # Samples inside a down interval (a fleet series that kept ticking) become NaN.
    tt = np.arange(10) * 1.0
    _, yy = gapped(tt, np.ones(10), 1.0, down=[(3.0, 6.0)])
    assert np.isnan(yy[3:6]).all()
    assert np.isfinite(yy[:3]).all()
    assert np.isfinite(yy[6:]).all()


def test_down_intervals_pair_kills_with_restarts() -> None:
    ev = [Event("kill", 4.0, robot=1), Event("restart", 8.0, robot=1), Event("kill", 9.0, robot=0),
          Event("topology", 5.0)]
    assert down_intervals(ev, 20.0) == {1: [(4.0, 8.0)], 0: [(9.0, 20.0)]}


def test_run_events_come_from_the_recording_and_the_schedules(run_dir: Path) -> None:
    events = run_events(load_run(run_dir))
    by_kind: dict[str, list[Event]] = {}
    for e in events:
        by_kind.setdefault(e.kind, []).append(e)
    assert sorted(by_kind) == ["formation", "kill", "restart", "stall", "topology"]
    (kill,), (restart,), (stall,) = by_kind["kill"], by_kind["restart"], by_kind["stall"]
    assert kill.robot == 2
    assert abs(kill.t - KILL) < 0.31
    assert restart.robot == 2
    assert restart.t == pytest.approx(RESTART)
    assert stall.robot == 1
    assert stall.end == pytest.approx(STALL + 0.9)
    assert [e.t for e in by_kind["topology"]] == [TOPO_SWITCH]
    (form,) = by_kind["formation"]
    assert (form.t, form.end) == (FORM_AT, FORM_AT + FORM_BLEND)


def test_time_plots_leave_a_gap_where_the_robot_was_down(run_dir: Path, figures: dict[str, Any]) -> None:
    state = load_run(run_dir).channel("/robot/2/state")
    t = state["t"]
    assert np.diff(t).max() > 1.0  # the recording itself has the hole
    kill = float(t[np.diff(t).argmax()])
    (ax,) = figures["inputs.png"].get_axes()
    line = _robot_line(ax, "C2")
    _assert_gap(line.get_xdata(), line.get_ydata(), kill, RESTART)
    # Robots that never went down are drawn without a break.
    assert np.isfinite(_robot_line(ax, "C0").get_ydata()).all()
    (ax,) = figures["estimation_error.png"].get_axes()
    line = _robot_line(ax, "C2")
    _assert_gap(line.get_xdata(), line.get_ydata(), kill, RESTART)


def test_paths_break_at_the_dead_interval(run_dir: Path, figures: dict[str, Any]) -> None:
    (ax,) = figures["paths.png"].get_axes()
    thick = [ln for ln in ax.get_lines() if ln.get_linewidth() == 2.4 and ln.get_color() == "C2"]
    xy = thick[0].get_xydata()
    assert np.isnan(xy).any(axis=1).sum() >= 1


def test_every_time_plot_marks_the_events(figures: dict[str, Any]) -> None:
    for name in ("estimation_error.png", "task_errors.png", "inputs.png", "formation.png"):
        for ax in figures[name].get_axes():
            gids = [a.get_gid() or "" for a in ax.get_children()]
            marks = {g.split(":")[1]: float(g.split(":")[2]) for g in gids
                     if g.startswith("event:") and not g.endswith(":span")}
            assert set(marks) == {"kill", "restart", "stall", "topology", "formation"}, name
            assert marks["restart"] == pytest.approx(RESTART)
            assert marks["topology"] == pytest.approx(TOPO_SWITCH)
            assert marks["formation"] == pytest.approx(FORM_AT)
            # The blend and the stall are drawn over their duration.
            assert f"event:formation:{FORM_AT:g}:span" in gids, name
            assert any(g.startswith("event:stall:") and g.endswith(":span") for g in gids), name
        legend = figures[name].get_axes()[0].get_legend()
        texts = [t.get_text() for t in legend.get_texts()]
        assert {"robot killed", "robot restarted", "topology switch"} <= set(texts), name


def test_legends_name_every_robot(figures: dict[str, Any]) -> None:
    for name in ("paths.png", "estimation_error.png", "inputs.png"):
        texts = [t.get_text() for t in figures[name].get_axes()[0].get_legend().get_texts()]
        assert [t for t in texts if t.startswith("robot ") and t[6:].isdigit()] == [f"robot {i}" for i in range(4)]


def test_paths_draw_the_arena_of_a_unicycle_plant(tmp_path: Path) -> None:
    raw = yaml.safe_load((CONFIGS / "experiment1_unicycle.yaml").read_text())
    raw["duration"] = 3.0
    res = simulate(FormationApp(), parse(raw), tmp_path / "u", progress=False)
    from robots.arenas import ARENAS

    arena = ARENAS[raw["plant"]["arena"]]
    figs = make_figures(res.run_dir)
    (ax,) = figs["paths.png"].get_axes()
    walls = [ln for ln in ax.get_lines() if ln.get_gid() == "arena"]
    assert len(walls) == len(arena.segments())
    drawn = np.array([[*ln.get_xydata()[0], *ln.get_xydata()[1]] for ln in walls])
    np.testing.assert_allclose(drawn, arena.segments())
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(t.startswith("arena ") for t in texts)
    n = raw["robots"]["count"]
    assert [t for t in texts if t.startswith("robot ")] == [f"robot {i}" for i in range(n)]


def test_blocks_and_deviations_are_marked_over_the_ticks_they_acted(tmp_path: Path) -> None:
    """Each band runs from the fault's start event to its ``<kind>_end`` event, the ticks it
    acted (T = 0.3: a block from 1.0 s for 1.9 s acts from 1.2 s up to 3.0 s, not 2.9 s);
    a window lasting to the end of the mission is drawn to its scheduled end."""
    raw = yaml.safe_load((CONFIGS / "quick.yaml").read_text())
    raw["name"] = "deviations"
    raw["duration"] = 8.0
    raw["faults"] = [{"at": 1.0, "kind": "block", "robot": 1, "duration": 1.9},
                     {"at": 2.1, "kind": "slip", "robot": 3, "duration": 0.9, "factor": 0.5},
                     {"at": 3.0, "kind": "bias", "robot": 2, "duration": 1.5, "velocity": [0.05, 0.0]},
                     {"at": 4.0, "kind": "map_offset", "robot": 0, "duration": 10.0, "shift": [0.05, 0.0]}]
    res = simulate(FormationApp(), parse(raw), tmp_path / "run", progress=False)
    events = {e.kind: e for e in run_events(load_run(res.run_dir)) if e.robot is not None}
    assert sorted(events) == ["bias", "block", "map_offset", "slip"]  # no separate *_end marks
    spans = {k: (e.robot, e.t, e.end) for k, e in events.items()}
    assert spans["block"] == (1, pytest.approx(1.2), pytest.approx(3.0))
    assert spans["slip"] == (3, pytest.approx(2.1), pytest.approx(3.0))
    assert spans["bias"] == (2, pytest.approx(3.0), pytest.approx(4.5))
    assert spans["map_offset"] == (0, pytest.approx(4.2), pytest.approx(14.0))
    figs = make_figures(res.run_dir)
    for name in ("estimation_error.png", "task_errors.png", "inputs.png", "formation.png"):
        ax = figs[name].get_axes()[0]
        gids = {a.get_gid() or "" for a in ax.get_children()}
        for kind, e in events.items():
            assert f"event:{kind}:{e.t:g}" in gids, (name, kind)
            assert f"event:{kind}:{e.t:g}:span" in gids, (name, kind)
        assert not any(g.startswith("event:") and "_end" in g for g in gids), name
        texts = {t.get_text() for t in ax.get_legend().get_texts()}
        assert {"robot blocked", "robot biased", "robot slipping", "robot on a shifted map"} <= texts, name
