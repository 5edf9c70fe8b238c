"""Directed communication graphs and their schedule in mission time.

An edge ``(j, i)`` means robot j sends to robot i (the paper's a_ij = 1).
Graph properties needed by the paper's theory (Appendix B, section 6):
strong connectivity and balance, and the Laplacian L of section 2.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from runtime import schema
from runtime.errors import MissionError

MAX_GRAPHS = 10_000
"""Most graphs in a schedule (a cycle counts each repetition)."""
MAX_EDGES = 2_000_000
"""Most edges the schedule's graphs hold (a preset is held once however often it recurs;
the complete graph on 1000 robots has 999000)."""

PRESETS = ("ring", "reverse_ring", "bidirectional_line", "complete")

Edge = tuple[int, int]


def preset_edges(name: str, n: int) -> frozenset[Edge]:
    """Edges of a named graph on robots 0..n-1."""
    if name == "ring":
        return frozenset((k, (k + 1) % n) for k in range(n) if n > 1)
    if name == "reverse_ring":
        return frozenset(((k + 1) % n, k) for k in range(n) if n > 1)
    if name == "bidirectional_line":
        return frozenset([(k, k + 1) for k in range(n - 1)] + [(k + 1, k) for k in range(n - 1)])
    if name == "complete":
        return frozenset((j, i) for j in range(n) for i in range(n) if i != j)
    raise ValueError(f"unknown topology preset {name!r}")


@dataclass(frozen=True)
class Graph:
    """A directed graph on robots 0..n-1."""

    n: int
    edges: frozenset[Edge]
    name: str = ""
    proximity: float | None = None
    """If set, the graph is not fixed: j -> i exists while the robots are closer than this [m]
    (from their true positions); ``edges`` is then empty."""
    in_neighbours: tuple[tuple[int, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        ins: list[list[int]] = [[] for _ in range(self.n)]
        for j, i in sorted(self.edges):
            ins[i].append(j)
        object.__setattr__(self, "in_neighbours", tuple(tuple(v) for v in ins))

    def adjacency(self) -> np.ndarray:
        """(n, n) adjacency with A[i, j] = 1 when j sends to i."""
        a = np.zeros((self.n, self.n))
        for j, i in self.edges:
            a[i, j] = 1.0
        return a

    def laplacian(self) -> np.ndarray:
        """(n, n) Laplacian L = diag(in-degree) - A (section 2)."""
        a = self.adjacency()
        return np.diag(a.sum(axis=1)) - a

    def strongly_connected(self) -> bool:
        if self.n <= 1:
            return True
        out: list[list[int]] = [[] for _ in range(self.n)]
        back: list[list[int]] = [[] for _ in range(self.n)]
        for j, i in self.edges:
            out[j].append(i)
            back[i].append(j)
        return _reaches_all(out, self.n) and _reaches_all(back, self.n)

    def balanced(self) -> bool:
        indeg = [0] * self.n
        outdeg = [0] * self.n
        for j, i in self.edges:
            outdeg[j] += 1
            indeg[i] += 1
        return indeg == outdeg

    def unreached(self) -> list[int]:
        """Robots that robot 0's information never reaches (empty when strongly connected)."""
        out: list[list[int]] = [[] for _ in range(self.n)]
        for j, i in self.edges:
            out[j].append(i)
        seen = _reach(out, 0)
        return [k for k in range(self.n) if k not in seen]


def _reach(adj: Sequence[Sequence[int]], start: int) -> set[int]:
    seen = {start}
    stack = [start]
    while stack:
        for nxt in adj[stack.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                stack.append(nxt)
    return seen


def _reaches_all(adj: Sequence[Sequence[int]], n: int) -> bool:
    return len(_reach(adj, 0)) == n


@dataclass(frozen=True)
class Schedule:
    """Piecewise-constant sequence of graphs: ``graphs[k]`` is in force on [times[k], times[k+1])."""

    times: tuple[float, ...]
    graphs: tuple[Graph, ...]

    def index_at(self, t: float) -> int:
        # A switch at 0.9 s must take effect at the tick 3 * 0.3 = 0.8999999999999999 s.
        return max(0, bisect.bisect_right(self.times, t + 1e-9) - 1)

    def graph_at(self, t: float) -> Graph:
        return self.graphs[self.index_at(t)]

    def in_neighbours(self, t: float, i: int, positions: np.ndarray | None = None) -> tuple[int, ...]:
        """Robot i's in-neighbours at t; a proximity graph needs the true ``positions`` (N, n)."""
        g = self.graph_at(t)
        if g.proximity is None:
            return g.in_neighbours[i]
        if positions is None:
            raise ValueError("a proximity topology needs the robots' true positions")
        return proximity_in_neighbours(positions, i, g.proximity)

    def needs_positions(self) -> bool:
        return any(g.proximity is not None for g in self.graphs)

    def intervals(self, end: float) -> list[tuple[float, float, Graph]]:
        bounds = list(self.times[1:]) + [end]
        return [(t0, t1, g) for t0, t1, g in zip(self.times, bounds, self.graphs, strict=True)]

    @property
    def switching(self) -> bool:
        return len(self.graphs) > 1


def proximity_in_neighbours(positions: np.ndarray, i: int, comm_range: float) -> tuple[int, ...]:
    """Robots closer to robot i than ``comm_range`` (unknown positions: not neighbours)."""
    d = np.sqrt(((positions - positions[i]) ** 2).sum(axis=1))
    return tuple(int(j) for j in np.nonzero(d < comm_range)[0] if j != i)


def proximity_graph(positions: np.ndarray, comm_range: float) -> Graph:
    n = positions.shape[0]
    edges = frozenset((j, i) for i in range(n) for j in proximity_in_neighbours(positions, i, comm_range))
    return Graph(n, edges, f"proximity<{comm_range:g}m")


def parse_edges(raw: object, path: str, n: int) -> frozenset[Edge]:
    edges: dict[Edge, int] = {}
    for k, item in enumerate(schema.sequence(raw, path)):
        p = schema.join(path, k)
        pair = schema.sequence(item, p)
        if len(pair) != 2:
            raise schema.fail(p, "an edge [j, i] (j sends to i)", item)
        j, i = (schema.integer(v, schema.join(p, m)) for m, v in enumerate(pair))
        for v in (j, i):
            if not 0 <= v < n:
                raise MissionError(p, f"robot {v} does not exist (robots.count is {n})")
        if i == j:
            raise MissionError(p, f"self-loop [{j}, {i}] is not an edge")
        if (j, i) in edges:
            raise MissionError(p, f"edge [{j}, {i}] is given twice (first as {schema.join(path, edges[j, i])})")
        edges[j, i] = k
    return frozenset(edges)

