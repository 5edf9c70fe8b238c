"""Formation missions: one YAML file says everything needed to reproduce a run.

The loader turns the raw mapping into a frozen :class:`Mission`; every error
names the field path, the expectation and the value (``runtime.schema``).
Every field is documented in docs/missions.md.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robots import fields as _fields  # noqa: F401  (the documented fields)
from robots import formation, references
from robots.plants.spec import PlantSpec, check_initial, parse_plant
from robots.types import ControlLaw, Gains
from runtime import missionfile, schema
from runtime.errors import MissionError
from runtime.faults import NetworkFaults, check_override_edges, parse_network_faults
from runtime.robotfaults import RobotFaults, parse_robot_faults
from runtime.topology import Schedule, parse_schedule

LAWS = ("unsaturated", "saturated", "scaled")

MAX_ROBOTS = 1000
"""Largest ``robots.count``: the per-robot tick was measured up to N = 1000 (docs/benchmarks.md);
every robot keeps an N x n estimate of the whole team, so ``fleet sim`` holds N x N x n
values and ``fleet check`` N x N matrices (about 4 s of analysis at N = 1000, 70 s at 2000)."""
MAX_TICKS = 1_000_000
"""Most ticks (duration / sample_time + 1) without ``allow_large: true``."""
MAX_RECORD_BYTES = 1e9
"""Largest estimated recording (run.mcap) without ``allow_large: true``: the summary and
the figures read a whole recording into memory."""
MAX_FAULTS = 1000
"""Longest ``faults``, ``network.partitions`` and ``network.links`` lists (``fleet check``
of 1000 stalls takes about 5 s; its cost grows with the square of the count)."""
# Recording cost, measured with fleet sim (docs/missions.md): about 1000 bytes per robot
# and tick (its state, the fleet metrics and reference, its link counters), 20 bytes per
# recorded estimate value, and about 800 more per robot and tick with a unicycle plant.
_BYTES_PER_ROBOT_TICK = 1000
_BYTES_PER_VALUE = 20
_BYTES_PER_UNICYCLE_TICK = 800
OBSERVER_INIT = ("zero", "own_position")
RECORD_ESTIMATES = ("all", "own", "none")


@dataclass(frozen=True)
class RecordSpec:
    estimates: str = "all"


@dataclass(frozen=True)
class Mission:
    name: str
    fleet: str
    seed: int
    n_robots: int
    dims: int
    initial: np.ndarray  # (N, n) [m]
    sample_time: float
    duration: float
    gains: Gains
    law: ControlLaw
    max_speed: float | None
    observer_init: str
    reference: Any  # robots.references.Reference
    topology: Schedule
    max_age: float
    link_timeout: float | None
    min_usable_ratio: float | None
    plant: PlantSpec
    record: RecordSpec
    robot_faults: RobotFaults
    network_faults: NetworkFaults
    raw: dict[str, Any] = field(repr=False, compare=False)
    source: str = ""
    allow_large: bool = False

    @property
    def needs_truth(self) -> bool:
        """The plants' sensors see the other robots (the laser): share true poses."""
        return self.plant.model == "unicycle"

    @property
    def record_bytes(self) -> float:
        """Estimated size of the run's recording [bytes] (see :func:`record_bytes`)."""
        return record_bytes(self.n_robots, self.dims, self.n_ticks, self.record.estimates, self.plant.model)

    @property
    def payload_shape(self) -> tuple[int, ...]:
        return (self.n_robots, self.dims)

    @property
    def n_ticks(self) -> int:
        """Ticks at t_k = k*T for k = 0 .. n_ticks-1, covering [0, duration]."""
        return int(math.floor(self.duration / self.sample_time + 1e-9)) + 1

    def resolved(self) -> dict[str, Any]:
        out = copy.deepcopy(self.raw)
        out.setdefault("app", "formation")
        out["fleet"] = self.fleet
        out["seed"] = self.seed
        out.setdefault("network", {})
        out["network"]["max_age"] = self.max_age
        ctl = out.setdefault("control", {})
        ctl["law"] = self.law.kind
        if self.law.kind == "scaled":
            ctl["scale"] = [self.law.sf1, self.law.sf2]
        out.setdefault("observer", {})["initial"] = self.observer_init
        out.setdefault("record", {})["estimates"] = self.record.estimates
        out["plant"] = self.plant.resolved()
        return out


def load(path: str | Path) -> Mission:
    """Read and validate a mission file."""
    return parse(missionfile.read_yaml(path), str(path))


