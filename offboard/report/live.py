"""The live terminal view of a flight (rich): one row per vehicle, refreshed 4 times a second.

It is fed a :class:`~offboard.fleet.FleetSnapshot` in every phase, from connect to the
end: before the common frame is known positions show as "-", times count from mission
start (negative before it), and the last snapshot carries the outcome.
"""

from __future__ import annotations

import math

from rich.console import Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from offboard.fleet import FleetSnapshot
from offboard.mission import Mission

__all__ = ["LiveView", "render"]


def _f(x: float, fmt: str = "{:.2f}") -> str:
    return fmt.format(x) if math.isfinite(x) else "-"


def render(snap: FleetSnapshot, mission_name: str) -> Group:
    when = "waiting for telemetry" if not snap.t_known else f"t = {snap.t_s:.1f} s"
    table = Table(title=f"{mission_name}  phase {snap.phase}  {when}")
    cols = ("vehicle", "mode", "armed", "state", "north", "east", "down", "to goal", "says")
    for col in cols:
        table.add_column(col, justify="left" if col in ("vehicle", "mode", "state", "says")
                         else "right")
    for v in snap.vehicles:
        table.add_row(v.name + (" (LOST)" if v.lost else ""), v.mode, "yes" if v.armed else "no",
                      v.landed_state, _f(v.pos_ned_m[0]), _f(v.pos_ned_m[1]),
                      _f(v.pos_ned_m[2]), _f(v.dist_to_goal_m), Text(v.status_text))
    foot = Text(f"min separation {_f(snap.min_separation_m)} m   "
                f"min obstacle clearance {_f(snap.min_obstacle_clearance_m)} m   "
                f"formation error {_f(snap.formation_error_m)} m   "
                f"guard fallbacks {snap.fallbacks}")
    parts: list[Table | Text] = [table, foot]
    if snap.outcome:
        parts.append(Text(snap.outcome, style="bold green" if snap.outcome.startswith("SUCCESS")
                          else "bold red"))
    return Group(*parts)


class LiveView:
    def __init__(self, mission: Mission) -> None:
        self.mission = mission
        self._live: Live | None = None

    def start(self) -> None:
        self._live = Live(Text(f"{self.mission.name}: connecting..."), refresh_per_second=4,
                          transient=False)
        self._live.start()

    def update(self, snap: FleetSnapshot) -> None:
        if self._live is not None:
            self._live.update(render(snap, self.mission.name))

    def stop(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None
