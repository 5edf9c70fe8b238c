"""Unicycle missions end to end: the controller sees only the EKF, the formation converges."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from robots.app import FormationApp
from robots.mission import parse
from runtime.errors import MissionError
from runtime.plant import check_plant
from runtime.runs import load_run
from runtime.sim import simulate
from tests.conftest import CONFIGS


def short(name: str, duration: float) -> dict:
    raw = yaml.safe_load((CONFIGS / name).read_text())
    raw["duration"] = duration
    return raw


def test_experiment1_with_unicycles_converges_on_localization_alone(tmp_path: Path) -> None:
    raw = short("experiment1_unicycle.yaml", 51.0)  # just before the second corner
    res = simulate(FormationApp(), parse(copy.deepcopy(raw)), tmp_path / "u", progress=False)
    run = load_run(res.run_dir)
    m = run.channel("/fleet/metrics")
    assert m["formation_error"][-1] < 0.1 * m["formation_error"][0]
    assert m["formation_error"][-1] < 0.06
    positions = []
    for i in range(5):
        st = run.channel(f"/robot/{i}/state")
        true, meas = st["true_position"], st["measured_position"]
        loc_err = np.linalg.norm(true - meas, axis=1)
        assert np.all(loc_err[10:] < 0.05)          # the EKF stays within a few centimetres ...
        assert np.any(loc_err > 1e-4)               # ... and is what the controller sees, not the truth
        assert np.allclose(st["measured_position"], st["plant.est_pose"][:, :2])
        positions.append(true)
    p = np.stack(positions, axis=1)
    closest = min(np.linalg.norm(p[:, a] - p[:, b], axis=1).min() for a in range(5) for b in range(a + 1, 5))
    assert closest > 0.13  # two Khepera III bodies (0.065 m radius) never touch
    from robots.plots import plot_run

    names = {f.name for f in plot_run(res.run_dir)}
    assert "localization.png" in names
    assert (res.run_dir / "figures" / "localization.png").read_bytes().startswith(b"\x89PNG")


def test_every_plant_of_the_missions_passes_the_checker() -> None:
    from robots.agent import make_plant
    from robots.plants.spec import make_world

    for name in ("experiment1.yaml", "experiment1_unicycle.yaml", "experiment2_unicycle.yaml"):
        m = parse(yaml.safe_load((CONFIGS / name).read_text()))
        world = make_world(m.plant, m.n_robots)
        if world is not None:  # the others must be where the laser can see them
            for j in range(m.n_robots):
                world.update_from(j, [*m.initial[j], np.pi / 2])
        assert check_plant(make_plant(m, 0, world=world)) == [], name


@pytest.mark.parametrize(("edit", "path"), [
    ({"robots.dims": 3}, "plant.model"),
    ({"plant.arena": "moon"}, "plant.arena"),
    ({"plant.localization.beam_stride": 0}, "plant.localization.beam_stride"),
    ({"robots.initial": [[-1.0, 1.0], [1.2, 0.8], [1.6, 0.9], [1.9, 1.2], [1.3, 1.7]]}, "robots.initial[0]"),
])
def test_plant_errors_name_the_field(edit: dict, path: str) -> None:
    raw = yaml.safe_load((CONFIGS / "experiment1_unicycle.yaml").read_text())
    for dotted, value in edit.items():
        node = raw
        keys = dotted.split(".")
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    if edit.get("robots.dims") == 3:
        raw["robots"]["initial"] = [[*p, 0.0] for p in raw["robots"]["initial"]]
        for piece in raw["centroid"]["path"]:
            for key in ("from", "to", "center"):
                if key in piece:
                    piece[key] = [*piece[key], 0.0]
    with pytest.raises(MissionError) as exc:
        parse(raw)
    assert exc.value.path == path
