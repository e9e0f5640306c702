"""The simulator's ground truth as the judge of a flight: any contact in truth fails it.

With the bundled simulator (``--sitl`` over UDP, or ``--lockstep`` in-process) the
service does not take its own word for the outcome. Every contact the simulator
recorded, with an obstacle the planner knew or not, with another vehicle, with the
terrain, or an entry into a no-fly zone, fails the flight, and the summary names each.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import make_reader

from offboard.fleet import FlightResult
from offboard.mission import Mission

__all__ = ["TruthCollision", "read_truth_collisions", "describe", "judge"]


@dataclass(frozen=True)
class TruthCollision:
    t_s: float  # vehicle time since the simulation started
    kind: str  # "vehicle" | "obstacle" | "terrain" | "no_fly_zone"
    vehicle: int
    other: int  # the other vehicle's index, the obstacle or zone id, or -1
    distance_m: float


def read_truth_collisions(path: str | Path) -> list[TruthCollision]:
    """Every ``/truth/collisions`` message of a truth log (also of one never closed)."""
    out = []
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, _channel, message in reader.iter_messages(topics=["/truth/collisions"]):
            d = json.loads(message.data)
            out.append(TruthCollision(float(d["t_s"]), str(d["kind"]), int(d["vehicle"]),
                                      int(d["other"]), float(d.get("distance_m", 0.0))))
    return out


def describe(c: TruthCollision, mission: Mission) -> str:
    names = [v.name for v in mission.vehicles]
    who = names[c.vehicle] if 0 <= c.vehicle < len(names) else f"vehicle {c.vehicle}"
    if c.kind == "vehicle":
        other = names[c.other] if 0 <= c.other < len(names) else f"vehicle {c.other}"
        what = f"collided with {other}"
    elif c.kind == "obstacle":
        known = {o.obstacle_id: o.known for o in mission.world.obstacles}.get(c.other)
        tag = "" if known is None else (" (known to the planner)" if known
                                        else " (not known to the planner)")
        what = f"hit obstacle {c.other}{tag}"
    elif c.kind == "no_fly_zone":
        what = f"entered no-fly zone {c.other}"
    else:
        what = "hit the terrain"
    return f"t = {c.t_s:.2f} s: {who} {what}"


def judge(result: FlightResult, collisions: list[TruthCollision], mission: Mission) -> None:
    """Fail ``result`` for every contact in truth, naming each (in time order)."""
    if not collisions:
        return
    lines = [describe(c, mission) for c in sorted(collisions, key=lambda c: c.t_s)]
    result.truth_collisions = lines
    result.fail(f"{len(lines)} collision(s) in the simulator's truth, the first at {lines[0]}")