@schema.mission_parser
def parse(raw: Any, source: str = "") -> Mission:
    root = schema.Section(raw, "")
    root.get("app", "formation")  # consumed by the runtime's app lookup
    name = _safe_name(root, "name", schema._MISSING)
    fleet = _safe_name(root, "fleet", name)
    seed = root.integer("seed", 0, lo=0)
    allow_large = root.boolean("allow_large", False)

    robots = root.section("robots")
    n = _robot_count(robots)
    dims = robots.integer("dims", 2, lo=2, hi=3)
    initial = _initial_positions(robots, n, dims)
    robots.done()

    T = root.number("sample_time", 0.3, lo=0.0, lo_open=True)
    duration = root.number("duration", lo=0.0, lo_open=True)
    if duration < T:
        raise MissionError("duration", f"must be at least one sample_time ({T:g} s), got {duration:g}")
    ratio = duration / T
    ticks = math.floor(ratio + 1e-9) + 1 if ratio < 1e18 else math.inf
    if ticks > MAX_TICKS and (not allow_large or ticks == math.inf):
        raise MissionError(_size_field(T), f"duration {duration:g} s / sample_time {T:g} s is {ratio + 1:.3g} ticks, "
                           f"more than the {MAX_TICKS} a mission may have"
                           + (" without 'allow_large: true'" if ticks < math.inf else ""))

    rec = root.section("record", {})
    record = RecordSpec(rec.choice("estimates", RECORD_ESTIMATES, "all"))
    rec.done()
    plant = parse_plant(root.get("plant", None), "plant", n, dims)
    check_initial(plant, initial)
    size = record_bytes(n, dims, ticks, record.estimates, plant.model)
    if size > MAX_RECORD_BYTES and not allow_large:
        field_ = "record.estimates" if record.estimates == "all" and record_bytes(
            n, dims, ticks, "own", plant.model) <= MAX_RECORD_BYTES else _size_field(T)
        raise MissionError(field_, f"{ticks} ticks x {n} robots would record about {_bytes(size)} "
                           f"(record.estimates: {record.estimates}), more than the {_bytes(MAX_RECORD_BYTES)} "
                           "a mission may record without 'allow_large: true'")

    g = root.section("gains")
    gains = Gains(
        observer=g.number("observer", lo=0.0, lo_open=True),
        centroid=g.number("centroid", lo=0.0, lo_open=True),
        formation=g.number("formation", lo=0.0, lo_open=True),
    )
    g.done()

    reference = references.build_reference(
        references.parse_centroid(root.get("centroid"), "centroid", dims),
        references.parse_formation(root.get("formation"), "formation", n, dims),
    )

    ctl = root.section("control", {})
    kind = ctl.choice("law", LAWS, "unsaturated")
    max_speed = None
    sf1 = sf2 = 0.0
    if kind == "scaled":
        max_speed = ctl.number("max_speed", lo=0.0, lo_open=True)
        if ctl.has("scale"):
            sf1, sf2 = schema.vector(ctl.get("scale"), "control.scale", 2)
            if min(sf1, sf2) <= 0:
                raise schema.fail("control.scale", "two positive scale factors [sf1, sf2] in m/s", [sf1, sf2])
        else:
            total = scale_headroom(reference, n, dims, duration, T, max_speed)
            if total <= 0.0:
                raise MissionError("control.max_speed", f"{max_speed:g} m/s leaves no headroom: the "
                                   "reference's feedforward alone reaches it")
            sf1 = sf2 = 0.5 * total
    elif ctl.has("max_speed"):
        raise MissionError("control.max_speed", "only the 'scaled' law takes max_speed")
    law = ControlLaw(kind, gains.centroid, gains.formation, sf1, sf2)
    ctl.done()

    obs = root.section("observer", {})
    observer_init = obs.choice("initial", OBSERVER_INIT, "zero")
    obs.done()

    topology = parse_schedule(root.get("topology", None), "topology", n, duration)

    net = root.section("network", {})
    net_raw = net.raw
    max_age = net.number("max_age", 3 * T, lo=0.0, lo_open=True)
    link_timeout = net.get("link_timeout", None)
    if link_timeout is not None:
        link_timeout = schema.number(link_timeout, "network.link_timeout", lo=0.0, lo_open=True)
    min_usable = net.get("min_usable_ratio", None)
    if min_usable is not None:
        min_usable = schema.number(min_usable, "network.min_usable_ratio", lo=0.0, hi=1.0)
    _bounded_list(net_raw.get("partitions"), "network.partitions")
    _bounded_list(net_raw.get("links"), "network.links")
    network_faults = parse_network_faults(
        {k: v for k, v in net_raw.items() if k not in ("max_age", "link_timeout", "min_usable_ratio")} or None, "network", n)
    check_override_edges(net_raw.get("links"), "network.links", topology)

    robot_faults = parse_robot_faults(_bounded_list(root.get("faults", None), "faults"), "faults", n, duration,
                                      dims)
    root.done()

    return Mission(
        name=name, fleet=fleet, seed=seed, n_robots=n, dims=dims, initial=initial,
        sample_time=T, duration=duration, gains=gains, law=law, max_speed=max_speed,
        observer_init=observer_init, reference=reference, topology=topology, max_age=max_age,
        link_timeout=link_timeout, min_usable_ratio=min_usable,
        plant=plant, record=record, robot_faults=robot_faults, network_faults=network_faults, raw=dict(raw), source=source,
        allow_large=allow_large,
    )


