"""Tests that run against the wall clock, ahead of the other tests beside them."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["AHEAD_NICE", "ahead_of_the_other_workers"]

#: the niceness of the tests that run against the wall clock (the real autopilots', the
#: flights over UDP at a high --speed), ahead of the other workers' tests beside them
AHEAD_NICE = -10


@contextmanager
def ahead_of_the_other_workers() -> Iterator[None]:
    """Run the caller, and the processes it starts, at a niceness of AHEAD_NICE, restored
    after; where that is not allowed (no CAP_SYS_NICE), at the workers' own.

    The real autopilots run in real time (PX4 SIH cannot run faster), and a flight over
    UDP at ``--speed 10`` has 50 ms of wall time where a vehicle's offboard timeout has
    0.5 s: the other xdist workers' tests beside them would load the machine past what
    such a test models (test_px4_dmpc's two CPU burners; the differential's response
    times; the service's tick at ten times real time)."""
    before = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, AHEAD_NICE)
    except OSError:
        yield
        return
    try:
        yield
    finally:
        os.setpriority(os.PRIO_PROCESS, 0, before)
