"""fleet plot --animate: the file is written, with one frame per drawn tick."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from robots.animate import animation_frames
from runtime.cli import main
from tests.conftest import CONFIGS


def test_frames_drawn() -> None:
    assert animation_frames(21, 4) == [0, 4, 8, 12, 16, 20]
    assert animation_frames(22, 4) == [0, 4, 8, 12, 16, 20, 21]  # the last tick always
    assert len(animation_frames(1001, None)) <= 201


def test_plot_animate_writes_the_expected_frames(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    raw = yaml.safe_load((CONFIGS / "quick.yaml").read_text())
    raw.update({"duration": 6.0, "name": "anim"})
    mission = tmp_path / "anim.yaml"
    mission.write_text(yaml.safe_dump(raw))
    run = tmp_path / "run"
    assert main(["sim", str(mission), "--out", str(run), "--no-progress"]) == 0
    assert main(["plot", str(run), "--animate", "--every", "4", "--fps", "5"]) == 0
    out = capsys.readouterr().out
    if shutil.which("ffmpeg"):
        path = run / "figures" / "fleet.mp4"
        assert path.stat().st_size > 1000
    else:
        from PIL import Image

        path = run / "figures" / "fleet.gif"
        with Image.open(path) as im:
            assert im.n_frames == 6  # ticks 0, 4, ..., 20 of 21
            assert im.size[0] > 100
    assert f"{path} (6 frames at 5 fps)" in out
    assert main(["plot", str(run), "--animate", "--every", "0"]) == 2