def _safe_name(root: schema.Section, key: str, default: Any) -> str:
    # ``name`` becomes a directory (runs/<name>-<time>), ``fleet`` a Zenoh key chunk (fleet/<fleet>/...).
    return schema.safe_name(root.get(key, default), key)


def _bounded_list(raw: Any, path: str) -> Any:
    """Fault schedules: fleet check compares every interval with every fault (quadratic)."""
    if isinstance(raw, list) and len(raw) > MAX_FAULTS:
        raise MissionError(path, f"expected a list of at most {MAX_FAULTS} items, got {len(raw)}")
    return raw


def _robot_count(robots: schema.Section) -> int:
    n = robots.integer("count", lo=1)
    if n > MAX_ROBOTS:
        # fleet sim holds every robot's N x n estimate (and fleet check N x N matrices).
        dims = robots.raw.get("dims", 2)
        state = float(n) * n * (dims if dims in (2, 3) else 2) * 8
        raise MissionError(robots.path_of("count"), f"expected an integer <= {MAX_ROBOTS} (the largest fleet "
                           f"measured), got {n}: every robot estimates the whole team, so fleet sim would hold "
                           f"N x N x n = {state / 8:.3g} values ({_bytes(state)})")
    return n


def record_bytes(n: int, dims: int, ticks: int, estimates: str, plant_model: str) -> float:
    """Estimated size of a run's recording (run.mcap) [bytes]; see the constants above."""
    per_robot = _BYTES_PER_ROBOT_TICK + (_BYTES_PER_VALUE * n * dims if estimates == "all" else 0)
    if plant_model == "unicycle":
        per_robot += _BYTES_PER_UNICYCLE_TICK
    return float(ticks) * n * per_robot


def _size_field(T: float) -> str:
    """The field a too-large run is blamed on: sub-millisecond ticks are the unusual part."""
    return "sample_time" if T < 1e-3 else "duration"


def _bytes(b: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if b >= scale:
            return f"{b / scale:.3g} {unit}"
    return f"{b / 1e3:.3g} kB"


def _initial_positions(robots: schema.Section, n: int, dims: int) -> np.ndarray:
    raw = robots.get("initial", None)
    path = robots.path_of("initial")
    if raw is None:
        raw = {"kind": "grid", "spacing": 0.3}
    if isinstance(raw, dict):
        sec = schema.Section(raw, path)
        kind = sec.choice("kind", ("grid",))
        origin = np.array(schema.vector(sec.get("origin", [0.0] * dims), sec.path_of("origin"), dims))
        spacing = sec.number("spacing", lo=0.0, lo_open=True)
        cols = sec.integer("columns", int(math.ceil(math.sqrt(n))), lo=1)
        sec.done()
        del kind
        k = np.arange(n)
        out = np.tile(origin, (n, 1))
        out[:, 0] += spacing * (k % cols)
        out[:, 1] += spacing * (k // cols)
        return out
    items = schema.sequence(raw, path)
    if len(items) != n:
        raise schema.fail(path, f"a list of {n} positions (robots.count is {n})", f"{len(items)} positions")
    return np.array([schema.vector(v, schema.join(path, k), dims) for k, v in enumerate(items)])


MAX_GRID = 100_000
"""Most reference samples ``fleet check`` takes for the input bound (about 50 µs each)."""


@functools.lru_cache(maxsize=32)
def _grid(duration: float, T: float) -> np.ndarray:
    """Sample times over the mission: every min(T, 0.1) s, coarser if that is more than MAX_GRID."""
    return np.arange(0.0, duration + T, max(min(T, 0.1), (duration + T) / MAX_GRID))


def scale_headroom(reference: Any, n: int, dims: int, duration: float, T: float, max_speed: float) -> float:
    """Largest s = sf1 + sf2 for which the scaled law (eq. 46) keeps ||u_i|| <= max_speed.

    At a tick, robot i's input is f_i plus two component-wise tanh terms bounded by sf1
    and sf2, so ||u_i|| <= || |f_i| + s 1 || with f_i = ds1d + J2,i^+ ds2d the feedforward.
    Setting that to max_speed gives n s^2 + 2 s sum|f| + (sum f^2 - v^2) = 0 per robot and
    tick; the answer is the smallest positive root over every tick the mission runs
    (the law is only evaluated at the ticks t_k = k T, so the guarantee is exact).
    """
    best = math.inf
    for k in range(int(math.floor(duration / T + 1e-9)) + 1):
        ref = reference.sample(k * T)
        f = np.abs(formation.j2_pinv_apply(ref.ds2d) + ref.ds1d)  # (N, n)
        b = f.sum(axis=1)
        c = (f * f).sum(axis=1) - max_speed**2
        disc = b * b - dims * c
        roots = (-b + np.sqrt(np.maximum(disc, 0.0))) / dims
        best = min(best, float(roots.min()) if np.all(c < 0) else -1.0)
    return best
