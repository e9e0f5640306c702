"""Conformance: a real MAVLink client (MAVSDK, native 4.x binding) flies a sitl-sim fleet.

Starts ``sitl-sim --vehicles 3`` as a subprocess and, with one MAVSDK instance per vehicle, flies
all three at once exactly as a user would fly PX4 SITL: wait for health, arm, take off to
MIS_TAKEOFF_ALT, fly an offboard NED velocity, stop offboard, land, and see the auto-disarm.

Everything stays on 127.0.0.1 and uses non-default ports so a user's own sim is not disturbed.
Run with ``python -m pytest tests/integration/test_mavsdk_fleet.py -x -s`` to see progress lines.
"""

from __future__ import annotations

import asyncio
import math
import os
import subprocess
import sys
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, AsyncIterator, Callable

import pytest

from tests.ports import next_ports

pytest.importorskip("mavsdk.asyncio", reason="needs the native MAVSDK binding (mavsdk>=4)")

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync, ActionError, ActionResult  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    OffboardAsync,
    OffboardError,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

# --- configuration -----------------------------------------------------------------------------

#: Simulation speed factor passed as ``--speed``. 1.0 is real time, which is safest because MAVSDK's
#: own timeouts (0.5 s per command try, 3 s heartbeat loss, 20 Hz setpoint stream) are wall-clock.
#: Raise it to make the test faster, e.g. ``SITL_SIM_TEST_SPEED=4``.
SPEED = float(os.environ.get("SITL_SIM_TEST_SPEED", "1.0"))

N_VEHICLES = 3
PORTS = next_ports()  # this worker's block (tests/ports.py)
BASE_PORT = PORTS.sitl_base  # vehicle i binds 127.0.0.1:(BASE_PORT + i)
CLIENT_BASE_PORT = PORTS.client_base  # ... and sends to 127.0.0.1:(CLIENT_BASE_PORT + i), where MAVSDK listens
GCS_PORT = PORTS.port(10)

TAKEOFF_ALT_M = 2.5
ALT_TOL_M = 0.2
VEL_SETPOINT_NED = (1.0, 0.5, 0.0)  # m/s
VEL_TOL_M_S = 0.1  # norm of the 3D velocity error
OFFBOARD_FLIGHT_S = 5.0  # sim seconds at VEL_SETPOINT_NED
STEADY_WINDOW_S = 2.0  # the last sim seconds of that flight, checked sample by sample
MIN_STEADY_SAMPLES = 3

READY_TIMEOUT_S = 30.0  # wall seconds for "sitl-sim ready"
FLEET_TIMEOUT_S = 210.0  # wall seconds for the whole flight, below the pytest timeout of 240 s

REPO_ROOT = Path(__file__).resolve().parents[2]
READY_LINE = "sitl-sim ready"


def sim_s(seconds: float) -> float:
    """Wall-clock duration of ``seconds`` of simulated time."""
    return seconds / SPEED


def wall_timeout(sim_seconds: float, floor: float = 3.0) -> float:
    """A timeout for something that takes ``sim_seconds`` of sim time.

    The floor keeps room for things paced by wall time no matter the speed: MAVSDK's command
    retries, and streams such as HEARTBEAT, which MAVSDK needs to see arming and mode changes.
    """
    return max(sim_s(sim_seconds), floor)


T0 = time.monotonic()


def log(name: str, msg: str) -> None:
    print(f"[{time.monotonic() - T0:7.2f}s] {name}: {msg}", flush=True)


# --- the simulator subprocess ------------------------------------------------------------------


class SimProcess:
    def __init__(self, proc: subprocess.Popen[bytes], log_path: Path) -> None:
        self.proc = proc
        self.log_path = log_path

    def output(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def tail(self, lines: int = 40) -> str:
        text = self.output().splitlines()[-lines:]
        return "\n".join(text) if text else "(no output)"

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)


