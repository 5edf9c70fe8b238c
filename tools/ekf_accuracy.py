"""Measure the localization's accuracy and consistency on long runs (docs/plants.md).

One robot drives laps of room1's U-path corridor at 0.1 m/s on its own estimate,
with the default plant (every 100 ms scan processed), and the table gives the
position and heading errors against the truth and the filter's consistency (the
position NEES, 2 for an ideal 2-D estimate, and the share of ticks outside its
3-sigma region), with the exact map and with a shifted and a rotated map.

    python tools/ekf_accuracy.py [--minutes 10] [--seed 1]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from robots.arenas import ARENAS, Arena, map_with_error
from robots.plants import localization as loc
from robots.plants.unicycle import Unicycle
from robots.plants.world import World

CHI2_2DOF_3SIGMA = 11.83   # P(chi2_2 <= 11.83) = 0.9973, the 2-D "3 sigma" region


def loop_drive(minutes: float, seed: int, believed: Arena | None = None, speed: float = 0.1
               ) -> tuple[np.ndarray, np.ndarray]:
    """One robot driving laps of room1's U-path corridor on its own estimate.

    returns (errors (K, 3) estimate - truth, NEES of the position (K,)) per 0.3 s tick.
    """
    world = World(ARENAS["room1"], 1)
    u = Unicycle(np.array([1.2, 1.2, math.pi / 2]), world=world, believed_map=believed,
                 rng=np.random.default_rng(seed))
    corners = np.array([[1.2, 1.2], [1.2, 3.4], [3.0, 3.4], [3.0, 1.2]])
    k = 1
    errors, nees = [], []
    for _ in range(int(minutes * 60 / 0.3)):
        x = u.measure()
        d = corners[k] - x
        if np.linalg.norm(d) < 0.1:
            k = (k + 1) % 4
            d = corners[k] - x
        u.apply(speed * d / np.linalg.norm(d), 0.3)
        e = u.est_pose - u.true_pose
        e[2] = loc.wrap(e[2])
        P = u.est_cov[:2, :2]
        errors.append(e)
        nees.append(e[:2] @ np.linalg.solve(P, e[:2]))
    return np.array(errors), np.array(nees)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="exact-map run [min] (default 10)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    shift = (0.08, -0.04)
    runs = [(f"{args.minutes:g} min, exact map", args.minutes, None),
            (f"3 min, map shifted by {shift} m", 3.0, map_with_error(ARENAS["room1"], shift=shift)),
            ("3 min, map rotated by 2 deg about its centre", 3.0,
             map_with_error(ARENAS["room1"], rotate_deg=2.0))]
    print("| run | position error [mm]: mean / 95 % / max | heading error max [deg] "
          "| position NEES mean | ticks outside 3 sigma |")
    print("|---|---|---|---|---|")
    for name, minutes, believed in runs:
        errors, nees = loop_drive(minutes, seed=args.seed, believed=believed)
        pos = 1e3 * np.linalg.norm(errors[:, :2], axis=1)
        print(f"| {name} | {pos.mean():.1f} / {np.percentile(pos, 95):.1f} / {pos.max():.1f} "
              f"| {math.degrees(np.abs(errors[:, 2]).max()):.1f} | {nees.mean():.2f} "
              f"| {100 * np.mean(nees > CHI2_2DOF_3SIGMA):.1f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
