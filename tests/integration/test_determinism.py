"""Two lockstep flights with one seed write the same files, byte for byte: the flight
log (MCAP) and the simulator's truth log, signed or not. Every clock the service reads
in lockstep is the simulated one: log times, signing timestamps, ``started_utc``, the
recorder's chunking; the compute figures of ``/planner/tick`` are on that clock too."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from offboard.harness.lockstep import fly_lockstep
from offboard.mission import Mission, load_mission

REPO = Path(__file__).resolve().parents[2]
SEED002 = REPO / "config" / "missions" / "seed002_tetrahedron.toml"
DEMO = REPO / "config" / "missions" / "demo_triangle.toml"
KEY = bytes.fromhex("5b2e77c1" * 8)


def _pair(tmp: Path, mission: Mission, seed: int) -> tuple[Path, Path]:
    """The logs of two flights of ``mission`` with ``seed``. In lockstep the planner's
    budget is judged in vehicle time, in which a call takes none, so the machine's load
    (another test beside this one) changes nothing in them."""
    logs = []
    for run in "ab":
        log = tmp / f"{run}.mcap"
        flight = fly_lockstep(mission, log, seed=seed, truth_path=log.with_suffix(".truth.mcap"))
        assert flight.result.success, flight.result.reason
        assert flight.result.fallbacks == 0
        logs.append(log)
    return logs[0], logs[1]


def _assert_same_files(a: Path, b: Path) -> None:
    assert a.stat().st_size > 1_000_000
    assert a.read_bytes() == b.read_bytes()
    ta, tb = a.with_suffix(".truth.mcap"), b.with_suffix(".truth.mcap")
    assert ta.stat().st_size > 100_000
    assert ta.read_bytes() == tb.read_bytes()
    with open(a, "rb") as f:
        reader = make_reader(f)
        md = {m.name: m.metadata for m in reader.iter_metadata()}["offboard"]
    assert md["started_utc"] == "1970-01-01T00:00:00.000000+00:00"  # the simulation's start
    with open(a, "rb") as f:
        ticks = [json.loads(m.data) for _s, _c, m in
                 make_reader(f).iter_messages(topics=["/planner/tick"])]
    assert len(ticks) > 400
    assert {(d["compute_s"], d["plan_s"]) for d in ticks} == {(0.0, 0.0)}


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_two_lockstep_flights_of_seed002_with_one_seed_write_identical_files(
        tmp_path: Path) -> None:
    a, b = _pair(tmp_path, load_mission(SEED002), seed=2)
    _assert_same_files(a, b)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_two_signed_lockstep_flights_with_one_seed_write_identical_files(
        tmp_path: Path) -> None:
    (tmp_path / "fleet.key").write_text(KEY.hex() + "\n")
    path = tmp_path / "demo.toml"
    path.write_text(DEMO.read_text().replace(
        "[mission]\n", '[mission]\nsigning_key_file = "fleet.key"\n', 1))
    mission = load_mission(path)
    assert all(v.signing_key == KEY for v in mission.vehicles)
    a, b = _pair(tmp_path, mission, seed=5)
    _assert_same_files(a, b)
    with open(a, "rb") as f:
        signed = {c.metadata["signing"] for _s, c, _m in make_reader(f).iter_messages()
                  if c.message_encoding == "mavlink"}
    assert signed == {"on"}
