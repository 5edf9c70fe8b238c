"""configs/helix3d.yaml: a three-dimensional mission through check, sim and plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robots import checks
from robots.app import FormationApp
from robots.mission import parse
from robots.plots import FIGURES, plot_run
from runtime.missionfile import read_yaml
from runtime.runs import load_run
from runtime.sim import simulate
from tests.conftest import CONFIGS


def test_helix3d_converges_and_its_figures_are_written(tmp_path: Path) -> None:
    mission = parse(read_yaml(CONFIGS / "helix3d.yaml"))
    assert (mission.dims, mission.n_robots) == (3, 4)
    path = mission.reference.centroid.path
    # The centroid climbs: two turns of 0.5 m pitch.
    assert abs(path.end[2] - path.point(0.0)[2] - 1.0) < 1e-9
    rep = checks.check(mission)
    assert not any("strongly connected" in w or "unstable" in w for w in rep.warnings)
    res = simulate(FormationApp(), mission, tmp_path / "run", progress=False)
    m = load_run(res.run_dir).channel("/fleet/metrics")
    t = m["t"]
    moving = (t > 60) & (t < mission.reference.centroid.end_time)
    # Tracking while climbing stays within 1 cm (measured 7.8 and 4.4 mm: the feedforward
    # is held over each 0.3 s tick while the path turns), and everything converges once
    # the centroid has arrived.
    assert np.max(m["centroid_error"][moving]) < 0.01
    assert np.max(m["formation_error"][moving]) < 0.01
    assert np.max(m["estimation_error"][moving]) < 1e-4
    assert m["centroid_error"][-1] < 1e-6
    assert m["formation_error"][-1] < 1e-6
    assert m["estimation_error"][-1] < 1e-6
    written = plot_run(res.run_dir)
    names = {p.name for p in written}
    assert "paths3d.png" in names
    assert {"paths.png", "estimation_error.png", "task_errors.png", "inputs.png", "formation.png"} <= names
    for p in written:
        assert p.stat().st_size > 10_000
    assert set(names) <= set(FIGURES)


def test_paths3d_is_drawn_for_three_dimensional_runs_only(tmp_path: Path) -> None:
    raw = read_yaml(CONFIGS / "experiment2.yaml")
    raw["duration"] = 20
    res = simulate(FormationApp(), parse(raw), tmp_path / "run2d", progress=False)
    names = {p.name for p in plot_run(res.run_dir)}
    assert "paths.png" in names
    assert "paths3d.png" not in names