@pytest.fixture
def sitl_fleet(tmp_path: Path) -> Any:
    cmd = [
        sys.executable,
        "-m",
        "sitl_sim",
        "--vehicles",
        str(N_VEHICLES),
        "--speed",
        str(SPEED),
        "--base-port",
        str(BASE_PORT),
        "--client-base-port",
        str(CLIENT_BASE_PORT),
        "--gcs-port",
        str(GCS_PORT),
        "--gcs-bind-port",
        str(PORTS.port(240)),
    ]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH")) if p)
    env["PYTHONUNBUFFERED"] = "1"
    log_path = tmp_path / "sitl-sim.log"
    # Output goes to a file, not a pipe: nothing has to drain it, and it is kept for diagnostics.
    with open(log_path, "wb") as out:
        proc = subprocess.Popen(
            cmd,
            cwd=REPO_ROOT,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    sim = SimProcess(proc, log_path)
    try:
        deadline = time.monotonic() + READY_TIMEOUT_S
        while READY_LINE not in sim.output():
            if proc.poll() is not None:
                pytest.fail(
                    f"sitl-sim exited with code {proc.returncode} before printing {READY_LINE!r}.\n"
                    f"command: {' '.join(cmd)}\noutput:\n{sim.tail()}"
                )
            if time.monotonic() > deadline:
                pytest.fail(
                    f"sitl-sim did not print {READY_LINE!r} within {READY_TIMEOUT_S:.0f} s.\n"
                    f"command: {' '.join(cmd)}\noutput:\n{sim.tail()}"
                )
            time.sleep(0.1)
        log("sitl-sim", f"ready (pid {proc.pid}, speed {SPEED:g})")
        yield sim
    finally:
        sim.stop()


# --- telemetry recording -----------------------------------------------------------------------


class Monitor:
    """Keeps the latest value and a timestamped history of the MAVSDK telemetry streams."""

    def __init__(self, name: str, telemetry: TelemetryAsync) -> None:
        self.name = name
        self.latest: dict[str, Any] = {}
        self.history: dict[str, list[tuple[float, Any]]] = defaultdict(list)
        self._tasks: list[asyncio.Task[None]] = []
        self._streams: dict[str, Callable[[], AsyncIterator[Any]]] = {
            "health_all_ok": telemetry.subscribe_health_all_ok,
            "health": telemetry.subscribe_health,
            "armed": telemetry.subscribe_armed,
            "flight_mode": telemetry.subscribe_flight_mode,
            "in_air": telemetry.subscribe_in_air,
            "landed_state": telemetry.subscribe_landed_state,
            "position": telemetry.subscribe_position,
            "velocity_ned": telemetry.subscribe_velocity_ned,
        }

    def start(self) -> None:
        for key, subscribe in self._streams.items():
            self._tasks.append(asyncio.create_task(self._pump(key, subscribe())))

    async def _pump(self, key: str, stream: AsyncIterator[Any]) -> None:
        try:
            async for value in stream:
                self.latest[key] = value
                self.history[key].append((time.monotonic(), value))
        finally:
            await stream.aclose()  # type: ignore[attr-defined]  # unsubscribes

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks.clear()

    def rel_alt(self) -> float | None:
        pos = self.latest.get("position")
        return None if pos is None else pos.relative_altitude_m

    def mode_sequence(self) -> list[str]:
        seq: list[str] = []
        for _, mode in self.history["flight_mode"]:
            name = getattr(mode, "name", str(mode))
            if not seq or seq[-1] != name:
                seq.append(name)
        return seq

    def summary(self) -> str:
        """What MAVSDK has seen so far, to explain a failure from the client's side."""
        counts = {key: len(self.history[key]) for key in self._streams}
        vel = self.latest.get("velocity_ned")
        vel_s = (
            None
            if vel is None
            else f"({vel.north_m_s:.2f}, {vel.east_m_s:.2f}, {vel.down_m_s:.2f})"
        )
        landed = self.latest.get("landed_state")
        return (
            f"armed={self.latest.get('armed')} in_air={self.latest.get('in_air')} "
            f"landed_state={getattr(landed, 'name', landed)} "
            f"health_all_ok={self.latest.get('health_all_ok')} rel_alt={self.rel_alt()} "
            f"velocity_ned={vel_s}\n  health={self.latest.get('health')}\n"
            f"  flight modes seen: {self.mode_sequence()}\n"
            f"  updates received: {counts}\n"
            "  (MAVSDK sources: HEARTBEAT -> armed/flight_mode; SYS_STATUS + HOME_POSITION -> "
            "health; GLOBAL_POSITION_INT -> position/velocity_ned; EXTENDED_SYS_STATE -> "
            "in_air/landed_state)"
        )

    async def wait_until(self, predicate: Callable[[], Any], timeout_s: float, what: str) -> Any:
        deadline = time.monotonic() + timeout_s
        while True:
            value = predicate()
            if value:
                return value
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"{self.name}: timed out after {timeout_s:.1f} s waiting for {what}.\n"
                    f"  MAVSDK saw: {self.summary()}"
                )
            await asyncio.sleep(0.02)


# --- one vehicle's flight ----------------------------------------------------------------------


async def _arm(action: ActionAsync, mon: Monitor) -> None:
    """Arm; a COMMAND_DENIED right after health_all_ok is retried briefly."""
    deadline = time.monotonic() + wall_timeout(5.0, floor=5.0)
    while True:
        try:
            await action.arm()
            return
        except ActionError as exc:
            if exc.result == ActionResult.COMMAND_DENIED and time.monotonic() < deadline:
                log(mon.name, f"arm denied ({exc}), retrying")
                await asyncio.sleep(0.5)
                continue
            raise AssertionError(f"{mon.name}: arm() failed: {exc}\n  MAVSDK saw: {mon.summary()}") from exc


