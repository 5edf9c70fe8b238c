"""The paper's figures from a synthetic recorded run (robots.plots)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib.image as mpimg
import numpy as np
import pytest
import yaml

from robots.plots import FIGURES, make_figures, plot_run
from runtime.recorder import Recorder, infer_schema
from runtime.runs import load_run

# The figures every formation run has; localization.png needs a unicycle's telemetry.
CORE = tuple(f for f in FIGURES if f not in ("localization.png", "paths3d.png"))  # unicycle, n = 3 only

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def synthetic_trajectory(N: int = 5, n: int = 2, ticks: int = 200, dt: float = 0.4, seed: int = 1) -> dict[str, np.ndarray]:
    """A made-up converging run: the centroid follows a U-shaped arc, a V formation
    turns with the path tangent, robots converge exponentially to their desired
    positions and every robot's estimate of the team converges from zero."""
    rng = np.random.default_rng(seed)
    t = np.arange(ticks) * dt
    s = 0.5 * (1.0 - np.cos(np.pi * t / t[-1]))
    angle = np.pi + np.pi * s
    centroid = np.zeros((ticks, n))
    centroid[:, 0] = 2.1 + 0.7 * np.cos(angle)
    centroid[:, 1] = 1.4 + 0.7 * np.sin(angle)
    heading = angle + np.pi / 2
    v_shape = np.array([[-0.3 * abs(k - (N - 1) / 2), 0.25 * (k - (N - 1) / 2)] for k in range(N)])
    v_shape -= v_shape.mean(axis=0)
    rot = np.stack([np.stack([np.cos(heading), -np.sin(heading)], -1), np.stack([np.sin(heading), np.cos(heading)], -1)], -2)
    desired = np.zeros((ticks, N, n))
    desired[:, :, :2] = np.einsum("kab,jb->kja", rot, v_shape) + centroid[:, None, :2]
    start = desired[0] + rng.normal(scale=0.3, size=(N, n))
    true = desired + (start - desired[0])[None] * np.exp(-0.15 * t)[:, None, None]
    u = np.gradient(true, dt, axis=0)
    rates = 0.25 * (1.0 + 0.3 * np.arange(N))
    estimates = true[:, None, :, :] * (1.0 - np.exp(-rates[None, :, None, None] * t[:, None, None, None]))
    est_err = np.linalg.norm((true[:, None] - estimates).reshape(ticks, N, -1), axis=2)
    sigma2 = np.diff(true, axis=1).reshape(ticks, -1)
    sigma2_d = np.diff(desired, axis=1).reshape(ticks, -1)
    return {
        "t": t, "true": true, "desired": desired, "u": u, "estimates": estimates, "est_err": est_err,
        "centroid_d": desired.mean(axis=1), "sigma2": sigma2, "sigma2_d": sigma2_d,
    }


def write_synthetic_run(run_dir: Path, *, N: int = 5, n: int = 2, ticks: int = 200, estimates: bool = True) -> dict[str, np.ndarray]:
    """Record a synthetic run with the project's channels; return the trajectory."""
    traj = synthetic_trajectory(N, n, ticks)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "mission.yaml").write_text(yaml.safe_dump({"name": "synthetic-u-turn", "robots": {"count": N, "dims": n}}))
    (run_dir / "summary.json").write_text(json.dumps({"final": {"centroid_error": 0.0}}))
    with Recorder(run_dir / "run.mcap") as rec:
        for k, tk in enumerate(traj["t"]):
            tk = float(tk)
            for i in range(N):
                msg = {
                    "t": tk,
                    "true_position": traj["true"][k, i],
                    "measured_position": traj["true"][k, i] + 0.01,
                    "heading": None,
                    "u": traj["u"][k, i],
                    "estimate": traj["estimates"][k, i].ravel() if estimates else None,
                    "estimation_error": traj["est_err"][k, i],
                }
                topic = f"/robot/{i}/state"
                rec.ensure_channel(topic, infer_schema("fleet.RobotState", msg))
                rec.write(topic, tk, msg)
            ref = {"t": tk, "sigma1_d": traj["centroid_d"][k], "sigma2_d": traj["sigma2_d"][k],
                   "desired_positions": traj["desired"][k].ravel()}
            rec.ensure_channel("/fleet/reference", infer_schema("fleet.Reference", ref))
            rec.write("/fleet/reference", tk, ref)
            e1 = traj["centroid_d"][k] - traj["true"][k].mean(axis=0)
            e2 = traj["sigma2_d"][k] - traj["sigma2"][k]
            metrics = {
                "t": tk, "centroid_error": np.linalg.norm(e1), "formation_error": np.linalg.norm(e2),
                "estimation_error": np.linalg.norm(traj["est_err"][k]),
                "max_input": np.linalg.norm(traj["u"][k], axis=1).max(),
                "centroid_error_vec": e1, "formation_error_vec": e2, "sigma2": traj["sigma2"][k],
                "estimation_errors": traj["est_err"][k],
            }
            rec.ensure_channel("/fleet/metrics", infer_schema("fleet.Metrics", metrics))
            rec.write("/fleet/metrics", tk, metrics)
    return traj


