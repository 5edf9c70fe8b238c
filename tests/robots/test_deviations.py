"""Robot faults that make a robot deviate from what the others predict: bias, slip, map_offset."""

from __future__ import annotations

import copy
import math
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
from runtime.runs import load_run, read_messages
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
    slipping.set_ground_scale(0.5)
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


# One fault of each kind the host applies tick by tick; T = 0.3, so 1.0 s acts from the tick at
# 1.2 s and a window ending at 2.9 s holds the tick at 2.7 s, not the one at 3.0 s.
WINDOWS = [
    {"at": 1.0, "kind": "block", "robot": 1, "duration": 1.9},
    {"at": 2.1, "kind": "slip", "robot": 3, "duration": 0.9, "factor": 0.5},
    {"at": 3.0, "kind": "bias", "robot": 2, "duration": 1.5, "velocity": [0.05, 0.0]},
    {"at": 4.0, "kind": "map_offset", "robot": 0, "duration": 10.0, "shift": [0.05, 0.0]},  # to the end
    {"at": 5.0, "kind": "bias", "robot": 4, "duration": 0.1, "velocity": [0.05, 0.0]},  # holds no tick
]
EXPECTED_EVENTS = [(1.2, "block", 1), (2.1, "slip", 3), (3.0, "block_end", 1), (3.0, "bias", 2),
                   (3.0, "slip_end", 3), (4.2, "map_offset", 0), (4.5, "bias_end", 2)]


def fault_events(run_dir: Path) -> list[tuple[float, str, int]]:
    return [(round(float(m["t"]), 9), m["kind"], m["robot"])
            for _, _, m in read_messages(run_dir / "run.mcap", topics=["/faults/events"])]


def acting(rec: dict, kind: str) -> bool:
    """Does the state record say ``kind`` acted on the robot at its tick?"""
    return bool(rec.get("blocked")) if kind == "block" else kind in (rec.get("deviation") or [])


def assert_records_match_events(run_dir: Path, n: int, kinds: tuple[str, ...]) -> int:
    """Every robot's state record (but a stalled tick's, which makes no decision) says a fault of
    ``kinds`` acts exactly when the recorded events have it in force: from its start event up to
    its ``<kind>_end`` (or the end). Returns how many records said one acted."""
    events = fault_events(run_dir)
    windows: dict[tuple[str, int], list[list[float]]] = {}
    for t, k, r in events:
        if k in kinds:
            windows.setdefault((k, r), []).append([t, math.inf])
        elif k.endswith("_end") and k[:-4] in kinds:
            windows[(k[:-4], r)][-1][1] = t
    run = load_run(run_dir)
    said = 0
    for robot in range(n):
        for _, rec in run.messages(f"/robot/{robot}/state"):
            if rec.get("stalled"):
                continue
            t = float(rec["t"])
            for kind in kinds:
                expected = any(a - 1e-6 <= t < b - 1e-6 for a, b in windows.get((kind, robot), []))
                assert acting(rec, kind) == expected, (robot, kind, t)
                said += expected
    return said


def test_blocks_and_deviations_are_recorded_in_the_fault_events_when_they_act(tmp_path: Path) -> None:
    raw = mission(duration=6.0, faults=copy.deepcopy(WINDOWS))
    res = simulate(FormationApp(), parse(raw), tmp_path / "windows", progress=False)
    assert fault_events(res.run_dir) == EXPECTED_EVENTS
    # block 1.2-2.7, slip 2.1-2.7, bias 3.0-4.2, map_offset 4.2-6.0 (the last tick): 6 + 3 + 5 + 7 ticks
    assert assert_records_match_events(res.run_dir, 5, ("block", "slip", "bias", "map_offset")) == 21
