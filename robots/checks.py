"""``fleet check`` for formation missions: graphs, discrete-time stability, gain conditions, bounds.

Reports, per topology of the schedule, strong connectivity and balance
(Appendix B; switching needs both, section 6), the spectral radius of the
forward-Euler observer at the mission's sample time, the closed-loop radius of
the whole unsaturated scheme when N is small enough to build it, and the
paper's sufficient observer-gain conditions (eq. 32, eq. 44), which are
conservative: not meeting them is a warning, not an error.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from robots import analysis, formation
from robots.mission import MAX_RECORD_BYTES, MAX_TICKS, Mission, _bytes, _grid
from runtime.app import CheckReport
from runtime.topology import Graph


def check(mission: Mission) -> CheckReport:
    rep = CheckReport()
    m = mission
    rep.lines.append(
        f"mission {m.name}: {m.n_robots} robots in {m.dims}D, T = {m.sample_time:g} s, "
        f"duration {m.duration:g} s ({m.n_ticks} ticks), law {m.law.kind}, "
        f"gains k_o={m.gains.observer:g} k_1c={m.gains.centroid:g} k_2c={m.gains.formation:g}")
    intervals = m.topology.intervals(m.duration)
    reports = _analyse_distinct(intervals, m)
    rep.lines.extend(analysis.format_report(reports))
    for k, ((t0, t1, g), r) in enumerate(zip(intervals, reports, strict=True)):
        named = "" if g.name.startswith("topology[") else f" ({g.name})"
        label = f"topology[{k}]{named} [{t0:g}, {t1:g}) s"
        if not r.strongly_connected:
            rep.warnings.append(f"{label} is not strongly connected: the observer cannot converge "
                                "(Theorem 1 needs a strongly connected graph)")
        if m.topology.switching and not r.balanced:
            rep.warnings.append(f"{label} is not balanced: the switching result of section 6 does not apply")
        if r.observer_radius >= 1.0:
            rep.warnings.append(f"{label}: the discretised observer is unstable at T = {m.sample_time:g} s "
                                f"(spectral radius {r.observer_radius:.3f} >= 1); lower k_o or T")
        if r.closed_loop_radius is not None and r.closed_loop_radius >= 1.0:
            rep.warnings.append(f"{label}: the discrete closed loop is unstable "
                                f"(spectral radius {r.closed_loop_radius:.3f} >= 1)")
        cond = r.condition
        if cond is not None and not cond.satisfied:
            rep.warnings.append(f"{label}: eq. {cond.equation} asks k_o > {cond.required_ko:.4g} "
                                f"(given {cond.given_ko:g}); a conservative sufficient condition"
                                + analysis._symmetric_note(cond))
    violations = assumption_violations(m)
    if violations:
        rep.lines.append("intervals where the paper's assumptions do not hold:")
        for t0, t1, why in violations:
            rep.lines.append(f"  [{t0:g}, {t1:g}) s: {why}")
            rep.warnings.append(f"[{t0:g}, {t1:g}) s: {why}")
    else:
        rep.lines.append("every interval of the mission meets the paper's assumptions "
                         "(strongly connected; balanced where the graph switches)")
    if m.network_faults.enabled:
        rep.lines.append("network faults are injected (loss, delay, partitions): see summary.json 'network' "
                         "for what was measured")
    rep.lines.extend(_input_lines(m))
    rep.lines.append(f"run size: {m.n_ticks} ticks x {m.n_robots} robots, recording about "
                     f"{_bytes(m.record_bytes)} (record.estimates: {m.record.estimates})")
    if m.n_ticks > MAX_TICKS or m.record_bytes > MAX_RECORD_BYTES:
        rep.warnings.append(f"allow_large: the run is beyond the bounds of a mission ({MAX_TICKS} ticks, "
                            f"a recording of {_bytes(MAX_RECORD_BYTES)}); the summary at the end of a run reads "
                            "the whole recording into memory")
    return rep


def _analyse_distinct(intervals: list[tuple[float, float, Graph]], m: Mission) -> list[analysis.GraphReport]:
    """``analysis.analyse_schedule`` once per distinct graph (a cycle repeats a few graphs many
    times; at N = 1000 one analysis takes seconds), then one report per interval."""
    first: dict[tuple[frozenset[tuple[int, int]], float | None], int] = {}
    distinct: list[tuple[float, float, Graph]] = []
    for t0, t1, g in intervals:
        if first.setdefault((g.edges, g.proximity), len(distinct)) == len(distinct):
            distinct.append((t0, t1, g))
    base = analysis.analyse_schedule(distinct, m.gains, m.sample_time, m.dims, m.law.kind)
    return [dataclasses.replace(base[first[g.edges, g.proximity]], index=k, name=g.name, start=float(t0),
                                end=float(t1)) for k, (t0, t1, g) in enumerate(intervals)]


def assumption_violations(m: Mission) -> list[tuple[float, float, str]]:
    """Intervals in which the graph actually available is not strongly connected, or not
    balanced while the topology switches (section 6), counting partitions and robots whose
    process is down. Proximity graphs depend on the motion: only their initial graph is checked."""
    cuts: set[float] = {0.0, m.duration}
    for t0, _t1, _g in m.topology.intervals(m.duration):
        cuts.add(t0)
    for p in m.network_faults.partitions:
        cuts.update(v for v in p.window if 0 <= v <= m.duration)
    for f in m.robot_faults.timed():
        cuts.add(f.at)
        if f.kind == "stall":
            cuts.add(min(m.duration, f.at + f.duration))
    bounds = sorted(cuts)
    out: list[tuple[float, float, str]] = []
    for a, b in zip(bounds, bounds[1:], strict=False):
        if b <= a:
            continue
        mid = 0.5 * (a + b)
        g = m.topology.graph_at(mid)
        if g.proximity is not None:
            if a == 0.0:
                from runtime.topology import proximity_graph

                g0 = proximity_graph(m.initial, g.proximity)
                if not g0.strongly_connected():
                    out.append((a, b, f"proximity graph (range {g.proximity:g} m) is not strongly connected "
                                      "at the initial positions; it changes with the motion"))
            continue
        down = {i for i in range(m.n_robots) if m.robot_faults.down(i, mid) or m.robot_faults.stalled(i, mid)}
        edges = {(j, i) for j, i in g.edges if not m.network_faults.cut(j, i, mid) and j not in down and i not in down}
        reasons = []
        if down:
            reasons.append(f"robot{'s' if len(down) > 1 else ''} {sorted(down)} not running")
        if len(edges) < len(g.edges) - sum(1 for j, i in g.edges if j in down or i in down):
            reasons.append("a partition cuts links")

        eff = Graph(m.n_robots, frozenset(edges))
        if not eff.strongly_connected():
            out.append((a, b, "the graph available is not strongly connected"
                        + (f" ({'; '.join(reasons)})" if reasons else "")))
        elif m.topology.switching and not eff.balanced():
            out.append((a, b, "the graph available is not balanced while the topology switches"
                        + (f" ({'; '.join(reasons)})" if reasons else "")))
    return _merge_intervals(out)


def _merge_intervals(items: list[tuple[float, float, str]]) -> list[tuple[float, float, str]]:
    merged: list[tuple[float, float, str]] = []
    for a, b, why in items:
        if merged and merged[-1][1] == a and merged[-1][2] == why:
            merged[-1] = (merged[-1][0], b, why)
        else:
            merged.append((a, b, why))
    return merged


def _input_lines(m: Mission) -> list[str]:
    if m.law.kind == "unsaturated":
        return ["inputs: unsaturated law (eq. 18-20), no bound"]
    peak = 0.0
    grid = _grid(m.duration, m.sample_time)
    for t in grid:
        ref = m.reference.sample(float(t))
        peak = max(peak, float(np.max(formation.saturated_bound(m.law, ref, m.n_robots, m.dims))))
    step = float(grid[1] - grid[0]) if len(grid) > 1 else 0.0
    sampled = f" (sampled every {step:.3g} s)" if step > min(m.sample_time, 0.1) * (1 + 1e-9) else ""
    if m.law.kind == "saturated":
        return [f"inputs: saturated law (eq. 33-35), ||u_i|| <= {peak:.4g} m/s over the mission{sampled} "
                "(honest bound: sqrt(dim) per component-wise tanh)"]
    above = ("" if m.max_speed is None or peak <= m.max_speed * (1 + 1e-9) else
             "; control.scale does not guarantee max_speed where the feedforward adds to the saturated "
             "terms (summary.json inputs.bound_exceeded_ticks counts the ticks above it)")
    return [f"inputs: scaled law (eq. 46) with sf1 = {m.law.sf1:.4g}, sf2 = {m.law.sf2:.4g} m/s: "
            f"||u_i|| <= {peak:.4g} m/s (max_speed {m.max_speed:g} m/s){sampled}{above}"]
