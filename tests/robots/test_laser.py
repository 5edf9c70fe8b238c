"""The URG-04LX model, the arenas and the world the sensors see."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.arenas import ARENAS, Arena, box, map_with_error, rect_walls, segment_distance
from robots.plants import laser as lz
from robots.plants.world import World

pytestmark = pytest.mark.filterwarnings(
    "ignore:mypy_extensions.TypedDict is deprecated:DeprecationWarning"
)
relaxed = settings(deadline=None, max_examples=60)

SQUARE = Arena("square", rect_walls(4.0, 4.0))
FRONT = lz.URG04LX.n_beams // 2


def square_ranges(theta: float, half: float = 2.0) -> np.ndarray:
    """Exact ranges from the centre of a square of side 2*half to its walls."""
    phi = lz.URG04LX.angles + theta
    with np.errstate(divide="ignore"):
        return np.minimum(half / np.abs(np.cos(phi)), half / np.abs(np.sin(phi)))


# -------------------------------------------------------------------------- sensor


def test_beam_geometry_matches_the_urg04lx():
    s = lz.URG04LX
    assert s.n_beams == 683
    assert s.angles[FRONT] == 0.0
    assert math.degrees(s.step) == pytest.approx(0.3515625)
    assert math.degrees(s.fov) == pytest.approx(682 * 0.3515625)
    assert 239.5 < math.degrees(s.fov) < 240.0
    np.testing.assert_allclose(np.diff(s.angles), s.step)
    assert (s.min_range, s.max_range, s.period) == (0.02, 5.6, 0.1)


def test_noise_model_is_30mm_then_3_percent():
    s = lz.URG04LX
    np.testing.assert_allclose(s.sigma(np.array([0.1, 0.5, 1.0, 2.0, 5.0])),
                               [0.03, 0.03, 0.03, 0.06, 0.15])
    # Continuous at 1 m, and scaled by noise_scale.
    assert s.sigma(np.array([1.0 + 1e-9]))[0] == pytest.approx(0.03)
    half = lz.Urg04lx(noise_scale=0.5)
    assert half.sigma(np.array([3.0]))[0] == pytest.approx(0.045)


@pytest.mark.parametrize("theta", [0.0, 0.3, math.pi / 4, 2.0, -2.9])
def test_noiseless_scan_reads_the_square_room_exactly(theta):
    r = lz.scan(np.array([2.0, 2.0, theta]), SQUARE.segments(), np.zeros((0, 3)), None)
    np.testing.assert_allclose(r, square_ranges(theta), atol=2e-5)


def test_front_beam_reads_the_wall_within_its_noise():
    rng = np.random.default_rng(11)
    pose = np.array([2.0, 2.0, 0.0])
    reads = np.array([lz.scan(pose, SQUARE.segments(), np.zeros((0, 3)), rng)[FRONT]
                      for _ in range(400)])
    sigma = 0.06  # 3 % of 2 m
    assert np.all(np.abs(reads - 2.0) < 4.5 * sigma)
    assert abs(reads.mean() - 2.0) < 3 * sigma / math.sqrt(len(reads))
    assert reads.std() == pytest.approx(sigma, rel=0.15)


def test_a_robot_in_front_is_seen_at_its_surface_and_hides_the_wall():
    pose = np.array([2.0, 2.0, 0.0])
    other = np.array([[3.0, 2.0, 0.065]])
    r = lz.scan(pose, SQUARE.segments(), other, None)
    assert r[FRONT] == pytest.approx(1.0 - 0.065, abs=1e-9)
    # The circle subtends +-asin(0.065 / 1.0); beams beyond it see the wall again.
    half_width = math.asin(0.065)
    a = lz.URG04LX.angles
    hidden = np.abs(a) < half_width - lz.URG04LX.step
    seen_wall = (np.abs(a) > half_width + lz.URG04LX.step) & (np.abs(a) < 0.3)
    assert np.all(r[hidden] < 1.0)
    np.testing.assert_allclose(r[seen_wall], square_ranges(0.0)[seen_wall], atol=2e-5)
    # With noise, the robot is still seen at its distance within 3 sigma.
    rng = np.random.default_rng(5)
    noisy = np.array([lz.scan(pose, SQUARE.segments(), other, rng)[FRONT] for _ in range(200)])
    assert abs(noisy.mean() - 0.935) < 3 * 0.03 / math.sqrt(200)


def test_nearest_of_several_circles_wins():
    pose = np.array([0.0, 0.0, 0.0])
    circles = np.array([[3.0, 0.0, 0.1], [1.5, 0.0, 0.1], [2.0, 0.0, 0.5]])
    r = lz.scan(pose, np.zeros((0, 4)), circles, None)
    assert r[FRONT] == pytest.approx(1.4)


def test_no_return_beyond_range_or_below_minimum():
    big = Arena("hall", rect_walls(30.0, 30.0))
    r = lz.scan(np.array([15.0, 15.0, 0.0]), big.segments(), np.zeros((0, 3)), None)
    assert np.isnan(r).all()
    capped = lz.Urg04lx(no_return=5.6)
    r = lz.scan(np.array([15.0, 15.0, 0.0]), big.segments(), np.zeros((0, 3)), None, capped)
    assert np.all(r == 5.6)
    # Closer than 2 cm: no return either.
    r = lz.scan(np.array([2.0, 2.0, 0.0]), SQUARE.segments(), np.array([[2.075, 2.0, 0.065]]), None)
    assert np.isnan(r[FRONT])
    pts, beams = lz.scan_points(r)
    assert FRONT not in beams
    assert np.isfinite(pts).all()


def test_scan_points_are_the_hits_in_the_sensor_frame():
    theta = 0.7
    r = lz.scan(np.array([2.0, 2.0, theta]), SQUARE.segments(), np.zeros((0, 3)), None)
    pts, beams = lz.scan_points(r)
    assert len(beams) == lz.URG04LX.n_beams
    c, s = math.cos(theta), math.sin(theta)
    world = pts @ np.array([[c, s], [-s, c]]) + 2.0
    assert segment_distance(world, SQUARE.segments()).min(axis=1).max() < 1e-4


@relaxed
@given(x=st.floats(0.3, 3.9), y=st.floats(0.3, 4.3), theta=st.floats(-math.pi, math.pi))
def test_room1_is_closed_and_hits_lie_on_its_segments(x, y, theta):
    arena = ARENAS["room1"]
    if arena.clearance(np.array([[x, y]]))[0] < 0.07:
        return
    pose = np.array([x, y, theta])
    r = lz.true_ranges(pose, arena.segments(), np.zeros((0, 3)))
    # No beam escapes through a corner of the closed room, none is shorter than the
    # clearance, and every hit point lies on a segment.
    assert np.isfinite(r).all()
    assert r.min() >= arena.clearance(np.array([[x, y]]))[0] - 1e-5
    phi = lz.URG04LX.angles + theta
    hits = np.column_stack([x + r * np.cos(phi), y + r * np.sin(phi)])
    assert segment_distance(hits, arena.segments()).min(axis=1).max() < 1e-4


# -------------------------------------------------------------------------- arenas


@pytest.mark.parametrize("name", ["room1", "corridor20"])
def test_arena_keeps_the_experiment_path_clear(name):
    arena = ARENAS[name]
    path = arena.path
    assert len(path) >= 2
    # Sample the path densely: the formation spans about +-0.45 m (V, room1) and
    # +-0.85 m across the path (line, corridor20), plus the robots' radius.
    s = np.linspace(0.0, 1.0, 50)
    pts = np.vstack([a + s[:, None] * (b - a) for a, b in zip(path[:-1], path[1:], strict=True)])
    clear = arena.clearance(pts)
    assert clear.min() > (0.7 if name == "room1" else 0.95)
    if name == "corridor20":  # across the corridor, past pillars and jambs
        assert clear[(pts[:, 0] > 2.0) & (pts[:, 0] < 20.0)].min() > 1.2


def test_room1_and_corridor20_have_the_stated_size():
    assert ARENAS["room1"].bounds() == pytest.approx((0.0, 0.0, 4.2, 4.6))
    assert ARENAS["corridor20"].bounds() == pytest.approx((0.0, 0.0, 22.0, 3.4))
    np.testing.assert_allclose(ARENAS["room1"].path[[0, -1]], [[1.4, 1.4], [2.8, 1.4]])
    np.testing.assert_allclose(ARENAS["corridor20"].path, [[1.0, 1.7], [21.0, 1.7]])


def test_clearance_is_negative_inside_obstacles_and_outside():
    arena = Arena("a", rect_walls(4.0, 4.0), obstacles=(box(1.0, 1.0, 2.0, 2.0),))
    c = arena.clearance(np.array([[1.5, 1.5], [0.5, 0.5], [5.0, 1.0], [1.5, 2.25]]))
    np.testing.assert_allclose(c, [-0.5, 0.5, -1.0, 0.25])


def test_map_with_error_shifts_and_rotates_about_the_centre():
    arena = ARENAS["room1"]
    shifted = map_with_error(arena, shift=(0.1, -0.05))
    np.testing.assert_allclose(shifted.segments(), arena.segments() + [0.1, -0.05, 0.1, -0.05])
    turned = map_with_error(arena, rotate_deg=90.0)
    c = arena.centre()
    a = arena.segments().reshape(-1, 2) - c
    b = turned.segments().reshape(-1, 2) - c
    np.testing.assert_allclose(b, np.column_stack([-a[:, 1], a[:, 0]]), atol=1e-12)
    assert turned.name != arena.name
    assert arena.segments().flags.writeable is False


# --------------------------------------------------------------------------- world


def test_world_shows_each_robot_the_others_only():
    w = World(SQUARE, 3, radius=0.065)
    assert w.circles(0).shape == (0, 3)                 # nobody known yet
    w.set_pose(0, np.array([1.0, 1.0, 0.0]))
    w.update_from(2, np.array([3.0, 2.0]))              # a published position, no heading
    np.testing.assert_allclose(w.circles(0), [[3.0, 2.0, 0.065]])
    np.testing.assert_allclose(w.circles(1), [[1.0, 1.0, 0.065], [3.0, 2.0, 0.065]])
    assert w.others(1).shape == (2, 3)
    assert np.isnan(w.others(0)[0]).all()               # robot 1 still unknown
    w.forget(2)
    assert w.circles(0).shape == (0, 3)
    with pytest.raises(ValueError, match="pose"):
        w.set_pose(1, np.array([1.0, 2.0]))


def test_world_takes_the_published_poses_of_all_the_others_at_once():
    w = World(SQUARE, 4, radius=0.065)
    w.set_pose(0, np.array([1.0, 1.0, 0.5]))
    w.set_pose(3, np.array([2.0, 3.0, 0.1]))
    positions = np.array([[9.0, 9.0], [3.0, 2.0], [1.5, 0.5], [np.nan, np.nan]])
    headings = np.array([0.0, 1.2, np.nan, 0.3])
    w.update_all(positions, headings, skip=0)
    np.testing.assert_allclose(w.pose(0), [1.0, 1.0, 0.5])   # its own: untouched
    np.testing.assert_allclose(w.pose(1), [3.0, 2.0, 1.2])
    np.testing.assert_allclose(w.pose(2), [1.5, 0.5, 0.0])   # no heading published
    np.testing.assert_allclose(w.pose(3), [2.0, 3.0, 0.1])   # nothing new: what was known


def test_the_laser_sees_other_robots_through_the_world():
    w = World(SQUARE, 2)
    w.set_pose(0, np.array([1.0, 2.0, 0.0]))
    w.set_pose(1, np.array([2.5, 2.0, math.pi]))
    r = lz.scan(w.pose(0), w.segments(), w.circles(0), None)
    assert r[FRONT] == pytest.approx(1.5 - 0.065)
