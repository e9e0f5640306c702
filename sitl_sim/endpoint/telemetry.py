"""The telemetry scheduler: which message each vehicle streams at what rate, and when.

Every vehicle starts at :data:`DEFAULT_RATES_HZ`; MAV_CMD_SET_MESSAGE_INTERVAL changes
a vehicle's rate of one message (:meth:`TelemetryScheduler.set_interval`), and
MAV_CMD_REQUEST_MESSAGE sends one at once to whoever asked
(:meth:`TelemetryScheduler.send_once`). :meth:`TelemetryScheduler.emit_due` sends, at
the current vehicle time, each stream that is due and the events since the last call:
the autopilots' STATUSTEXTs, the obstacle sensor's detections and the collisions.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_sim.autopilot import CommandResult
from sitl_sim.core import Simulation
from sitl_sim.endpoint import messages
from sitl_sim.endpoint.links import Link, LinkLayer
from sitl_sim.transport import Address

__all__ = ["DEFAULT_RATES_HZ", "TelemetryScheduler"]

MAV = mavlink

# message id -> default rate in Hz (0 = only on request)
DEFAULT_RATES_HZ: dict[int, float] = {
    MAV.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    MAV.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    MAV.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    MAV.MAVLINK_MSG_ID_HOME_POSITION: 0.0,
    MAV.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.0,
    MAV.MAVLINK_MSG_ID_GPS_RAW_INT: 0.0,
    MAV.MAVLINK_MSG_ID_VFR_HUD: 4.0,  # as PX4's
    MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0.0,
    MAV.MAVLINK_MSG_ID_BATTERY_STATUS: 0.0,
}


class TelemetryScheduler:
    """The streams of every vehicle of ``sim``, sent through ``wire``."""

    def __init__(self, sim: Simulation, wire: LinkLayer) -> None:
        self.sim = sim
        self.wire = wire
        self._interval_s = [
            {mid: (1.0 / hz if hz > 0 else math.inf) for mid, hz in DEFAULT_RATES_HZ.items()}
            for _ in range(sim.n)
        ]
        self._next_due = [{mid: 0.0 for mid in DEFAULT_RATES_HZ} for _ in range(sim.n)]
        self._last_collision = 0

    @staticmethod
    def knows(mid: int) -> bool:
        """Is ``mid`` a message this simulator sends (streamed or on request)?"""
        return mid in DEFAULT_RATES_HZ

    # ------------------------------------------------------------------ rates
    def set_interval(self, v: int, mid: int, interval_us: float) -> CommandResult:
        """MAV_CMD_SET_MESSAGE_INTERVAL's effect for a message :meth:`knows`: -1 stops the
        stream, 0 restores its default rate, a positive interval sets it (500 Hz at most);
        the next message is due at once. HEARTBEAT stays at 1 Hz (FAILED), as PX4's."""
        if mid == MAV.MAVLINK_MSG_ID_HEARTBEAT:  # PX4 keeps its heartbeat at 1 Hz
            return CommandResult.FAILED
        if interval_us == -1:
            self._interval_s[v][mid] = math.inf
        elif interval_us == 0:
            hz = DEFAULT_RATES_HZ[mid]
            self._interval_s[v][mid] = 1.0 / hz if hz > 0 else math.inf
        elif interval_us > 0:
            self._interval_s[v][mid] = max(interval_us * 1e-6, 1.0 / 500.0)
        else:
            return CommandResult.DENIED
        self._next_due[v][mid] = self.sim.t_s
        return CommandResult.ACCEPTED

    def interval_us(self, v: int, mid: int) -> int:
        """Vehicle ``v``'s interval of ``mid`` as MESSAGE_INTERVAL says it (-1: not streamed)."""
        iv = self._interval_s[v][mid]
        return -1 if iv == math.inf else round(iv * 1e6)

    # ------------------------------------------------------------------ send
    def send_once(self, link: Link, v: int, mid: int, addr: Address) -> None:
        """Vehicle ``v``'s message ``mid`` now, to ``addr`` only (MAV_CMD_REQUEST_MESSAGE)."""
        msg = messages.build(self.sim, v, mid, self.wire.sysids[v])
        if msg is not None:
            self.wire.reply(link, v, msg, addr)

    def emit_due(self) -> None:
        """Send every telemetry message whose interval has elapsed at the current sim time,
        then the autopilots' STATUSTEXTs, the sensor's detections and the collisions."""
        sim, wire = self.sim, self.wire
        t = sim.t_s
        for v in range(sim.n):
            due = self._next_due[v]
            intervals = self._interval_s[v]
            for mid, t_next in due.items():
                if t + 1e-9 >= t_next:
                    iv = intervals[mid]
                    if iv == math.inf:
                        due[mid] = math.inf
                        continue
                    # most of the traffic: encoded from its fields, without a message object
                    fast = messages.fast_fields(sim, v, mid) if mid in messages.FAST_IDS else None
                    if fast is not None:
                        wire.broadcast_frame(v, wire.encode_fields(v, *fast))
                    else:
                        msg = messages.build(sim, v, mid, wire.sysids[v])
                        if msg is not None:
                            wire.broadcast(v, msg)
                    due[mid] = t_next + iv if t_next + iv > t else t + iv
            ap = self.sim.autopilots[v]
            while ap.messages:
                severity, text = ap.messages.popleft()
                self.wire.broadcast(v, messages.statustext(severity, text.encode()[:50]))
        self._emit_detections()
        self._emit_collisions()

    def _emit_detections(self) -> None:
        dets = self.sim.detections
        if not dets:
            return
        self.sim.detections = []
        tb = self.sim.time_boot_ms
        rng = self.sim.scenario.sensor.range_m
        for d in dets:
            self.wire.broadcast(d.vehicle, messages.obstacle_distance(d, tb, rng))

    def _emit_collisions(self) -> None:
        events = self.sim.collisions
        while self._last_collision < len(events):
            ev = events[self._last_collision]
            self._last_collision += 1
            self.wire.broadcast(ev.vehicle, messages.collision_statustext(ev))
