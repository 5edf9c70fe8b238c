"""The mission's ``plant:`` section: which simulated robot each agent drives, and how to build it.

:func:`parse_plant` validates the section into a frozen :class:`PlantSpec` (unknown
keys are errors; every error names the field path, the expectation and the value);
:func:`make_world` and :func:`make_plant` build the shared world and one robot's
plant from it. Every field and default is documented in docs/plants.md.

```yaml
plant:
  model: unicycle                   # single_integrator | unicycle
  initial_heading_deg: 90           # one number, or one per robot
  arena: room1                      # a name in robots.arenas.ARENAS
  localization: {noise: 0.0, initial_error: 0.02, initial_heading_error_deg: 2.0,
                 map_error: {shift: [0.05, 0.0], rotate_deg: 1.0}}
  laser: {period: 0.1, noise_scale: 1.0}
  avoidance: {distance: 0.10, gain: 0.2}      # or false
  odometry: {noise: 0.005, slip: 0.005}
```

The single integrator keeps its fields: ``{model: single_integrator, localization_noise:
0.0, velocity_noise: 0.0}``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from robots.arenas import ARENAS, Arena, map_with_error
from robots.plants.avoidance import AvoidanceParams
from robots.plants.integrator import SingleIntegrator
from robots.plants.laser import URG04LX
from robots.plants.unicycle import KheperaIII, OdometryNoise, Unicycle
from robots.plants.world import World
from runtime import schema
from runtime.errors import MissionError
from runtime.plant import Plant

MIN_LASER_PERIOD = KheperaIII.fine_step
"""Shortest ``plant.laser.period`` [s]: the plant scans at most once per integration step."""

MODELS = ("single_integrator", "unicycle")
_UNICYCLE_ONLY = ("initial_heading_deg", "arena", "localization", "laser", "avoidance", "odometry")


@dataclass(frozen=True)
class MapErrorSpec:
    """The believed map: the arena rotated by rotate_deg [deg] about its centre, then shifted [m]."""

    shift: tuple[float, float] = (0.0, 0.0)
    rotate_deg: float = 0.0


@dataclass(frozen=True)
class LocalizationSpec:
    """noise: sigma [m] of white noise added to each reported estimate; initial_error [m]
    and initial_heading_error_deg [deg]: sigmas of the initial estimate's error (also its
    initial covariance); map_error: None for the exact map."""

    noise: float = 0.0
    initial_error: float = 0.02
    initial_heading_error_deg: float = 2.0
    map_error: MapErrorSpec | None = None
    beam_stride: int = 1
    min_travel: float = 0.002


@dataclass(frozen=True)
class LaserSpec:
    """period [s] between scans (of simulated time); noise_scale multiplies the range noise."""

    period: float = URG04LX.period
    noise_scale: float = 1.0


@dataclass(frozen=True)
class PlantSpec:
    """The validated ``plant:`` section.

    model: "single_integrator" (fields: localization_noise [m], velocity_noise [m/s]) or
    "unicycle" (every other field). initial_heading_deg: (N,) per-robot headings [deg].
    """

    model: str = "single_integrator"
    localization_noise: float = 0.0
    velocity_noise: float = 0.0
    initial_heading_deg: tuple[float, ...] = ()
    arena: str = ""
    localization: LocalizationSpec = field(default_factory=LocalizationSpec)
    laser: LaserSpec = field(default_factory=LaserSpec)
    avoidance: AvoidanceParams | None = field(default_factory=AvoidanceParams)
    odometry: OdometryNoise = field(default_factory=OdometryNoise)

    def resolved(self) -> dict[str, Any]:
        """The section with every default filled in (itself a valid section)."""
        if self.model == "single_integrator":
            return {"model": self.model, "localization_noise": self.localization_noise,
                    "velocity_noise": self.velocity_noise}
        loc = self.localization
        out_loc: dict[str, Any] = {"noise": loc.noise, "initial_error": loc.initial_error,
                                   "initial_heading_error_deg": loc.initial_heading_error_deg,
                                   "beam_stride": loc.beam_stride, "min_travel": loc.min_travel}
        if loc.map_error is not None:
            out_loc["map_error"] = {"shift": list(loc.map_error.shift),
                                    "rotate_deg": loc.map_error.rotate_deg}
        return {
            "model": self.model,
            "initial_heading_deg": list(self.initial_heading_deg),
            "arena": self.arena,
            "localization": out_loc,
            "laser": {"period": self.laser.period, "noise_scale": self.laser.noise_scale},
            "avoidance": False if self.avoidance is None else
            {"distance": self.avoidance.distance, "gain": self.avoidance.gain},
            "odometry": {"noise": self.odometry.noise, "slip": self.odometry.slip},
        }


@schema.mission_parser
def parse_plant(raw: Any, path: str = "plant", n_robots: int = 1, dims: int = 2) -> PlantSpec:
    """Validate a ``plant:`` mapping (None: the default single integrator)."""
    sec = schema.Section(raw, path)
    model = sec.choice("model", MODELS, "single_integrator")
    if model == "single_integrator":
        for key in _UNICYCLE_ONLY:
            if sec.has(key):
                raise MissionError(sec.path_of(key), "only model: unicycle takes this field")
        spec = PlantSpec(model, localization_noise=sec.number("localization_noise", 0.0, lo=0.0),
                         velocity_noise=sec.number("velocity_noise", 0.0, lo=0.0))
        sec.done()
        return spec
    if dims != 2:
        raise MissionError(sec.path_of("model"),
                           f"the unicycle moves in the plane: robots.dims must be 2, got {dims}")
    if sec.has("localization_noise"):
        raise MissionError(sec.path_of("localization_noise"),
                           "the unicycle takes localization.noise instead")
    if sec.has("velocity_noise"):
        raise MissionError(sec.path_of("velocity_noise"),
                           "the unicycle's motion errors are set in odometry (noise, slip)")
    headings = _headings(sec.get("initial_heading_deg", 90.0), sec.path_of("initial_heading_deg"),
                         n_robots)
    arena = sec.get("arena")
    if arena not in ARENAS:
        raise schema.fail(sec.path_of("arena"), "one of " + " | ".join(ARENAS), arena)

    ls = sec.section("localization", {})
    map_error = None
    if ls.has("map_error"):
        me = ls.section("map_error")
        shift = schema.vector(me.get("shift", [0.0, 0.0]), me.path_of("shift"), 2)
        map_error = MapErrorSpec((shift[0], shift[1]), me.number("rotate_deg", 0.0, lo=-180.0, hi=180.0))
        me.done()
    localization = LocalizationSpec(
        noise=ls.number("noise", 0.0, lo=0.0),
        initial_error=ls.number("initial_error", 0.02, lo=0.0),
        initial_heading_error_deg=ls.number("initial_heading_error_deg", 2.0, lo=0.0, hi=180.0),
        map_error=map_error,
        beam_stride=ls.integer("beam_stride", 1, lo=1, hi=16),
        min_travel=ls.number("min_travel", 0.002, lo=0.0),
    )
    ls.done()

    lz = sec.section("laser", {})
    # The plant scans at most once per integration step (10 ms); a shorter period only costs.
    laser = LaserSpec(period=lz.number("period", URG04LX.period, lo=MIN_LASER_PERIOD),
                      noise_scale=lz.number("noise_scale", 1.0, lo=0.0))
    lz.done()

    raw_av = sec.get("avoidance", True)
    avoidance: AvoidanceParams | None
    if raw_av is False:
        avoidance = None
    elif raw_av is True:
        avoidance = AvoidanceParams()
    else:
        av = schema.Section(raw_av, sec.path_of("avoidance"))
        d = AvoidanceParams()
        avoidance = AvoidanceParams(distance=av.number("distance", d.distance, lo=0.0, lo_open=True),
                                    gain=av.number("gain", d.gain, lo=0.0))
        av.done()

    od = sec.section("odometry", {})
    d_od = OdometryNoise()
    odometry = OdometryNoise(noise=od.number("noise", d_od.noise, lo=0.0),
                             slip=od.number("slip", d_od.slip, lo=0.0, hi=0.5))
    od.done()
    sec.done()
    return PlantSpec(model, initial_heading_deg=headings, arena=arena, localization=localization,
                     laser=laser, avoidance=avoidance, odometry=odometry)


def _headings(raw: Any, path: str, n_robots: int) -> tuple[float, ...]:
    if isinstance(raw, int | float) and not isinstance(raw, bool):
        return (schema.number(raw, path),) * n_robots
    items = schema.sequence(raw, path)
    if len(items) != n_robots:
        raise schema.fail(path, f"one number or a list of {n_robots} (robots.count is {n_robots})",
                          raw)
    return tuple(schema.number(v, schema.join(path, k)) for k, v in enumerate(items))


def believed_map(spec: PlantSpec) -> Arena:
    """The map the robots localize against (the arena, with the map error if any)."""
    arena = ARENAS[spec.arena]
    me = spec.localization.map_error
    if me is None:
        return arena
    return map_with_error(arena, me.shift, me.rotate_deg)


def make_world(spec: PlantSpec, n_robots: int) -> World | None:
    """The world the plants share (None for the single integrator, which senses nothing)."""
    if spec.model != "unicycle":
        return None
    return World(ARENAS[spec.arena], n_robots, KheperaIII().body_radius)


def make_plant(spec: PlantSpec, robot_id: int, initial_position: np.ndarray, world: World | None,
               rng: np.random.Generator, heading: float | None = None) -> Plant:
    """Robot ``robot_id``'s plant at ``initial_position`` (n,) [m].

    The unicycle needs ``world`` (see :func:`make_world`; under ``fleet run`` each agent
    has its own copy fed from the other robots' published true poses). ``heading`` [rad]
    overrides the spec's initial heading (a robot resuming from its last true pose).
    """
    if spec.model == "single_integrator":
        return SingleIntegrator(initial_position, noise=spec.localization_noise,
                                velocity_noise=spec.velocity_noise, rng=rng)
    if world is None:
        raise ValueError(f"robot {robot_id}: the unicycle plant needs a World")
    pos = np.asarray(initial_position, dtype=float).ravel()
    if heading is None:
        heading = math.radians(spec.initial_heading_deg[robot_id]) if spec.initial_heading_deg \
            else math.pi / 2
    loc = spec.localization
    sensor = replace(URG04LX, period=spec.laser.period, noise_scale=spec.laser.noise_scale)
    return Unicycle(
        np.array([pos[0], pos[1], heading]), robot_id=robot_id, world=world,
        believed_map=believed_map(spec), sensor=sensor, odometry=spec.odometry,
        avoidance=spec.avoidance,
        initial_sigma=(loc.initial_error, loc.initial_error, math.radians(loc.initial_heading_error_deg)),
        estimate_noise=loc.noise, rng=rng, beam_stride=loc.beam_stride, min_travel=loc.min_travel,
    )


def check_initial(spec: PlantSpec, initial: np.ndarray, path: str = "robots.initial") -> None:
    """Reject initial positions (N, n) [m] a unicycle cannot start from: outside the arena,
    inside or touching an obstacle or wall, or overlapping another robot."""
    if spec.model != "unicycle":
        return
    p = np.asarray(initial, dtype=float)[:, :2]
    r = KheperaIII().body_radius
    clear = ARENAS[spec.arena].clearance(p)
    for k in np.flatnonzero(clear < r):
        where = "outside the arena or inside an obstacle" if clear[k] < 0 else \
            f"{clear[k]:.3f} m from a wall or obstacle (the robot's radius is {r:g} m)"
        raise MissionError(schema.join(path, int(k)),
                           f"robot {int(k)} at {p[k].tolist()} is {where} in arena {spec.arena}")
    d = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(p)) * 1e9
    i, j = np.unravel_index(int(d.argmin()), d.shape)
    if len(p) > 1 and d[i, j] < 2 * r:
        raise MissionError(schema.join(path, int(max(i, j))),
                           f"robots {int(min(i, j))} and {int(max(i, j))} overlap "
                           f"({d[i, j]:.3f} m apart, each {r:g} m in radius)")
