"""PX4-like MAVLink endpoints over UDP: one adapter around :class:`Simulation`.

Vehicle i (0-based) is MAVLink system i+1, component 1 (MAV_COMP_ID_AUTOPILOT1). It
binds ``base_port + i`` and sends to ``client_base_port + i`` on 127.0.0.1, as PX4
SITL does (14580+i -> 14540+i). A GCS link binds ``gcs_bind_port`` and sends every
vehicle's telemetry to ``gcs_port`` (14550), where QGroundControl and MAVProxy listen.

Telemetry is encoded once and sent on both links, so each link sees its sender's
sequence numbers with small gaps where a reply went to the other link only.

Garbage bytes, unknown messages and messages for other systems are ignored and
counted (:class:`LinkStats`); nothing a peer sends can stop the simulator.
"""

from sitl_sim.endpoint.mavlink_endpoint import (
    DEFAULT_RATES_HZ,
    LinkStats,
    MavlinkEndpoint,
    PortConfig,
    run,
)

__all__ = ["PortConfig", "LinkStats", "MavlinkEndpoint", "DEFAULT_RATES_HZ", "run"]
