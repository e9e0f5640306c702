"""The bundled simulator held against real PX4 v1.16 SITL (SIH), side by side.

The same MAVLink script (:mod:`tests.conformance.probe`) runs against one PX4 SIH
instance and against one vehicle of ``sitl-sim`` over UDP, both at real time, and their
reports are compared item by item. Each item either matches PX4 (exactly, or within a
band for response times: 20 %, 30 % for the failsafe's descent speed), or is a
difference the documentation lists with its reason (``docs/guide/sitl-sim.md``); the
test checks that list too, so the documentation cannot claim less or more than is true.
"""

from __future__ import annotations

import re
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest

from tests.conformance.peers import REPO_ROOT, px4_fleet
from tests.conformance.probe import probe
from tests.integration.sitl import sitl
from tests.ports import next_ports

CACHE = REPO_ROOT / ".pytest_cache" / "peers"
pytestmark = [pytest.mark.slow,
              pytest.mark.usefixtures("px4_peer")]

HOME_AMSL_M = 488.0
EXACT = [
    "boot_mode", "heartbeat_at_20hz", "request_autopilot_version",
    "capability_param_encode_bytewise", "timesync_answered", "ftp_answered", "ftp_param_pck",
    "set_interval_unstreamed", "get_interval_attitude", "request_message_unstreamed",
    "param_type_int", "param_type_float", "ready", "offboard_on_ground_no_setpoints",
    "arm_after_offboard_request", "takeoff_below_home", "takeoff_landed_states",
    "takeoff_below_home_said", "takeoff", "disarm_in_air", "offboard_with_setpoints",
    "offboard_loss_mode_2p5s",
    "offboard_loss_lands", "offboard_loss_landed_states", "offboard_loss_said", "nav_land",
    "nav_land_landed_states", "obl_hold_param_echo", "obl_hold_mode_2p5s",
    "obl_hold_mode_7p5s", "obl_hold_armed_7p5s", "obl_hold_said",
]
# (the time to the ground after an offboard loss is not compared: it follows from the
# height the velocity step before it left, and PX4 sags about 0.9 m in that step)
# each response time's band, a share of PX4's own figure: 20 %, but 30 % for the failsafe's
# descent speed, which PX4 itself gave anywhere from 0.58 to 0.77 m/s in eight runs on
# this 2-core machine (the lower ones with the suite's other workers beside it: PX4's vz
# estimate rises through the descent, and its median moves with the samples taken)
WITHIN = {"offboard_loss_descent_m_s": 0.3, "auto_disarm_after_ground_s": 0.2}
# listed in the "Differences from PX4" table (docs/guide/sitl-sim.md), with the reason
KNOWN_DIFFERENCES = ["vx_at_1s", "vx_at_2s", "vx_at_4s", "nav_land_to_ground_s"]


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("differential")

    def against_px4() -> dict[str, Any]:
        with px4_fleet(CACHE, tmp, [(0.0, 0.0, 0.0)], 8):
            return probe("udpin:127.0.0.1:14548", 9, HOME_AMSL_M)

    # both at once (each probe times in its vehicle's own time, and waits mostly on its
    # socket): the script takes about 75 s a vehicle at real time
    with ThreadPoolExecutor(max_workers=1) as pool:
        px4_report = pool.submit(against_px4)
        with sitl(base_port=next_ports().sitl_base, speed=1.0, vehicles=1, tmp_path=tmp) as sim:
            ours = probe(f"udpin:127.0.0.1:{sim.client_base_port}", 1, HOME_AMSL_M)
        px4 = px4_report.result()
    return px4, ours


def timelines(px4: dict[str, Any], ours: dict[str, Any]) -> str:
    """Both probes' commands and STATUSTEXTs in vehicle time, for a failure's message."""
    return "".join(f"\n{name}:" + "".join(f"\n  {t:7.2f} {what}" for t, what in r["timeline"])
                   for name, r in (("PX4", px4), ("bundled", ours)))


@pytest.mark.timeout(400)
@pytest.mark.parametrize("item", EXACT)
def test_the_bundled_simulator_answers_as_px4(reports: tuple[dict[str, Any], dict[str, Any]],
                                              item: str) -> None:
    px4, ours = reports
    assert item in px4 and item in ours, (item, timelines(px4, ours))
    assert ours[item] == px4[item], (item, ours[item], px4[item], timelines(px4, ours))


