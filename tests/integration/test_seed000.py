"""Seed 000's result, reproduced: ``tools/reproduce_seed000.py --json`` as a user runs it,
judged on the trajectory it writes (not on its own summary)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
TARGET = np.array([322.0, 250.0, 50.0])
OFFSETS = np.array([[-20.0, 20.0, 0.0], [-20.0, -20.0, 0.0], [0.0, 0.0, 0.0]])
J_SEED = 11773.5  # seed 000, figure 5


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.parametrize("variant", [[], ["--qp", "sparse-osqp"], ["--centralised"], ["--nlp"]],
                         ids=["distributed", "distributed-sparse", "centralised", "nlp"])
def test_the_reproduction_keeps_r_reaches_the_formation_and_costs_no_more(
        tmp_path: Path, variant: list[str]) -> None:
    out = tmp_path / "seed000.json"
    r = subprocess.run([sys.executable, "tools/reproduce_seed000.py", "--json", str(out),
                        *variant],
                       capture_output=True, text=True, timeout=110, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    d = json.loads(out.read_text())
    t = np.array(d["time_s"])
    pos = np.array(d["pos_m"])  # [vehicle][k][3]
    assert pos.shape == (3, len(t), 3) and t[0] == 0.0 and abs(t[-1] - 20.0) < 1e-9
    assert np.allclose(np.diff(t), 0.5)
    sep = min(float(np.linalg.norm(pos[a] - pos[b], axis=1).min())
              for a in range(3) for b in range(a + 1, 3))
    # R, to DAQP's feasibility tolerance (1e-6) on a separation row its solution holds
    # binding (the condensed QP's)
    assert sep >= 25.0 - 1e-6, sep
    assert abs(sep - d["min_separation_m"]) < 1e-9
    # the formation at 20 s: its points and its velocity
    assert np.linalg.norm(pos[:, -1] - (TARGET + OFFSETS), axis=1).max() <= 0.5
    vel = np.array(d["vel_m_s"])
    assert np.linalg.norm(vel[:, -1] - np.array([20.0, 0.0, 0.0]), axis=1).max() <= 0.5
    assert d["terminal_pos_error_m"] <= 0.5 and d["terminal_vel_error_m_s"] <= 0.5
    # the positions are the velocities' (Euler) integral: x(k+1) = x(k) + v(k) dt
    assert np.allclose(np.diff(pos, axis=1), vel[:, :-1] * 0.5, atol=1e-6)
    # seed 000's own J of the same problem, within 2 % above and 5 % below (a cost far
    # under the seed's optimum would be another problem solved, not a better solution)
    assert 0.95 * J_SEED <= d["J_nash"] <= 1.02 * J_SEED, d["J_nash"]
    assert d["iterations"] >= 1 and d["converged"]
    assert "min separation" in r.stdout


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_condensed_qp_on_daqp_costs_what_the_sparse_one_on_osqp_does(
        tmp_path: Path) -> None:
    """The two formulations of each vehicle's QP are one problem: the first decision's
    Nash solution costs the same J_nash (within 0.1 %), each to its solver's accuracy."""
    costs = {}
    for form in ("condensed-daqp", "sparse-osqp"):
        out = tmp_path / f"{form}.json"
        r = subprocess.run([sys.executable, "tools/reproduce_seed000.py", "--qp", form,
                            "--json", str(out)],
                           capture_output=True, text=True, timeout=110, cwd=REPO)
        assert r.returncode == 0, r.stdout + r.stderr
        costs[form] = json.loads(out.read_text())["J_nash"]
    assert abs(costs["condensed-daqp"] - costs["sparse-osqp"]) <= 1e-3 * costs["sparse-osqp"], costs
