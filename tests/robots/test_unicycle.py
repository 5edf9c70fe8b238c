"""The Khepera III-like unicycle plant and the mission's ``plant:`` section."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.arenas import ARENAS
from robots.plants import laser as lz
from robots.plants import spec as ps
from robots.plants.integrator import SingleIntegrator
from robots.plants.unicycle import KheperaIII, OdometryNoise, Unicycle, point_ahead, saturate
from robots.plants.world import World
from runtime.errors import MissionError
from runtime.plant import check_plant
from tests.conftest import CONFIGS

pytestmark = pytest.mark.filterwarnings(
    "ignore:mypy_extensions.TypedDict is deprecated:DeprecationWarning"
)
relaxed = settings(deadline=None, max_examples=80)
K3 = KheperaIII()
EXACT = OdometryNoise(noise=0.0, slip=0.0)


def open_floor(pose, **kw) -> Unicycle:
    """A robot alone on an empty floor, dead-reckoning (no walls to see)."""
    kw.setdefault("odometry", EXACT)
    kw.setdefault("initial_sigma", (0.0, 0.0, 0.0))
    kw.setdefault("avoidance", None)
    return Unicycle(np.asarray(pose, dtype=float), localize=False,
                    rng=np.random.default_rng(0), **kw)


def drive(plant: Unicycle, u, seconds: float, T: float = 0.3) -> list[np.ndarray]:
    out = []
    for _ in range(int(round(seconds / T))):
        plant.apply(np.asarray(u, dtype=float), T)
        out.append(plant.truth()["position"])
    return out


# ------------------------------------------------------------------- conformance


def test_check_plant_passes_for_the_single_integrator_and_the_unicycle():
    assert check_plant(SingleIntegrator(np.array([1.0, 2.0]), noise=0.01)) == []
    spec = ps.parse_plant({"model": "unicycle", "arena": "room1"}, "plant", 1)
    world = ps.make_world(spec, 1)
    uni = ps.make_plant(spec, 0, np.array([1.4, 1.4]), world, np.random.default_rng(1))
    assert isinstance(uni, Unicycle)
    assert check_plant(uni) == []
    assert check_plant(open_floor([0.0, 0.0, 0.0])) == []
    assert check_plant(Unicycle(np.zeros(3))) == []       # a world of its own, no walls


def test_measure_is_the_localization_estimate_not_the_truth():
    world = World(ARENAS["room1"], 1)
    u = Unicycle(np.array([1.4, 1.4, 0.5]), world=world, rng=np.random.default_rng(2),
                 initial_sigma=(0.03, 0.03, 0.02))
    m = u.measure()
    np.testing.assert_array_equal(m, u.est_pose[:2])
    assert np.linalg.norm(m - u.truth()["position"]) > 1e-4
    assert isinstance(u.truth()["heading"], float)
    # The world holds the true pose, which the other robots' lasers see.
    np.testing.assert_allclose(world.pose(0), u.true_pose)


# -------------------------------------------------------------------- kinematics


@pytest.mark.parametrize("u", [(0.08, 0.05), (-0.05, 0.0), (0.0, -0.12), (0.2, 0.2)])
def test_constant_command_is_tracked_within_the_limits(u):
    plant = open_floor([1.0, 1.0, math.pi / 2])
    path = drive(plant, u, 12.0)
    v = (path[-1] - path[-11]) / 3.0
    np.testing.assert_allclose(v, u, atol=2e-3)
    assert K3.max_wheel_speed > np.hypot(*u)


def test_command_above_the_limits_is_saturated_to_the_wheel_speed():
    plant = open_floor([0.0, 0.0, 0.0])
    path = drive(plant, (1.0, 0.0), 6.0)
    v = (path[-1] - path[-11]) / 3.0
    assert np.linalg.norm(v) == pytest.approx(K3.max_wheel_speed, rel=1e-3)
    assert v[0] > 0.0
    assert abs(v[1]) < 1e-3
    # Turning on the spot saturates the turn rate too.
    spin = open_floor([0.0, 0.0, 0.0], robot=KheperaIII(offset=0.01))
    spin.apply(np.array([0.0, 1.0]), 0.05)
    assert abs(spin.telemetry()["omega"]) <= K3.max_wheel_speed * 2 / K3.wheel_base + 1e-9


def test_acceleration_is_limited_per_wheel():
    plant = open_floor([0.0, 0.0, 0.0])
    plant.apply(np.array([0.3, 0.0]), 0.1)
    # From rest at 1 m/s^2, 0.1 s covers at most a t^2 / 2 = 5 mm.
    assert 0.0 < plant.truth()["position"][0] <= 0.5 * 1.0 * 0.1 ** 2 + 1e-9


def test_zero_command_from_rest_does_not_move():
    plant = Unicycle(np.array([1.4, 1.4, 0.3]), world=World(ARENAS["room1"], 1),
                     rng=np.random.default_rng(3))
    before = plant.true_pose
    for _ in range(10):
        plant.apply(np.zeros(2), 0.3)
    np.testing.assert_array_equal(plant.true_pose, before)


def test_a_sideways_command_turns_the_robot_first():
    plant = open_floor([0.0, 0.0, 0.0])
    drive(plant, (0.0, 0.1), 6.0)
    assert plant.truth()["heading"] == pytest.approx(math.pi / 2, abs=0.01)
    assert plant.truth()["position"][1] > 0.4


@relaxed
@given(theta=st.floats(-math.pi, math.pi), ux=st.floats(-0.5, 0.5), uy=st.floats(-0.5, 0.5))
def test_point_ahead_moves_the_offset_point_with_the_command(theta, ux, uy):
    d = 0.05
    v, om = point_ahead(ux, uy, theta, d)
    c, s = math.cos(theta), math.sin(theta)
    # Velocity of p + d h: v h + d omega h_perp.
    assert v * c - d * om * s == pytest.approx(ux, abs=1e-12)
    assert v * s + d * om * c == pytest.approx(uy, abs=1e-12)


@relaxed
@given(v=st.floats(-2.0, 2.0), om=st.floats(-50.0, 50.0))
def test_saturation_respects_the_wheels_and_keeps_the_ratio(v, om):
    sv, so = saturate(v, om, K3)
    half = 0.5 * K3.wheel_base
    assert max(abs(sv + half * so), abs(sv - half * so)) <= K3.max_wheel_speed * (1 + 1e-12)
    assert sv * om == pytest.approx(so * v, abs=1e-9)
    assert abs(sv) <= abs(v)
    assert abs(so) <= abs(om)
    if max(abs(v + half * om), abs(v - half * om)) <= K3.max_wheel_speed:
        assert (sv, so) == (v, om)


@relaxed
@given(theta=st.floats(-math.pi, math.pi), ux=st.floats(-1.0, 1.0), uy=st.floats(-1.0, 1.0))
def test_the_plant_commands_what_point_ahead_and_saturate_specify(theta, ux, uy):
    plant = open_floor([0.5, -0.2, theta])
    plant.apply(np.array([ux, uy]), K3.fine_step)         # one integration step
    v, om = saturate(*point_ahead(ux, uy, theta, K3.offset), K3)
    tel = plant.telemetry()
    assert (tel["v"], tel["omega"]) == pytest.approx((v, om), rel=1e-12, abs=1e-12)


def test_exact_odometry_dead_reckons_exactly_and_noise_makes_it_drift():
    exact = open_floor([0.0, 0.0, 0.0])
    drive(exact, (0.1, 0.05), 20.0)
    np.testing.assert_allclose(exact.est_pose, exact.true_pose, atol=1e-12)
    drifts = []
    for seed in range(8):
        p = Unicycle(np.array([0.0, 0.0, 0.0]), localize=False, avoidance=None,
                     initial_sigma=(0.0, 0.0, 0.0), odometry=OdometryNoise(0.005, 0.005),
                     rng=np.random.default_rng(seed))
        drive(p, (0.1, 0.0), 20.0)
        drifts.append(np.linalg.norm(p.est_pose[:2] - p.true_pose[:2]))
    # 2 m of travel: a heading error of a few degrees gives centimetres, never zero.
    assert 1e-3 < np.mean(drifts) < 0.3


def test_telemetry_is_json_with_a_decimated_scan():
    world = World(ARENAS["room1"], 2)
    world.set_pose(1, np.array([2.0, 1.4, 0.0]))
    u = Unicycle(np.array([1.4, 1.4, 0.0]), world=world, rng=np.random.default_rng(4))
    u.apply(np.array([0.05, 0.0]), 0.3)
    tel = json.loads(json.dumps(u.telemetry(scan_every=4), allow_nan=False))
    assert set(tel) >= {"est_pose", "est_cov_diag", "true_pose", "v", "omega",
                        "avoidance_active", "scan", "lines_matched"}
    assert len(tel["scan"]) == len(range(0, 683, 4))
    assert tel["lines_matched"] >= 2
    assert all(c > 0 for c in tel["est_cov_diag"])
    assert "scan" not in u.telemetry()


def test_the_recorded_scan_carries_the_pose_it_was_taken_from():
    # One scan per 0.3 s period, taken at the start of each step: 0.3 s of motion before
    # the record, so the pose of the scan is not the pose of the record.
    sensor = replace(lz.URG04LX, period=0.3)
    u = Unicycle(np.array([1.4, 1.4, 0.0]), world=World(ARENAS["room1"], 1), sensor=sensor,
                 rng=np.random.default_rng(4))
    u.apply(np.array([0.1, 0.05]), 0.3)
    before = u.true_pose
    u.apply(np.array([0.1, 0.05]), 0.3)
    tel = u.telemetry(scan_every=2)
    np.testing.assert_allclose(tel["scan_pose"], before)
    assert np.linalg.norm(np.subtract(tel["true_pose"], before)[:2]) > 0.01


def test_bad_commands_are_rejected():
    u = open_floor([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="robot 0"):
        u.apply(np.array([0.1, 0.0, 0.0]), 0.3)
    with pytest.raises(ValueError, match="finite"):
        u.apply(np.array([np.nan, 0.0]), 0.3)


# -------------------------------------------------------------------- plant spec


def test_default_section_is_the_single_integrator():
    spec = ps.parse_plant(None, "plant", 5)
    assert spec.model == "single_integrator"
    assert spec.localization_noise == 0.0
    spec = ps.parse_plant({"localization_noise": 0.02, "velocity_noise": 0.01}, "plant", 5)
    assert ps.parse_plant(spec.resolved(), "plant", 5) == spec
    plant = ps.make_plant(spec, 0, np.array([1.0, 2.0, 3.0]), ps.make_world(spec, 5),
                          np.random.default_rng(0))
    assert plant.velocity_noise == 0.01
    assert isinstance(plant, SingleIntegrator)
    assert plant.noise == 0.02
    assert plant.dims == 3


def test_unicycle_section_defaults_and_round_trip():
    spec = ps.parse_plant({"model": "unicycle", "arena": "room1"}, "plant", 3)
    assert spec.initial_heading_deg == (90.0, 90.0, 90.0)
    assert spec.avoidance is not None
    assert spec.avoidance.distance == 0.10
    assert spec.localization.map_error is None
    assert spec.laser.period == 0.1
    full = {
        "model": "unicycle", "arena": "corridor20", "initial_heading_deg": [0, 10, 20],
        "localization": {"noise": 0.01, "initial_error": 0.05, "initial_heading_error_deg": 3,
                         "map_error": {"shift": [0.05, 0.0], "rotate_deg": 1.0}},
        "laser": {"period": 0.2, "noise_scale": 0.5},
        "avoidance": {"distance": 0.25, "gain": 0.5},
        "odometry": {"noise": 0.02, "slip": 0.01},
    }
    spec = ps.parse_plant(full, "plant", 3)
    assert spec.initial_heading_deg == (0.0, 10.0, 20.0)
    assert spec.localization.map_error == ps.MapErrorSpec(shift=(0.05, 0.0), rotate_deg=1.0)
    assert (spec.odometry.noise, spec.odometry.slip) == (0.02, 0.01)
    again = ps.parse_plant(yaml.safe_load(yaml.safe_dump(spec.resolved())), "plant", 3)
    assert again == spec
    off = ps.parse_plant({"model": "unicycle", "arena": "room1", "avoidance": False}, "plant", 1)
    assert off.avoidance is None
    assert ps.parse_plant(off.resolved(), "plant", 1) == off


@pytest.mark.parametrize(("raw", "path", "message"), [
    ({"model": "tank"}, "plant.model", "single_integrator | unicycle"),
    ({"model": "unicycle"}, "plant.arena", "required"),
    ({"model": "unicycle", "arena": "moon"}, "plant.arena", "room1 | corridor20"),
    ({"model": "unicycle", "arena": "room1", "colour": "red"}, "plant.colour", "unknown field"),
    ({"model": "unicycle", "arena": "room1", "laser": {"period": 0}}, "plant.laser.period", ">= 0.01"),
    ({"model": "unicycle", "arena": "room1", "laser": {"period": 1e-9}}, "plant.laser.period", ">= 0.01"),
    ({"model": "unicycle", "arena": "room1", "odometry": {"slop": 1}}, "plant.odometry.slop",
     "unknown field"),
    ({"model": "unicycle", "arena": "room1", "initial_heading_deg": [1, 2]},
     "plant.initial_heading_deg", "list of 3"),
    ({"model": "unicycle", "arena": "room1", "localization_noise": 0.1},
     "plant.localization_noise", "localization.noise"),
    ({"model": "unicycle", "arena": "room1", "localization": {"map_error": {"shift": [1]}}},
     "plant.localization.map_error.shift", "2 numbers"),
    ({"model": "unicycle", "arena": "room1", "avoidance": {"distance": -1}},
     "plant.avoidance.distance", "> 0"),
    ({"arena": "room1"}, "plant.arena", "only model: unicycle"),
    ({"model": "unicycle", "arena": "room1", "velocity_noise": 0.1}, "plant.velocity_noise",
     "odometry"),
])
def test_bad_sections_name_the_field(raw, path, message):
    with pytest.raises(MissionError, match=message) as err:
        ps.parse_plant(raw, "plant", 3)
    assert err.value.path == path


def test_the_unicycle_needs_two_dimensions():
    with pytest.raises(MissionError, match="robots.dims must be 2") as err:
        ps.parse_plant({"model": "unicycle", "arena": "room1"}, "plant", 3, dims=3)
    assert err.value.path == "plant.model"


def test_make_plant_places_the_robot_with_its_heading_in_the_shared_world():
    spec = ps.parse_plant({"model": "unicycle", "arena": "room1",
                           "initial_heading_deg": [0, 45],
                           "localization": {"map_error": {"shift": [0.1, 0.0]}}}, "plant", 2)
    world = ps.make_world(spec, 2)
    plants = [ps.make_plant(spec, i, p, world, np.random.default_rng(i))
              for i, p in enumerate(np.array([[1.0, 1.0], [2.0, 1.0]]))]
    assert plants[1].truth()["heading"] == pytest.approx(math.pi / 4)
    np.testing.assert_allclose(world.circles(0)[:, :2], [[2.0, 1.0]])
    # A restarted robot resumes from its last true pose, in the same world.
    resumed = ps.make_plant(spec, 1, np.array([2.0, 1.5]), world, np.random.default_rng(5), heading=1.0)
    assert resumed.truth()["heading"] == pytest.approx(1.0)
    np.testing.assert_allclose(world.circles(0)[:, :2], [[2.0, 1.5]])
    assert plants[0].map.segments()[0, 0] == pytest.approx(0.1)   # the believed map
    with pytest.raises(ValueError, match="World"):
        ps.make_plant(spec, 0, np.array([1.0, 1.0]), None, np.random.default_rng(0))


def test_check_initial_rejects_impossible_starts():
    spec = ps.parse_plant({"model": "unicycle", "arena": "room1"}, "plant", 3)
    ps.check_initial(spec, np.array([[1.0, 1.0], [1.5, 1.0], [2.0, 1.0]]))
    with pytest.raises(MissionError, match="inside an obstacle") as err:
        ps.check_initial(spec, np.array([[1.0, 1.0], [0.2, 2.3], [2.0, 1.0]]))
    assert err.value.path == "robots.initial[1]"
    with pytest.raises(MissionError, match="from a wall"):
        ps.check_initial(spec, np.array([[1.0, 1.0], [1.5, 1.0], [2.0, 0.03]]))
    with pytest.raises(MissionError, match="overlap") as err:
        ps.check_initial(spec, np.array([[1.0, 1.0], [1.05, 1.0], [2.0, 1.0]]))
    assert err.value.path == "robots.initial[1]"


@pytest.mark.parametrize(("config", "arena"), [("experiment1.yaml", "room1"),
                                               ("experiment2.yaml", "corridor20")])
def test_the_paper_experiments_start_inside_their_arenas(config, arena):
    raw = yaml.safe_load((CONFIGS / config).read_text())
    spec = ps.parse_plant({"model": "unicycle", "arena": arena}, "plant", raw["robots"]["count"])
    ps.check_initial(spec, np.array(raw["robots"]["initial"]))


# ------------------------------------------------------------------- contact

ROOM = ARENAS["room1"]


def walled(pose, world=None, robot_id=0, **kw) -> Unicycle:
    """A robot in room1 (or ``world``), dead-reckoning with exact odometry, no avoidance."""
    kw.setdefault("odometry", EXACT)
    kw.setdefault("initial_sigma", (0.0, 0.0, 0.0))
    kw.setdefault("avoidance", None)
    return Unicycle(np.asarray(pose, dtype=float), robot_id=robot_id,
                    world=world if world is not None else World(ROOM, 1),
                    localize=False, rng=np.random.default_rng(robot_id), **kw)


def clearance(p) -> float:
    """Distance [m] from the body's edge to the nearest wall or obstacle (negative: overlap)."""
    return float(ROOM.clearance(np.asarray(p)[None])[0]) - K3.body_radius


