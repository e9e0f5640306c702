"""The simulator's telemetry: the fast encoders against the pymavlink messages they stand for."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_sim.core import Simulation
from sitl_sim.endpoint import PortConfig, messages
from sitl_sim.endpoint.links import LinkLayer
from sitl_sim.scenario import default_scenario

FAST = (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_the_fast_telemetry_path_sends_the_bytes_of_the_built_message(signed: bool) -> None:
    """On 200 random states (some with velocities beyond the int16 fields), ATTITUDE,
    LOCAL_POSITION_NED and GLOBAL_POSITION_INT encoded from their field values are the
    frames of the messages :func:`messages.build` makes, sent by pymavlink: the same
    sequence numbers and, signed, the same signatures on the same clock."""
    scenario = default_scenario(2)
    if signed:
        scenario = replace(scenario, vehicles=tuple(
            replace(v, signing_key=bytes(range(i, i + 32)))
            for i, v in enumerate(scenario.vehicles)))
    sim = Simulation(scenario)

    def wire() -> LinkLayer:  # never opened: encoding only
        return LinkLayer(sim, PortConfig(), lambda link, msg, addr: None,
                         wall_s=lambda: 1.7e9 + sim.t_s)

    fast, built = wire(), wire()
    rng = np.random.default_rng(3)
    for k in range(200):
        sim.step_count = k * 7
        sim.x[:, 0:3] = rng.uniform(-500.0, 500.0, (sim.n, 3))
        sim.x[:, 3:6] = rng.normal(0.0, 5.0 if k % 4 else 400.0, (sim.n, 3))
        sim.x[:, 6:9] = rng.uniform(-np.pi, np.pi, (sim.n, 3))
        sim.x[:, 9:12] = rng.normal(0.0, 2.0, (sim.n, 3))
        for v in range(sim.n):
            for mid in FAST:
                got = messages.fast_fields(sim, v, mid)
                assert got is not None
                encoder, values = got
                msg = messages.build(sim, v, mid, built.sysids[v])
                assert msg is not None
                assert fast.encode_fields(v, encoder, values) == built.encode(v, msg)



@pytest.mark.parametrize(("kind", "other", "text"), [
    ("vehicle", 1, "Collision with vehicle 2"),
    ("obstacle", 7, "Collision with obstacle 7"),
    ("terrain", -1, "Collision with terrain"),
    ("no_fly_zone", 3, "Entered no-fly zone 3"),
])
def test_every_kind_of_contact_is_said_in_one_critical_statustext(kind: str, other: int,
                                                                   text: str) -> None:
    from sitl_sim.world import CollisionEvent

    msg = messages.collision_statustext(CollisionEvent(1.0, kind, 0, other, 0.1))
    assert msg.severity == mavlink.MAV_SEVERITY_CRITICAL
    assert msg.text.rstrip("\0") == text


def test_a_vehicle_in_a_no_fly_zone_is_said_and_the_simulator_goes_on() -> None:
    """A vehicle spawned inside a no-fly zone: the endpoint's next telemetry says so to the
    GCS, and the simulation keeps stepping (in memory, no sockets)."""
    from offboard.common.geometry import NoFlyZone
    from offboard.harness.memory import MemoryNetwork
    from sitl_sim.endpoint import MavlinkEndpoint

    scenario = replace(default_scenario(2),
                       no_fly_zones=(NoFlyZone(4, (0.0, 3.0), 1.0, 50.0),))  # round uav2
    net = MemoryNetwork()
    ports = PortConfig(host="127.0.0.1", base_port=9000, client_base_port=9100, gcs_port=9200,
                       gcs_bind_port=9300)
    endpoint = MavlinkEndpoint(Simulation(scenario), ports, port_factory=net.bind)
    endpoint.open()
    try:
        gcs = net.port("127.0.0.1", 9200)
        gcs.open()
        parser = mavlink.MAVLink(None)
        texts: list[tuple[int, str]] = []
        for _ in range(50):
            endpoint.sim.step(10)
            endpoint.emit_due()
            while (got := gcs.recv()) is not None:
                texts += [(m.get_srcSystem(), m.text.rstrip("\0"))
                          for m in parser.parse_buffer(bytearray(got[0])) or []
                          if m.get_type() == "STATUSTEXT"]
        assert (2, "Entered no-fly zone 4") in texts, texts
        assert not any(sysid == 1 and "no-fly" in t for sysid, t in texts)
        assert endpoint.sim.t_s > 0.4
    finally:
        endpoint.close()
