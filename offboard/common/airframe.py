"""Airframe parameter sets (``offboard/common/airframes/*.toml``) as frozen dataclasses.

The bundled files are package data (``config/airframes`` links to them), so an
installed package finds them. Pure: the simulator builds its dynamics from these, and
a planner can read the same file for its model.

The mixer is seed 003's plus configuration::

    [U1]   [ kF     kF    kF     kF  ] [w1^2]
    [U2] = [ 0    -kF l   0    kF l  ] [w2^2]      U1 thrust (N), U2..U4 torques (N m)
    [U3]   [ kF l   0   -kF l    0   ] [w3^2]      in the body FRD frame
    [U4]   [ kM   -kM    kM    -kM   ] [w4^2]

Rotor 1 is forward, 2 right, 3 aft, 4 left; rotors 1 and 3 spin so that their
reaction torque yaws the body clockwise seen from above (positive NED yaw).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.common.config import ConfigError

__all__ = ["Airframe", "load_airframe", "airframe_dir", "GRAVITY_M_S2"]

GRAVITY_M_S2 = 9.81


def airframe_dir() -> Path:
    """Folder of the bundled airframe files (package data)."""
    return Path(__file__).resolve().parent / "airframes"


@dataclass(frozen=True)
class Airframe:
    """Physical parameters of one quadrotor type. SI units, as the field names say."""

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    rotor_inertia_kg_m2: float
    arm_length_m: float
    thrust_coeff_N_s2: float
    torque_coeff_N_m_s2: float
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    motor_time_constant_s: float
    drag_lin_N_s_m: tuple[float, float, float]
    drag_rot: tuple[float, float, float]
    description: str = ""

    @property
    def mixer(self) -> NDArray[np.float64]:
        """(4, 4) map from squared rotor speeds to [U1, U2, U3, U4] (seed 003)."""
        kf, km, arm = self.thrust_coeff_N_s2, self.torque_coeff_N_m_s2, self.arm_length_m
        return np.array(
            [
                [kf, kf, kf, kf],
                [0.0, -kf * arm, 0.0, kf * arm],
                [kf * arm, 0.0, -kf * arm, 0.0],
                [km, -km, km, -km],
            ]
        )

    @property
    def max_thrust_N(self) -> float:
        return 4.0 * self.thrust_coeff_N_s2 * self.rotor_speed_max_rad_s**2

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        return float(np.sqrt(self.mass_kg * GRAVITY_M_S2 / (4.0 * self.thrust_coeff_N_s2)))


_FLOAT_KEYS = (
    "mass_kg",
    "rotor_inertia_kg_m2",
    "arm_length_m",
    "thrust_coeff_N_s2",
    "torque_coeff_N_m_s2",
    "rotor_speed_min_rad_s",
    "rotor_speed_max_rad_s",
    "motor_time_constant_s",
)
_VEC_KEYS = ("inertia_kg_m2", "drag_lin_N_s_m", "drag_rot")


def _number(src: str, key: str, value: Any, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(src, key, f"expected a number, got {value!r}")
    v = float(value)
    if not np.isfinite(v):
        raise ConfigError(src, key, f"must be finite, got {v}")
    if positive and v <= 0.0:
        raise ConfigError(src, key, f"must be > 0, got {v}")
    if not positive and v < 0.0:
        raise ConfigError(src, key, f"must be >= 0, got {v}")
    return v


def parse_airframe(data: dict[str, Any], src: str) -> Airframe:
    """Build an :class:`Airframe` from a parsed TOML table, checking every key."""
    known = set(_FLOAT_KEYS) | set(_VEC_KEYS) | {"name", "description"}
    for key in data:
        if key not in known:
            raise ConfigError(src, key, "unknown key")
    fields: dict[str, Any] = {}
    for key in _FLOAT_KEYS:
        if key not in data:
            raise ConfigError(src, key, "missing")
        fields[key] = _number(src, key, data[key], positive=key != "rotor_speed_min_rad_s")
    for key in _VEC_KEYS:
        if key not in data:
            raise ConfigError(src, key, "missing")
        value = data[key]
        if not isinstance(value, list) or len(value) != 3:
            raise ConfigError(src, key, f"expected a list of 3 numbers, got {value!r}")
        fields[key] = tuple(
            _number(src, f"{key}[{i}]", v, positive=key == "inertia_kg_m2")
            for i, v in enumerate(value)
        )
    if fields["rotor_speed_min_rad_s"] >= fields["rotor_speed_max_rad_s"]:
        raise ConfigError(src, "rotor_speed_min_rad_s", "must be below rotor_speed_max_rad_s")
    name = data.get("name", Path(src).stem)
    if not isinstance(name, str) or not name:
        raise ConfigError(src, "name", f"expected a non-empty string, got {name!r}")
    af = Airframe(name=name, description=str(data.get("description", "")), **fields)
    if af.max_thrust_N <= af.mass_kg * GRAVITY_M_S2 * 1.2:
        raise ConfigError(
            src,
            "rotor_speed_max_rad_s",
            f"max thrust {af.max_thrust_N:.1f} N cannot lift {af.mass_kg} kg with margin",
        )
    return af


def load_airframe(name_or_path: str | Path) -> Airframe:
    """Load a bundled airframe by name (``seed002_1p4kg``) or any airframe TOML by path."""
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = airframe_dir() / f"{name_or_path}.toml"
    if not path.is_file():
        known = sorted(p.stem for p in airframe_dir().glob("*.toml"))
        raise ConfigError(str(name_or_path), "airframe", f"no such airframe; bundled: {known}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), "<toml>", str(exc)) from exc
    return parse_airframe(data, str(path))
