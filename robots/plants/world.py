"""The shared physical truth the simulated sensors see: the arena and every robot's true pose.

Under ``fleet sim`` one :class:`World` is shared in memory by every plant; under
``fleet run`` each agent process keeps its own copy, fed with the other robots'
published true poses through :meth:`World.update_from`. A plant writes its own pose
with :meth:`World.set_pose` and reads the other robots only through the world
(:meth:`World.others`, :meth:`World.circles`), so both arrangements behave alike.
"""

from __future__ import annotations

import numpy as np

from robots.arenas import Arena


class World:
    """True poses (N, 3) [x m, y m, theta rad] of ``n_robots`` round robots of ``radius`` [m]
    in ``arena``. A robot whose pose was never set is unknown (NaN) and invisible."""

    def __init__(self, arena: Arena, n_robots: int, radius: float = 0.065) -> None:
        if n_robots < 1:
            raise ValueError(f"a world needs at least one robot, got {n_robots}")
        if not radius > 0.0:
            raise ValueError(f"robot radius must be > 0 m, got {radius}")
        self.arena = arena
        self.n_robots = int(n_robots)
        self.radius = float(radius)
        self._poses = np.full((self.n_robots, 3), np.nan)

    def segments(self) -> np.ndarray:
        """(S, 4) the arena's true segments [m]."""
        return self.arena.segments()

    def set_pose(self, i: int, pose: np.ndarray) -> None:
        """Set robot i's true pose (3,) [x, y, theta]."""
        p = np.asarray(pose, dtype=float)
        if p.shape != (3,):
            raise ValueError(f"robot {i}: a pose is [x, y, theta], got shape {p.shape}")
        self._poses[i] = p

    def update_from(self, i: int, pose: np.ndarray) -> None:
        """Record robot i's published true pose: (3,) [x, y, theta], or (2,) [x, y] when
        its plant has no heading (the heading is then taken as 0; only positions matter to
        the sensors)."""
        p = np.asarray(pose, dtype=float).ravel()
        if p.shape == (2,):
            p = np.array([p[0], p[1], 0.0])
        self.set_pose(i, p)

    def update_all(self, positions: np.ndarray, headings: np.ndarray, skip: int) -> None:
        """Record every robot's published true pose at once but robot ``skip``'s (the
        caller's own): positions (N, 2 or more; x, y first) [m] and headings (N,) [rad] (NaN: no heading,
        taken as 0); robots whose position is not finite keep what was known of them."""
        known = np.isfinite(positions).all(axis=1)
        known[skip] = False
        self._poses[known, :2] = positions[known, :2]
        h = headings[known]
        self._poses[known, 2] = np.where(np.isfinite(h), h, 0.0)

    def forget(self, i: int) -> None:
        """Make robot i unknown again (e.g. its process stopped publishing)."""
        self._poses[i] = np.nan

    def pose(self, i: int) -> np.ndarray:
        """(3,) robot i's true pose (NaN if unknown)."""
        return self._poses[i].copy()

    def poses(self) -> np.ndarray:
        """(N, 3) every robot's true pose (NaN rows for unknown robots)."""
        return self._poses.copy()

    def others(self, i: int) -> np.ndarray:
        """(N-1, 3) the true poses of every robot but i, in id order (NaN rows if unknown)."""
        keep = np.ones(self._poses.shape[0], dtype=bool)
        keep[i] = False
        return self._poses[keep]

    def circles(self, i: int) -> np.ndarray:
        """(M, 3) [x, y, radius] of the known robots other than i, as the laser sees them."""
        keep = np.isfinite(self._poses[:, 0])
        keep &= np.isfinite(self._poses[:, 1])
        keep[i] = False
        c = self._poses[keep]
        c[:, 2] = self.radius
        return c