def _assert_pngs(paths: list[Path], where: Path, names: tuple[str, ...] = CORE) -> None:
    assert [p.name for p in paths] == list(names)
    for p in paths:
        assert p.parent == where
        data = p.read_bytes()
        assert data.startswith(PNG_SIGNATURE), p
        image = mpimg.imread(p)
        assert image.shape[0] >= 600, p
        assert image.shape[1] >= 1200, p
        # A real drawing: many distinct colours, not a blank canvas.
        rgba = np.ascontiguousarray((image * 255).astype(np.uint8)).view(np.uint32)
        assert np.unique(rgba).size > 50, p


@pytest.fixture(scope="module")
def plotted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    run_dir = tmp_path_factory.mktemp("plots") / "run"
    write_synthetic_run(run_dir)
    return run_dir, plot_run(run_dir)


def test_plot_run_writes_the_five_figures_into_figures(plotted: tuple[Path, list[Path]]) -> None:
    run_dir, paths = plotted
    _assert_pngs(paths, run_dir / "figures")


def _lines(ax: Any, width: float | None = None) -> list[Any]:
    """Data lines of an axes (not legend proxies or zero lines), optionally of one width."""
    lines = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 2]
    return [ln for ln in lines if width is None or ln.get_linewidth() == width]


@pytest.fixture(scope="module")
def figures(plotted: tuple[Path, list[Path]]) -> dict[str, Any]:
    run = load_run(plotted[0])
    return {"run": run, "traj": synthetic_trajectory(), **make_figures(run)}


def test_figures_are_labelled_with_units_and_legends_outside(figures: dict[str, Any]) -> None:
    for name in CORE:
        fig = figures[name]
        fig.canvas.draw()
        axes = fig.get_axes()
        assert "synthetic-u-turn" in axes[0].get_title(), name
        for ax in axes:
            assert "[" in ax.get_ylabel(), (name, ax.get_ylabel())
            legend = ax.get_legend()
            if legend is None:
                continue
            assert 1 <= len(legend.get_texts()) <= 10, name
            # Legends sit right of the plotting area, so they never hide data.
            assert legend.get_window_extent().x0 >= ax.get_window_extent().x1, name
        assert "[" in axes[-1].get_xlabel(), name


def test_paths_figure_draws_true_and_estimated_paths_in_metres(figures: dict[str, Any]) -> None:
    (ax,) = figures["paths.png"].get_axes()
    traj = figures["traj"]
    assert ax.get_aspect() == 1.0
    thick = _lines(ax, 2.4)
    assert len(thick) == 5
    for i, line in enumerate(thick):
        np.testing.assert_allclose(line.get_xydata(), traj["true"][:, i])
    thin = _lines(ax, 0.9)
    assert len(thin) == 5  # robot 0's estimate of every robot
    np.testing.assert_allclose(thin[3].get_xydata(), traj["estimates"][:, 0, 3])
    centroid = [ln for ln in _lines(ax) if ln.get_linestyle() == "--"]
    np.testing.assert_allclose(centroid[0].get_xydata(), traj["centroid_d"])
    snapshots = [ln for ln in ax.get_lines() if ln.get_marker() == "o" and len(ln.get_xdata()) == 5]
    assert len(snapshots) == 4  # the desired formation at four instants
    np.testing.assert_allclose(snapshots[0].get_xydata(), traj["desired"][0])


