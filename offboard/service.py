"""Wiring of the planner service: links, planner, recorder and latency tuning, for the CLI,
the lockstep harness and the tools."""

from __future__ import annotations

import gc
import sys
from collections.abc import Callable
from pathlib import Path

from offboard import __version__
from offboard.clock import SystemClock, WallClock
from offboard.link.flavours import flavour
from offboard.link.mavlink_link import MavlinkLink
from offboard.link.transport import Transport
from offboard.mission import Mission
from offboard.planning.base import Planner, PlannerContext
from offboard.planning.registry import get_spec
from offboard.recording.background import BackgroundRecorder

__all__ = ["open_recorder", "build_links", "build_planner", "tune_for_latency"]


def build_planner(mission: Mission) -> Planner:
    """The planner the mission's ``[planner]`` asks for, with its typed parameters."""
    spec = get_spec(mission.planner.kind)
    ctx = PlannerContext(tuple(v.name for v in mission.vehicles), mission.planner.rate_hz)
    return spec.build(mission.planner.params, ctx)


def open_recorder(mission: Mission, log_path: Path, live_port: int | None = None,
                  clock: WallClock | None = None) -> BackgroundRecorder:
    """An open flight recorder (a separate process) with every vehicle registered; with
    ``live_port`` it also serves the Foxglove views live on that port.

    ``clock`` is the flight's wall clock (default the machine's): it gives the log's
    ``started_utc``; on a clock that moves only when waited on (lockstep) the
    crash-safety flushes follow log time, so that the file repeats byte for byte.
    """
    clock = clock if clock is not None else SystemClock()
    rec = BackgroundRecorder(log_path, mission_text=mission.text,
                             software_version=__version__, mission_name=mission.name,
                             live_port=live_port, started_ns=clock.time_ns(),
                             flush_on_log_time=not clock.real_time)
    rec.open()
    for v in mission.vehicles:
        rec.add_vehicle(v.name, v.sysid, 1, v.connection, signing=v.signing_key is not None)
    return rec


def build_links(mission: Mission, recorder: BackgroundRecorder | None,
                clock: WallClock | None = None,
                transport: Callable[[int, str], Transport] | None = None) -> list[MavlinkLink]:
    """One MAVLink link per vehicle, in mission order, recording every frame if asked.

    ``transport(index, connection)`` gives each link its transport (default: the UDP
    socket its connection names).
    """
    tap = recorder.frame if recorder is not None else None
    return [MavlinkLink(v.name, v.sysid, v.connection, flavour(v.autopilot),
                        mission.origin.lat_lon_alt, tap=tap, clock=clock, compid=v.compid,
                        signing_key=v.signing_key, signing_link_id=v.index,
                        transport=None if transport is None else transport(v.index,
                                                                           v.connection))
            for v in mission.vehicles]


def tune_for_latency(switch_interval_s: float = 0.0005) -> None:
    """Process settings for the tick loop's latency.

    Full garbage collections, which take tens of ms once a flight has allocated a
    lot, are made rare; what exists at start-up is moved out of the collector's way.
    The interpreter's thread switch interval drops from 5 ms to ``switch_interval_s``:
    the loop shares the GIL with the planner's thread and the recorder's sender thread,
    and a thread that wants the GIL back waits up to one interval for it.
    """
    gc.freeze()
    gc.set_threshold(20_000, 50, 100)
    sys.setswitchinterval(switch_interval_s)
