"""The Foxglove layout of a run (``docs/foxglove-layout.json``), built with the SDK's
``foxglove.layouts``: a 3-D panel of ``/scene`` in the ``world`` frame, and plots of the
recording's plot channels: formation error, NMPC solve time, link delay, and the
leader–follower distances against d_c.

The plots name each vehicle's field (``/plot.formation_error.auv2``), so the layout is made for a
team (the paper's by default); ``python -m swarm.results.layout [MISSION] > FILE`` writes one
for another mission. The file is in the SDK's layout format (``"version": 1``), which the
Foxglove app imports (Layouts → Import from file).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import foxglove.layouts as fl

from swarm.mission import Mission, load_mission
from swarm.results.scene import (
    FORMATION_ERROR,
    LEADER_DISTANCE,
    LINK_DELAY,
    SCENE_TOPIC,
    SOLVE_TIME,
    WORLD_FRAME,
    link_field,
    plot_path,
)


def _plot(
    title: str, group: str, fields: list[str], y_label: str, dashed: set[str] = frozenset()
) -> fl.PlotPanel:
    series = [
        fl.PlotSeries(
            value=plot_path(group, name),
            label=name,
            enabled=True,
            timestamp_method="receiveTime",
            line_style="dashed" if name in dashed else "solid",
        )
        for name in fields
    ]
    config = fl.PlotConfig(paths=series, show_legend=True, y_axis_label=y_label, x_axis_val="timestamp")
    return fl.PlotPanel(title=title, config=config)


def layout(mission: Mission) -> fl.Layout:
    order = mission.chain_order()
    followers = [v.id for v in mission.team if v.leader is not None]
    links = [link_field(a, b) for a in order for b in order if a != b]
    scene = fl.ThreeDeePanel(
        title="scene (NED shown z-up)",
        config=fl.ThreeDeeConfig(
            follow_tf=WORLD_FRAME,
            topics={SCENE_TOPIC: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        ),
    )
    plots = [
        _plot("formation error [m]", FORMATION_ERROR, order, "m"),
        _plot("NMPC solve time [ms]", SOLVE_TIME, order, "ms"),
        _plot("link delay [s]", LINK_DELAY, links, "s"),
        _plot("leader–follower distance vs d_c [m]", LEADER_DISTANCE, [*followers, "d_c"], "m", {"d_c"}),
    ]
    column = fl.SplitContainer(direction="column", items=[fl.SplitItem(content=p) for p in plots])
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[fl.SplitItem(proportion=3, content=scene), fl.SplitItem(proportion=2, content=column)],
        )
    )


def layout_json(mission: Mission) -> str:
    """The layout as the repository keeps it: indented JSON, one trailing newline."""
    return json.dumps(json.loads(layout(mission).to_json()), indent=2, ensure_ascii=False) + "\n"


if __name__ == "__main__":  # pragma: no cover - regenerates docs/foxglove-layout.json
    path = (
        Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parents[2] / "mission_files" / "paper.yaml"
    )
    sys.stdout.write(layout_json(load_mission(path)))
