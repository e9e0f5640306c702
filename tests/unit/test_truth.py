"""The simulator's truth log holds the simulation's state exactly, as standard JSON."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from sitl_sim.core import Simulation
from sitl_sim.scenario import default_scenario
from sitl_sim.truth import TruthRecorder


def _vehicle_messages(path: Path) -> list[bytes]:
    with open(path, "rb") as f:
        return [m.data for _s, ch, m in make_reader(f).iter_messages(topics=["/truth/vehicles"])]


def test_vehicle_records_are_the_state_and_the_json_that_json_dumps_writes(
        tmp_path: Path) -> None:
    sim = Simulation(default_scenario(3))
    rng = np.random.default_rng(5)
    sim.x[:, 0:9] = rng.normal(size=(3, 9)) * 7.3
    sim.w[:] = rng.uniform(0.0, 900.0, size=(3, 4))
    sim.on_ground[:] = [True, False, True]
    rec = TruthRecorder(tmp_path / "truth.mcap", sim)
    rec.open()
    rec.sample()
    want = {"t_s": sim.t_s, "vehicles": [
        {"name": v.name, "pos_ned_m": sim.x[i, 0:3].tolist(),
         "vel_ned_m_s": sim.x[i, 3:6].tolist(), "euler_rad": sim.x[i, 6:9].tolist(),
         "rotor_speed_rad_s": sim.w[i].tolist(), "armed": bool(sim.autopilots[i].armed),
         "on_ground": bool(sim.on_ground[i]), "mode": sim.autopilots[i].mode.name}
        for i, v in enumerate(sim.scenario.vehicles)]}
    sim.x[1, 4] = math.nan  # a diverged state is still written, as JSON's NaN
    sim.step(1)
    rec.close()
    first, nan_row, *_ = _vehicle_messages(tmp_path / "truth.mcap")
    assert first == json.dumps(want, separators=(",", ":")).encode()  # exact floats
    assert math.isnan(json.loads(nan_row)["vehicles"][1]["vel_ned_m_s"][1])
