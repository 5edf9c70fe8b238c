"""Scheduled robot faults: kill, restart, stall, block, deviations and clock offset (the mission's ``faults:``).

The same schedule is obeyed by both hosts:

- ``kill`` at t: the robot's process dies (SIGKILL under ``fleet run``): it stops
  ticking and publishing; its robot stays where it is.
- ``restart`` at t (after a kill): a new process (new incarnation) re-initialises its
  estimate as the mission says and rejoins at the current tick; a simulated plant
  resumes from the robot's last recorded pose (physics persists across processes).
- ``stall`` at t for d seconds: the process is frozen (SIGSTOP/SIGCONT under ``fleet
  run``), as an overloaded computer would be: no ticks, no messages, and the robot
  keeps executing its last velocity command until the process wakes up.
- ``block`` at t for d seconds: the robot is physically blocked (stuck wheels, an
  obstacle) while its process runs normally: it measures itself, estimates and
  publishes, but its commands do not move it. The others learn of it only through
  communication.
- ``bias`` at t for d seconds: a steady, non-zero-mean disturbance (a slope, a current, a
  drive that pulls to one side): the robot moves with its command plus ``velocity``.
- ``slip`` at t for d seconds: the wheels slip: the robot covers only ``factor`` of the
  motion it commands (a single integrator moves with factor * u; a unicycle's wheels turn
  as commanded but the ground distance is scaled, so its odometry over-estimates it).
- ``map_offset`` at t for d seconds: the robot localizes against an inaccurate map: it
  believes it is at its true position plus ``shift``, and acts and reports accordingly.

  These three make the robot deviate from what the others predict of it (they predict
  it moves as commanded and measures itself exactly); they are deterministic, and the
  robot's state record says which is acting (``deviation``).
- ``clock_offset``: the robot's clock is ahead (offset > 0) or behind by ``offset``
  seconds for the whole mission: it ticks at what it believes is t_k = k T, i.e. at
  true mission time k T - offset, and stamps its messages with its own time.

Every fault is recorded on ``/faults/events``: kills, restarts and stalls by the host that
carries them out, the rest from the schedule (:meth:`RobotFaults.schedule_events`, written
by ``fleet sim`` and by ``fleet merge``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from runtime import schema
from runtime.errors import MissionError

KINDS = ("kill", "restart", "stall", "block", "bias", "slip", "map_offset", "clock_offset")
WINDOWED = ("stall", "block", "bias", "slip", "map_offset")
DEVIATIONS = ("bias", "slip", "map_offset")
"""Faults that make a robot move or measure itself otherwise than the others predict."""
ACTED = ("block", *DEVIATIONS)
"""Windowed faults the robot's host applies tick by tick (no signal to a process): their start
and end are recorded from the schedule (:meth:`RobotFaults.schedule_events`)."""
_EPS = 1e-9


@dataclass(frozen=True)
class RobotFault:
    kind: str
    robot: int
    at: float = 0.0
    duration: float = 0.0
    offset: float = 0.0
    velocity: tuple[float, ...] = ()   # bias [m/s]
    factor: float = 1.0                # slip [-]
    shift: tuple[float, ...] = ()      # map_offset [m]

    def describe(self) -> str:
        what = {"bias": f" (velocity {list(self.velocity)} m/s)", "slip": f" (factor {self.factor:g})",
                "map_offset": f" (shift {list(self.shift)} m)"}.get(self.kind, "")
        if self.kind in WINDOWED:
            return f"{self.kind} robot {self.robot} at {self.at:g} s for {self.duration:g} s{what}"
        if self.kind == "clock_offset":
            return f"clock of robot {self.robot} offset by {self.offset:+g} s"
        return f"{self.kind} robot {self.robot} at {self.at:g} s"


@dataclass(frozen=True)
class RobotFaults:
    faults: tuple[RobotFault, ...] = ()

    @property
    def enabled(self) -> bool:
        return bool(self.faults)

    def timed(self) -> list[RobotFault]:
        """Kill, restart and stall events in time order (clock offsets hold all along)."""
        return sorted((f for f in self.faults if f.kind != "clock_offset"), key=lambda f: (f.at, f.robot))

    def clock_offset(self, robot: int) -> float:
        return sum(f.offset for f in self.faults if f.kind == "clock_offset" and f.robot == robot)

    def down(self, robot: int, t: float) -> bool:
        """True while ``robot`` is killed and not yet restarted at mission time t."""
        state = False
        for f in self.timed():
            if f.robot != robot or f.at > t + 1e-9:
                continue
            if f.kind == "kill":
                state = True
            elif f.kind == "restart":
                state = False
        return state

    def restarts_at(self, robot: int, t0: float, t1: float) -> bool:
        """True if ``robot`` restarts in (t0, t1]."""
        return any(f.kind == "restart" and f.robot == robot and t0 < f.at <= t1 + 1e-9 for f in self.faults)

    def stalled(self, robot: int, t: float) -> bool:
        return self._within("stall", robot, t)

    def blocked(self, robot: int, t: float) -> bool:
        return self._within("block", robot, t)

    def deviations(self, robot: int, t: float) -> tuple[RobotFault, ...]:
        """The ``bias``, ``slip`` and ``map_offset`` faults acting on ``robot`` at mission time t."""
        return tuple(f for f in self.faults if f.kind in DEVIATIONS and f.robot == robot
                     and f.at <= t + 1e-9 < f.at + f.duration)

    def _within(self, kind: str, robot: int, t: float) -> bool:
        return any(f.kind == kind and f.robot == robot and f.at <= t + 1e-9 < f.at + f.duration
                   for f in self.faults)

    def schedule_events(self, sample_time: float, n_ticks: int) -> list[dict[str, Any]]:
        """The ``/faults/events`` records both hosts write from the schedule, in time order.

        A ``clock_offset`` at 0 s; a ``block``, ``bias``, ``slip`` or ``map_offset`` (kind) at the
        robot's first tick in its window, and ``<kind>_end`` at its first tick after it (none
        when the window lasts to the end of the mission; neither when it holds no tick). Times
        are the robot's mission times of those ticks (k T, as in its state records): the
        host applies the fault at exactly these ticks (:meth:`blocked`, :meth:`deviations`).
        Kills, restarts and stalls are recorded by the hosts as they carry them out."""
        out: list[dict[str, Any]] = []
        T = sample_time
        for f in self.faults:
            if f.kind == "clock_offset":
                out.append({"t": 0.0, "kind": f.kind, "robot": f.robot, "detail": f.describe()})
            if f.kind not in ACTED:
                continue
            k0 = _first_tick(functools.partial(_reached, f.at), T)  # as _within and deviations decide
            k1 = _first_tick(functools.partial(_reached, f.at + f.duration), T)
            if k1 <= k0 or k0 >= n_ticks:
                continue  # the window holds no tick: the fault never acts
            out.append({"t": k0 * T, "kind": f.kind, "robot": f.robot, "detail": _start_detail(f)})
            if k1 < n_ticks:
                out.append({"t": k1 * T, "kind": f"{f.kind}_end", "robot": f.robot,
                            "detail": f"robot {f.robot}: {f.kind} ends"})
        return sorted(out, key=lambda e: (e["t"], e["robot"]))


def _reached(at: float, t: float) -> bool:
    return at <= t + _EPS


def _first_tick(holds: Callable[[float], bool], T: float) -> int:
    """The first tick k whose time k T satisfies ``holds`` (monotone: false, then true)."""
    lo, hi = 0, 1
    while not holds(hi * T):
        lo, hi = hi, 2 * hi
    if holds(lo * T):
        return lo
    while hi - lo > 1:  # holds(hi T), not holds(lo T)
        mid = (lo + hi) // 2
        if holds(mid * T):
            hi = mid
        else:
            lo = mid
    return hi


def _start_detail(f: RobotFault) -> str:
    what = {"block": "blocked", "bias": f"biased by {list(f.velocity)} m/s",
            "slip": f"slipping (factor {f.factor:g})",
            "map_offset": f"localizing against a map shifted by {list(f.shift)} m"}[f.kind]
    return f"robot {f.robot} {what} for {f.duration:g} s"


def check_sequence(faults: RobotFaults, path: str) -> None:
    """Refuse a schedule a process cannot follow (a second kill, a restart of a live robot, a dead one stalled)."""
    dead: dict[int, bool] = {}
    for f in faults.timed():
        k = faults.faults.index(f)
        where = schema.join(path, k)
        if f.kind == "kill":
            if dead.get(f.robot):
                raise MissionError(where, f"robot {f.robot} is already killed at {f.at:g} s")
            dead[f.robot] = True
        elif f.kind == "restart":
            if not dead.get(f.robot):
                raise MissionError(where, f"robot {f.robot} is not killed before its restart at {f.at:g} s")
            dead[f.robot] = False
        elif f.kind == "stall" and dead.get(f.robot):
            raise MissionError(where, f"robot {f.robot} is killed at {f.at:g} s: a dead process cannot stall")
    for f in faults.faults:
        if f.kind in WINDOWED and not math.isfinite(f.at + f.duration):
            raise MissionError(path, "stall windows must be finite")
