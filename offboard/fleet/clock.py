"""The fleet's one clock: vehicle time from the vehicles' own stamps, and the wall clock.

Vehicle time (``time_boot_ms`` in telemetry) drives everything about the mission: the
planner's ticks and ``t``, where declared moving obstacles are, phase timeouts and the
mission time limit, so a simulation at ``--speed 10`` flies like one at ``--speed 1``.
The wall clock (injected) drives what belongs to the network and the machine: command
retries, link liveness and log timestamps.

Each vehicle counts its own time since boot. The fleet's vehicle time is
``epoch + median_i((t_i - t0_i))``: the median over reachable vehicles of the time each
has counted since it was first heard (``t0_i``), on the clock of the first vehicle
heard (``epoch``). The median keeps it steady when a vehicle is lost or its clock
stalls. In a simulation all vehicles share one clock and this is the simulator's time,
on which the mission's moving obstacles are declared.

A link may count on another link's clock (``clock_of``): an agent's neighbours, whose
states it hears over the network, are stamped on its own vehicle's clock
(:class:`~offboard.agents.peer.PeerLink`), so they take that vehicle's first stamp and do
not count in the fleet's time.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from offboard.clock import WallClock
from offboard.link.base import VehicleLink

__all__ = ["FleetClock"]


class FleetClock:
    def __init__(self, wall: WallClock, links: Sequence[VehicleLink],
                 clock_of: Sequence[int] | None = None) -> None:
        self.wall = wall
        self._links = list(links)
        self._boot0_ms = np.full(len(self._links), np.nan)
        self._epoch_s = float("nan")
        n = len(self._links)
        self._clock_of = list(range(n)) if clock_of is None else list(clock_of)
        if len(self._clock_of) != n or any(
                not 0 <= c < n or self._clock_of[c] != c for c in self._clock_of):
            raise ValueError(f"clock_of {self._clock_of}: each link counts on its own clock "
                             f"or on one that does")
        self._own = np.array([c == i for i, c in enumerate(self._clock_of)], dtype=bool)

    @property
    def started(self) -> bool:
        """True once any vehicle has reported its time."""
        return self._epoch_s == self._epoch_s  # not NaN

    def observe(self) -> None:
        """Note the first stamp of every vehicle heard for the first time."""
        for i, link in enumerate(self._links):
            if not self._own[i] or self._boot0_ms[i] == self._boot0_ms[i]:
                continue
            if link.telemetry.time_boot_ms > 0:
                tb = float(link.telemetry.time_boot_ms)
                self._boot0_ms[i] = tb
                if not self.started:
                    self._epoch_s = tb / 1000.0
        for i, c in enumerate(self._clock_of):
            if c != i:
                self._boot0_ms[i] = self._boot0_ms[c]

    def vehicle_s(self, reachable: NDArray[np.bool_] | None = None) -> float:
        """Fleet vehicle time (s); 0 before any vehicle has reported its time."""
        if not self.started:
            return 0.0
        b0, own = self._boot0_ms, self._own
        since = [lk.telemetry.time_boot_ms - b0[i] for i, lk in enumerate(self._links)
                 if own[i] and b0[i] == b0[i] and (reachable is None or reachable[i])]
        if not since:  # every vehicle heard is lost: the last word of any of them
            since = [lk.telemetry.time_boot_ms - b0[i] for i, lk in enumerate(self._links)
                     if own[i] and b0[i] == b0[i]]
        since.sort()
        k = len(since)
        mid = since[k // 2] if k % 2 else 0.5 * (since[k // 2 - 1] + since[k // 2])
        return self._epoch_s + float(mid) / 1000.0

    def to_fleet_s(self, time_boot_ms: NDArray[np.float64]) -> NDArray[np.float64]:
        """Each vehicle's own stamps (N,) on the fleet's clock (NaN before it was heard)."""
        return self._epoch_s + (np.asarray(time_boot_ms, dtype=float) - self._boot0_ms) / 1000.0

    def calibration(self) -> dict[str, Any]:
        """What the clock learnt from the first stamps (recorded, so that a replay of the
        frames keeps the same clock): the epoch (s) and each vehicle's first stamp (ms,
        None if not heard yet)."""
        return {"epoch_s": self._epoch_s if self.started else None,
                "boot0_ms": [None if b != b else float(b) for b in self._boot0_ms]}

    def calibrate(self, calibration: dict[str, Any]) -> None:
        """Take a recorded :meth:`calibration` (replay)."""
        b0 = calibration["boot0_ms"]
        if len(b0) != len(self._links):
            raise ValueError(f"the clock's calibration has {len(b0)} vehicles, the fleet "
                             f"{len(self._links)}")
        e = calibration["epoch_s"]
        self._epoch_s = float("nan") if e is None else float(e)
        self._boot0_ms = np.array([np.nan if b is None else float(b) for b in b0])

    def one_to_fleet_s(self, vehicle: int, time_boot_ms: float) -> float:
        return self._epoch_s + (time_boot_ms - float(self._boot0_ms[vehicle])) / 1000.0
