"""The obstacle tracker's settings (the mission's ``[tracking]`` table), apart from the
tracker itself so that reading a mission loads no filter library."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["TrackerConfig"]


@dataclass(frozen=True)
class TrackerConfig:
    """The tracker's settings (the mission's ``[tracking]`` table)."""

    model: str = "cv"  # "cv" | "imm"
    measurement_noise_m: float = 0.2  # std of a detection, per axis
    process_noise_m_s2: float = 1.0  # cv: std of the white-noise acceleration
    manoeuvre_noise_m_s3: float = 3.0  # imm, ca model: std of the white-noise jerk
    imm_switch_probability: float = 0.01  # imm: per scan, of leaving a model
    initial_speed_m_s: float = 10.0  # std of a new track's velocity
    gate_probability: float = 0.999  # chi-square gate on the innovation, 3 dof
    confirm_hits: int = 3  # M of
    confirm_window: int = 5  # N
    max_silent_s: float = 0.6  # deleted: no hit for this long while in some sensor's view
    max_unseen_s: float = 2.0  # deleted: out of every sensor's view for this long
    sensor_range_m: float = 10.0  # the vehicles' sensors, as the service knows them
    sensor_fov_deg: float = 180.0
    # the size given to a tracked obstacle (0: a point)
    obstacle_radius_m: float = 0.0
    # what a detection locates: "surface", the obstacle's nearest point (a range sensor;
    # the simulator's default), moved on by obstacle_radius_m along the line of sight to
    # where the centre would be, so that vehicles seeing one obstacle from different
    # sides agree on it; or "centre" (a detector that reports an object's position)
    detection_point: str = "surface"
    fleet_exclusion_m: float = 1.0  # a detection this close to a fleet member is that member
    declared_exclusion_m: float = 1.0  # ... this close to a declared obstacle's surface, it

    def __post_init__(self) -> None:
        if self.model not in ("cv", "imm"):
            raise ValueError(f"model {self.model!r} (known: cv, imm)")
        if self.detection_point not in ("surface", "centre"):
            raise ValueError(f"detection_point {self.detection_point!r} (known: surface, centre)")
        if not 1 <= self.confirm_hits <= self.confirm_window:
            raise ValueError("confirm_hits must be 1..confirm_window")
