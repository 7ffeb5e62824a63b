"""The simulated vehicle's mission protocol, at the pymavlink level over real UDP."""

from __future__ import annotations

import math
from collections.abc import Iterator
from functools import partial

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from tests.test_sim_support import VIEWS, Gcs, MissionItemSpec, layout_mission, make_vehicle

pytestmark = pytest.mark.timeout(60)


@pytest.fixture()
def link() -> Iterator[tuple[Gcs, object]]:
    gcs = Gcs()
    with make_vehicle(gcs.port, max_mission_items=50) as sim:
        assert gcs.wait("HEARTBEAT") is not None
        yield gcs, sim
    gcs.close()


def seq_is(m: mavlink.MAVLink_message, seq: int) -> bool:
    return bool(m.seq == seq)


def download(gcs: Gcs) -> list[mavlink.MAVLink_message]:
    gcs.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    count = gcs.wait("MISSION_COUNT")
    assert count is not None
    items = []
    for seq in range(count.count):
        gcs.send(mavlink.MAVLink_mission_request_int_message(1, 1, seq, 0))
        item = gcs.wait("MISSION_ITEM_INT", partial(seq_is, seq=seq))
        assert item is not None, f"no item {seq}"
        items.append(item)
    gcs.send(mavlink.MAVLink_mission_ack_message(1, 1, 0, 0))
    return items


def test_upload_then_download_returns_items_with_int_frames(link):
    gcs, sim = link
    items = layout_mission(VIEWS)
    assert gcs.upload(items) == mavlink.MAV_MISSION_ACCEPTED
    back = download(gcs)
    assert len(back) == len(items)
    for spec, got in zip(items, back, strict=True):
        assert got.command == spec.command
        assert got.frame == (6 if spec.frame == 3 else spec.frame)  # 3 comes back as 6
        assert (got.x, got.y) == (spec.x, spec.y)
        for a, b in ((got.param1, spec.p1), (got.param4, spec.p4), (got.z, spec.z)):
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b)
    assert [it.seq for it in sim.mission_items] == list(range(len(items)))


def test_requests_every_item_in_order_with_request_int(link):
    gcs, _ = link
    items = layout_mission(VIEWS[:1])
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    seen = []
    for seq in range(len(items)):
        req = gcs.wait("MISSION_REQUEST_INT")
        assert req is not None
        seen.append(req.seq)
        gcs.send(items[seq].to_mavlink(seq))
    ack = gcs.wait("MISSION_ACK")
    assert seen == list(range(len(items)))
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED


def test_partial_upload_keeps_the_old_mission_and_rerequests(link):
    gcs, sim = link
    old = layout_mission(VIEWS[:1])
    assert gcs.upload(old) == mavlink.MAV_MISSION_ACCEPTED
    new = layout_mission(VIEWS)
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, len(new), 0))
    assert gcs.wait("MISSION_REQUEST_INT", lambda m: m.seq == 0) is not None
    gcs.send(new[0].to_mavlink(0))
    assert gcs.wait("MISSION_REQUEST_INT", lambda m: m.seq == 1) is not None
    # Stop answering: the vehicle asks for seq 1 again (retry), the old mission stays.
    again = gcs.wait("MISSION_REQUEST_INT", lambda m: m.seq == 1, timeout_s=2.0)
    assert again is not None
    assert len(sim.mission_items) == len(old)
    # A fresh MISSION_COUNT restarts the transfer and completes it.
    assert gcs.upload(new) == mavlink.MAV_MISSION_ACCEPTED
    assert len(sim.mission_items) == len(new)


def test_out_of_range_download_seq_is_refused(link):
    gcs, _ = link
    items = layout_mission(VIEWS[:1])
    assert gcs.upload(items) == mavlink.MAV_MISSION_ACCEPTED
    gcs.send(mavlink.MAVLink_mission_request_int_message(1, 1, len(items) + 3, 0))
    ack = gcs.wait("MISSION_ACK")
    assert ack is not None and ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_item_out_of_sequence_aborts_upload(link):
    gcs, sim = link
    items = layout_mission(VIEWS[:1])
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    assert gcs.wait("MISSION_REQUEST_INT", lambda m: m.seq == 0) is not None
    gcs.send(items[3].to_mavlink(3))
    ack = gcs.wait("MISSION_ACK")
    assert ack is not None and ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    assert sim.mission_items == []


@pytest.mark.parametrize(
    ("bad", "result"),
    [
        (MissionItemSpec(3, 31337), mavlink.MAV_MISSION_UNSUPPORTED),
        (MissionItemSpec(9, 16, x=1, y=1, z=10), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
        (MissionItemSpec(3, 16, x=950_000_000, y=0, z=10), mavlink.MAV_MISSION_INVALID_PARAM5_X),
    ],
)
def test_invalid_items_are_refused_with_the_px4_result(link, bad, result):
    gcs, sim = link
    items = [*layout_mission(VIEWS[:1])[:2], bad]
    assert gcs.upload(items) == result
    assert sim.mission_items == []


def test_too_many_items_get_no_space_and_empty_count_clears(link):
    gcs, sim = link
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 51, 0))
    ack = gcs.wait("MISSION_ACK")
    assert ack is not None and ack.type == mavlink.MAV_MISSION_NO_SPACE
    assert gcs.upload(layout_mission(VIEWS[:1])) == mavlink.MAV_MISSION_ACCEPTED
    gcs.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
    ack = gcs.wait("MISSION_ACK")
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert sim.mission_items == []
    current = gcs.wait("MISSION_CURRENT")
    assert current is not None and current.total == 65535  # PX4: no mission


def test_legacy_mission_item_floats_are_stored_as_degE7(link):
    gcs, sim = link
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 2, 0))
    assert gcs.wait("MISSION_REQUEST_INT", lambda m: m.seq == 0) is not None
    gcs.send(
        mavlink.MAVLink_mission_item_message(
            1, 1, 0, 3, 22, 1, 1, 0, 0, 0, 0, 47.3977419, 8.5455938, 10.0, 0
        )
    )
    assert gcs.wait("MISSION_REQUEST_INT", lambda m: m.seq == 1) is not None
    gcs.send(
        mavlink.MAVLink_mission_item_message(1, 1, 1, 2, 1000, 0, 1, -45, 0, 0, 0, 12, 0, 0, 0)
    )
    ack = gcs.wait("MISSION_ACK")
    assert ack is not None and ack.type == mavlink.MAV_MISSION_ACCEPTED
    takeoff, gimbal = sim.mission_items
    # MISSION_ITEM carries float32 degrees (~1 m at this latitude): PX4 stores what arrives.
    expected = (
        round(float(np.float32(47.3977419)) * 1e7),
        round(float(np.float32(8.5455938)) * 1e7),
    )
    assert (takeoff.frame, takeoff.x, takeoff.y) == (6, *expected)
    assert (gimbal.frame, gimbal.x) == (2, 12)  # param5 (flags) stays an integer
