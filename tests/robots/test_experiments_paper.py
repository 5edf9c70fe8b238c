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
    # The bundled factors: the largest equal ones (0.005 m/s steps) with which experiment 1's
    # inputs reach 25 cm/s and stay within it (the next test runs it).
    assert (m.law.sf1, m.law.sf2) == (0.12, 0.12)


def test_saturated_experiment_uses_more_of_the_bound_than_the_guaranteed_factors(tmp_path: Path) -> None:
    raw = read_yaml(CONFIGS / "experiment1_saturated.yaml")
    res = simulate(FormationApp(), parse(copy.deepcopy(raw)), tmp_path / "run", progress=False)
    peak = float(np.nanmax(load_run(res.run_dir).channel("/fleet/metrics")["input_norms"]))
    # The factors that guarantee 25 cm/s at every tick (the loader's choice without
    # control.scale) peak at 0.141 m/s; these saturate at the paper's 25 cm/s: the inputs
    # reach it (within 1 %) and no tick exceeds it.
    assert 0.99 * PAPER_BOUND < peak <= PAPER_BOUND
    assert res.summary["inputs"]["bound_exceeded_ticks"] == 0
    # 0.005 m/s more and the start exceeds it: 0.12 is the largest such factor.
    more = copy.deepcopy(raw)
    more["control"]["scale"] = [0.125, 0.125]
    res2 = simulate(FormationApp(), parse(more), tmp_path / "more", progress=False)
    assert res2.summary["inputs"]["bound_exceeded_ticks"] > 0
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


@pytest.mark.parametrize("name", ["experiment1.yaml", "experiment1_saturated.yaml",
                                  "experiment1_unicycle.yaml", "experiment1_unicycle_saturated.yaml"])
def test_experiment1_follows_circular_paths_in_the_papers_70_to_110_s(name: str) -> None:
    # Section 7.1: a U of about 5 m from [1.4, 1.4] to [2.8, 1.4], 5 cm/s, and "in the
    # interval 70-110 s the robots follow circular paths".
    m = parse(read_yaml(CONFIGS / name))
    c = m.reference.centroid
    assert c.path.length == pytest.approx(5.0, abs=0.05)
    assert np.allclose(c.path.point(0.0), [1.4, 1.4])
    assert np.allclose(c.path.end, [2.8, 1.4])
    assert c.profile.cruise == 0.05
    curving = []
    for t in np.arange(0.0, m.duration, 0.5):
        s, _ = c.profile.at(float(t))
        if 0.0 < s < c.path.length and abs(c.path.curvature(s)) > 1e-9:
            curving.append(float(t))
    assert curving[0] <= 70.0
    assert curving[-1] >= 110.0
    assert curving[0] >= 65.0
    assert curving[-1] <= 115.0
    assert np.all(np.diff(curving) < 0.51)                 # one curve, not two corners
    s0, v0 = c.profile.at(30.0)
    assert s0 == 0.0
    assert v0 == 0.0
