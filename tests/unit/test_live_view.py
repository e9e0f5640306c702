"""The live view renders what the fleet reports."""

from __future__ import annotations

import math

from rich.console import Console

from offboard.fleet import FleetSnapshot, VehicleView
from offboard.report.live import render


def test_live_view_shows_mode_armed_position_goal_distance_and_fleet_metrics() -> None:
    snap = FleetSnapshot(
        phase="mission", t_s=12.5,
        vehicles=(VehicleView("uav1", "px4:offboard", True, (10.0, -2.5, -5.0), 31.25, False),
                  VehicleView("uav2", "px4:hold", False, (1.0, 2.0, 0.0), math.nan, True,
                              "on ground", "PreArm: Battery 1 low [voltage]")),
        min_separation_m=2.75, min_obstacle_clearance_m=4.5, formation_error_m=0.33)
    console = Console(record=True, width=160)
    console.print(render(snap, "demo"))
    text = console.export_text()
    assert "demo" in text and "phase mission" in text and "t = 12.5 s" in text
    assert "uav1" in text and "px4:offboard" in text and "31.25" in text and "-2.50" in text
    assert "uav2 (LOST)" in text
    assert "PreArm: Battery 1 low [voltage]" in text  # its last STATUSTEXT, as it said it
    assert "min separation 2.75 m" in text and "formation error 0.33 m" in text


def test_live_view_before_the_frame_is_known_and_with_the_outcome() -> None:
    nan3 = (math.nan, math.nan, math.nan)
    snap = FleetSnapshot(
        phase="takeoff", t_s=-4.0,
        vehicles=(VehicleView("uav1", "px4:takeoff", True, nan3, math.nan, False, "takeoff"),),
        min_separation_m=math.inf, min_obstacle_clearance_m=math.inf, formation_error_m=math.nan,
        outcome="FAILED: uav1: takeoff refused: DENIED", fallbacks=2)
    console = Console(record=True, width=140)
    console.print(render(snap, "demo"))
    text = console.export_text()
    assert "phase takeoff" in text and "t = -4.0 s" in text and "takeoff" in text
    assert "FAILED: uav1: takeoff refused: DENIED" in text and "guard fallbacks 2" in text
