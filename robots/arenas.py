"""Arenas: the rooms of the paper's experiments (section 7) as line segments.

An arena is walls and obstacles, all stored as 2-D line segments ``[x0, y0, x1, y1]``
[m]: the laser ray-casts against them and the localization matches the straight
lines it extracts from a scan against them (the paper's robots localize with an
EKF on Hough-transform line features against a map). Obstacles are closed
polygons, kept so they can be drawn.

``room1`` is the room of experiment 1 (section 7.1: the U path from [1.4, 1.4] up to
y = 2.8, a semicircle of radius 0.7 m over to x = 2.8 and back down), ``corridor20`` the 20 m indoor corridor of
experiment 2 (section 7.2: a straight path along y = 1.7 from x = 1 to 21). The
paper does not give the rooms' geometry; these are plausible rooms with the stated
paths and start areas inside, obstacles kept out of the formation's corridor, and
enough walls and wall features (pillars, door jambs) within the laser's 5.6 m
range for line-based localization to see both coordinates.

:func:`map_with_error` builds the map a robot *believes*: the same segments rigidly
shifted and rotated about the arena centre, to reproduce the paper's remark on
"scarce localization accuracy (due to the use of an inaccurate map)".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    """(4, 2) corners [m] of the axis-aligned rectangle [x0, x1] x [y0, y1], counter-clockwise."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def polygon_segments(vertices: np.ndarray) -> np.ndarray:
    """(P, 4) edges of a closed polygon given by (P, 2) vertices [m]."""
    v = np.asarray(vertices, dtype=float)
    return np.hstack([v, np.roll(v, -1, axis=0)])


@dataclass(frozen=True, eq=False)
class Arena:
    """A named arena.

    walls:     (W, 4) wall segments [x0, y0, x1, y1] [m]
    obstacles: polygons, each (P_k, 2) vertices [m] (closed implicitly)
    path:      (K, 2) waypoints [m] of the experiment's centroid path, for drawing (may be empty)
    """

    name: str
    walls: np.ndarray
    obstacles: tuple[np.ndarray, ...] = ()
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    description: str = ""

    def __post_init__(self) -> None:
        walls = np.asarray(self.walls, dtype=float).reshape(-1, 4)
        object.__setattr__(self, "walls", _readonly(walls))
        object.__setattr__(self, "obstacles", tuple(_readonly(np.asarray(p).reshape(-1, 2))
                                                    for p in self.obstacles))
        object.__setattr__(self, "path", _readonly(np.asarray(self.path).reshape(-1, 2)))
        segs = np.vstack([walls] + [polygon_segments(p) for p in self.obstacles])
        object.__setattr__(self, "_segments", _readonly(segs))

    def segments(self) -> np.ndarray:
        """(S, 4) every wall and obstacle edge [x0, y0, x1, y1] [m] (read-only)."""
        return self._segments  # type: ignore[attr-defined]

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) [m] of all segments."""
        s = self.segments()
        xs = np.concatenate([s[:, 0], s[:, 2]])
        ys = np.concatenate([s[:, 1], s[:, 3]])
        return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())

    def centre(self) -> np.ndarray:
        """(2,) centre of the bounding box [m]; the pivot of :func:`map_with_error`."""
        x0, y0, x1, y1 = self.bounds()
        return np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1)])

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """(K,) distance [m] from each of (K, 2) points to the nearest segment,
        negative for points inside an obstacle or outside the walls' bounding box."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        d = segment_distance(p, self.segments()).min(axis=1)
        x0, y0, x1, y1 = self.bounds()
        outside = (p[:, 0] < x0) | (p[:, 0] > x1) | (p[:, 1] < y0) | (p[:, 1] > y1)
        inside = np.zeros(len(p), dtype=bool)
        for poly in self.obstacles:
            inside |= point_in_polygon(p, poly)
        return np.where(outside | inside, -d, d)


def segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(K, S) distance [m] from (K, 2) points to (S, 4) segments."""
    p = np.asarray(points, dtype=float)[:, None, :]
    a = segments[None, :, 0:2]
    e = segments[None, :, 2:4] - a
    ee = np.maximum((e * e).sum(axis=2), 1e-300)
    s = np.clip(((p - a) * e).sum(axis=2) / ee, 0.0, 1.0)
    q = a + s[..., None] * e
    return np.sqrt(((p - q) ** 2).sum(axis=2))


def point_in_polygon(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """(K,) bool: which of (K, 2) points lie inside the polygon (P, 2) (even-odd rule)."""
    p = np.asarray(points, dtype=float)
    v = np.asarray(vertices, dtype=float)
    a, b = v, np.roll(v, -1, axis=0)
    px, py = p[:, 0:1], p[:, 1:2]
    crosses = (a[None, :, 1] > py) != (b[None, :, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = a[None, :, 0] + (py - a[None, :, 1]) * (b[None, :, 0] - a[None, :, 0]) / (
            b[None, :, 1] - a[None, :, 1])
    return (crosses & (px < xi)).sum(axis=1) % 2 == 1


def rect_walls(width: float, height: float) -> np.ndarray:
    """(4, 4) walls of the rectangle [0, width] x [0, height] [m]."""
    return polygon_segments(box(0.0, 0.0, width, height))


def transformed(arena: Arena, shift: tuple[float, float] = (0.0, 0.0), rotate_deg: float = 0.0,
                name: str | None = None) -> Arena:
    """The arena rigidly rotated by ``rotate_deg`` [deg] about its centre, then shifted [m]."""
    c = arena.centre()
    a = math.radians(rotate_deg)
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    t = np.asarray(shift, dtype=float)

    def move(p: np.ndarray) -> np.ndarray:
        return (np.asarray(p).reshape(-1, 2) - c) @ R.T + c + t

    walls = move(arena.walls.reshape(-1, 2)).reshape(-1, 4)
    return Arena(name=name or arena.name, walls=walls,
                 obstacles=tuple(move(p) for p in arena.obstacles),
                 path=arena.path, description=arena.description)


def map_with_error(arena: Arena, shift: tuple[float, float] = (0.0, 0.0),
                   rotate_deg: float = 0.0) -> Arena:
    """The map a robot believes: ``arena`` rotated by ``rotate_deg`` about its centre and
    shifted by ``shift`` = (dx, dy) [m]. A robot localizing against it estimates its pose
    in the erroneous map's frame, so its position error is of the order of the map error
    (shift plus rotation times the distance from the centre)."""
    return transformed(arena, shift, rotate_deg,
                       name=f"{arena.name}+error(shift={tuple(shift)}, rotate_deg={rotate_deg:g})")


def _u_path() -> np.ndarray:
    """Experiment 1's U (configs/experiment1.yaml) as points for drawing."""
    a = np.linspace(math.pi, 0.0, 37)
    arc = np.stack([2.1 + 0.7 * np.cos(a), 2.8 + 0.7 * np.sin(a)], axis=1)
    return np.vstack([[[1.4, 1.4]], arc, [[2.8, 1.4]]])


def _room1() -> Arena:
    # 4.2 m x 4.6 m; the formation (V, 0.3 m spacing) spans about +-0.45 m around the
    # U path, i.e. x in [0.95, 3.25], y in [0.8, 3.95]: every obstacle stays >= 0.45 m
    # outside that corridor.
    return Arena(
        name="room1",
        walls=rect_walls(4.2, 4.6),
        obstacles=(
            box(0.0, 2.0, 0.4, 2.6),     # a box against the west wall
            box(3.7, 0.0, 4.2, 0.6),     # a cabinet in the south-east corner
            box(3.65, 4.05, 3.9, 4.3),   # a pillar near the north-east corner
        ),
        path=_u_path(),
        description="experiment 1 (section 7.1): a 4.2 m x 4.6 m room, U path "
                    "[1.4, 1.4] -> [1.4, 2.8], a semicircle of radius 0.7 m, [2.8, 2.8] -> [2.8, 1.4]",
    )


def _corridor20() -> Arena:
    # 22 m x 3.4 m. A long corridor only shows two parallel walls to a laser, which fix y
    # and heading but not x; the pillars on the south wall and the door jambs on the
    # north wall give faces across the corridor every 2 to 3 m. They must be deep: with
    # the range noise at 2 m (60 mm) a face shorter than about 0.3 m fits too poorly to
    # be used. They protrude 0.4 m (pillars) and 0.3 m (jambs), leaving more than 0.4 m
    # to the formation (|y - 1.7| <= 0.85).
    pillars = tuple(box(x - 0.2, 0.0, x + 0.2, 0.4) for x in (3.0, 7.0, 11.0, 15.0, 19.0))
    jambs = tuple(box(x + dx - 0.05, 3.4 - 0.3, x + dx + 0.05, 3.4)
                  for x in (5.0, 10.0, 17.0) for dx in (-0.5, 0.5))
    return Arena(
        name="corridor20",
        walls=rect_walls(22.0, 3.4),
        obstacles=pillars + jambs,
        path=np.array([[1.0, 1.7], [21.0, 1.7]]),
        description="experiment 2 (section 7.2): a 22 m x 3.4 m corridor with pillars "
                    "(south) and door jambs (north), straight path y = 1.7 from x = 1 to 21",
    )


ARENAS: dict[str, Arena] = {a.name: a for a in (_room1(), _corridor20())}
"""The registry of named arenas (missions name one in ``plant.arena``)."""
