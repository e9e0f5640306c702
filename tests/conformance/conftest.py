"""The real autopilots as session fixtures: ``px4_peer`` and ``ardupilot_peer`` find out,
once and at the first test that needs them (never at collection), whether that autopilot
runs here. Where it does not, its tests skip with the reason; with
``OFFBOARD_REQUIRE_PEERS=1`` (``.ci/run`` sets it) they fail with it instead, and so does
any other conformance test that would skip, so that a run without the real autopilots
cannot pass for one with them."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

from tests.conformance.peers import PEER_CACHE, ardupilot_missing, px4_missing
from tests.realtime import ahead_of_the_other_workers

REQUIRE_PEERS = os.environ.get("OFFBOARD_REQUIRE_PEERS", "") not in ("", "0")


def _need(reason: str | None) -> None:
    if reason is None:
        return
    if REQUIRE_PEERS:
        pytest.fail(f"OFFBOARD_REQUIRE_PEERS is set and {reason}", pytrace=False)
    pytest.skip(reason)


@pytest.fixture(scope="module", autouse=True)
def _ahead_of_the_other_workers() -> Iterator[None]:
    """Each module's tests and fixtures, and the autopilots, the service and the burners
    they start, ahead of the other workers' tests (tests/conftest.py)."""
    with ahead_of_the_other_workers():
        yield


@pytest.fixture(scope="session")
def px4_peer() -> None:
    _need(px4_missing(PEER_CACHE))


@pytest.fixture(scope="session")
def ardupilot_peer() -> None:
    _need(ardupilot_missing())


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]
                              ) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()
    if REQUIRE_PEERS and report.skipped:
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = "failed"
        report.longrepr = (f"{item.nodeid}: skipped, and OFFBOARD_REQUIRE_PEERS is set: "
                           f"{reason}")
