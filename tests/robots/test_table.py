"""``fleet table``: the results table of run directories, including runs with a restart."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from robots.app import FormationApp
from robots.mission import parse
from runtime.cli import main
from runtime.runs import load_run
from runtime.sim import simulate
from tests.conftest import CONFIGS


@pytest.fixture(scope="module")
def restarted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    raw = yaml.safe_load((CONFIGS / "quick.yaml").read_text())
    raw["faults"] = [{"at": 4.5, "kind": "kill", "robot": 2}, {"at": 9.0, "kind": "restart", "robot": 2}]
    out = tmp_path_factory.mktemp("table") / "restart"
    simulate(FormationApp(), parse(copy.deepcopy(raw)), out, progress=False)
    return out


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def test_table_of_a_run_with_a_restart(restarted: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = load_run(restarted)
    # The killed robot recorded fewer ticks than the others: the table must still be made.
    sizes = {i: run.channel(f"/robot/{i}/state")["t"].size for i in run.robot_ids()}
    assert sizes[2] < sizes[0]
    assert main(["table", str(restarted)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3
    cells = _cells(lines[2])
    assert cells[0] == f"quick [{restarted.name}]"
    m = run.channel("/fleet/metrics")
    window = m["t"] >= m["t"][-1] - 0.1 * (m["t"][-1] - m["t"][0])
    assert float(cells[1]) == pytest.approx(100 * m["centroid_error"][window].mean(), abs=0.006)
    assert float(cells[2]) == pytest.approx(100 * m["formation_error"][window].mean(), abs=0.006)
    mean, worst = (float(v) for v in cells[3].split("/"))
    assert np.isfinite(mean)
    assert worst >= mean
    assert float(cells[7]) == pytest.approx(np.nanmax(m["input_norms"]), abs=0.0006)
    assert cells[6] == "nan"  # point robots have no localization error: unknown, never 0


def test_moving_table_from_a_given_start(restarted: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["table", "--moving", "--from", "2", str(restarted), str(restarted)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 4
    # From the first tick at or after 2 s to the path's end: 1 m at 0.1 m/s with 0.05 m/s^2 ramps.
    assert _cells(lines[2])[1].endswith("-12.0")
    assert 2.0 <= float(_cells(lines[2])[1].split("-")[0]) < 2.5


def test_table_refuses_what_is_not_a_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["table", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"fleet table: error: {tmp_path}: not a run directory (no run.mcap)"]


def test_table_of_a_run_without_metrics_exits_2_in_one_line(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    from runtime.recorder import Recorder

    run = tmp_path / "robots-only"
    with Recorder(run / "run.mcap") as rec:
        rec.ensure_channel("/robot/0/state")
        rec.write("/robot/0/state", 0.0, {"t": 0.0, "true_position": [0.0, 0.0]})
    assert main(["table", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"fleet table: error: {run}: the recording has no /fleet/metrics (no tick was recorded)"]
