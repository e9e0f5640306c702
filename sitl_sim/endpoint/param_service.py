"""The parameter protocol (PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET), as PX4's.

Each vehicle's parameters are its autopilot's (:mod:`sitl_sim.params`), indexed in name
order. Floats travel as MAV_PARAM_TYPE_REAL32, integers as MAV_PARAM_TYPE_INT32 sent
bytewise in the float field. An unknown name or index gets no answer, as from PX4 (the
client times out).
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_sim.autopilot import Autopilot
from sitl_sim.core import Simulation
from sitl_sim.endpoint.links import Link, LinkLayer
from sitl_sim.transport import Address

__all__ = ["ParamService"]

MAV = mavlink


class ParamService:
    """Answers the parameter protocol for every vehicle of ``sim``, through ``wire``."""

    def __init__(self, sim: Simulation, wire: LinkLayer) -> None:
        self.sim = sim
        self.wire = wire

    def _param_value(self, ap: Autopilot, name: str) -> mavlink.MAVLink_message:
        names = sorted(ap.params)
        value = ap.params[name]
        if ap.param_is_int(name):
            # PX4 sends integers bytewise in the float field
            fval = float(np.frombuffer(np.int32(int(value)).tobytes(), dtype=np.float32)[0])
            ptype = MAV.MAV_PARAM_TYPE_INT32
        else:
            fval, ptype = float(value), MAV.MAV_PARAM_TYPE_REAL32
        return MAV.MAVLink_param_value_message(
            param_id=name.encode(), param_value=fval, param_type=ptype,
            param_count=len(names), param_index=names.index(name))

    def on_request_list(self, link: Link, v: int, msg: mavlink.MAVLink_message,
                        addr: Address) -> None:
        """PARAM_REQUEST_LIST: every parameter, one PARAM_VALUE each, in index order."""
        ap = self.sim.autopilots[v]
        for name in sorted(ap.params):
            self.wire.reply(link, v, self._param_value(ap, name), addr)

    def on_request_read(self, link: Link, v: int, msg: mavlink.MAVLink_message,
                        addr: Address) -> None:
        """PARAM_REQUEST_READ: one parameter by index, or by name when the index is negative."""
        ap = self.sim.autopilots[v]
        names = sorted(ap.params)
        name = _param_name(msg.param_id)
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                return
            name = names[msg.param_index]
        if name in ap.params:
            self.wire.reply(link, v, self._param_value(ap, name), addr)

    def on_set(self, link: Link, v: int, msg: mavlink.MAVLink_message, addr: Address) -> None:
        """PARAM_SET: the autopilot takes the value if it accepts it; the answer is the value
        the parameter then holds."""
        ap = self.sim.autopilots[v]
        name = _param_name(msg.param_id)
        if name not in ap.params:
            return  # PX4 stays silent on unknown parameters; the client times out
        value = float(msg.param_value)
        if ap.param_is_int(name) and msg.param_type == MAV.MAV_PARAM_TYPE_INT32:
            value = float(np.frombuffer(np.float32(msg.param_value).tobytes(), dtype=np.int32)[0])
        ap.set_param(name, value)
        self.wire.reply(link, v, self._param_value(ap, name), addr)


def _param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]
