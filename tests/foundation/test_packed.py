"""The packed wire form (shared/wire.py) of the messages that cross a narrow link: small, versioned, validated."""

from __future__ import annotations

import dataclasses

import msgpack
import pytest

from shared import messages
from shared.messages import PlanCompact, PlanRequest, PlanRequestCompact, SubTaskSpec, TelemetryCompact
from shared.mission_spec import Avoid, TargetRef
from shared.wire import DecodeError, EncodeError, decode, encode

FAR = TargetRef(kind="pillar", rank="farthest")
PLAN = PlanCompact(
    stamp_ns=12_000_000_000,
    request_id=3,
    mission_digest=0xDEADBEEF,
    sub_tasks=(
        SubTaskSpec(
            action="detour",
            target=FAR,
            done="clear_path",
            distance_cm=60,
            side="right",
            obstacle=Avoid(target=TargetRef(kind="pillar", rank="middle")),
        ),
        SubTaskSpec(action="approach", target=FAR, done="close", distance_cm=80),
    ),
)


def _reason(cls: type[messages.Message], body: object) -> str:
    with pytest.raises(DecodeError) as e:
        decode(cls, msgpack.packb(body, use_bin_type=True))
    return e.value.reason


def test_packed_messages_have_unique_numbers_and_names() -> None:
    ids = [m.WIRE_ID for m in messages.PACKED_MESSAGES]
    assert messages.PACKED_MESSAGES and all(i > 0 for i in ids) and len(set(ids)) == len(ids)
    assert all(m.WIRE_ID == 0 for m in messages.ALL_MESSAGES if m not in messages.PACKED_MESSAGES)


def test_the_packed_form_is_an_array_of_values_with_enum_indices_and_no_trailing_defaults() -> None:
    body = msgpack.unpackb(encode(PLAN), raw=False)
    assert body[:5] == [PlanCompact.WIRE_ID, PlanCompact.VERSION, 12_000_000_000, 3, 0xDEADBEEF]
    detour, approach = body[6]
    assert approach == [
        1,
        [0, 0, "", 2],
        1,
        80,
    ]  # approach, pillar farthest, close, 80 cm; side and obstacle left out
    assert detour[0] == 6 and detour[4] == 2 and detour[5] == [[0, 0, "", 5]]  # detour, right, middle pillar
    assert decode(PlanCompact, encode(PLAN)) == PLAN
    bare = PlanCompact(request_id=0, mission_digest=0)
    assert msgpack.unpackb(encode(bare)) == [
        1,
        1,
        0,
        0,
        0,
    ]  # every field at its default after the required ones


def test_sizes_on_the_narrow_link() -> None:
    assert len(encode(PLAN)) <= 64
    req = PlanRequestCompact(
        stamp_ns=3_600 * 10**9,
        request_id=200,
        mission_digest=0xFFFFFFFF,
        reason="sub_task_budget",
        steps=119,
        sub_tasks_done=3,
    )
    assert len(encode(req)) <= 32  # one acoustic_fsk80 frame
    full = PlanRequest(
        stamp_ns=req.stamp_ns,
        request_id=200,
        mission="Go to the farthest pillar while avoiding the middle one.",
    )
    assert len(encode(full)) > 3 * len(encode(req))


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ({"_s": "uvla.PlanCompact", "_v": 1, "request_id": 1, "mission_digest": 1}, "not_packed"),
        ([99, 1, 0, 1, 1], "wrong_schema"),
        ([True, 1, 0, 1, 1], "wrong_schema"),
        ([1], "wrong_schema"),
        ([1, 2, 0, 1, 1], "wrong_version"),
        ([1, 1, 0, 1], "missing_field"),
        ([1, 1, 0, 1, 1, 9], "bad_enum"),
        ([1, 1, 0, 1, 1, "ok"], "bad_enum"),
        ([1, 1, 0, 1, 1, 0, [[0, [0], 0, 0, 0, None, 7]]], "unknown_field"),
        ([1, 1, 0, 1, 1, 0, [[0, [9], 0]]], "bad_enum"),
        ([1, 1, 0, 1, 1, 0, [[0, "pillar", 0]]], "wrong_type"),
        ([1, 1, 0, 1, 1, 0, [[1, [0], 1, -5]]], "out_of_range"),
        ([1, 1, 0, 1, 2**33], "out_of_range"),
        ([1, 1, 0, 1, 1, 0, [], "x" * 65], "too_long"),
        ([1, 1, 0, 1, 1, 0, [], "", None], "unknown_field"),
    ],
)
def test_bad_packed_bytes_are_typed_rejections(body: object, reason: str) -> None:
    assert _reason(PlanCompact, body) == reason


def test_a_map_message_refuses_the_packed_form_and_encoding_validates() -> None:
    assert _reason(PlanRequest, [1, 1, 0, 1, 1]) == "not_a_map"
    with pytest.raises(EncodeError) as e:
        encode(dataclasses.replace(PLAN, refusal="x" * 65))
    assert e.value.reason == "too_long"
    tel = TelemetryCompact(
        stamp_ns=5,
        position_ned_dm=(-12, 40, 15),
        yaw_deg=-170,
        step=9,
        sub_task_index=1,
        phase="executing",
        run="running",
        sonar_nearest_dm=bytes([12, 255, 40, 0, 255, 255, 7, 254]),
    )
    assert decode(TelemetryCompact, encode(tel)) == tel
