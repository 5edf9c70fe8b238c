"""Conformance checks of an application and its robot programs (in the spirit of ``check_env``).

:func:`check_app` runs an application's mission through everything the runtime will ask of
it, on fresh objects and without a network, and returns what is wrong, one readable line per
problem (an empty list: it conforms). :func:`check_program` does the same for one robot
program: the declared contract of :class:`runtime.app.RobotProgram`, its declared
capabilities, the shape of what it publishes, JSON-able records, and determinism (two
programs of the same robot fed the same inputs publish the same payloads, which ``fleet sim``
relies on to be repeatable).

    problems = check_app(app, mission)
    assert not problems, "\\n".join(problems)
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from runtime import recorder
from runtime.app import (
    APP_CAPABILITIES,
    PROGRAM_CAPABILITIES,
    SEES_OTHERS,
    SUMMARY_METRICS,
    TRUTH,
    App,
    MissionLike,
    RobotProgram,
    TickInput,
    TickOutput,
)
from runtime.plant import capability_problems
from runtime.runspec import RunSpec
from runtime.world import TruthBoard

CHECK_TICKS = 3
"""Ticks each program is run for by the checks."""


def _call(problems: list[str], where: str, fn: Callable[[], Any]) -> Any:
    """``fn()``; an exception becomes one problem naming ``where``, and None is returned."""
    try:
        return fn()
    except Exception as exc:  # the point of a checker: report, do not crash
        problems.append(f"{where} raised {type(exc).__name__}: {exc}")
        return None


def _jsonable(problems: list[str], where: str, value: Any) -> None:
    if not isinstance(value, dict):
        problems.append(f"{where} must be a dict, got {type(value).__name__}")
        return
    try:
        recorder.encode(value)
    except Exception as exc:
        problems.append(f"{where} is not JSON-able ({type(exc).__name__}: {exc})")


def check_spec(mission: MissionLike) -> list[str]:
    """What is wrong with a mission's identity and run spec (the runtime's side of the mission)."""
    problems: list[str] = []
    for name, kind in (("name", str), ("fleet", str), ("seed", int), ("n_robots", int)):
        if not isinstance(getattr(mission, name, None), kind):
            problems.append(f"mission.{name} must be a {kind.__name__}, got {getattr(mission, name, None)!r}")
    shape = getattr(mission, "payload_shape", None)
    if not (isinstance(shape, tuple) and shape and all(isinstance(v, int) and v > 0 for v in shape)):
        problems.append(f"mission.payload_shape must be a tuple of positive ints, got {shape!r}")
    spec = _call(problems, "mission.run_spec()", mission.run_spec)
    if spec is None:
        return problems
    if not isinstance(spec, RunSpec):
        return [*problems, f"mission.run_spec() must return a runtime.runspec.RunSpec, got {type(spec).__name__}"]
    if mission.run_spec() is not spec:
        problems.append("mission.run_spec() must return the same object at every call (it is read every tick)")
    n = getattr(mission, "n_robots", 0)
    if spec.topology.graphs and spec.topology.graphs[0].n != n:
        problems.append(f"run_spec().topology is on {spec.topology.graphs[0].n} robots, mission.n_robots is {n}")
    resolved = _call(problems, "mission.resolved()", mission.resolved)
    if resolved is not None and not isinstance(resolved, dict):
        problems.append(f"mission.resolved() must return a dict, got {type(resolved).__name__}")
    return problems


def _inputs(mission: MissionLike, robot_id: int, k: int, payload: np.ndarray | None) -> TickInput:
    """Tick k's input: every other robot 'sent' ``payload`` (or zeros); actuators off at tick 1."""
    T = mission.run_spec().timing.sample_time
    data = np.zeros(mission.payload_shape) if payload is None else np.array(payload, dtype=float)
    others = [j for j in range(mission.n_robots) if j != robot_id][:3]
    return TickInput(k * T, {j: data for j in others}, actuators_enabled=k != 1)


