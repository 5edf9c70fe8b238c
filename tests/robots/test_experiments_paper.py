"""The bundled missions against the paper's section 7: eq. 46's 25 cm/s, a fixed bound over
the speed campaign, and experiment 2's blend without robots crossing."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest

from robots.app import FormationApp
from robots.mission import parse
from robots.plants.avoidance import AvoidanceParams
from robots.plants.unicycle import KheperaIII
from runtime import campaign as cp
from runtime.missionfile import read_yaml
from runtime.runs import load_run
from runtime.sim import simulate
from tests.conftest import CONFIGS

PAPER_BOUND = 0.25  # [m/s], section 7.1


@pytest.mark.parametrize("name", ["experiment1_saturated.yaml", "experiment1_unicycle_saturated.yaml"])
def test_saturated_experiments_saturate_at_the_papers_25_cm_per_s(name: str) -> None:
    m = parse(read_yaml(CONFIGS / name))
    assert m.law.kind == "scaled"
    assert m.max_speed == PAPER_BOUND
    # The two tanh terms together reach 25 cm/s in norm (sqrt(n) per component-wise tanh).
    assert math.sqrt(m.dims) * (m.law.sf1 + m.law.sf2) == pytest.approx(PAPER_BOUND, rel=1e-3)


def test_saturated_experiment_uses_more_of_the_bound_than_the_guaranteed_factors(tmp_path: Path) -> None:
    raw = read_yaml(CONFIGS / "experiment1_saturated.yaml")
    res = simulate(FormationApp(), parse(copy.deepcopy(raw)), tmp_path / "run", progress=False)
    peak = float(np.nanmax(load_run(res.run_dir).channel("/fleet/metrics")["input_norms"]))
    # The factors that guarantee 25 cm/s at every tick (the loader's choice without
    # control.scale) peak at 0.134 m/s; these use more of it and stay within it.
    assert 0.18 < peak <= PAPER_BOUND
    assert res.summary["inputs"]["bound_exceeded_ticks"] == 0
    auto = copy.deepcopy(raw)
    auto["control"].pop("scale")
    assert parse(auto).law.sf1 < 0.6 * parse(copy.deepcopy(raw)).law.sf1


def test_speed_campaign_keeps_the_bound_fixed() -> None:
    camp = cp.load_campaign(CONFIGS / "campaigns" / "experiment1_unicycle.yaml")
    controls = {}
    for case, raw in cp.prepare(camp):
        m = parse(raw)
        if m.law.kind == "scaled":
            controls[case.label] = (m.max_speed, m.law.sf1, m.law.sf2, m.reference.centroid.profile.cruise)
    assert len(controls) == 3
    assert len({c[:3] for c in controls.values()}) == 1, controls
    assert sorted(c[3] for c in controls.values()) == [0.05, 0.10, 0.15]


@pytest.mark.parametrize("name", ["experiment2.yaml", "experiment2_unicycle.yaml"])
def test_experiment2_robots_do_not_cross_in_the_line_to_circle_blend(name: str) -> None:
    m = parse(read_yaml(CONFIGS / name))
    ref = m.reference
    entry = ref.formation.entries[1]
    # Bodies (two radii) plus the distance below which avoidance acts.
    clearance = 2 * KheperaIII().body_radius + AvoidanceParams().distance
    closest = math.inf
    for t in np.arange(entry.at - 1.0, entry.at + entry.blend + 1.0, 0.05):
        x = ref.desired_positions(float(t))
        d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2) + np.eye(m.n_robots) * 9.0
        closest = min(closest, float(d.min()))
    assert closest > clearance + 0.1, closest
    # Robot k at corner k (the default) makes two robots meet in the blend.
    default = copy.deepcopy(read_yaml(CONFIGS / name))
    default["formation"][1]["shape"] = {"kind": "circle", "radius": 0.5}
    ref0 = parse(default).reference
    worst = min(float(np.min(np.linalg.norm(x[:, None] - x[None], axis=2) + np.eye(m.n_robots) * 9))
                for x in (ref0.desired_positions(float(t)) for t in np.arange(90.0, 120.0, 0.05)))
    assert worst < clearance
