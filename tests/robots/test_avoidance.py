"""Reactive avoidance: the rule's invariants, and robots that do (not) collide."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robots.arenas import Arena, rect_walls
from robots.plants import avoidance as av
from robots.plants import laser as lz
from robots.plants.unicycle import Unicycle
from robots.plants.world import World

pytestmark = pytest.mark.filterwarnings(
    "ignore:mypy_extensions.TypedDict is deprecated:DeprecationWarning"
)
relaxed = settings(deadline=None, max_examples=80)
R = 0.065
S = lz.URG04LX
HALL = Arena("hall", rect_walls(6.0, 4.0))


def wall_ahead(clearance: float) -> np.ndarray:
    """Noiseless ranges to a wall across the robot's heading, ``clearance`` from its edge."""
    d = R + clearance
    with np.errstate(divide="ignore"):
        r = np.where(S.cos > 1e-9, d / S.cos, np.inf)
    return np.where(r <= S.max_range, r, np.nan)


def test_silent_when_everything_is_far():
    rep = av.repulsion(wall_ahead(0.3), S.cos, S.sin, R)
    assert not rep.active
    assert rep.weight == 0.0
    assert rep.clearance == pytest.approx(0.3, abs=1e-4)
    u = np.array([0.1, -0.02])
    np.testing.assert_array_equal(av.blend(u, rep, 0.2), u)
    assert not av.repulsion(np.full(S.n_beams, np.nan), S.cos, S.sin, R).active


def test_a_wall_ahead_pushes_straight_back():
    rep = av.repulsion(wall_ahead(0.04), S.cos, S.sin, R)
    assert rep.active
    assert 0.0 < rep.weight < 1.0
    np.testing.assert_allclose(rep.direction, [-1.0, 0.0], atol=1e-9)
    assert rep.clearance == pytest.approx(0.04, abs=1e-4)
    # Driving on into it: the approach is partly cancelled and a push added.
    u = av.blend(np.array([0.1, 0.0]), rep, 0.2)
    assert u[0] < 0.1
    assert u[1] == pytest.approx(0.0, abs=1e-12)


def test_weight_falls_smoothly_to_zero_at_the_threshold():
    c = np.linspace(0.0, 0.12, 61)
    w = np.array([av.repulsion(wall_ahead(x), S.cos, S.sin, R).weight for x in c])
    assert np.all(np.diff(w) <= 1e-12)                   # monotone in the clearance
    assert w[0] == pytest.approx(1.0, abs=0.01)           # contact: full weight
    assert np.all(w[c >= 0.1] == 0.0)                      # silent from the threshold on
    assert w[np.argmin(np.abs(c - 0.098))] < 0.01          # and near it, almost nothing
    assert np.max(np.abs(np.diff(w))) < 0.1               # no jump


def test_noise_alone_does_not_trigger_it_at_formation_spacing():
    """A neighbour 0.3 m away (the experiments' V spacing): 0.17 m of clearance."""
    rng = np.random.default_rng(3)
    circles = np.array([[0.3, 0.0, R]])
    active = [av.repulsion(lz.scan(np.zeros(3), np.zeros((0, 4)), circles, rng), S.cos, S.sin,
                           R).active for _ in range(300)]
    assert not any(active)


@relaxed
@given(ux=st.floats(-0.5, 0.5), uy=st.floats(-0.5, 0.5), phi=st.floats(-math.pi, math.pi),
       w=st.floats(0.0, 1.0), gain=st.floats(0.0, 0.5))
def test_blend_only_acts_along_the_escape_direction(ux, uy, phi, w, gain):
    n = np.array([math.cos(phi), math.sin(phi)])
    u = np.array([ux, uy])
    out = av.blend(u, av.Repulsion(n, w, 0.05), gain)
    t = np.array([-n[1], n[0]])
    assert out @ t == pytest.approx(u @ t, abs=1e-12)                 # tangential unchanged
    assert out @ n >= u @ n - 1e-12                                    # never pushed inwards
    assert out @ n >= (1.0 - w) * min(u @ n, 0.0) + w * gain - 1e-12    # bounded approach
    if w == 1.0:
        assert out @ n >= gain - 1e-12                                 # contact: moves away


@relaxed
@given(d=st.floats(0.5, 3.0))
def test_median_filter_keeps_steps_and_removes_spikes(d):
    r = np.full(50, d)
    r[20] = 0.01                      # a single spurious short reading
    r[35:] = d + 1.0                  # a real step
    f = av.median_filter(r, 5)
    assert f[20] == d
    assert f[34] == d
    assert f[36] == d + 1.0


# ------------------------------------------------------------------ two robots


def head_on(avoidance: av.AvoidanceParams | None, speed: float = 0.1, seconds: float = 20.0,
            seed: int = 1) -> float:
    """Two robots 1.6 m apart commanded straight at each other; their least true distance."""
    world = World(HALL, 2)
    a = Unicycle(np.array([2.2, 2.0, 0.0]), robot_id=0, world=world, avoidance=avoidance,
                 rng=np.random.default_rng([seed, 0]))
    b = Unicycle(np.array([3.8, 2.0, math.pi]), robot_id=1, world=world, avoidance=avoidance,
                 rng=np.random.default_rng([seed, 1]))
    least = math.inf
    for _ in range(int(seconds / 0.3)):
        # The formation command each robot would get: go to the other's start.
        a.apply(np.array([speed, 0.0]), 0.3)
        b.apply(np.array([-speed, 0.0]), 0.3)
        least = min(least, float(np.linalg.norm(a.truth()["position"] - b.truth()["position"])))
    return least


@pytest.mark.parametrize("speed", [0.05, 0.1, 0.2])
def test_avoidance_keeps_robots_driven_at_each_other_apart(speed):
    least = head_on(av.AvoidanceParams(), speed=speed)
    assert least > 2 * R + 0.02


def test_without_avoidance_the_same_robots_touch_and_do_not_overlap():
    # The bodies meet (contact holds them at 2 R, never closer), as
    # tests/robots/test_unicycle.py checks tick by tick with the contacts recorded.
    assert 2 * R - 1e-9 <= head_on(None) < 2 * R + 0.005


def test_a_robot_driven_into_a_wall_stops_short_of_it():
    world = World(HALL, 1)
    u = Unicycle(np.array([5.0, 2.0, 0.0]), world=world, rng=np.random.default_rng(2))
    least = math.inf
    for _ in range(60):
        u.apply(np.array([0.2, 0.0]), 0.3)
        least = min(least, HALL.clearance(u.truth()["position"][None])[0] - R)
        assert u.telemetry()["avoidance_active"] or least > 0.09
    assert 0.01 < least < 0.1
