"""The fleet command as a user meets it: exit codes, one-line errors, files written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from runtime.cli import main
from tests.conftest import CONFIGS, ROOT


def write_mission(tmp_path: Path, edit: dict | None = None, drop: tuple[str, ...] = ()) -> Path:
    raw = yaml.safe_load((CONFIGS / "quick.yaml").read_text())
    for k in drop:
        raw.pop(k)
    for path, value in (edit or {}).items():
        node = raw
        keys = path.split(".")
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    p = tmp_path / "m.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


@pytest.mark.parametrize(("edit", "drop", "field"), [
    ({"robots.count": 0}, (), "robots.count"),
    ({"robots.colour": "red"}, (), "robots.colour"),
    ({"gains.observer": -0.6}, (), "gains.observer"),
    ({"control.law": "fuzzy"}, (), "control.law"),
    ({"topology": [{"at": 0, "edges": [[0, 9]]}]}, (), "topology[0].edges[0]"),
    ({"formation": [{"at": 0, "shape": {"kind": "square"}}]}, (), "formation[0].shape.kind"),
    ({}, ("duration",), "duration"),
    ({"sample_time": "fast"}, (), "sample_time"),
])
@pytest.mark.parametrize("command", ["check", "sim", "run"])
def test_bad_mission_exits_2_naming_the_field(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                               command: str, edit: dict, drop: tuple[str, ...],
                                               field: str) -> None:
    mission = write_mission(tmp_path, edit, drop)
    code = main([command, str(mission), "--out", str(tmp_path / "out")] if command != "check" else [command, str(mission)])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert f"error: {field}:" in lines[0]
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_unreadable_and_invalid_yaml(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(tmp_path / "missing.yaml")]) == 2
    assert "cannot read mission" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    assert main(["sim", str(bad)]) == 2
    assert "not valid YAML at line" in capsys.readouterr().err


def test_check_paper_mission(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", str(CONFIGS / "experiment1.yaml")]) == 0
    out = capsys.readouterr().out
    assert "strongly connected" in out
    assert "balanced" in out
    assert "eq. 32" in out
    # The paper's gains do not meet the conservative condition: information, not a warning,
    # so --strict passes.
    assert "information: eq. 32" in out
    assert "warning:" not in out
    assert main(["check", "--strict", str(CONFIGS / "experiment1.yaml")]) == 0


def test_check_reports_graph_not_strongly_connected(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    mission = write_mission(tmp_path, {"topology": [{"at": 0, "edges": [[0, 1], [1, 2], [2, 3]]}]})
    assert main(["check", str(mission)]) == 0
    out = capsys.readouterr().out
    assert "not strongly connected" in out
    assert main(["check", "--strict", str(mission)]) == 1


def test_sim_then_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["sim", str(CONFIGS / "quick.yaml"), "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "simulated 15 s" in text
    assert str(out) in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks"] == 51
    assert summary["errors"]["estimation_error"]["final"] < summary["errors"]["estimation_error"]["initial"]
    assert main(["plot", str(out)]) == 0
    pngs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert pngs == ["estimation_error.png", "formation.png", "inputs.png", "paths.png", "task_errors.png"]
    assert all((out / "figures" / p).read_bytes().startswith(b"\x89PNG") for p in pngs)


def test_progress_bar_appears_on_long_work(capsys: pytest.CaptureFixture[str]) -> None:
    from runtime.progress import LazyProgress

    with LazyProgress(10.0, "sim demo", enabled=True, delay=0.0) as bar:
        for t in range(11):
            bar.update(float(t), "est 0.1 m")
    err = capsys.readouterr().err
    assert "sim demo" in err
    assert "10.0/10.0" in err
    with LazyProgress(10.0, "quiet", enabled=True, delay=60.0) as bar:
        bar.update(10.0)
    assert "quiet" not in capsys.readouterr().err  # short work prints nothing


def test_plot_of_a_directory_that_is_not_a_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plot", str(tmp_path)]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_console_script_entry_point_runs(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "runtime", "sim", str(CONFIGS / "quick.yaml"),
                           "--out", str(tmp_path / "r")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "r" / "run.mcap").stat().st_size > 0


def test_check_reports_intervals_that_violate_the_assumptions(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    mission = write_mission(tmp_path, {
        "topology": [{"at": 0, "preset": "complete"}],
        "network": {"partitions": [{"window": [5, 8], "groups": [[0, 1], [2, 3]]}]},
        "faults": [{"at": 10, "kind": "kill", "robot": 2}, {"at": 12, "kind": "restart", "robot": 2}],
    })
    assert main(["check", str(mission)]) == 0
    out = capsys.readouterr().out
    assert "[5, 8) s: the graph available is not strongly connected (a partition cuts links)" in out
    assert "[10, 12) s: the graph available is not strongly connected (robot [2] not running)" in out
    assert "[0, 5)" not in out


class QuietApp:
    """The formation app with its optional methods left undeclared (``fleet check`` must refuse it)."""

    def __new__(cls) -> object:
        from robots.app import FormationApp

        app = type("QuietApp", (FormationApp,), {"capabilities": frozenset()})()
        return app


class CrashingApp:
    """The formation app whose robot 0 crashes on its first tick."""

    def __new__(cls) -> object:
        from robots.agent import FormationRobot
        from robots.app import FormationApp

        class Crashing(FormationRobot):
            def tick(self, inp):  # type: ignore[no-untyped-def]
                if self.robot_id == 0:
                    raise RuntimeError("no wheels")
                return super().tick(inp)

        class App(FormationApp):
            def robot(self, mission, robot_id, resume=None):  # type: ignore[no-untyped-def]
                return Crashing(mission, robot_id, resume=resume)

        return App()


@pytest.mark.parametrize(("app", "expected"), [
    ("tests.test_cli:QuietApp", "error: conformance: app 'formation': has a method table() but does not declare it "
                                "in app.capabilities (it would never be called)"),
    ("tests.test_cli:CrashingApp", "error: conformance: app 'formation': robot 0: tick(t=0) raised RuntimeError: "
                                   "no wheels"),
])
def test_check_runs_the_conformance_checker_and_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                        app: str, expected: str) -> None:
    mission = write_mission(tmp_path, {"app": app})
    assert main(["check", str(mission)]) == 2
    out = capsys.readouterr().out
    assert expected in out.splitlines()
    assert "quick: ok" not in out
    assert main(["check", str(write_mission(tmp_path))]) == 0  # the same mission, the formation app: it conforms
    assert "error:" not in capsys.readouterr().out