def check_program(make: Callable[[], RobotProgram], mission: MissionLike, robot_id: int) -> list[str]:
    """What is wrong with robot ``robot_id``'s program; ``make()`` builds a fresh one (called twice)."""
    problems: list[str] = []
    where = f"robot {robot_id}"
    a = _call(problems, f"{where}: making its program", make)
    b = _call(problems, f"{where}: making its program a second time", make)
    if a is None or b is None:
        return problems
    if getattr(a, "robot_id", None) != robot_id:
        problems.append(f"{where}: program.robot_id must be {robot_id}, got {getattr(a, 'robot_id', None)!r}")
    caps = getattr(a, "capabilities", None)
    if not isinstance(caps, frozenset):
        problems.append(f"{where}: program.capabilities must be a frozenset (of {sorted(PROGRAM_CAPABILITIES)}), "
                        f"got {caps!r}")
        caps = frozenset()
    for c in sorted(caps - PROGRAM_CAPABILITIES):
        problems.append(f"{where}: unknown capability {c!r} (known: {sorted(PROGRAM_CAPABILITIES)})")
    for c in sorted(caps & PROGRAM_CAPABILITIES):
        if not callable(getattr(a, c, None)):
            problems.append(f"{where}: declares capability {c!r} but has no method {c}()")
    for name in ("tick", "hold", "close"):
        if not callable(getattr(a, name, None)):
            problems.append(f"{where}: program has no method {name}()")
    if problems:
        return problems
    dims = mission.payload_shape[-1]
    T = mission.run_spec().timing.sample_time
    if SEES_OTHERS in caps:
        for p in (a, b):
            board = TruthBoard(mission.n_robots, dims)
            _call(problems, f"{where}: attach_truth(board)", functools.partial(p.attach_truth, board))
    last: np.ndarray | None = None
    for k in range(CHECK_TICKS):
        inp = _inputs(mission, robot_id, k, last)
        out_a = _call(problems, f"{where}: tick(t={inp.t:g})", functools.partial(a.tick, inp))
        out_b = _call(problems, f"{where}: tick(t={inp.t:g}) of a second program", functools.partial(b.tick, inp))
        if out_a is None or out_b is None:
            break
        if not isinstance(out_a, TickOutput):
            problems.append(f"{where}: tick() must return a runtime.app.TickOutput, got {type(out_a).__name__}")
            break
        _jsonable(problems, f"{where}: tick(t={inp.t:g}).record", out_a.record)
        if out_a.publish is not None:
            pub = np.asarray(out_a.publish)
            if pub.shape != tuple(mission.payload_shape):
                problems.append(f"{where}: tick(t={inp.t:g}).publish must have shape {tuple(mission.payload_shape)} "
                                f"(mission.payload_shape), got {pub.shape}")
                break
            if not np.isfinite(pub).all():
                problems.append(f"{where}: tick(t={inp.t:g}).publish is not finite")
            other = None if not isinstance(out_b, TickOutput) or out_b.publish is None else np.asarray(out_b.publish)
            if other is None or other.shape != pub.shape or not np.array_equal(pub, other):
                problems.append(f"{where}: two programs given the same inputs published different payloads at "
                                f"t={inp.t:g} (fleet sim must be repeatable)")
            last = pub
        if TRUTH in caps:
            _check_truth(problems, where, _call(problems, f"{where}: truth()", a.truth), dims)
    held = _call(problems, f"{where}: hold(t={CHECK_TICKS * T:g}, dt={T:g})", lambda: a.hold(CHECK_TICKS * T, T))
    if held is not None:
        _jsonable(problems, f"{where}: hold()", held)
    for p in (a, b):
        _call(problems, f"{where}: close()", p.close)
    return problems


def _check_truth(problems: list[str], where: str, pose: Any, dims: int) -> None:
    if pose is None:
        return
    if not isinstance(pose, Mapping):
        problems.append(f"{where}: truth() must return a dict, got {type(pose).__name__}")
        return
    pos = np.asarray(pose.get("position"))
    if pos.shape != (dims,) or not np.isfinite(pos).all():
        problems.append(f"{where}: truth()['position'] must be {dims} finite numbers, got {pose.get('position')!r}")
    heading = pose.get("heading")
    if heading is not None and not isinstance(heading, int | float):
        problems.append(f"{where}: truth()['heading'] must be a number or None, got {heading!r}")


