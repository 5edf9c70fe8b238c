"""What a robot fault costs with and without communication, from a campaign's results.csv.

    python tools/deviation_costs.py runs/campaigns/deviations/results.csv --by case,gains.observer
    python tools/deviation_costs.py runs/campaigns/deviations_network/results.csv --by case \
        --plot docs/img/faults/deviations_network_costs.png

The campaign must carry the references ``twin`` (no fault), ``no-comm`` (every message
lost) and ``no-comm-twin`` (no fault, no communication), as configs/campaigns/deviations*.yaml
do. Per run, for the formation error (and the centroid error for the benefit):

- cost with links    = ISE(case) - ISE(twin)             (the ``twin.*.excess_ise`` column)
- cost without links = ISE(no-comm) - ISE(no-comm-twin)  (no-comm-twin's minus no-comm's column)
- benefit of links   = cost without - cost with          (positive: communication makes it cheaper)

and the peak excess of the formation error over the twin's, with links and (no-comm
against no-comm-twin, read from the runs) without. Prints a markdown table, each cell the
mean [min, max] over the rows grouped by ``--by`` (the value when they agree); ``--plot``
draws both costs per group with their min-max.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import OrderedDict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from robots.paired import compare_runs  # noqa: E402

HEADERS = ("cost with links, formation [m² s]", "cost without links", "benefit of links, formation [m² s]",
           "benefit of links, centroid [m² s]", "peak excess over the twin, formation, with links [m]",
           "without links [m]")


def _g(x: float) -> str:
    s = f"{x:.3g}"
    return "0" if s in ("0", "-0") else s


def cell(values: list[float]) -> str:
    if not values:
        return "-"
    lo, hi = min(values), max(values)
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        return _g(values[0])
    return f"{_g(sum(values) / len(values))} [{_g(lo)}, {_g(hi)}]"


def costs(results: Path, by: list[str]) -> OrderedDict[tuple[str, ...], dict[str, list[float]]]:
    root = results.parent
    with results.open(newline="") as f:
        rows = list(csv.DictReader(f))
    for col in ("twin.formation_error.excess_ise", "no-comm.formation_error.excess_ise",
                "no-comm-twin.formation_error.excess_ise"):
        if rows and col not in rows[0]:
            raise SystemExit(f"{results}: no column {col} (the campaign needs twin, no-comm and no-comm-twin)")
    groups: OrderedDict[tuple[str, ...], dict[str, list[float]]] = OrderedDict()
    for r in rows:
        if r.get("status") != "ok":
            continue
        g = groups.setdefault(tuple(r[k] for k in by), {h: [] for h in HEADERS})
        for err in ("formation_error", "centroid_error"):
            w = float(r[f"twin.{err}.excess_ise"])
            without = float(r[f"no-comm-twin.{err}.excess_ise"]) - float(r[f"no-comm.{err}.excess_ise"])
            if err == "formation_error":
                g[HEADERS[0]].append(w)
                g[HEADERS[1]].append(without)
                g[HEADERS[2]].append(without - w)
            else:
                g[HEADERS[3]].append(without - w)
        g[HEADERS[4]].append(float(r["twin.formation_error.peak_excess"]))
        alone = compare_runs(root / r["no-comm.run"], root / r["no-comm-twin.run"])
        g[HEADERS[5]].append(float(alone["formation_error.peak_excess"]))
    return groups


def table(groups: OrderedDict[tuple[str, ...], dict[str, list[float]]], by: list[str]) -> str:
    lines = ["| " + " / ".join(by) + " | " + " | ".join(HEADERS) + " |", "|" + "---|" * (len(HEADERS) + 1)]
    for key, vals in groups.items():
        lines.append("| " + " / ".join(key) + " | " + " | ".join(cell(vals[h]) for h in HEADERS) + " |")
    return "\n".join(lines) + "\n"


def plot(groups: OrderedDict[tuple[str, ...], dict[str, list[float]]], out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    labels = [" / ".join(k) for k in groups]
    x = np.arange(len(labels))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.4 * len(labels) + 2), 4.8))
    for off, h, name, color in ((-0.15, HEADERS[0], "with links", "tab:blue"),
                                (0.15, HEADERS[1], "without links (no-comm against no-comm-twin)", "tab:orange")):
        v = [groups[k][h] for k in groups]
        mean = np.array([np.mean(a) for a in v])
        lo = mean - np.array([np.min(a) for a in v])
        hi = np.array([np.max(a) for a in v]) - mean
        ax.errorbar(x + off, mean, yerr=[lo, hi], fmt="o", color=color, capsize=3, label=name)
    ax.set_xticks(x, labels, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("cost of the fault, formation error\nISE over its twin [m² s]")
    every = [v for k in groups for h in HEADERS[:2] for v in groups[k][h]]
    if min(every) > 0.0:
        ax.set_yscale("log")
    else:
        ax.set_yscale("symlog", linthresh=0.1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path)
    ap.add_argument("--by", default="case", help="comma-separated columns to group by (default: case)")
    ap.add_argument("--plot", type=Path, help="also draw the two costs per group into this PNG")
    args = ap.parse_args(argv)
    by = args.by.split(",")
    groups = costs(args.results, by)
    print(table(groups, by), end="")
    if args.plot is not None:
        plot(groups, args.plot, f"{args.results.parent.name}: what the fault costs, mean and min-max over seeds")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
