"""The estimation-error dynamics of docs/algorithm.md, checked against recorded runs.

With e_ji = x_i - ^j x_i (robot j's error about robot i), an exact single integrator
and the forward-Euler observer (eq. 8), one tick gives exactly

    e_ii[k+1] = e_ii[k] - T k_o ((1 + |N_i|) e_ii[k] - sum_{j in N_i} e_ji[k])
    e_ji[k+1] = e_ji[k] + T (u_i(^i x) - u_i(^j x)) - T k_o sum_{m in N_j} (e_ji[k] - e_mi[k])

and with equal gains k the input difference is k (e_ii - e_ji), while the tracking error
eps_i = x_i,d - x_i obeys eps_i[k+1] = (1 - T k) eps_i[k] - T k e_ii[k] + r_i[k], r_i the
discretisation residual of the reference. Without links the first line is
e_ii[k] = (1 - T k_o)^k e_ii[0] for every law and gains. The runs are short `fleet sim`
runs of experiment 1, in process; the bounds are floating-point rounding, not tolerances
of a model.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from robots import formation
from robots.app import FormationApp
from robots.mission import Mission, parse
from robots.types import ControlLaw, RefSample
from runtime.runs import load_run
from runtime.sim import simulate
from tests.conftest import CONFIGS

APP = FormationApp()
EPS = np.finfo(float).eps


def experiment1(**over: Any) -> dict[str, Any]:
    raw = yaml.safe_load((CONFIGS / "experiment1.yaml").read_text())
    raw["duration"] = 15.0  # before the topology switch at 57 s
    raw.update(over)
    return raw


def simulate_run(tmp_path: Path, raw: dict[str, Any], name: str) -> tuple[Mission, dict[str, np.ndarray]]:
    """Run the mission; return it and the recorded arrays: t (K,), x (K, N, n), xh (K, N, N, n),
    neighbours (list per tick of per-robot in-neighbour lists)."""
    mission = parse(copy.deepcopy(raw))
    res = simulate(APP, mission, tmp_path / name, progress=False)
    run = load_run(res.run_dir)
    N, n = mission.n_robots, mission.dims
    states = [run.messages(f"/robot/{i}/state") for i in range(N)]
    K = len(states[0])
    assert all(len(s) == K for s in states), "every robot ticks at every sample"
    t = np.array([m["t"] for _, m in states[0]])
    x = np.array([[s[k][1]["true_position"] for s in states] for k in range(K)])
    xh = np.array([[np.reshape(s[k][1]["estimate"], (N, n)) for s in states] for k in range(K)])
    nbrs = [[list(s[k][1]["neighbours"]) for s in states] for k in range(K)]
    return mission, {"t": t, "x": x, "xh": xh, "neighbours": nbrs}


def own_errors(rec: dict[str, np.ndarray]) -> np.ndarray:
    """(K, N, n): e_ii[k] = x_i[k] - ^i x_i[k]."""
    N = rec["x"].shape[1]
    own = rec["xh"][:, np.arange(N), np.arange(N)]
    return rec["x"] - own


def all_errors(rec: dict[str, np.ndarray]) -> np.ndarray:
    """(K, N, N, n): E[k, j, i] = e_ji[k] = x_i[k] - ^j x_i[k]."""
    return rec["x"][:, None, :, :] - rec["xh"]


# ----------------------------------------------------------------------------- no links


def test_without_links_the_own_estimate_error_is_geometric_to_rounding(tmp_path: Path) -> None:
    """Equal gains, unsaturated law, every message lost: e_ii[k] = (1 - T k_o)^k e_ii[0]."""
    mission, rec = simulate_run(tmp_path, experiment1(network={"loss": 1.0}), "nolinks")
    assert all(nb == [] for tick in rec["neighbours"] for nb in tick), "no estimate may arrive at loss 1.0"
    T, ko = mission.sample_time, mission.gains.observer
    e = own_errors(rec)
    k = np.rint(rec["t"] / T).astype(int)
    assert np.array_equal(k, np.arange(len(k)))
    predicted = (1.0 - T * ko) ** k[:, None, None] * e[0]
    # Each tick rounds a sum of terms of the size of the positions (~2 m): a few ulps of
    # 2 m per tick bounds the accumulated difference.
    scale = float(np.abs(rec["x"]).max())
    tol = 4.0 * EPS * scale * len(k)
    dev = float(np.abs(e - predicted).max())
    assert dev <= tol, f"max deviation {dev:.3g} m > {tol:.3g} m"
    # The error itself has fallen by many orders of magnitude: the match is not trivial.
    assert np.abs(e[0]).max() > 0.5
    assert np.abs(e[-1]).max() < 1e-3


@pytest.mark.parametrize("kind", ["unsaturated", "saturated", "scaled"])
def test_without_links_the_own_error_ignores_the_law_and_the_gains(kind: str) -> None:
    """Pure functions: the robot applies row i of its own input estimate, so with no
    neighbour the input cancels from e_ii whatever the law and gains."""
    rng = np.random.default_rng(3)
    N, n, T, ko = 5, 2, 0.3, 2.0
    law = ControlLaw(kind, 0.1, 1.0, 0.05, 0.05)
    x = rng.normal(size=(N, n))
    xh = np.zeros((N, N, n))
    e0 = x - xh[np.arange(N), np.arange(N)]
    for k in range(40):
        t = k * T
        ref = RefSample(np.array([np.cos(0.1 * t), np.sin(0.1 * t)]), np.array([-0.1, 0.1]) * 0.5,
                        rng.normal(size=(N - 1, n)) * 0.3, rng.normal(size=(N - 1, n)) * 0.01)
        x_next = x.copy()
        for i in range(N):
            uhat = formation.input_estimate(law, xh[i], ref)
            xh[i] = formation.observer_step(xh[i], i, x[i], [], uhat, ko, T)
            x_next[i] = x[i] + T * uhat[i]
        x = x_next
        e = x - xh[np.arange(N), np.arange(N)]
        expected = (1.0 - T * ko) ** (k + 1) * e0
        assert np.abs(e - expected).max() <= 8.0 * EPS * (k + 1) * max(1.0, float(np.abs(x).max()))


# --------------------------------------------------------------------------- with links


def derived_step(E: np.ndarray, nbrs: list[list[int]], T: float, ko: float, kc: float) -> np.ndarray:
    """One tick of the derived error dynamics (equal gains kc), E[j, i] = e_ji."""
    N = E.shape[0]
    out = np.empty_like(E)
    for i in range(N):
        for j in range(N):
            cons = sum((E[j, i] - E[m, i] for m in nbrs[j]), np.zeros(E.shape[2]))
            if j == i:
                out[j, i] = E[i, i] - T * ko * (cons + E[i, i])
            else:
                out[j, i] = E[j, i] + T * kc * (E[i, i] - E[j, i]) - T * ko * cons
    return out


def test_with_links_the_recorded_errors_follow_the_derived_coupled_dynamics(tmp_path: Path) -> None:
    mission, rec = simulate_run(tmp_path, experiment1(), "links")
    T, ko, kc = mission.sample_time, mission.gains.observer, mission.gains.centroid
    assert kc == mission.gains.formation
    E = all_errors(rec)
    assert all(len(nb) == 1 for tick in rec["neighbours"][1:] for nb in tick), "a ring: one in-neighbour each"
    # Propagate the derived recursion from the recorded e[0] with the recorded neighbour sets.
    P = E[0].copy()
    scale = float(np.abs(rec["x"]).max())
    for k in range(len(E) - 1):
        P = derived_step(P, rec["neighbours"][k], T, ko, kc)
        dev = float(np.abs(P - E[k + 1]).max())
        assert dev <= 64.0 * EPS * scale * (k + 1), f"tick {k + 1}: derived and recorded differ by {dev:.3g} m"


def test_with_links_neighbours_drag_the_own_estimate_back(tmp_path: Path) -> None:
    """Neighbours whose estimates start at zero pull ^i x_i towards zero: at 3 s robot 0's
    own-estimate error is about 0.50 m with the ring against 0.18 m without links."""
    _, linked = simulate_run(tmp_path, experiment1(duration=6.0), "links")
    _, alone = simulate_run(tmp_path, experiment1(duration=6.0, network={"loss": 1.0}), "alone")
    k3 = int(np.flatnonzero(np.isclose(linked["t"], 3.0))[0])
    e_link = np.linalg.norm(own_errors(linked)[k3], axis=1)
    e_alone = np.linalg.norm(own_errors(alone)[k3], axis=1)
    assert e_alone[0] == pytest.approx(0.82 ** 10 * np.hypot(0.9, 1.0), rel=1e-12)
    assert e_link[0] == pytest.approx(0.5005, abs=5e-4)
    assert np.all(e_link > 2.0 * e_alone), (e_link, e_alone)


def test_equal_gains_tracking_error_is_driven_by_the_own_estimate_error_only(tmp_path: Path) -> None:
    """eps_i[k+1] = (1 - T k) eps_i[k] - T k e_ii[k] + r_i[k], r_i[k] = x_d(t_k+1) - x_d(t_k) - T xdot_d(t_k)."""
    mission, rec = simulate_run(tmp_path, experiment1(), "links")
    T, kc = mission.sample_time, mission.gains.centroid
    ref = mission.reference
    t = rec["t"]
    xd = np.array([ref.desired_positions(tt) for tt in t])
    xdot = []
    for tt in t:
        s = ref.sample(tt)
        xdot.append(formation.j2_pinv_apply(s.ds2d) + s.ds1d)
    xdot = np.array(xdot)
    eps = xd - rec["x"]
    e = own_errors(rec)
    for k in range(len(t) - 1):
        r = xd[k + 1] - xd[k] - T * xdot[k]
        predicted = (1.0 - T * kc) * eps[k] - T * kc * e[k] + r
        assert np.abs(predicted - eps[k + 1]).max() <= 64.0 * EPS * 4.0


def _biased_ring(links: bool, ticks: int = 1000) -> tuple[float, float]:
    """Steady e_00 / d and eps_0 / d [s] for a velocity bias d on robot 0 (pure functions)."""
    N, n, T, ko = 5, 2, 0.3, 0.6
    law = ControlLaw("unsaturated", 0.5, 0.5)
    ref = RefSample(np.array([1.0, 1.0]), np.zeros(n), np.tile([0.3, 0.0], (N - 1, 1)), np.zeros((N - 1, n)))
    d = 0.01
    x, xh = np.zeros((N, n)), np.zeros((N, N, n))
    for _ in range(ticks):
        new, xn = xh.copy(), x.copy()
        for i in range(N):
            u = formation.input_estimate(law, xh[i], ref)
            nbrs = [xh[(i - 1) % N]] if links else []
            new[i] = formation.observer_step(xh[i], i, x[i], nbrs, u, ko, T)
            xn[i] = x[i] + T * u[i] + (T * np.array([d, 0.0]) if i == 0 else 0.0)
        x, xh = xn, new
    xd = ref.s1d + formation.j2_pinv_apply(ref.s2d)
    return (x[0, 0] - xh[0, 0, 0]) / d, (xd[0, 0] - x[0, 0]) / d


def test_a_biased_robot_is_pulled_away_from_its_measurement_by_its_neighbours() -> None:
    """docs/algorithm.md: with a ring, e_ii -> 3.49 s * d instead of d / k_o = 1.67 s * d."""
    k, ko, N = 0.5, 0.6, 5
    # The continuous steady state of steps 2-3 for block 0 (robot m hears m - 1).
    A = np.zeros((N, N))
    for j in range(N):
        p = (j - 1) % N
        if j == 0:
            A[j, j], A[j, p] = -2 * ko, ko
        else:
            A[j, 0] += k
            A[j, j] += -k - ko
            A[j, p] += ko
    e = np.linalg.solve(A, -np.ones(N))
    e_link, eps_link = _biased_ring(True)
    e_alone, eps_alone = _biased_ring(False)
    assert e_link == pytest.approx(e[0], rel=1e-9)
    assert e_link == pytest.approx(3.4896, abs=1e-4)
    assert eps_link == pytest.approx(-(e[0] + 1 / k), rel=1e-9)
    assert e_alone == pytest.approx(1 / ko, rel=1e-9)
    assert eps_alone == pytest.approx(-(1 / ko + 1 / k), rel=1e-9)
