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


class Point:
    """A conforming plant without capabilities: a point that moves as commanded."""

    dims = 2
    capabilities: frozenset[str] = frozenset()

    def __init__(self) -> None:
        self.x = np.zeros(2)

    def measure(self) -> np.ndarray:
        return self.x.copy()

    def apply(self, command: np.ndarray, dt: float) -> None:
        self.x = self.x + np.asarray(command, dtype=float) * dt

    def truth(self) -> dict[str, Any]:
        return {"position": self.x.copy(), "heading": None}

    def close(self) -> None:
        pass


def test_a_plant_declares_its_capabilities():
    from runtime.plant import GROUND_SCALE, check_plant

    class Slipping(Point):
        capabilities = frozenset({GROUND_SCALE})

        def set_ground_scale(self, factor: float) -> None:
            self.scale = factor

    class Undeclared(Point):  # the robot would never call it: its slips would be lost
        def set_ground_scale(self, factor: float) -> None:
            pass

    class Missing(Point):
        capabilities = frozenset({GROUND_SCALE, "teleport"})

    assert check_plant(Point()) == []
    assert check_plant(Slipping()) == []
    assert check_plant(Undeclared()) == ["plant has a method set_ground_scale() but does not declare it in "
                                         "plant.capabilities (it would never be called)"]
    assert "plant.capabilities must be a frozenset of ['set_ground_scale', 'telemetry']" in check_plant(Missing())[0]
    Missing.capabilities = frozenset({GROUND_SCALE})
    assert check_plant(Missing()) == ["plant declares capability 'set_ground_scale' but has no method "
                                      "set_ground_scale()"]


def test_an_app_declares_its_optional_methods(quick):
    from runtime.app import APP_CAPABILITIES, capability
    from runtime.check import check_capabilities

    app, m = quick
    assert app.capabilities == APP_CAPABILITIES
    assert check_capabilities(app) == []

    class Quiet(type(app)):  # has every method, declares none: the runtime would call none of them
        capabilities = frozenset()

    quiet = Quiet()
    assert capability(quiet, "summary_metrics") is None
    assert capability(app, "summary_metrics") is not None
    got = check_capabilities(quiet)
    assert len(got) == len(APP_CAPABILITIES)
    assert ("has a method summary_metrics() but does not declare it in app.capabilities (it would never be "
            "called)") in got

    class Broken(type(app)):
        capabilities = frozenset({"summary_metrics", "teleport"})
        summary_metrics = None

    got = check_capabilities(Broken())
    assert "unknown capability 'teleport'" in got[0]
    assert "declares capability 'summary_metrics' but has no method summary_metrics()" in got
    assert "has a method plot_campaign() but does not declare it in app.capabilities (it would never be called)" in got
    assert any("app 'formation': declares capability 'summary_metrics'" in p for p in check_app(Broken(), m))
    with pytest.raises(ValueError, match="not an application capability"):
        capability(app, "teleport")

    class Undeclaring(type(app)):  # no declaration at all: one clear error where the runtime asks
        capabilities = None

    from runtime.errors import AppError

    with pytest.raises(AppError, match="app.capabilities must be a frozenset"):
        capability(Undeclaring(), "table")
    assert check_capabilities(Undeclaring()) == [f"app.capabilities must be a frozenset (of "
                                                 f"{sorted(APP_CAPABILITIES)}), got None"]
