"""UDP and TCP ports for tests that bind real sockets, one block per test.

The suite runs on several pytest-xdist workers at once, so no two tests that run at the
same time may bind the same port. Each worker owns a region of its own, and each call of
:func:`next_ports` on it (per test, or per test module) takes the next block of that
region in turn:

* worker ``w`` (``gw0``, ``gw1``, ...; 0 without xdist) owns ``20000 + 1000 w`` up to
  ``+ 1000``, below Linux's ephemeral range (32768-60999), so that no socket bound to
  port 0 can take one of them;
* a block is ``BLOCK`` ports wide, and a worker cycles through ``BLOCKS`` of them;
* ``offboard fly --sitl`` puts the simulator's GCS bind port 4030 above the mission's
  ``client_base_port`` (PX4 SITL's 14540 / 18570 layout): those land in
  ``24030 + 1000 w``, clear of every worker's region as long as there are at most
  :data:`MAX_WORKERS` workers.

Tests whose ports cannot move (the real autopilots' fixed instance ports, the README's
commands as a user types them) are in one xdist group instead, ``FIXED_PORTS_GROUP``,
run one test at a time on one worker (``--dist loadgroup``; tests/conftest.py).
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass

__all__ = ["Ports", "next_ports", "worker_index", "MAX_WORKERS", "FIXED_PORTS_GROUP"]

FIRST = 20000
REGION = 1000
BLOCK = 250  # sitl()'s GCS bind port is client_base + 240; a 12-vehicle --sitl run's + 224
BLOCKS = 4
MAX_WORKERS = 4  # the regions' --sitl GCS bind ports (+4030) start above the 4th region
FIXED_PORTS_GROUP = "real_autopilots_and_default_ports"

_counter = itertools.count()


def worker_index() -> int:
    """This process's pytest-xdist worker number (0 without xdist)."""
    name = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    index = int(name.removeprefix("gw") or 0)
    if index >= MAX_WORKERS:
        raise RuntimeError(f"tests/ports.py has port regions for {MAX_WORKERS} workers, "
                           f"not for worker {name}: run with -n {MAX_WORKERS} or fewer")
    return index


@dataclass(frozen=True)
class Ports:
    """One test's block. ``client_base`` is a mission's ``client_base_port`` (vehicle i's
    link listens on ``client_base + i``); ``sitl_base`` the simulator's ``--base-port``
    for :func:`tests.integration.sitl.sitl` (which puts the links 40 below it, its GCS
    port 30 below and its GCS bind port 200 above)."""

    client_base: int

    @property
    def sitl_base(self) -> int:
        return self.client_base + 40

    def port(self, offset: int) -> int:
        """A port ``offset`` into the block, for a socket of the test's own."""
        if not 0 <= offset < BLOCK:
            raise ValueError(f"offset {offset} is outside the {BLOCK}-port block")
        return self.client_base + offset


def next_ports() -> Ports:
    """The next block of this worker's region."""
    block = next(_counter) % BLOCKS
    return Ports(FIRST + REGION * worker_index() + BLOCK * block)
