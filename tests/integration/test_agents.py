"""One agent per vehicle (``fly --agents``), judged on the simulator's truth log.

In lockstep, every agent in one process over the in-memory network with its seeded delay
and loss: the swap flown by agents matches the centralised service's; with 300 ms of
delay and 30 % loss nothing comes closer than 0.9 d_safe_vehicle_m; an agent killed in
the mission leaves its vehicle to its autopilot's failsafe and the others keep clear of
it. Over UDP, one ``offboard agent`` process per vehicle over Zenoh.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from offboard.agents.bus import LinkModel
from offboard.harness.agents import fly_agents_lockstep
from offboard.harness.lockstep import fly_lockstep
from offboard.mission import Mission, load_mission
from tests.integration.truthlog import Truth, read_truth
from tests.ports import next_ports

REPO = Path(__file__).resolve().parents[2]
SWAP6 = REPO / "config" / "missions" / "swap_6.toml"
SWAP12 = REPO / "config" / "missions" / "swap_12.toml"

pytestmark = pytest.mark.slow


def at_goals(truth: Truth, mission: Mission, skip: tuple[str, ...] = ()) -> list[str]:
    """The vehicles that did not land under their goal (horizontally within its radius):
    judged on the truth's last sample, where every vehicle has landed straight down."""
    goals = mission.final_slots_ned_m()
    last = truth.pos_ned_m[-1]
    out = []
    for i, name in enumerate(truth.names):
        if name in skip:
            continue
        miss = float(np.linalg.norm(last[i, :2] - goals[i, :2]))
        if miss > mission.goal.radius_m:
            out.append(f"{name} {miss:.2f} m off")
    return out


def with_planner(mission: Path, kind: str, tmp_path: Path) -> Path:
    """The mission file (a dmpc swap) with another planner (its defaults: no table)."""
    text = mission.read_text()
    rate = {"nsb": 25, "dmpc": 20}[kind]
    text = text.replace('[planner]\nkind = "dmpc"\nrate_hz = 20\n',
                        f'[planner]\nkind = "{kind}"\nrate_hz = {rate}\n')
    assert f'kind = "{kind}"' in text
    out = tmp_path / f"{mission.stem}_{kind}.toml"
    out.write_text(text)
    return out


# with no delay, the agents fly what the service flies, to within: the least separation
# (a share of the service's) and the mission time (s). NSB: the same crossing, but for the
# few ticks by which the neighbours' states are older than the vehicles' own telemetry.
# dmpc: each agent's decision is one best response to its neighbours' plans of the
# decision before, where the service iterates to a Nash point within each decision, and
# how long the crossing takes to resolve moves by seconds with the inputs' least change
# (measured: 4.30 against 4.34 m, 15.8 against 12.0 s; 13.4 s before the states were
# stamped at their telemetry's instant instead of when sent, 10 ms earlier at the median)
AS_CENTRAL = {"nsb": (0.1, 0.5), "dmpc": (0.2, 4.0)}


@pytest.mark.timeout(240)
@pytest.mark.parametrize("kind", ["nsb", "dmpc"])
def test_six_agents_swap_as_the_centralised_service_does(tmp_path: Path, kind: str) -> None:
    mission = load_mission(with_planner(SWAP6, kind, tmp_path))
    d_safe = mission.safety.d_safe_vehicle_m
    central = fly_lockstep(mission, None, seed=1, truth_path=tmp_path / "central.mcap")
    agents = fly_agents_lockstep(mission, tmp_path / "logs", seed=1,
                                 truth_path=tmp_path / "agents.mcap")
    assert central.result.success, central.result.reason
    assert agents.result.success, agents.result.reason
    tc, ta = read_truth(tmp_path / "central.mcap"), read_truth(tmp_path / "agents.mcap")
    for truth in (tc, ta):
        assert truth.collisions == []
        assert truth.min_separation_m() >= 0.9 * d_safe
        assert truth.landed_and_disarmed()
        assert at_goals(truth, mission) == []
    share, seconds = AS_CENTRAL[kind]
    assert abs(tc.min_separation_m() - ta.min_separation_m()) <= share * tc.min_separation_m()
    assert abs(agents.result.mission_time_s - central.result.mission_time_s) <= seconds
    # each agent wrote its own log, with its own vehicle's frames
    assert sorted(p.name for p in (tmp_path / "logs").iterdir()) == sorted(
        f"{v.name}.mcap" for v in mission.vehicles)
    # ... and every network message it sent and took in, read with the plain mcap reader
    for name, counts in agents.messages.items():
        with open(tmp_path / "logs" / f"{name}.mcap", "rb") as f:
            ways = [ch.metadata["direction"] for _s, ch, _m in make_reader(f).iter_messages()
                    if ch.message_encoding == "offboard-agent"]
        assert ways.count("tx") == counts["sent"] and ways.count("rx") == counts["received"]
    if kind == "dmpc":
        report_of_the_agents(tmp_path, ta, mission)
    else:
        replay_check_refuses_an_agents_log(tmp_path / "logs" / "uav2.mcap")


