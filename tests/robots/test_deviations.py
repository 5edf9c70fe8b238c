"""Robot faults that make a robot deviate from what the others predict: bias, slip, map_offset."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from robots.agent import FormationRobot
from robots.app import FormationApp
from robots.mission import parse
from robots.plants.unicycle import OdometryNoise, Unicycle
from runtime.app import TickInput
from runtime.errors import MissionError
from runtime.robotfaults import RobotFault
from runtime.runs import load_run
from runtime.sim import simulate
from tests.robots.test_robot_faults import mission

T = 0.3


def one_tick(fault: RobotFault | None) -> tuple[np.ndarray, np.ndarray, dict]:
    """(displacement of robot 2 over one tick, its commanded u, the tick's record)."""
    m = parse(mission())
    robot = FormationRobot(m, 2)
    before = robot.plant.truth()["position"].copy()
    out = robot.tick(TickInput(3.0, {}, deviations=() if fault is None else (fault,)))
    return robot.plant.truth()["position"] - before, out.record["u"], out.record


def test_bias_adds_a_steady_velocity_to_the_motion() -> None:
    moved, u, rec = one_tick(RobotFault("bias", 2, at=0.0, duration=5.0, velocity=(0.02, -0.01)))
    assert np.allclose(moved, T * (u + np.array([0.02, -0.01])), atol=1e-12)
    assert rec["deviation"] == ["bias"]
    plain, u0, rec0 = one_tick(None)
    assert np.allclose(plain, T * u0, atol=1e-12)
    assert "deviation" not in rec0


def test_slip_covers_a_fraction_of_the_commanded_motion() -> None:
    moved, u, rec = one_tick(RobotFault("slip", 2, at=0.0, duration=5.0, factor=0.25))
    assert np.allclose(moved, 0.25 * T * u, atol=1e-12)
    assert rec["deviation"] == ["slip"]


def test_map_offset_shifts_what_the_robot_believes_not_where_it_is() -> None:
    moved, _, rec = one_tick(RobotFault("map_offset", 2, at=0.0, duration=5.0, shift=(0.05, -0.03)))
    assert np.allclose(rec["measured_position"] - rec["true_position"], [0.05, -0.03], atol=1e-12)
    assert rec["deviation"] == ["map_offset"]


def test_unicycle_slip_moves_less_than_its_odometry_says() -> None:
    def robot() -> Unicycle:
        return Unicycle(np.array([0.0, 0.0, 0.0]), localize=False, rng=np.random.default_rng(0),
                        odometry=OdometryNoise(noise=0.0, slip=0.0), initial_sigma=(0.0, 0.0, 0.0),
                        avoidance=None)
    full, slipping = robot(), robot()
    slipping.ground_scale = 0.5
    for _ in range(20):
        full.apply(np.array([0.1, 0.0]), T)
        slipping.apply(np.array([0.1, 0.0]), T)
    d_full = float(full.truth()["position"][0])
    d_slip = float(slipping.truth()["position"][0])
    assert d_full > 0.3
    assert d_slip == pytest.approx(0.5 * d_full, rel=1e-9)
    # The wheels turned as commanded: dead reckoning believes the full distance.
    assert float(slipping.est_pose[0]) == pytest.approx(d_full, rel=1e-9)


def test_the_schedule_acts_in_its_window_only_and_is_recorded(tmp_path: Path) -> None:
    faults = [{"at": 3.0, "kind": "bias", "robot": 2, "duration": 1.5, "velocity": [0.05, 0.0]}]
    raw = mission(duration=6.0, faults=faults)
    res = simulate(FormationApp(), parse(copy.deepcopy(raw)), tmp_path / "bias", progress=False)
    run = load_run(res.run_dir)
    st = run.channel("/robot/2/state")
    biased = [float(rec["t"]) for _, rec in run.messages("/robot/2/state") if rec.get("deviation")]
    assert biased == pytest.approx([3.0, 3.3, 3.6, 3.9, 4.2])
    for other in (0, 1, 3, 4):
        assert not any(rec.get("deviation") for _, rec in run.messages(f"/robot/{other}/state"))
    twin = simulate(FormationApp(), parse(mission(duration=6.0)), tmp_path / "twin", progress=False)
    t2 = load_run(twin.run_dir).channel("/robot/2/state")
    k = int(np.argmin(np.abs(st["t"] - 3.0)))
    assert np.allclose(st["true_position"][: k + 1], t2["true_position"][: k + 1])  # the same until 3 s
    assert not np.allclose(st["true_position"][k + 1], t2["true_position"][k + 1])  # then pushed


@pytest.mark.parametrize(("fault", "field"), [
    ({"at": 1, "kind": "bias", "robot": 2, "duration": 1}, "faults[0].velocity"),
    ({"at": 1, "kind": "bias", "robot": 2, "duration": 1, "velocity": [0.1]}, "faults[0].velocity"),
    ({"at": 1, "kind": "slip", "robot": 2, "duration": 1, "factor": 1.5}, "faults[0].factor"),
    ({"at": 1, "kind": "slip", "robot": 2, "factor": 0.5}, "faults[0].duration"),
    ({"at": 1, "kind": "map_offset", "robot": 2, "duration": 1, "offset": 0.1}, "faults[0]"),
])
def test_bad_deviation_faults_name_the_field(fault: dict, field: str) -> None:
    with pytest.raises(MissionError) as err:
        parse(mission(faults=[fault]))
    assert err.value.path.startswith(field)
