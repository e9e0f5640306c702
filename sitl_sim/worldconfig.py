"""The simulated world's settings that a mission file gives: the wind and the obstacle
sensor. Plain data, kept out of :mod:`sitl_sim.world` (which steps them, with compiled
code) so that reading a mission compiles nothing: ``sitl-sim`` checks its arguments
and mission before it loads the simulator."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Wind", "SensorConfig"]


@dataclass(frozen=True)
class Wind:
    """Mean wind plus gusts as a first-order Gauss-Markov process per axis."""

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 2.0
    seed: int = 0


@dataclass(frozen=True)
class SensorConfig:
    """Per-vehicle obstacle sensor (seed 004: 10 m range, 180 deg front field of view)."""

    enabled: bool = True
    range_m: float = 10.0
    fov_deg: float = 180.0
    noise_std_m: float = 0.05
    rate_hz: float = 10.0
    report_ids: bool = False
    seed: int = 0
    # what a detection locates: "surface", the obstacle's nearest point (a range sensor),
    # or "centre", its centre (a detector that reports an object's position)
    report: str = "surface"
    # the other vehicles are detected too (as spheres of the vehicle radius)
    detect_vehicles: bool = False