async def _wait_takeoff_settled(mon: Monitor) -> float:
    """Wait until the climb has started and the altitude is steady; return the settled altitude."""
    await mon.wait_until(
        lambda: (mon.rel_alt() or 0.0) > 0.5 * TAKEOFF_ALT_M,
        wall_timeout(15.0, floor=10.0),
        f"the climb to pass {0.5 * TAKEOFF_ALT_M:.2f} m after takeoff()",
    )
    window = sim_s(1.0)

    def steady() -> float | None:
        now = time.monotonic()
        hist = mon.history["position"]
        if not hist or now - hist[0][0] < window:
            return None
        alts = [p.relative_altitude_m for t, p in hist if t >= now - window]
        vel = mon.latest.get("velocity_ned")
        if len(alts) < 3 or vel is None or abs(vel.down_m_s) > 0.1:
            return None
        if max(alts) - min(alts) > 0.05:
            return None
        return sum(alts) / len(alts)

    settled = await mon.wait_until(
        steady, wall_timeout(30.0, floor=15.0), "the altitude to settle after takeoff"
    )
    return float(settled)


async def fly_vehicle(index: int) -> None:
    sysid = index + 1
    port = CLIENT_BASE_PORT + index
    name = f"vehicle {index} (sysid {sysid}, udp 127.0.0.1:{port})"
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=20.0)
        assert system is not None, (
            f"{name}: MAVSDK found no autopilot within 20 s (it needs a HEARTBEAT from compid 1 "
            f"sent to 127.0.0.1:{port})"
        )
        got_sysid = await system.get_system_id()
        assert got_sysid == sysid, f"{name}: autopilot on port {port} has sysid {got_sysid}"
        log(name, "connected")

        telemetry = TelemetryAsync(system)
        action = ActionAsync(system)
        offboard = OffboardAsync(system)
        mon = Monitor(name, telemetry)
        mon.start()
        try:
            # 1. Health, then arm.
            await mon.wait_until(
                lambda: mon.latest.get("health_all_ok") is True,
                wall_timeout(30.0, floor=30.0),
                "health_all_ok == True",
            )
            log(name, "health_all_ok")
            await _arm(action, mon)
            await mon.wait_until(
                lambda: mon.latest.get("armed") is True, wall_timeout(3.0, floor=10.0),
                "armed == True",
            )
            log(name, "armed")

            # 2. Takeoff to 2.5 m (MIS_TAKEOFF_ALT via PARAM_SET, then MAV_CMD_NAV_TAKEOFF).
            try:
                await action.set_takeoff_altitude(TAKEOFF_ALT_M)
                readback = await action.get_takeoff_altitude()
            except ActionError as exc:
                raise AssertionError(
                    f"{name}: setting/reading MIS_TAKEOFF_ALT failed: {exc} (MAVSDK needs a "
                    "PARAM_VALUE echoing the same name, type REAL32 and value)"
                ) from exc
            assert abs(readback - TAKEOFF_ALT_M) < 1e-3, f"{name}: MIS_TAKEOFF_ALT reads {readback}"
            try:
                await action.takeoff()
            except ActionError as exc:
                raise AssertionError(
                    f"{name}: takeoff() failed: {exc}\n  MAVSDK saw: {mon.summary()}"
                ) from exc
            log(name, "takeoff accepted")
            settled_alt = await _wait_takeoff_settled(mon)
            log(name, f"takeoff settled at {settled_alt:.2f} m")
            assert abs(settled_alt - TAKEOFF_ALT_M) <= ALT_TOL_M, (
                f"{name}: settled at {settled_alt:.3f} m relative altitude, expected "
                f"{TAKEOFF_ALT_M} +/- {ALT_TOL_M} m"
            )

            # 3. Offboard: zero setpoint first (MAVSDK refuses start() otherwise), then start.
            await offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            try:
                await offboard.start()
            except OffboardError as exc:
                raise AssertionError(
                    f"{name}: offboard.start() failed: {exc}\n  MAVSDK saw: {mon.summary()}"
                ) from exc
            # MAVSDK stops streaming setpoints by itself if the heartbeat does not show OFFBOARD
            # within 3 s of start(), so this is a hard requirement on the sim.
            await mon.wait_until(
                lambda: mon.latest.get("flight_mode") == FlightMode.OFFBOARD,
                3.0,
                "flight_mode == OFFBOARD (HEARTBEAT custom_mode main_mode 6)",
            )
            log(name, "offboard active")

            # 4. Fly at the NED velocity setpoint; check the steady state.
            await offboard.set_velocity_ned(VelocityNedYaw(*VEL_SETPOINT_NED, 0.0))
            t_start = time.monotonic()
            await asyncio.sleep(sim_s(OFFBOARD_FLIGHT_S))
            t_end = time.monotonic()
            assert mon.latest.get("flight_mode") == FlightMode.OFFBOARD, (
                f"{name}: left OFFBOARD during the velocity flight.\n  MAVSDK saw: {mon.summary()}"
            )
            t_steady = t_end - sim_s(STEADY_WINDOW_S)
            steady = [v for t, v in mon.history["velocity_ned"] if t_steady <= t <= t_end]
            flown = [v for t, v in mon.history["velocity_ned"] if t_start <= t <= t_end]
            assert len(steady) >= MIN_STEADY_SAMPLES, (
                f"{name}: only {len(steady)} velocity_ned samples (GLOBAL_POSITION_INT) in the "
                f"last {STEADY_WINDOW_S} s of the offboard flight "
                f"({len(flown)} in the whole flight)"
            )
            errors = [
                math.dist(
                    (v.north_m_s, v.east_m_s, v.down_m_s),
                    VEL_SETPOINT_NED,
                )
                for v in steady
            ]
            worst = max(range(len(errors)), key=errors.__getitem__)
            w = steady[worst]
            log(
                name,
                f"velocity steady state: {len(steady)} samples, max error {errors[worst]:.3f} m/s",
            )
            assert errors[worst] <= VEL_TOL_M_S, (
                f"{name}: velocity_ned off the setpoint {VEL_SETPOINT_NED} by up to "
                f"{errors[worst]:.3f} m/s (> {VEL_TOL_M_S}) in the last {STEADY_WINDOW_S} s; worst "
                f"sample ({w.north_m_s:.3f}, {w.east_m_s:.3f}, {w.down_m_s:.3f}); "
                f"{sum(e > VEL_TOL_M_S for e in errors)}/{len(errors)} samples out of tolerance"
            )

            # 5. Stop offboard (-> HOLD), land, and expect the auto-disarm after touchdown.
            try:
                await offboard.stop()
                await action.land()
            except (OffboardError, ActionError) as exc:
                raise AssertionError(
                    f"{name}: offboard.stop()/land() failed: {exc}\n  MAVSDK saw: {mon.summary()}"
                ) from exc
            log(name, "landing")
            await mon.wait_until(
                lambda: mon.latest.get("armed") is False,
                wall_timeout(40.0, floor=10.0),
                "armed == False (auto-disarm after landing)",
            )
            alt = mon.rel_alt()
            log(name, f"disarmed at relative altitude {alt}")
            assert alt is not None and alt < 0.5, (
                f"{name}: disarmed at relative altitude {alt} m, i.e. not on the ground"
            )
            await mon.wait_until(
                lambda: mon.latest.get("in_air") is False,
                wall_timeout(3.0, floor=10.0),
                "in_air == False after the disarm (EXTENDED_SYS_STATE landed_state ON_GROUND)",
            )
            log(name, f"done; flight modes seen: {mon.mode_sequence()}")
        finally:
            await mon.stop()