def check_capabilities(app: Any) -> list[str]:
    """What is wrong with an application's declared optional methods (``app.capabilities``):
    unknown names, a declared one that is not a method, a method left undeclared (the runtime
    would never call it), and a ``summary_metrics`` that does not give columns for an empty summary."""
    caps = getattr(app, "capabilities", None)
    if not isinstance(caps, frozenset):
        return [f"app.capabilities must be a frozenset (of {sorted(APP_CAPABILITIES)}), got {caps!r}"]
    problems = [f"unknown capability {c!r} (known: {sorted(APP_CAPABILITIES)})" for c in sorted(caps - APP_CAPABILITIES)]
    problems += capability_problems(app, caps, APP_CAPABILITIES, "app")
    if SUMMARY_METRICS in caps and callable(getattr(app, SUMMARY_METRICS, None)):
        # A campaign's table has the columns of an empty summary (a failed run) too.
        cols = _call(problems, "summary_metrics({})", lambda: app.summary_metrics({}))
        if cols is not None and not (isinstance(cols, Mapping) and all(isinstance(k, str) for k in cols)):
            problems.append(f"summary_metrics() must return a mapping column name -> value, got {cols!r}")
    return problems


def _topic_known(topic: str, channels: Mapping[str, Any]) -> bool:
    if topic in channels:
        return True
    return any("{i}" in c and re.fullmatch(re.escape(c).replace(r"\{i\}", r"\d+"), topic) for c in channels)


def check_app(app: App, mission: MissionLike) -> list[str]:
    """What is wrong with ``app`` running ``mission`` (an empty list: it conforms).

    Checks the mission's run spec (:func:`check_spec`), the application's declared optional
    methods (:func:`check_capabilities`), the first and the last robot's programs
    (:func:`check_program`), that every channel has a JSON Schema, and that
    :meth:`App.observe` turns a tick's records into messages on declared channels only,
    also when a robot did not tick (its record None).
    """
    problems = [f"app {getattr(app, 'name', '?')!r}: {p}" for p in check_spec(mission)]
    if problems:
        return problems
    name = f"app {app.name!r}"
    problems += [f"{name}: {p}" for p in check_capabilities(app)]
    ids = sorted({0, mission.n_robots - 1})
    for i in ids:
        problems += [f"{name}: {p}" for p in check_program(functools.partial(app.robot, mission, i), mission, i)]
    channels = _call(problems, f"{name}: channels(mission)", lambda: app.channels(mission))
    if not isinstance(channels, dict):
        if channels is not None:
            problems.append(f"{name}: channels() must return a dict topic -> JSON Schema")
        return problems
    for topic, schema in channels.items():
        if not (isinstance(topic, str) and topic.startswith("/")) or not isinstance(schema, dict):
            problems.append(f"{name}: channel {topic!r} must be a topic '/...' with a JSON Schema (a dict)")
    if problems:
        return problems
    programs = {i: app.robot(mission, i) for i in range(mission.n_robots)}
    try:
        records: list[dict[str, Any] | None] = []
        for i, p in programs.items():
            out = p.tick(_inputs(mission, i, 0, None))
            records.append(out.record)
    finally:
        for p in programs.values():
            p.close()
    resumed = _call(problems, f"{name}: resume(mission, record, 1)", lambda: app.resume(mission, records[0] or {}, 1))
    if resumed is not None:
        if not isinstance(resumed, Mapping):
            problems.append(f"{name}: resume() must return a mapping, got {type(resumed).__name__}")
        else:
            _call(problems, f"{name}: robot(mission, 0, resume=...)",
                  lambda: app.robot(mission, 0, resume=resumed).close())
    for label, recs in (("every robot ticked", records), ("robot 0 did not tick", [None, *records[1:]])):
        msgs = _call(problems, f"{name}: observe(t=0, {label})", functools.partial(app.observe, mission, 0.0, recs))
        if msgs is None:
            continue
        if not isinstance(msgs, dict):
            problems.append(f"{name}: observe() must return a dict topic -> message, got {type(msgs).__name__}")
            continue
        for topic, msg in msgs.items():
            if not _topic_known(topic, channels):
                problems.append(f"{name}: observe() wrote {topic!r}, which channels() does not declare")
            _jsonable(problems, f"{name}: observe({label})[{topic!r}]", msg)
        note = _call(problems, f"{name}: progress(mission, messages)", functools.partial(app.progress, mission, msgs))
        if note is not None and not isinstance(note, str):
            problems.append(f"{name}: progress() must return a str, got {type(note).__name__}")
    return problems
