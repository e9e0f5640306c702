"""The planning model (offboard.planning.trajopt.model) against the simulator's dynamics
(sitl_sim.dynamics), which the plans are flown on: the same 12-state derivative for the
same inputs, with the two differences the model's docstring declares removed (no rotor
gyroscopic term, the inputs as the rotor speeds produce them, at steady rotor speed)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from offboard.common.airframe import load_airframe
from offboard.planning.trajopt.model import QuadModel
from sitl_sim.dynamics import DynamicsParams, derivative


@pytest.mark.parametrize("name", ["seed001_0p087kg", "seed002_1p4kg", "seed003_0p625kg",
                                  "seed004_0p5kg"])
@pytest.mark.parametrize("drag", [True, False])
def test_the_planning_model_is_the_simulators_derivative_without_the_rotor_gyro(
        name: str, drag: bool) -> None:
    af = load_airframe(name)
    model = QuadModel.from_airframe(af, drag=drag)
    sim = DynamicsParams.from_airframe(af)
    sim = dataclasses.replace(sim, rotor_inertia_kg_m2=0.0)
    if not drag:
        sim = dataclasses.replace(sim, drag_lin_N_s_m=np.zeros(3), drag_over_mass=np.zeros(3),
                                  drag_rot_N_m_s=np.zeros(3))
    rng = np.random.default_rng(24)
    n = 64
    x = rng.normal(size=(n, 12))
    x[:, 6:8] = rng.uniform(-1.2, 1.2, size=(n, 2))  # roll, pitch away from the pole
    x[:, 8] = rng.uniform(-np.pi, np.pi, size=n)
    w_min, w_max = sim.rotor_speed_min_rad_s, sim.rotor_speed_max_rad_s
    w = rng.uniform(max(w_min, 0.3 * w_max), w_max, size=(n, 4))
    u = (sim.mixer @ (w * w).T).T  # U1..U4 of those rotor speeds
    dx_sim, _ = derivative(x, w, w, sim, np.zeros((n, 3)))
    dx_plan = model.xdot_np(x, u)
    scale = 1.0 + np.abs(dx_sim)
    np.testing.assert_allclose(dx_plan / scale, dx_sim / scale, rtol=0, atol=1e-12)
