"""The formation mission's schema (robots/fields.py, robots/plants/spec.py) on runtime.schema's models."""

from __future__ import annotations

import pytest

from robots import analysis, fields, formation, mission
from robots.plants import spec as plant_spec
from runtime import schema
from runtime.errors import MissionError
from tests.runtime.test_docs_schema import base, merged


def test_the_control_laws_are_written_once() -> None:
    """The math's list of laws is the one the schema and the analysis accept."""
    (choice,) = [m for m in fields.ControlSpec.model_fields["law"].metadata if isinstance(m, schema.Choice)]
    assert choice.options is formation.KINDS
    assert mission.LAWS is formation.KINDS
    assert analysis.LAWS is formation.KINDS
    for law in formation.KINDS:
        raw = merged({"control": {"law": law, "max_speed": 0.25} if law == "scaled" else {"law": law}})
        assert mission.parse(raw).law.kind == law


def test_each_plant_model_is_one_class_of_the_union() -> None:
    assert plant_spec.MODELS == ("single_integrator", "unicycle")
    for cls in plant_spec.PLANTS:
        model = cls.model_fields["model"].default
        raw = {"model": model, "arena": "room1"} if cls.needs_truth else {"model": model}
        assert type(plant_spec.parse_plant(raw, "plant", 3)) is cls


@pytest.mark.parametrize(("edit", "path", "message"), [
    ({"seed": -1}, "seed", "expected an integer >= 0, got -1"),
    ({"seed": True}, "seed", "expected an integer, got True"),
    ({"sample_time": "fast"}, "sample_time", "expected a finite number, got 'fast'"),
    ({"allow_large": "yes"}, "allow_large", "expected true or false, got 'yes'"),
    ({"gains": {"observer": 0.6, "centroid": 0.5}}, "gains.formation", "required field is missing"),
    ({"gains": [1, 2]}, "gains", "expected a mapping, got [1, 2]"),
    ({"observer": {"initial": "random"}}, "observer.initial", "expected one of zero | own_position, got 'random'"),
    ({"control": {"law": "saturated", "scale": [0.1, 0.1]}}, "control.scale", "only the 'scaled' law takes scale"),
    ({"control": {"law": "scaled"}}, "control.max_speed", "required field is missing"),
    ({"robots": {"count": 5, "initial": {"kind": "grid"}}}, "robots.initial.spacing", "required field is missing"),
    ({"robots": {"count": 5, "initial": {"kind": "grid", "spacing": 0.3, "origin": [0]}}},
     "robots.initial.origin", "expected a list of 2 numbers, got [0]"),
    ({"colour": 1}, "colour", "unknown field (known here: allow_large, app, centroid, control, duration, faults, "
     "fleet, formation, gains, name, network, observer, plant, record, robots, sample_time, seed, topology)"),
])
def test_messages_name_the_field_the_expectation_and_the_value(edit: dict, path: str, message: str) -> None:
    with pytest.raises(MissionError) as exc:
        mission.parse(merged(edit))
    assert (exc.value.path, exc.value.message) == (path, message)


def test_a_mission_that_is_not_a_mapping_is_refused_as_such() -> None:
    with pytest.raises(MissionError) as exc:
        mission.parse([base()])
    assert str(exc.value).startswith("mission: expected a mapping, got [")