@pytest.mark.parametrize(("pose", "u"), [
    ([3.8, 2.0, 0.0], [0.3, 0.0]),            # head-on into the east wall (x = 4.2)
    ([3.8, 2.0, math.pi], [0.3, 0.0]),         # backing into it (the laser cannot see behind)
    ([3.8, 2.0, 0.3], [0.3, 0.1]),             # at an angle: slides north along it
    ([3.6, 4.2, 0.8], [0.3, 0.3]),             # into the north-east corner past the pillar
    ([3.2, 1.0, -0.5], [0.3, -0.2]),           # into the cabinet's corner (3.7, 0.6)
])
@pytest.mark.parametrize("avoid", [False, True])
def test_a_unicycle_driven_at_a_wall_stops_at_it_and_the_contacts_are_recorded(pose, u, avoid):
    plant = walled(pose, avoidance=ps.AvoidanceParams() if avoid else None)
    contacts = 0
    for _ in range(100):                       # 30 s at up to 0.32 m/s: far enough to pass through
        before = plant.truth()["position"]
        plant.apply(np.array(u, dtype=float), 0.3)
        p = plant.truth()["position"]
        assert clearance(p) >= -1e-9, f"the body is {-clearance(p):.4f} m into a wall at {p}"
        # Never out of the room either (a body that tunnelled would come out beyond the wall).
        assert ROOM.clearance(p[None])[0] > 0
        assert np.linalg.norm(p - before) <= 0.3 * 0.32
        tel = plant.telemetry()
        assert tel["contact"] == {"wall": plant.contact[0], "robots": []}
        contacts += tel["contact"]["wall"]
        if tel["contact"]["wall"]:
            assert clearance(p) < 0.1         # touched within the last step's reach
    if not avoid:                              # avoidance may hold it short of the wall
        assert contacts > 30                   # it keeps pressing: contact in most ticks
        assert clearance(plant.truth()["position"]) < 0.005


