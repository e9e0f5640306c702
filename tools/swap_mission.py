"""Write a scaling mission: N quadrotors on a circle exchange places through its centre.

Each vehicle flies to the diametrically opposite point at the take-off altitude, so every
straight path crosses every other in the middle, all at once: the case reactive planners
find hardest, and the one the DMPC's separation rows are for. The radius grows with N so
that neighbours start (and end) ``--spacing`` apart.

    python tools/swap_mission.py 25 --planner dmpc > config/missions/swap_25.toml
"""

from __future__ import annotations

import argparse
import math

PLANNER = {
    # no [planner.dmpc] table: the planner's defaults, and what it derives from the
    # fleet's size at reset, are safe at any size (docs/guide/planners.md, "Distributed MPC")
    "dmpc": """[planner]
kind = "dmpc"
rate_hz = 20
""",
    "nsb": """[planner]
kind = "nsb"
rate_hz = 25
""",
}


def mission(n: int, spacing_m: float, planner: str, altitude_m: float) -> str:
    radius = max(10.0, spacing_m / (2.0 * math.sin(math.pi / n)))
    lines = [
        f"# {n} quadrotors on a circle of radius {radius:.1f} m exchange places through its",
        "# centre: each flies to the opposite point, so every straight path crosses every",
        f"# other in the middle at once. Neighbours start {spacing_m:g} m apart. Written by",
        f"#   python tools/swap_mission.py {n} --planner {planner}",
        "#",
        f"#   offboard fly config/missions/swap_{n}.toml --lockstep",
        "",
        "[mission]",
        f'name = "swap_{n}"',
        "origin = { lat_deg = 47.397742, lon_deg = 8.545594, alt_m = 488.0 }",
        f"takeoff_alt_m = {altitude_m:.1f}",
        f"time_limit_s = {60.0 + 2.0 * radius / 2.0:.0f}.0",
        f'log_path = "logs/swap_{n}.mcap"',
        "",
    ]
    for i in range(n):
        a = 2.0 * math.pi * i / n
        x, y = radius * math.cos(a), radius * math.sin(a)
        lines += ["[[vehicles]]", f'name = "uav{i + 1}"',
                  f"spawn_ned_m = [{x:.3f}, {y:.3f}, 0.0]",
                  f"goal_ned_m = [{-x:.3f}, {-y:.3f}, {-altitude_m:.1f}]"]
    lines += ["", "[goal]", "radius_m = 1.0", "hold_s = 2.0", ""]
    lines += [PLANNER[planner]]
    lines += ["[safety]",
              "v_max_m_s = 5.0",
              "d_safe_obstacle_m = 3.0     # no obstacles in this mission",
              "d_safe_vehicle_m = 2.5      # between vehicle centres",
              "min_separation_m = 2.25",
              "", "[sim]", 'airframe = "seed002_1p4kg"', ""]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", type=int, help="number of vehicles (2 or more)")
    ap.add_argument("--spacing", type=float, default=6.0,
                    help="distance between neighbours on the circle (m)")
    ap.add_argument("--planner", choices=sorted(PLANNER), default="dmpc")
    ap.add_argument("--altitude", type=float, default=5.0, help="take-off and goal altitude (m)")
    a = ap.parse_args()
    if a.n < 2:
        ap.error("n must be 2 or more")
    print(mission(a.n, a.spacing, a.planner, a.altitude), end="")


if __name__ == "__main__":
    main()
