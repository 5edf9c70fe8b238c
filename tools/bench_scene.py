"""What the scene in run.mcap costs fleet sim: wall time and file size with and without it.

    python tools/bench_scene.py configs/experiment1.yaml [--reps 3] [--out /tmp/bench_scene]

Runs ``runtime.sim.simulate`` (no summary) alternately with the scene (as fleet sim does) and
with ``attach_scene`` replaced by a no-op, and prints the wall time of each run and the size of
its run.mcap.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import runtime.sim as sim  # noqa: E402
import runtime.view as view  # noqa: E402
from runtime import missionfile  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mission", type=Path)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--out", type=Path, default=Path("/tmp/bench_scene"))
    args = p.parse_args()
    app, mission = missionfile.load(args.mission)
    walls: dict[str, list[float]] = {"without": [], "with": []}
    sizes: dict[str, int] = {}
    for _rep in range(args.reps):
        for mode in ("without", "with"):
            sim.attach_scene = view.attach_scene if mode == "with" else (lambda *a, **k: None)
            out = args.out / f"{mission.name}-{mode}"
            t = time.perf_counter()
            sim.simulate(app, mission, out, progress=False, summarize=False)
            walls[mode].append(time.perf_counter() - t)
            sizes[mode] = (out / "run.mcap").stat().st_size
            print(f"{mission.name} {mode} scene: {walls[mode][-1]:.2f} s, {sizes[mode] / 1e6:.1f} MB",
                  file=sys.stderr, flush=True)
    print(f"| {mission.name} ({mission.n_robots} robots) | "
          f"{statistics.median(walls['without']):.2f} s | {statistics.median(walls['with']):.2f} s | "
          f"{sizes['without'] / 1e6:.1f} MB | {sizes['with'] / 1e6:.1f} MB |")


if __name__ == "__main__":
    main()
