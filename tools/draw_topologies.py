"""Draw the communication graphs of a mission's topology schedule (the paper's Fig. 2 and 7).

    python tools/draw_topologies.py configs/experiment1.yaml docs/img/experiments/e1_topologies.png

One panel per distinct graph of the schedule, robots on a circle, an arrow j -> i when
robot i receives robot j's estimate, titled with the interval(s) in which the graph is
in force and whether it is strongly connected and balanced (the assumptions of the
paper's sections 4 and 6). A proximity topology has no fixed edges and is refused.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robots import analysis  # noqa: E402
from robots.mission import parse  # noqa: E402
from runtime.missionfile import read_yaml  # noqa: E402


def distinct_graphs(mission_file: Path) -> tuple[str, list[tuple[list[tuple[float, float]], object]]]:
    m = parse(read_yaml(mission_file))
    groups: list[tuple[list[tuple[float, float]], object]] = []
    for t0, t1, g in m.topology.intervals(m.duration):
        if t1 <= t0:
            continue  # an empty interval at the mission's end
        if g.proximity is not None:
            raise SystemExit(f"{mission_file}: a proximity topology has no fixed edges to draw")
        for spans, h in groups:
            if h.edges == g.edges:
                spans.append((t0, t1))
                break
        else:
            groups.append(([(t0, t1)], g))
    return m.name, groups


def draw(mission_file: Path, out: Path) -> Path:
    name, groups = distinct_graphs(mission_file)
    fig, axes = plt.subplots(1, len(groups), figsize=(3.4 * len(groups), 3.6), squeeze=False)
    for ax, (spans, g) in zip(axes[0], groups, strict=True):
        n = g.n
        ang = np.pi / 2 - 2 * np.pi * np.arange(n) / n
        xy = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        for j, i in sorted(g.edges):
            a, b = xy[j], xy[i]
            d = b - a
            d = d / np.linalg.norm(d)
            # Two opposite edges are drawn side by side.
            side = np.array([-d[1], d[0]]) * (0.06 if (i, j) in g.edges else 0.0)
            ax.annotate("", xy=b - 0.16 * d + side, xytext=a + 0.16 * d + side,
                        arrowprops={"arrowstyle": "-|>", "lw": 1.3, "color": "tab:blue", "shrinkA": 0, "shrinkB": 0})
        for k in range(n):
            ax.add_patch(plt.Circle(xy[k], 0.14, color="white", ec="black", zorder=3))
            ax.text(*xy[k], str(k), ha="center", va="center", zorder=4, fontsize=11)
        L = g.laplacian()
        connected = analysis._strongly_connected(L)
        balanced = analysis._balanced(L)
        when = ", ".join(f"[{t0:g}, {t1:g}) s" for t0, t1 in spans)
        props = ("strongly connected, " if connected else "not strongly connected, ") + \
            ("balanced" if balanced else "not balanced")
        ax.set_title(f"{g.name or 'graph'}\n{when}\n{props}", fontsize=9)
        ax.set_xlim(-1.35, 1.35)
        ax.set_ylim(-1.35, 1.35)
        ax.set_aspect("equal")
        ax.axis("off")
    fig.suptitle(f"{name}: communication graphs (j -> i: i receives j's estimate)", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission", type=Path)
    ap.add_argument("out", type=Path)
    args = ap.parse_args(argv)
    print(draw(args.mission, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
