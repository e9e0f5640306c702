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

