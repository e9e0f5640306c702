"""The plan file: what ``offboard plan`` writes and the ``trajectory`` planner flies.

One ``.npz`` (numpy's zip of arrays, compressed) with::

    t_s        (K,)         a uniform grid from 0 to t_f, at grid_hz or faster (>= 50 Hz)
    state      (V, K, 12)   each vehicle's state in the simulator's order: pos_ned_m,
                            vel_ned_m_s, euler_rad (roll, pitch, yaw), rates_frd_rad_s
    control    (V, K, 4)    U1 (N), U2..U4 (N m)
    meta_json  ()           a JSON string: the mission, the vehicles' names, the problem,
                            the method, the mesh (and each refinement), the solve time,
                            the objective, the model and the bounds

The state and the inputs are the collocation polynomials evaluated on the grid (the inputs
held within their bounds), not a re-integration. Pure: reading and writing happen in
:func:`save_plan` and :func:`load_plan` only.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Plan", "PlanError", "save_plan", "load_plan", "MIN_GRID_HZ"]

Array = NDArray[np.float64]
MIN_GRID_HZ = 50.0


class PlanError(ValueError):
    """A plan file that cannot be read or does not hold a plan."""


@dataclass(frozen=True)
class Plan:
    t_s: Array  # (K,)
    state: Array  # (V, K, 12)
    control: Array  # (V, K, 4)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t, x, u = self.t_s, self.state, self.control
        if t.ndim != 1 or len(t) < 2:
            raise PlanError(f"t_s must be (K,) with K >= 2, got {t.shape}")
        k = len(t)
        if x.ndim != 3 or x.shape[1:] != (k, 12):
            raise PlanError(f"state must be (V, {k}, 12), got {x.shape}")
        if u.shape != (x.shape[0], k, 4):
            raise PlanError(f"control must be ({x.shape[0]}, {k}, 4), got {u.shape}")
        dt = np.diff(t)
        if abs(t[0]) > 1e-12 or np.any(dt <= 0.0) or np.ptp(dt) > 1e-9 * max(1.0, t[-1]):
            raise PlanError("t_s must be a uniform grid from 0")
        if dt[0] > 1.0 / MIN_GRID_HZ + 1e-12:
            raise PlanError(f"t_s has {1.0 / dt[0]:.1f} Hz, below {MIN_GRID_HZ:g} Hz")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
            raise PlanError("state and control must be finite")

    @property
    def n_vehicles(self) -> int:
        return int(self.state.shape[0])

    @property
    def tf_s(self) -> float:
        return float(self.t_s[-1])

    @property
    def dt_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0])

    @property
    def names(self) -> tuple[str, ...]:
        names = self.meta.get("vehicles")
        if isinstance(names, list) and len(names) == self.n_vehicles:
            return tuple(str(n) for n in names)
        return tuple(f"v{i}" for i in range(self.n_vehicles))


def save_plan(plan: Plan, path: Path) -> None:
    """Write ``plan`` to ``path`` (written whole, then moved into place)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, t_s=plan.t_s, state=plan.state, control=plan.control,
                        meta_json=np.array(json.dumps(plan.meta, sort_keys=True)))
    tmp = path.with_name(path.name + ".part")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(path)


def load_plan(path: Path) -> Plan:
    """The plan in ``path``; :class:`PlanError` says what is wrong with it."""
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = {"t_s", "state", "control", "meta_json"} - set(z.files)
            if missing:
                raise PlanError(f"{path}: not a plan file (no {', '.join(sorted(missing))})")
            t = np.asarray(z["t_s"], dtype=float)
            x = np.asarray(z["state"], dtype=float)
            u = np.asarray(z["control"], dtype=float)
            meta = json.loads(str(z["meta_json"][()]))
    except (OSError, zipfile.BadZipFile, ValueError, KeyError) as exc:
        if isinstance(exc, PlanError):
            raise
        raise PlanError(f"{path}: cannot be read as a plan: {exc}") from exc
    if not isinstance(meta, dict):
        raise PlanError(f"{path}: meta_json is not an object")
    try:
        return Plan(t, x, u, meta)
    except PlanError as exc:
        raise PlanError(f"{path}: {exc}") from None