async def fly_fleet(sim: SimProcess) -> None:
    loop = asyncio.get_running_loop()
    # Every blocking MAVSDK call runs in the default executor; make room for all vehicles.
    loop.set_default_executor(ThreadPoolExecutor(max_workers=4 * N_VEHICLES + 4))
    results = await asyncio.gather(
        *(fly_vehicle(i) for i in range(N_VEHICLES)), return_exceptions=True
    )
    failures = [
        f"--- vehicle {i}: {type(r).__name__}: {r}"
        for i, r in enumerate(results)
        if isinstance(r, BaseException)
    ]
    if failures:
        raise AssertionError(
            f"{len(failures)}/{N_VEHICLES} vehicles failed:\n"
            + "\n".join(failures)
            + f"\n--- sitl-sim output (tail):\n{sim.tail()}"
        )


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_mavsdk_flies_three_vehicles_concurrently(sitl_fleet: SimProcess) -> None:
    async def main() -> None:
        try:
            await asyncio.wait_for(fly_fleet(sitl_fleet), timeout=FLEET_TIMEOUT_S)
        except TimeoutError:
            raise AssertionError(
                f"fleet flight did not finish within {FLEET_TIMEOUT_S:.0f} s\n"
                f"--- sitl-sim output (tail):\n{sitl_fleet.tail()}"
            ) from None

    asyncio.run(main())
    assert sitl_fleet.proc.poll() is None, (
        f"sitl-sim exited (code {sitl_fleet.proc.returncode}) during the flight:\n"
        f"{sitl_fleet.tail()}"
    )
