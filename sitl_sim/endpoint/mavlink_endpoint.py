"""The MAVLink adapter of a :class:`Simulation`: its link layer and services, composed.

Each message that passes the link layer (:mod:`~sitl_sim.endpoint.links`) is routed by
type, target system and target component to one service: commands and setpoints
(:mod:`~sitl_sim.endpoint.commands`), parameters (:mod:`~sitl_sim.endpoint.param_service`),
PING, TIMESYNC, mission and FTP (:mod:`~sitl_sim.endpoint.services`). Telemetry
(:mod:`~sitl_sim.endpoint.telemetry`) goes out on :meth:`MavlinkEndpoint.emit_due`, and
:func:`run` paces the simulation and the endpoint in vehicle time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_sim.core import Simulation
from sitl_sim.endpoint.commands import CommandService
from sitl_sim.endpoint.links import Link, LinkLayer, LinkStats, PortConfig, Tap
from sitl_sim.endpoint.param_service import ParamService
from sitl_sim.endpoint.services import MinorServices
from sitl_sim.endpoint.telemetry import DEFAULT_RATES_HZ, TelemetryScheduler
from sitl_sim.transport import Address, PortFactory, udp_port

__all__ = ["PortConfig", "LinkStats", "MavlinkEndpoint", "DEFAULT_RATES_HZ", "run"]

_DEFAULT_PORTS = PortConfig()  # PX4 SITL's (frozen, so one instance serves every default)


class MavlinkEndpoint:
    """MAVLink adapter of a :class:`Simulation`. Open with :meth:`open`, close with :meth:`close`.

    ``tap`` (optional) is called with (vehicle, direction, frame bytes) for every frame.
    ``port_factory`` binds the ports (UDP sockets by default; the lockstep harness passes
    in-memory ones). ``wall_s`` (unix seconds) stamps the signed frames and judges the
    age of new signed streams: the machine's clock by default; the lockstep harness
    passes the simulated time, so that its signed frames repeat for a seed.
    """

    def __init__(self, sim: Simulation, ports: PortConfig = _DEFAULT_PORTS, seed: int = 0,
                 tap: Tap | None = None, port_factory: PortFactory = udp_port,
                 wall_s: Callable[[], float] = time.time) -> None:
        self.sim = sim
        self.ports = ports
        self.wire = LinkLayer(sim, ports, self._dispatch, seed=seed, tap=tap,
                              port_factory=port_factory, wall_s=wall_s)
        self.sysids = self.wire.sysids
        self.telemetry = TelemetryScheduler(sim, self.wire)
        self.param_service = ParamService(sim, self.wire)
        self.commands = CommandService(sim, self.wire, self.telemetry)
        self.services = MinorServices(sim, self.wire)
        # message type -> its service's handler of (link, vehicle, message, sender)
        self._handlers: dict[str, Callable[[Link, int, mavlink.MAVLink_message, Address],
                                           None]] = {
            "COMMAND_LONG": self.commands.on_command,
            "COMMAND_INT": self.commands.on_command,
            "SET_POSITION_TARGET_LOCAL_NED": self.commands.on_position_target,
            "PARAM_REQUEST_LIST": self.param_service.on_request_list,
            "PARAM_REQUEST_READ": self.param_service.on_request_read,
            "PARAM_SET": self.param_service.on_set,
            "MISSION_REQUEST_LIST": self.services.on_mission_request_list,
            "FILE_TRANSFER_PROTOCOL": self.services.on_ftp,
        }

    @property
    def links(self) -> list[Link]:
        """The open links: one per vehicle, then the GCS link's (none when closed)."""
        return self.wire.links

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Bind every socket. Raises OSError naming the port if one is taken."""
        self.wire.open()

    def close(self) -> None:
        self.wire.close()

    def __enter__(self) -> "MavlinkEndpoint":
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stats(self) -> LinkStats:
        """Sum of every link's counters."""
        return self.wire.stats()

    def poll(self, timeout_s: float = 0.0) -> int:
        """Read every pending datagram (waiting up to ``timeout_s``); returns how many."""
        return self.wire.poll(timeout_s)

    # ------------------------------------------------------------------ dispatch
    def _targets(self, link: Link, target_system: int) -> list[int]:
        """Vehicles a message addressed to ``target_system`` reaches on this link."""
        if link.vehicle is not None:
            if target_system in (0, self.sysids[link.vehicle]):
                return [link.vehicle]
            return []
        if target_system in self.sysids:
            return [self.sysids.index(target_system)]
        return []

    def _dispatch(self, link: Link, msg: mavlink.MAVLink_message, addr: Address) -> None:
        mtype = msg.get_type()
        if mtype == "PING" and msg.target_system == 0 and link.vehicle is not None:
            self.services.on_ping(link, link.vehicle, msg, addr)
            return
        if mtype in ("HEARTBEAT", "TIMESYNC", "PING") or mtype.startswith("RADIO"):
            if mtype == "TIMESYNC" and msg.tc1 == 0 and link.vehicle is not None:
                self.services.on_timesync(link, link.vehicle, msg, addr)
            return
        handler = self._handlers.get(mtype)
        if handler is None:
            link.stats.unknown_messages += 1
            return
        target = getattr(msg, "target_system", 0)
        vehicles = self._targets(link, target)
        if not vehicles:
            link.stats.foreign_target += 1
            return
        for v in vehicles:
            comp = getattr(msg, "target_component", 0)
            if comp not in (0, 1):
                link.stats.foreign_target += 1
                continue
            handler(link, v, msg, addr)

    def emit_due(self) -> None:
        """Send every telemetry message whose interval has elapsed at the current sim time."""
        self.wire.release_delayed()
        self.telemetry.emit_due()


def run(endpoint: MavlinkEndpoint, speed: float | None, duration_s: float | None = None,
        should_stop: Callable[[], bool] = lambda: False,
        on_tick: Callable[[], None] | None = None) -> float:
    """Run the simulation in vehicle time paced at ``speed`` (None: as fast as possible).

    Sockets are read and telemetry is sent every 10 ms of vehicle time. If the machine
    cannot keep up, vehicle time slips rather than racing to catch up, so watchdogs
    see a steady clock. Returns the achieved real-time factor.
    """
    sim = endpoint.sim
    chunk = max(1, round(0.01 / sim.dt_s))
    wall0 = time.monotonic()
    t0 = sim.t_s
    while not should_stop():
        if duration_s is not None and sim.t_s - t0 >= duration_s - 1e-9:
            break
        if speed is not None:
            target = t0 + (time.monotonic() - wall0) * speed
            ahead = sim.t_s - target
            if ahead > 0:
                endpoint.poll(timeout_s=min(ahead / speed, 0.05))
                continue
            if -ahead > 0.5:  # more than 0.5 s of vehicle time behind: slip
                wall0 = time.monotonic() - (sim.t_s - t0) / speed
        endpoint.poll(0.0)
        sim.step(chunk)
        endpoint.emit_due()
        if on_tick is not None:
            on_tick()
    elapsed = time.monotonic() - wall0
    return (sim.t_s - t0) / elapsed if elapsed > 0 else math.inf
