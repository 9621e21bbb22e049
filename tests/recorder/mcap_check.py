"""Test helpers: a short synthetic mission on a bus, and a check of every message of an MCAP file
against the schema the file declares for it."""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import jsonschema
import numpy as np
from google.protobuf.unknown_fields import UnknownFieldSet
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from shared import keys
from shared.bus import Bus
from shared.messages import (
    CameraFrame,
    Decision,
    EnhancedFrame,
    Episode,
    LinkState,
    Mission,
    MotionCmd,
    MotionStatus,
    NavState,
    Plan,
    SimClock,
    SubTask,
    ThrusterCmd,
)

STEP_NS = 20_000_000  # the simulator's 50 Hz


def jpeg(value: int = 120) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.full((24, 32, 3), value, np.uint8))
    assert ok
    return buf.tobytes()


def nav(seq: int) -> NavState:
    t = seq * 0.02
    return NavState(
        stamp_ns=seq * STEP_NS,
        seq=seq,
        position_ned_m=(0.3 * t, 0.05 * t, 1.5),
        euler_rad=(0.01, -0.02, 0.2 * t),
        velocity_body_mps=(0.3, 0.05, 0.0),
        angular_velocity_body_radps=(0.0, 0.0, 0.2),
        depth_m=1.5,
    )


@dataclass
class Published:
    """What the synthetic mission put on the bus, by kind, to compare a recording with."""

    nav: list[NavState] = field(default_factory=list)
    raw: list[CameraFrame] = field(default_factory=list)
    enhanced: list[EnhancedFrame] = field(default_factory=list)
    decisions: list[Decision] = field(default_factory=list)
    thrust: list[ThrusterCmd] = field(default_factory=list)


def synthetic_mission(
    bus: Bus, steps: int = 150, on_step: Callable[[int], None] | None = None, scenario: str = "case_study"
) -> Published:
    """`steps` sim steps of a mission: clock and state every step, frames every 5th, a decision every
    50th (a sub-task change halfway), motion commands and statuses, thrust, episode, link, plan."""
    out = Published()
    bus.publish(keys.LINK_STATE, LinkState(stamp_ns=0, profile="surface_radio", surfaced=True))
    # A shore service stamps with its wall clock, the runner not at all: log time must still be sim time.
    bus.publish(keys.MISSION, Mission(stamp_ns=0, mission_id=1, text="go to the farthest pillar"))
    bus.publish(
        keys.DOWNLINK_PLAN,
        Plan(
            stamp_ns=1_700_000_000_000_000_000,
            request_id=0,
            mission="go",
            sub_tasks=(
                SubTask(instruction="turn to the far pillar"),
                SubTask(instruction="approach it", done_when="it fills the view"),
            ),
            reasoning="the far pillar is the goal",
            model="cloud",
        ),
    )
    for k in range(steps):
        stamp = k * STEP_NS
        bus.publish(keys.SIM_CLOCK, SimClock(stamp_ns=stamp, step=k, mode="lockstep"))
        n = nav(k)
        bus.publish(keys.NAV_STATE, n)
        out.nav.append(n)
        forces = tuple(10.0 * math.sin(0.1 * k + i) for i in range(8))
        thr = ThrusterCmd(stamp_ns=stamp, forces_n=forces, state_seq=k, source="mpc")
        bus.publish(keys.THRUSTERS_CMD, thr)
        out.thrust.append(thr)
        if k % 50 == 0:
            d = Decision(
                stamp_ns=stamp,
                step=k // 50,
                sub_task_index=0 if k < steps // 2 else 1,
                sub_task="turn to the far pillar" if k < steps // 2 else "approach it",
                reasoning=f"reasoning of step {k // 50}",
                decision="forward",
                velocity="medium",
                sub_task_done=(k // 50) == 1,
                frame_seq=k,
                cmd_id=k // 50,
            )
            bus.publish(keys.DECISION, d)
            out.decisions.append(d)
            bus.publish(
                keys.MOTION_CMD,
                MotionCmd(stamp_ns=stamp, cmd_id=k // 50, direction="forward", velocity="medium"),
            )
        bus.publish(keys.MOTION_STATUS, MotionStatus(stamp_ns=stamp, cmd_id=k // 50, phase="cruise"))
        if k % 5 == 0:
            f = CameraFrame(stamp_ns=stamp, seq=k // 5, state_seq=k, width=32, height=24, data=jpeg(k % 255))
            bus.publish(keys.CAMERA_RAW, f)
            out.raw.append(f)
            e = EnhancedFrame(
                stamp_ns=stamp, seq=k // 5, state_seq=k, width=32, height=24, data=jpeg(255 - k % 255)
            )
            bus.publish(keys.CAMERA_ENHANCED, e)
            out.enhanced.append(e)
        if k % 25 == 0:
            bus.publish(keys.SIM_EPISODE, Episode(stamp_ns=stamp, scenario=scenario, elapsed_s=stamp / 1e9))
        if on_step is not None:
            on_step(k)
    bus.publish(
        keys.SIM_EPISODE,
        Episode(
            stamp_ns=steps * STEP_NS,
            scenario=scenario,
            status="success",
            reason="reached",
            elapsed_s=steps * STEP_NS / 1e9,
        ),
    )
    return out


@dataclass
class Checked:
    """What `check_mcap` saw: per-topic counts, schema names, and the decoded messages."""

    counts: Counter[str] = field(default_factory=Counter)
    schemas: dict[str, str] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, int, Any]]] = field(
        default_factory=dict
    )  # topic -> [(log, publish, msg)]


def check_mcap(path: Path) -> Checked:
    """Every message against its schema: JSON against its JSON Schema (itself checked), protobuf
    decoded with the file's own descriptors into the message the schema names, with no unknown
    fields. Raises AssertionError (or a validation error) on the first message that fails."""
    out = Checked()
    factory = DecoderFactory()
    validators: dict[int, Any] = {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            assert schema is not None, f"{channel.topic}: no schema"
            topic = channel.topic
            if schema.encoding == "jsonschema":
                assert channel.message_encoding == "json", topic
                v = validators.get(schema.id)
                if v is None:
                    doc = json.loads(schema.data)
                    cls = jsonschema.validators.validator_for(doc)
                    cls.check_schema(doc)
                    v = validators[schema.id] = cls(doc)
                body = json.loads(message.data)
                v.validate(body)
                decoded: Any = body
            else:
                assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf"), topic
                decode = factory.decoder_for(channel.message_encoding, schema)
                assert decode is not None, topic
                decoded = decode(message.data)
                assert decoded.DESCRIPTOR.full_name == schema.name, (topic, schema.name)
                assert not decoded.FindInitializationErrors(), topic
                assert len(UnknownFieldSet(decoded)) == 0, f"{topic}: fields the schema does not declare"
            out.counts[topic] += 1
            out.schemas[topic] = schema.name
            out.messages.setdefault(topic, []).append((message.log_time, message.publish_time, decoded))
    return out


def stamp_ns(ts: Any) -> int:
    """A Foxglove protobuf timestamp (google.protobuf.Timestamp) in ns."""
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)