def replay_check_refuses_an_agents_log(log: Path) -> None:
    """``replay --check`` and ``--planner`` cannot run an agent's ticks again (its
    neighbours' messages are not fed back): bad input, exit 2, the cause named, and no
    output file; the summary reads the log."""
    for extra in (["--check"], ["--planner", "nsb", "-o", str(log.with_suffix(".x.mcap"))]):
        r = subprocess.run([sys.executable, "-m", "offboard", "replay", str(log), *extra],
                           capture_output=True, text=True, timeout=120, cwd=REPO)
        assert r.returncode == 2, r.stdout + r.stderr
        assert "an agent's log (vehicle uav2)" in r.stderr, r.stderr
        assert "does not feed back" in r.stderr, r.stderr
    assert not log.with_suffix(".x.mcap").exists()
    r = subprocess.run([sys.executable, "-m", "offboard", "replay", str(log)],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0 and "mission 'swap_6', planner nsb" in r.stdout, r.stdout


def report_of_the_agents(tmp_path: Path, truth: Truth, mission: Mission) -> None:
    """``offboard report`` of the agents' logs (their directory) reports one flight: every
    agent's vehicle, the mission complete, and the least separation, from the frames
    each agent received from its own vehicle, as the truth has it (within what the
    telemetry's period leaves: a vehicle's latest position is up to a frame old)."""
    out = tmp_path / "report"
    r = subprocess.run([sys.executable, "-m", "offboard", "report", str(tmp_path / "logs"),
                        "--truth", str(tmp_path / "agents.mcap"), "-o", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((out / "summary.json").read_text())
    names = [v.name for v in mission.vehicles]
    assert s["mission"]["result"] == "completed", s["mission"]
    assert s["mission"]["agents"] == {n: "completed" for n in names}
    assert sorted(s["link"]) == sorted(names)
    assert all(v["rx_frames"] > 0 for v in s["link"].values())
    assert len(s["log"]) == len(names)
    assert abs(s["min_separation_m"]["value"] - truth.min_separation_m()) <= 0.1, (
        s["min_separation_m"], truth.min_separation_m())
    for fig in ("trajectory_3d", "separation", "velocity", "dmpc"):
        assert (out / f"{fig}.png").stat().st_size > 0
    # without one agent's log: refused, naming the vehicle whose frames are missing
    some = sorted((tmp_path / "logs").glob("*.mcap"))
    gone = some.pop()
    r = subprocess.run([sys.executable, "-m", "offboard", "report", *map(str, some),
                        "-o", str(tmp_path / "report2")],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 2, r.stdout + r.stderr
    assert f"no log holds the frames of {gone.stem}" in r.stderr, r.stderr


@pytest.mark.timeout(300)
@pytest.mark.parametrize("mission_path,kind", [(SWAP6, "dmpc"), (SWAP12, "nsb")],
                         ids=["6-dmpc", "12-nsb"])
def test_agents_keep_separation_under_300_ms_delay_and_30_percent_loss(
        tmp_path: Path, mission_path: Path, kind: str) -> None:
    mission = load_mission(with_planner(mission_path, kind, tmp_path))
    flight = fly_agents_lockstep(mission, None, seed=3,
                                 network=LinkModel(delay_s=0.3, loss=0.3, seed=3),
                                 truth_path=tmp_path / "truth.mcap")
    truth = read_truth(tmp_path / "truth.mcap")
    assert truth.collisions == []
    assert truth.min_separation_m() >= 0.9 * mission.safety.d_safe_vehicle_m
    assert flight.result.success, flight.result.reason
    assert truth.landed_and_disarmed()
    assert at_goals(truth, mission) == []
    # each agent judged its separation on measurements, not on its neighbours' states
    # carried 300 ms forward: its least is its vehicle's least in truth, to within the
    # telemetry's error below and the states' sampling (20-25 a second, 30 % lost) above
    p = truth.pos_ned_m
    for i, name in enumerate(truth.names):
        others = [j for j in range(p.shape[1]) if j != i]
        least = float(np.linalg.norm(p[:, others] - p[:, i:i + 1], axis=2).min())
        own = flight.results[name].min_separation_m
        assert least - 0.1 <= own <= least + 0.3, (name, own, least)
    # the network did lose about 30 % of what was sent
    sent = sum(m["sent"] for m in flight.messages.values()) * (len(mission.vehicles) - 1)
    received = sum(m["received"] for m in flight.messages.values())
    assert 0.6 < received / sent < 0.8


@pytest.mark.timeout(240)
def test_a_killed_agent_leaves_its_vehicle_to_the_failsafe_and_the_others_keep_clear(
        tmp_path: Path) -> None:
    mission = load_mission(with_planner(SWAP6, "nsb", tmp_path))
    flight = fly_agents_lockstep(mission, None, seed=1, truth_path=tmp_path / "truth.mcap",
                                 kill=("uav1", 2.0))
    assert flight.killed == ["uav1"]
    truth = read_truth(tmp_path / "truth.mcap")
    assert truth.collisions == []
    # its vehicle: offboard until its watchdog fired, then PX4's failsafe (POSCTL descent)
    modes = [row[0] for row in truth.modes]
    changes = [m for k, m in enumerate(modes) if k == 0 or m != modes[k - 1]]
    assert changes[-2:] == ["OFFBOARD", "POSCTL"], changes
    # the others: each saw uav1 go (its liveliness token), flew round where it was left
    # and finished the mission
    for name, r in flight.results.items():
        if name == "uav1":
            continue
        assert r.success, (name, r.reason)
        assert "uav1" in r.lost_vehicles
    p = truth.pos_ned_m
    to_uav1 = float(np.linalg.norm(p[:, :1] - p[:, 1:], axis=2).min())
    assert to_uav1 >= 0.9 * mission.safety.d_safe_vehicle_m
    assert truth.min_separation_m() >= 0.9 * mission.safety.d_safe_vehicle_m
    assert at_goals(truth, mission, skip=("uav1",)) == []
    assert truth.landed_and_disarmed()


@pytest.mark.timeout(240)
def test_agents_in_lockstep_repeat_for_a_seed(tmp_path: Path) -> None:
    mission = load_mission(REPO / "config" / "missions" / "demo_triangle.toml")
    runs = []
    for k in range(2):
        fly_agents_lockstep(mission, None, seed=5, network=LinkModel(0.05, 0.05, 0.2, seed=5),
                            truth_path=tmp_path / f"truth{k}.mcap")
        runs.append((tmp_path / f"truth{k}.mcap").read_bytes())
    assert runs[0] == runs[1]


@pytest.mark.realtime
@pytest.mark.alone  # with the real autopilots' group, one at a time (tests/conftest.py)
@pytest.mark.timeout(240)
def test_six_agent_processes_fly_the_swap_over_udp_and_zenoh(tmp_path: Path) -> None:
    ports = next_ports()
    # six companion computers' work on two cores: the agents tick at the same instants
    # (the mission's clock is theirs), so each tick waits for the others' on the two
    # cores, and nsb's p99 tick reached 29 ms in an agent against the 20 ms default
    # budget; the budget is one tick period here (the most a mission may give), as a
    # computer per agent would not need
    text = with_planner(SWAP6, "nsb", tmp_path).read_text().replace(
        'log_path = "logs/swap_6.mcap"',
        f'log_path = "{tmp_path / "swap.mcap"}"\nclient_base_port = {ports.client_base}'
    ).replace('kind = "nsb"\nrate_hz = 25\n', 'kind = "nsb"\nrate_hz = 25\nbudget_s = 0.04\n')
    assert "budget_s = 0.04" in text
    mission_path = tmp_path / "swap_6.toml"
    mission_path.write_text(text)
    mission = load_mission(mission_path)
    # in real time: at --speed 2 the seven processes took 1.6 of the 2 cores of an idle
    # machine, and beside the suite's other workers the agents overran their budgets and
    # lost their links; at 1 they take 1.2 beside two busy loops, and succeed (but not
    # beside a PX4 instance's real-time threads: hence ``alone``)
    proc = subprocess.run(
        [sys.executable, "-m", "offboard", "fly", str(mission_path), "--agents", "--sitl",
         "--agent-base-port", str(ports.port(200)), "--no-live"],
        capture_output=True, text=True, timeout=200, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    truth = read_truth(tmp_path / "swap.truth.mcap")
    assert truth.collisions == []
    assert truth.min_separation_m() >= 0.9 * mission.safety.d_safe_vehicle_m
    assert truth.landed_and_disarmed()
    assert at_goals(truth, mission) == []
    logs = tmp_path / "swap.agents"
    assert sorted(p.name for p in logs.iterdir()) == sorted(
        f"{v.name}.mcap" for v in mission.vehicles)
