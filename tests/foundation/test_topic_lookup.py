"""shared/keys.py: keys map back to their topic (recordings are read by topic, not by spelled keys);
the recorder's two wildcards cover every topic of their side and no other."""

from __future__ import annotations

import pytest
import zenoh

from shared import keys


@pytest.mark.parametrize("prefix", ["", "t1", "a/b"])
@pytest.mark.parametrize("vehicle", ["auv0", "shore", "uvla"])
def test_every_key_maps_back_to_its_topic(prefix: str, vehicle: str) -> None:
    for t in keys.ALL_TOPICS:
        key = t.key(vehicle, prefix)
        assert keys.topic_of(key) is t, key
        assert (
            keys.topic_of("/" + key.removeprefix(prefix + "/" if prefix else "")) is t
        )  # a recording's channel


def test_other_names_have_no_topic() -> None:
    for name in (
        "/uvla/auv0/camera/raw/image",
        "uvla/auv0/no/such",
        "uvla/nav/state",
        "",
        "/uvla/auv0/nav/state/x",
    ):
        assert keys.topic_of(name) is None, name


def test_the_recorder_wildcards_cover_their_side() -> None:
    vehicle = zenoh.KeyExpr(keys.VEHICLE_WILDCARD.format(v="auv0"))
    shore = zenoh.KeyExpr(keys.SHORE_WILDCARD.format(v="auv0"))
    for t in keys.ALL_TOPICS:
        k = zenoh.KeyExpr(t.key("auv0"))
        mine, other = (vehicle, shore) if t.side is keys.Side.VEHICLE else (shore, vehicle)
        assert mine.includes(k) and not other.intersects(k), t.template