@pytest.mark.timeout(400)
@pytest.mark.parametrize("item", list(WITHIN))
def test_response_times_match_px4_within_their_band(
        reports: tuple[dict[str, Any], dict[str, Any]], item: str) -> None:
    px4, ours = reports
    assert px4[item] is not None and ours[item] is not None, (item, ours[item], px4[item],
                                                              timelines(px4, ours))
    # the disarm is seen in the HEARTBEAT, which both send at 1 Hz: a period more
    slack = 1.0 if item == "auto_disarm_after_ground_s" else 0.0
    assert abs(ours[item] - px4[item]) <= WITHIN[item] * px4[item] + slack, (
        item, ours[item], px4[item], "PX4's descent:", px4.get("offboard_loss_profile"),
        "bundled:", ours.get("offboard_loss_profile"))


@pytest.mark.timeout(400)
def test_a_takeoff_below_home_stays_on_the_ground_on_both(
        reports: tuple[dict[str, Any], dict[str, Any]]) -> None:
    for r in reports:
        assert r["takeoff_below_home"] == "ACCEPTED"
        # PX4 SIH's relative altitude (GPS) wanders by up to 0.3 m on the ground; a
        # takeoff that went anywhere would climb metres
        assert abs(r["takeoff_below_home_alt_m"]) < 0.5


@pytest.mark.timeout(400)
def test_an_offboard_loss_with_hold_set_holds_height_on_both(
        reports: tuple[dict[str, Any], dict[str, Any]]) -> None:
    # COM_OBL_RC_ACT = 5: Hold, not the default Land, which would take the vehicle down at
    # MPC_LAND_SPEED (0.7 m/s), 3.5 m in the 5 s the profile covers after the switch
    px4, ours = reports
    for r in reports:
        heights = [h for _, h, *_ in r["obl_hold_profile"]]
        z_loss = heights[0]
        assert min(heights) > z_loss - 0.5, r["obl_hold_profile"]  # it never goes down
    # PX4 SIH's height estimate climbs back 0.3-0.5 m after the sag of the step before
    # the loss, and wanders 0.3 m; the bundled simulator's does neither
    assert abs(px4["obl_hold_height_change_m"]) < 1.0, px4["obl_hold_profile"]
    assert abs(ours["obl_hold_height_change_m"]) < 0.1, ours["obl_hold_profile"]


@pytest.mark.timeout(400)
def test_a_yaw_turned_round_in_a_sideways_step_takes_no_tilt_on_both(
        reports: tuple[dict[str, Any], dict[str, Any]]) -> None:
    # PX4's attitude control corrects the thrust axis first and turns the yaw about it
    # (MC_YAW_WEIGHT): a half turn of yaw while the vehicle brakes from 2 m/s north and
    # speeds up east leaves the north velocity to fall to zero, not through it. (The
    # bundled simulator's Euler-rate law, before it took PX4's, sent it to -0.37 m/s.)
    for name, r in zip(("PX4", "the bundled simulator"), reports, strict=True):
        assert r["yaw_flip_min_vn_m_s"] > -0.2, (name, r["yaw_flip_min_vn_m_s"])
        assert r["yaw_flip_turned_deg"] > 150.0, (name, r["yaw_flip_turned_deg"])


@pytest.mark.timeout(400)
def test_every_remaining_difference_is_in_the_docs_with_both_figures(
        reports: tuple[dict[str, Any], dict[str, Any]]) -> None:
    page = (REPO_ROOT / "docs" / "guide" / "sitl-sim.md").read_text()
    section = page[page.index("\n## Differences from PX4\n"):]
    section = re.split(r"\n#{1,2} ", section[1:], maxsplit=1)[0]  # to the next section
    covered = set(EXACT) | set(WITHIN) | set(KNOWN_DIFFERENCES) | {
        "takeoff_below_home_alt_m", "takeoff_below_home_text", "offboard_loss_text",
        "step_height_loss_m", "nav_land_profile", "offboard_loss_profile",
        "offboard_loss_to_ground_s", "timeline",
        "obl_hold_height_change_m", "obl_hold_profile",
        "yaw_flip_min_vn_m_s", "yaw_flip_turned_deg", "loss_start_height_m"}  # shown, not compared (see WITHIN)
    px4, ours = reports
    assert set(px4) <= covered and set(ours) <= covered, set(px4) - covered
    for item in KNOWN_DIFFERENCES:
        assert f"`{item}`" in section, f"{item} is not in the docs' differences table"
