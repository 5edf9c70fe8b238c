"""The lockstep simulator running the formation app: Theorem 1, bounds, determinism."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from robots import formation
from robots.app import FormationApp
from robots.mission import parse
from runtime.runs import load_run, read_messages
from runtime.sim import simulate
from tests.conftest import CONFIGS

APP = FormationApp()


def base_mission(**over: Any) -> dict[str, Any]:
    m: dict[str, Any] = {
        "name": "t1", "seed": 5,
        "robots": {"count": 5, "dims": 2,
                   "initial": [[0.9, 1.0], [1.2, 0.8], [1.6, 0.9], [1.9, 1.2], [1.3, 1.7]]},
        "sample_time": 0.3, "duration": 90,
        "gains": {"observer": 0.6, "centroid": 0.5, "formation": 0.5},
        "control": {"law": "unsaturated"},
        # Constant speed and a fixed heading: the feedforward is exact in discrete time,
        # so the errors must vanish (Theorem 1), not merely stay bounded.
        "centroid": {"path": {"kind": "line", "from": [1.0, 1.0], "to": [30.0, 1.0]},
                     "speed": {"cruise": 0.05}},
        "formation": [{"at": 0, "shape": {"kind": "v", "spacing": 0.3, "angle_deg": 90}, "heading": 0}],
        "topology": [{"at": 0, "edges": [[0, 1], [1, 2], [2, 3], [3, 4], [4, 0]]}],
        "record": {"estimates": "all"},
    }
    m.update(over)
    return m


def run(tmp_path: Path, raw: dict[str, Any], name: str = "run") -> tuple[Any, dict[str, np.ndarray]]:
    mission = parse(copy.deepcopy(raw))
    res = simulate(APP, mission, tmp_path / name, progress=False)
    return res, load_run(res.run_dir).channel("/fleet/metrics")


@pytest.mark.parametrize("law", ["unsaturated", "saturated"])
def test_theorem1_errors_decay_exponentially_on_a_fixed_directed_ring(tmp_path: Path, law: str) -> None:
    _, m = run(tmp_path, base_mission(control={"law": law}))
    t = m["t"]
    for key in ("centroid_error", "formation_error", "estimation_error"):
        y = m[key]
        assert y[-1] < 1e-6, f"{key} ends at {y[-1]:.3g}"
        # Exponential decay: the error shrinks by a steady factor over equal windows.
        a, b, c = (np.nanmax(y[(t >= s) & (t < s + 15)]) for s in (30, 45, 60))
        assert b < 0.5 * a, f"{key}: {a:.3g} {b:.3g}"
        assert c < 0.5 * b, f"{key}: {b:.3g} {c:.3g}"


def test_scaled_law_never_exceeds_max_speed(tmp_path: Path) -> None:
    raw = yaml.safe_load((CONFIGS / "experiment1_saturated.yaml").read_text())
    raw["control"].pop("scale")  # the loader's factors, which guarantee max_speed
    res, m = run(tmp_path, raw)
    assert np.nanmax(m["input_norms"]) <= 0.25 + 1e-12
    assert res.summary["inputs"]["bound_exceeded_ticks"] == 0
    # The tanh terms do saturate: at the start some robot comes close to its tick's bound.
    mission = parse(copy.deepcopy(raw))
    ratio = [np.max(m["input_norms"][k] / formation.saturated_bound(mission.law, mission.reference.sample(float(t)), 5, 2))
             for k, t in enumerate(m["t"][:10])]
    assert 0.8 < max(ratio) <= 1.0


def test_saturated_law_respects_its_bound_at_every_tick(tmp_path: Path) -> None:
    raw = yaml.safe_load((CONFIGS / "experiment1.yaml").read_text())
    raw["control"] = {"law": "saturated"}
    raw["duration"] = 60
    mission = parse(copy.deepcopy(raw))
    _, m = run(tmp_path, raw)
    for k, t in enumerate(m["t"]):
        bound = formation.saturated_bound(mission.law, mission.reference.sample(float(t)), 5, 2)
        assert np.all(m["input_norms"][k] <= bound + 1e-12)


def test_same_seed_same_run_bit_for_bit(tmp_path: Path) -> None:
    raw = base_mission(duration=20, plant={"model": "single_integrator", "localization_noise": 0.01})
    _, a = run(tmp_path, raw, "a")
    _, b = run(tmp_path, raw, "b")
    _, c = run(tmp_path, dict(raw, seed=6), "c")
    for key in ("estimation_error", "centroid_error", "input_norms"):
        assert np.array_equal(a[key], b[key])
    assert not np.array_equal(a["estimation_error"], c["estimation_error"])


def test_run_directory_contents(tmp_path: Path) -> None:
    res, m = run(tmp_path, base_mission(duration=6, record={"estimates": "own"}))
    d = res.run_dir
    assert {p.name for p in d.iterdir()} >= {"mission.yaml", "run.mcap", "summary.json"}
    assert len(m["t"]) == 21  # ticks at 0, 0.3, ..., 6.0
    loaded = load_run(d)
    st = loaded.channel("/robot/3/state")
    assert st["true_position"].shape == (21, 2)
    assert st["own_estimate"].shape == (21, 2)
    assert np.isnan(st["estimate"]).all() if st["estimate"] is not None else True
    # The resolved mission reproduces the run.
    again = parse(yaml.safe_load((d / "mission.yaml").read_text()))
    assert again.n_robots == 5
    assert again.law.kind == "unsaturated"
    # Robot 0 publishes right after each of its 21 ticks, before robot 1's tick at the same
    # instant: robot 1 accepts all 21 (holding each for its next tick), and uses 20.
    assert res.summary["robots"]["1"]["accepted"] == 21
    used = [msg["used"] for _, _, msg in read_messages(d / "run.mcap", topics=["/robot/1/link"])]
    assert sum(len(u) for u in used) == 20
