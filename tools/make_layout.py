"""Write configs/foxglove-layout.json: the Foxglove layout of the fleet's view (docs/view.md).

    python tools/make_layout.py [--robots N] [--out configs/foxglove-layout.json]

Built with foxglove-sdk's ``foxglove.layouts`` (the layout format the Foxglove app imports):
a 3D panel on the scene topics in the frame ``world``, seen from above; plots of the centroid,
formation and estimation errors and of every robot's tick lateness; the fault events' log.
Lateness is plotted for robots 0..N-1 (default 5); add more series in the app for larger fleets.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import foxglove.layouts as fl

SCENE = ["/scene/arena", "/scene/reference", "/scene/trails", "/scene/robots", "/scene/graph",
         "/scene/estimates", "/scene/covariance"]


def layout(robots: int) -> fl.Layout:
    topics: dict[str, fl.BaseRendererTopicSettings] = {
        t: fl.BaseRendererSceneUpdateTopicSettings(visible=True) for t in SCENE}
    for i in range(robots):
        topics[f"/robot/{i}/scan"] = fl.BaseRendererLaserScanTopicSettings(visible=True, point_size=3,
                                                                           decay_time=0.0)
    three = fl.ThreeDeePanel(title="fleet", config=fl.ThreeDeeConfig(
        follow_tf="world", topics=topics,
        camera_state=fl.ThreeDeeCameraState(perspective=False, distance=8.0, phi=0.0, theta_offset=90.0,
                                            target_offset=(1.5, 1.5, 0.0))))
    errors = fl.PlotPanel(title="errors [m]", config=fl.PlotConfig(show_legend=True, paths=[
        fl.PlotSeries(value="/fleet/metrics.centroid_error", label="centroid", enabled=True),
        fl.PlotSeries(value="/fleet/metrics.formation_error", label="formation", enabled=True),
        fl.PlotSeries(value="/fleet/metrics.estimation_error", label="estimation", enabled=True),
    ]))
    late = fl.PlotPanel(title="tick lateness [s]", config=fl.PlotConfig(show_legend=True, paths=[
        fl.PlotSeries(value=f"/robot/{i}/link.lateness", label=f"robot {i}", enabled=True) for i in range(robots)]))
    log = fl.LogPanel(title="fault events", config=fl.LogConfig(topic_to_render="/scene/events"))
    side = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=1, content=errors), fl.SplitItem(proportion=1, content=late),
        fl.SplitItem(proportion=1, content=log)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=three), fl.SplitItem(proportion=1, content=side)]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=5)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "configs" / "foxglove-layout.json")
    args = p.parse_args()
    text = json.dumps(json.loads(layout(args.robots).to_json()), indent=1) + "\n"
    args.out.write_text(text)
    print(args.out)


if __name__ == "__main__":
    main()
