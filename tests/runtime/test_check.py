"""The conformance checker (runtime/check.py) over every shipped mission, and against broken programs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from runtime import missionfile
from runtime.app import TRUTH, TickInput, TickOutput
from runtime.check import check_app, check_program, check_spec

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
MISSIONS = sorted([*CONFIGS.glob("*.yaml"), *CONFIGS.glob("soak/*.yaml")])


def test_there_are_shipped_missions():
    assert len(MISSIONS) >= 10


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.name)
def test_every_shipped_mission_conforms(path: Path):
    app, mission = missionfile.load(path)
    assert check_app(app, mission) == []


@pytest.fixture(scope="module")
def quick() -> Any:
    return missionfile.load(CONFIGS / "quick.yaml")


class Good:
    """A minimal conforming program: publishes its tick count, records t."""

    capabilities = frozenset({TRUTH})

    def __init__(self, shape: tuple[int, ...], robot_id: int = 0) -> None:
        self.robot_id, self.shape, self.k = robot_id, shape, 0

    def tick(self, inp: TickInput) -> TickOutput:
        self.k += 1
        return TickOutput(np.full(self.shape, float(self.k)), {"t": inp.t, "enabled": inp.actuators_enabled})

    def hold(self, t: float, dt: float) -> dict[str, Any]:
        return {"t": t, "stalled": True}

    def truth(self) -> dict[str, Any]:
        return {"position": np.zeros(self.shape[-1]), "heading": None}

    def close(self) -> None:
        pass


def test_a_minimal_program_conforms(quick):
    _app, m = quick
    assert check_program(lambda: Good(m.payload_shape), m, 0) == []


def test_a_broken_program_is_rejected_with_clear_messages(quick):
    _app, m = quick

    class WrongShape(Good):
        def tick(self, inp):
            return TickOutput(np.zeros(3), {"t": inp.t})

    class Undeclared(Good):
        capabilities = frozenset({TRUTH, "attach_truth", "teleport"})

    class NoTruth(Good):
        truth = None  # type: ignore[assignment]

    class NotJson(Good):
        def tick(self, inp):
            return TickOutput(np.zeros(self.shape), {"t": object()})

    class Random(Good):
        def tick(self, inp):
            return TickOutput(np.random.default_rng().normal(size=self.shape), {"t": inp.t})

    class OldSignature(Good):
        def tick(self, t, neighbours):  # the pre-TickInput contract
            return TickOutput(np.zeros(self.shape), {"t": t})

    def problems(cls: type) -> str:
        return "\n".join(check_program(lambda: cls(m.payload_shape), m, 0))

    assert "publish must have shape (4, 2) (mission.payload_shape), got (3,)" in problems(WrongShape)
    got = problems(Undeclared)
    assert "unknown capability 'teleport'" in got
    assert "declares capability 'attach_truth' but has no method" in got
    assert "declares capability 'truth' but has no method truth()" in problems(NoTruth)
    assert "record is not JSON-able" in problems(NotJson)
    assert "published different payloads" in problems(Random)
    assert "tick(t=0) raised TypeError" in problems(OldSignature)
    assert "program.robot_id must be 1, got 0" in "\n".join(check_program(lambda: Good(m.payload_shape), m, 1))


def test_a_mission_without_a_run_spec_is_rejected(quick):
    _app, m = quick

    class NoSpec:
        name, fleet, seed, n_robots, payload_shape = "x", "x", 0, 3, (3, 2)

        def run_spec(self):
            return {"sample_time": 0.1}

        def resolved(self):
            return {}

    assert check_spec(NoSpec()) == ["mission.run_spec() must return a runtime.runspec.RunSpec, got dict"]
    assert check_spec(m) == []
