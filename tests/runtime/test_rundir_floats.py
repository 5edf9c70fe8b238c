"""mission.yaml without float noise from arithmetic (runtime.rundir.write_mission)."""

from __future__ import annotations

from pathlib import Path

import yaml

from runtime import rundir


def test_written_missions_have_no_arithmetic_noise(tmp_path: Path) -> None:
    resolved = {"network": {"max_age": 3 * 0.3}, "sample_time": 0.1 + 0.2, "third": 1 / 3,
                "given": 0.0222222, "list": [0.7 * 3, 1e-300 * 3, 12345678.900000001], "n": 3, "flag": True}
    assert resolved["network"]["max_age"] == 0.8999999999999999  # what the arithmetic gives
    text = rundir.write_mission(tmp_path, resolved).read_text()
    assert "0.8999999999999999" not in text
    assert "0.30000000000000004" not in text
    back = yaml.safe_load(text)
    assert back["network"]["max_age"] == 0.9
    assert back["sample_time"] == 0.3
    assert back["list"][0] == 2.1
    assert back["third"] == 1 / 3  # a value of many digits is kept as it is
    assert back["given"] == 0.0222222
    assert back["n"] == 3
    assert back["flag"] is True


def test_a_resolved_mission_reads_as_written(tmp_path: Path) -> None:
    from robots.mission import load
    from tests.conftest import CONFIGS

    mission = load(CONFIGS / "quick.yaml")
    assert mission.max_age == 3 * 0.3  # the default, 3 sample times of 0.3 s
    text = rundir.write_mission(tmp_path, mission.resolved()).read_text()
    assert yaml.safe_load(text)["network"]["max_age"] == 0.9
    assert load(tmp_path / "mission.yaml").resolved()["network"]["max_age"] == 0.9