def test_time_figures_plot_the_recorded_series(figures: dict[str, Any]) -> None:
    run, traj = figures["run"], figures["traj"]
    metrics = run.channel("/fleet/metrics")
    (ax,) = figures["estimation_error.png"].get_axes()
    (total,) = _lines(ax, 2.4)
    np.testing.assert_allclose(total.get_ydata(), metrics["estimation_error"])
    assert len(_lines(ax)) == 6
    top, bottom = figures["task_errors.png"].get_axes()
    assert len(_lines(top)) == 2
    assert len(_lines(bottom)) == 8
    np.testing.assert_allclose(_lines(bottom)[5].get_ydata(), metrics["formation_error_vec"][:, 5])
    (ax,) = figures["inputs.png"].get_axes()
    speeds = _lines(ax)
    assert len(speeds) == 5
    np.testing.assert_allclose(speeds[2].get_ydata(), np.linalg.norm(traj["u"][:, 2], axis=1))
    (ax,) = figures["formation.png"].get_axes()
    actual, desired = _lines(ax, 2.4), _lines(ax, 0.9)
    assert len(actual) == 8
    assert len(desired) == 8
    np.testing.assert_allclose(desired[1].get_ydata(), traj["sigma2_d"][:, 1])
    np.testing.assert_allclose(actual[1].get_ydata(), traj["sigma2"][:, 1])


def test_plot_run_without_estimates_or_mission_file(tmp_path: Path) -> None:
    run_dir = tmp_path / "noest"
    write_synthetic_run(run_dir, estimates=False)
    (run_dir / "mission.yaml").unlink()
    (run_dir / "summary.json").unlink()
    assert np.isnan(load_run(run_dir).channel("/robot/0/state")["estimate"]).all()
    out = tmp_path / "elsewhere"
    paths = plot_run(run_dir, out)
    _assert_pngs(paths, out)
    assert not (run_dir / "figures").exists()
    # The estimated paths are drawn only when recorded.
    (ax,) = make_figures(run_dir)["paths.png"].get_axes()
    assert len(_lines(ax, 2.4)) == 5
    assert _lines(ax, 0.9) == []
    assert not any("estimated" in t.get_text() for t in ax.get_legend().get_texts())
    assert ax.get_title().startswith("noest")  # no mission.yaml: named after the directory


def test_plot_run_handles_large_three_dimensional_fleets(tmp_path: Path) -> None:
    run_dir = tmp_path / "big"
    write_synthetic_run(run_dir, N=12, n=3, ticks=40)
    figures = make_figures(run_dir, observer=3)
    for name in ("paths.png", "estimation_error.png", "inputs.png"):
        # Legends name every robot, however many there are (in columns).
        (ax,) = figures[name].get_axes()
        texts = [t.get_text() for t in ax.get_legend().get_texts()]
        assert [f"robot {i}" for i in range(12)] == [t for t in texts if t.startswith("robot ")], name
    (ax,) = figures["paths.png"].get_axes()
    assert len(_lines(ax, 2.4)) == 12
    assert len(_lines(ax, 0.9)) == 12
    _assert_pngs(plot_run(run_dir, observer=3), run_dir / "figures", (*CORE, "paths3d.png"))


def test_plot_run_skips_figures_whose_channels_are_missing(tmp_path: Path) -> None:
    run_dir = tmp_path / "robots-only"
    traj = synthetic_trajectory(3, 2, 20)
    with Recorder(run_dir / "run.mcap") as rec:
        for i in range(3):
            rec.ensure_channel(f"/robot/{i}/state")
        for k, tk in enumerate(traj["t"]):
            for i in range(3):
                rec.write(f"/robot/{i}/state", float(tk), {"t": float(tk), "true_position": traj["true"][k, i],
                                                           "u": traj["u"][k, i], "estimation_error": traj["est_err"][k, i]})
    paths = plot_run(run_dir)
    _assert_pngs(paths, run_dir / "figures", ("paths.png", "estimation_error.png", "inputs.png"))
