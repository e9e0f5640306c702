"""Write the Foxglove layout for offboard's logs and live views (``tools/foxglove_layout.json``).

Built with the Foxglove SDK's typed layout classes (``foxglove.layouts``): a 3D panel
in the ``world`` frame with the ``/scene`` (vehicles, obstacles, no-fly zones, tracks
with their covariance ellipsoids, planned paths), a map of ``/location/*``, the
setpoints and the planner's tick latency plotted, and the sequence's phases. Import
the JSON in Foxglove (Layouts, Import from file), then open a log (``offboard fly``
writes one) or a connection to ``ws://127.0.0.1:8765`` (``offboard fly --live``,
``offboard replay LOG --live``).

    python tools/foxglove_layout.py [--vehicles N] [-o tools/foxglove_layout.json]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import foxglove.layouts as fl

OUT = Path(__file__).resolve().parent / "foxglove_layout.json"


def layout(vehicles: int) -> fl.Layout:
    three_d = fl.ThreeDeePanel(title="flight (NED, 3D)", config=fl.ThreeDeeConfig(
        follow_tf="world", fixed_frame="world", follow_mode="follow-none"))
    world_map = fl.MapPanel(title="map", config=fl.MapConfig(
        follow_topic="/location/uav1", layer="map", zoom_level=18.0))
    speed = fl.PlotPanel(title="setpoints (m/s)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"/planner/setpoints.vehicles[{i}].vel_ned_m_s[{c}]",
                      label=f"uav{i + 1} v{axis}", enabled=True, timestamp_method="receiveTime")
        for i in range(vehicles) for c, axis in enumerate("NED")], show_legend=True))
    latency = fl.PlotPanel(title="tick latency (s)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value="/planner/tick.compute_s", label="telemetry in to setpoints out",
                      enabled=True, timestamp_method="receiveTime"),
        fl.PlotSeries(value="/planner/tick.plan_s", label="plan()", enabled=True,
                      timestamp_method="receiveTime")], show_legend=True))
    phases = fl.StateTransitionsPanel(title="phases", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value="/planner/phase.phase", label="phase")]))
    raw = fl.RawMessagesPanel(title="tick", config=fl.RawMessagesConfig(
        topic_path="/planner/tick"))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=1.2, content=world_map),
        fl.SplitItem(content=speed), fl.SplitItem(content=latency),
        fl.SplitItem(proportion=0.5, content=phases), fl.SplitItem(content=raw)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1.6, content=three_d), fl.SplitItem(content=right)]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=3, help="vehicles whose setpoints to plot")
    ap.add_argument("-o", "--out", type=Path, default=OUT)
    a = ap.parse_args()
    a.out.write_text(layout(a.vehicles).to_json() + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
