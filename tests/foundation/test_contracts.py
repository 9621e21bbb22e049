"""Contracts: every key is valid and bound to one message; every message round-trips; bad bytes
are typed rejections (never a crash, never a half-valid object)."""

from __future__ import annotations

import dataclasses
import math
import os

import msgpack
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings

from shared import keys, messages
from shared.wire import (
    SCHEMA_KEY,
    VERSION_KEY,
    DecodeError,
    EncodeError,
    decode,
    encode,
    json_schema,
    to_jsonable,
)
from tests.strategies import valid, wire_garbage

# CI budget: 60 examples per decoder; `make test-fuzz` runs UVLA_FUZZ_EXAMPLES=2000.
FUZZ = settings(
    max_examples=int(os.environ.get("UVLA_FUZZ_EXAMPLES", "60")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def test_every_topic_is_a_valid_key_bound_to_a_message() -> None:
    seen = set()
    for t in keys.ALL_TOPICS:
        key = t.key("auv0")
        assert str(zenoh.KeyExpr(key)) == key
        assert t.msg in messages.ALL_MESSAGES
        assert isinstance(t.delivery, keys.Delivery)
        assert key not in seen, f"{key} defined twice"
        seen.add(key)
        assert "*" not in key and "$" not in key
        assert t.key("auv0", "ns1").startswith("ns1/")


def test_every_message_has_a_topic_and_a_unique_schema() -> None:
    schemas = [m.SCHEMA for m in messages.ALL_MESSAGES]
    assert len(set(schemas)) == len(schemas)
    for m in messages.ALL_MESSAGES:
        assert m.SCHEMA.startswith("uvla.") and m.VERSION >= 1
        assert keys.topics_for(m), f"{m.__name__} has no topic"


def test_link_routes_join_vehicle_and_shore_sides() -> None:
    for r in keys.LINK_ROUTES:
        assert r.src.msg is r.dst.msg
        assert r.src.side != r.dst.side
        assert r.direction in ("up", "down")
        wildcard = keys.VEHICLE_UPLINK_WILDCARD if r.direction == "up" else keys.SHORE_DOWNLINK_WILDCARD
        assert zenoh.KeyExpr(wildcard.format(v="auv0")).intersects(zenoh.KeyExpr(r.src.key("auv0")))


@pytest.mark.parametrize("vehicle", ["", "a/b", "*", "x y", "$*"])
def test_bad_vehicle_ids_are_refused(vehicle: str) -> None:
    with pytest.raises(ValueError):
        keys.NAV_STATE.key(vehicle)


def test_health_keys_round_trip() -> None:
    k = keys.health_key("auv0", "sim", "t1")
    assert keys.parse_health_key(k) == ("auv0", "sim")
    assert zenoh.KeyExpr(keys.health_wildcard("t1")).intersects(zenoh.KeyExpr(k))
    with pytest.raises(ValueError):
        keys.parse_health_key("uvla/auv0/nav/state")


@pytest.mark.parametrize("cls", messages.ALL_MESSAGES, ids=lambda c: c.__name__)
def test_round_trip_property(cls: type[messages.Message]) -> None:
    @FUZZ
    @given(valid(cls))
    def check(msg: messages.Message) -> None:
        back = decode(cls, encode(msg))
        assert back == msg
        json_form = to_jsonable(back)
        assert set(json_form) >= {f.name for f in dataclasses.fields(cls)}

    check()


@pytest.mark.parametrize("cls", messages.ALL_MESSAGES, ids=lambda c: c.__name__)
def test_garbage_is_a_typed_rejection(cls: type[messages.Message]) -> None:
    @FUZZ
    @given(wire_garbage(cls))
    def check(data: bytes) -> None:
        try:
            msg = decode(cls, data)
        except DecodeError as e:
            assert e.reason and isinstance(e.reason, str)
            return
        # Where garbage happens to be valid it must be a valid message of the type.
        assert decode(cls, encode(msg)) == msg

    check()


def _nav(**kw: object) -> messages.NavState:
    base = dict(
        seq=1,
        position_ned_m=(0.0, 0.0, 1.0),
        euler_rad=(0.0, 0.0, 0.0),
        velocity_body_mps=(0.0, 0.0, 0.0),
        angular_velocity_body_radps=(0.0, 0.0, 0.0),
        depth_m=1.0,
    )
    base.update(kw)
    return messages.NavState(**base)  # type: ignore[arg-type]


def _reason(data: bytes, cls: type[messages.Message] = messages.NavState) -> str:
    with pytest.raises(DecodeError) as e:
        decode(cls, data)
    return e.value.reason


def test_specific_rejections() -> None:
    good = encode(_nav())
    assert _reason(b"\xc1\xff garbage") == "not_msgpack"
    assert _reason(good[: len(good) // 2]) == "not_msgpack"
    assert _reason(msgpack.packb([1, 2, 3])) == "not_a_map"
    body = msgpack.unpackb(good, raw=False)
    assert _reason(msgpack.packb({**body, VERSION_KEY: 99})) == "wrong_version"
    assert _reason(msgpack.packb({**body, SCHEMA_KEY: "uvla.Other"})) == "wrong_schema"
    assert _reason(msgpack.packb({**body, "depth_m": math.nan})) == "non_finite"
    assert _reason(msgpack.packb({**body, "depth_m": math.inf})) == "non_finite"
    assert _reason(msgpack.packb({**body, "seq": -1})) == "out_of_range"
    assert _reason(msgpack.packb({**body, "seq": "1"})) == "wrong_type"
    assert _reason(msgpack.packb({**body, "position_ned_m": [1.0, 2.0]})) == "wrong_length"
    del body["depth_m"]
    assert _reason(msgpack.packb(body)) == "missing_field"
    assert _reason(encode(messages.Ping(seq=1, sent_ns=1))) == "wrong_schema"


def test_encode_refuses_invalid_messages() -> None:
    with pytest.raises(EncodeError) as e:
        encode(_nav(depth_m=math.nan))
    assert e.value.reason == "non_finite"
    with pytest.raises(EncodeError):
        encode(messages.MotionCmd(cmd_id=1, direction="sideways"))  # type: ignore[arg-type]
    with pytest.raises(EncodeError):
        encode(messages.Decision(step=0, reasoning="x" * (messages.MAX_TEXT + 1)))


def test_images_travel_as_bytes_not_base64() -> None:
    data = bytes(range(256)) * 100
    frame = messages.CameraFrame(seq=1, width=2, height=2, data=data)
    wire = encode(frame)
    assert len(wire) < len(data) + 200


@pytest.mark.parametrize("cls", messages.ALL_MESSAGES, ids=lambda c: c.__name__)
def test_json_schema_names_every_field(cls: type[messages.Message]) -> None:
    schema = json_schema(cls)
    assert set(schema["properties"]) >= {f.name for f in dataclasses.fields(cls)}