def test_a_body_held_by_a_wall_slides_along_it():
    plant = walled([4.0, 1.5, 0.0])
    drive(plant, [0.2, 0.1], 3.0)              # reaches the wall, then keeps going north
    y0 = plant.truth()["position"][1]
    drive(plant, [0.2, 0.1], 3.0)
    p = plant.truth()["position"]
    assert p[0] == pytest.approx(4.2 - K3.body_radius, abs=1e-6)
    assert p[1] - y0 > 0.15                    # the tangential part of the motion is kept
    assert plant.contact[0]


@relaxed
@given(x=st.floats(1.0, 3.2), y=st.floats(1.0, 3.6), th=st.floats(-math.pi, math.pi),
       ang=st.floats(-math.pi, math.pi), speed=st.floats(0.05, 1.0))
def test_no_command_takes_the_body_through_a_wall(x, y, th, ang, speed):
    plant = walled([x, y, th])
    u = [speed * math.cos(ang), speed * math.sin(ang)]
    for _ in range(60):
        plant.apply(np.array(u), 0.3)
        assert clearance(plant.truth()["position"]) >= -1e-9


def pair(world, a, b, **kw):
    return (walled(a, world=world, robot_id=0, **kw), walled(b, world=world, robot_id=1, **kw))


@pytest.mark.parametrize("offset", [0.0, 0.03, 0.1])
@pytest.mark.parametrize("shared", [True, False])
def test_two_robots_driven_into_each_other_do_not_overlap(offset, shared):
    # shared: one world, the second robot sees the first's new pose (fleet sim's order);
    # else each robot has its own world, fed the other's pose at the start of every tick
    # (both see the other's old pose, as agents fed from the truth board).
    R = K3.body_radius
    worlds = [World(ROOM, 2)] * 2 if shared else [World(ROOM, 2), World(ROOM, 2)]
    a = walled([1.2, 2.0, 0.0], world=worlds[0], robot_id=0)
    b = walled([3.0, 2.0 + offset, math.pi], world=worlds[1], robot_id=1)
    touched = []
    least = math.inf
    for _ in range(60):
        if not shared:
            worlds[0].update_from(1, b.true_pose)
            worlds[1].update_from(0, a.true_pose)
        a.apply(np.array([0.25, 0.0]), 0.3)
        b.apply(np.array([-0.25, 0.0]), 0.3)
        d = float(np.linalg.norm(a.truth()["position"] - b.truth()["position"]))
        assert d >= 2 * R - 1e-9, f"the bodies overlap by {2 * R - d:.4f} m"
        least = min(least, d)
        touched.append((a.contact[1], b.contact[1]))
    if offset == 0.0:
        assert least < 2 * R + 0.005            # face to face, held at contact
    assert any(ca == (1,) for ca, _ in touched)
    assert any(cb == (0,) for _, cb in touched)


def test_a_robot_is_held_by_a_standing_robot():
    world = World(ROOM, 2)
    a, b = pair(world, [1.5, 2.0, 0.0], [2.5, 2.0, 0.0])
    for _ in range(30):
        a.apply(np.array([0.3, 0.0]), 0.3)
        b.apply(np.array([0.0, 0.0]), 0.3)
        assert np.linalg.norm(a.truth()["position"] - b.truth()["position"]) >= 2 * K3.body_radius - 1e-9
    assert a.contact == (False, (1,))
    assert b.contact == (False, ())             # it did not move: nothing held it back
