"""MCAP writing and reading, free of the bus: one JSON channel per topic, images as
`foxglove.CompressedImage`, so Foxglove opens a recording as it is.

Log time is the recorder's wall clock at receipt; publish time is the message's `stamp_ns` (sim
time in a simulation). `flush()` ends the chunk in progress, so a crash loses only what arrived
since the last flush.
"""

from __future__ import annotations

import base64
import json
import logging
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer

from shared import keys
from shared.messages import CameraFrame, EnhancedFrame, PlanRequest
from shared.wire import Message, json_schema, to_jsonable

# Foxglove's CompressedImage, as JSON (https://docs.foxglove.dev/docs/visualization/message-schemas/compressed-image).
COMPRESSED_IMAGE_SCHEMA = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}
log = logging.getLogger("uvla.recorder")
IMAGE_FORMATS = {"jpeg": "jpeg", "png": "png"}
IMAGE_SUFFIX = "/image"  # a topic's image channel is `<topic>/image`


def image_of(msg: Message) -> tuple[bytes, str] | None:
    """The compressed image a message carries (bytes, format), if any."""
    if isinstance(msg, (CameraFrame, EnhancedFrame)) and msg.encoding in IMAGE_FORMATS and msg.data:
        return msg.data, IMAGE_FORMATS[msg.encoding]
    if isinstance(msg, PlanRequest) and msg.snapshot:
        return msg.snapshot, "jpeg"
    return None


class McapLog:
    """Appends messages to an MCAP file; channels are registered on first use."""

    def __init__(self, path: Path, metadata: dict[str, str] | None = None) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._fh: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._fh, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="uvla-recorder")
        if metadata:
            self._w.add_metadata("mission", dict(metadata))
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.messages = 0

    def _channel(self, topic: str, schema_name: str, schema: dict[str, Any]) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            sid = self._schemas.get(schema_name)
            if sid is None:
                sid = self._w.register_schema(schema_name, "jsonschema", json.dumps(schema).encode())
                self._schemas[schema_name] = sid
            ch = self._w.register_channel(topic, "json", sid)
            self._channels[topic] = ch
        return ch

    def _add(self, ch: int, log_ns: int, pub_ns: int, data: bytes) -> None:
        seq = self._seq.get(ch, 0)
        self._seq[ch] = seq + 1
        self._w.add_message(ch, log_time=log_ns, publish_time=pub_ns, data=data, sequence=seq)
        self.messages += 1

    def write(self, topic: str, msg: Message, log_ns: int) -> None:
        cls = type(msg)
        ch = self._channel(topic, cls.SCHEMA, json_schema(cls))
        self._add(ch, log_ns, msg.stamp_ns, json.dumps(to_jsonable(msg)).encode())
        img = image_of(msg)
        if img is not None:
            data, fmt = img
            ich = self._channel(topic + IMAGE_SUFFIX, "foxglove.CompressedImage", COMPRESSED_IMAGE_SCHEMA)
            body = {
                "timestamp": {"sec": msg.stamp_ns // 1_000_000_000, "nsec": msg.stamp_ns % 1_000_000_000},
                "frame_id": f"{topic}#{getattr(msg, 'seq', getattr(msg, 'request_id', 0))}",
                "data": base64.b64encode(data).decode(),
                "format": fmt,
            }
            self._add(ich, log_ns, msg.stamp_ns, json.dumps(body).encode())

    def flush(self) -> None:
        self._w.flush()
        self._fh.flush()

    def close(self) -> None:
        if self._fh.closed:
            return
        self._w.finish()
        self._fh.close()


@dataclass(frozen=True)
class Record:
    topic: str  # the channel: '/' + the key without the bus prefix, or that + IMAGE_SUFFIX
    schema: str
    log_ns: int
    stamp_ns: int
    data: dict[str, Any]

    @property
    def registry_topic(self) -> keys.Topic[Message] | None:
        """The shared/keys.py topic this message came on (None for image channels and unknown keys)."""
        return keys.topic_of(self.topic)

    @property
    def image_topic(self) -> keys.Topic[Message] | None:
        """For an image channel's record, the topic whose image it holds; else None."""
        if not self.topic.endswith(IMAGE_SUFFIX):
            return None
        return keys.topic_of(self.topic.removesuffix(IMAGE_SUFFIX))

    def image_bytes(self) -> bytes:
        """The compressed image of an image channel's record."""
        return base64.b64decode(self.data["data"])


def read_mcap(path: Path) -> list[Record]:
    """Every message of a recording, in log-time order, as decoded JSON.

    A file cut short by a crash (no summary, a partial last record) is read up to its last
    complete chunk: the records before the damage stand.
    """
    out: list[Record] = []
    with open(path, "rb") as fh:
        try:
            out = _read(make_reader(fh))
        except (McapError, EOFError, struct.error):
            # No valid summary: read the file front to back instead.
            fh.seek(0)
            try:
                _read(NonSeekingReader(fh), out)
            except (McapError, EOFError, struct.error) as e:
                log.warning("recording ends early", extra={"path": str(path), "error": str(e)[:200]})
    out.sort(key=lambda r: r.log_ns)
    return out


def segments(path: Path) -> list[Path]:
    """A recording and the segments a restarted recorder added (name.1.mcap, name.2.mcap, ...)."""
    out = [path] if path.exists() else []
    n = 1
    while (p := path.with_name(f"{path.stem}.{n}.mcap")).exists():
        out.append(p)
        n += 1
    return out


def read_recording(path: Path) -> list[Record]:
    """Every segment of a recording, merged in log-time order."""
    records = [r for seg in segments(path) for r in read_mcap(seg)]
    records.sort(key=lambda r: r.log_ns)
    return records


def _read(reader: Any, out: list[Record] | None = None) -> list[Record]:
    out = [] if out is None else out
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        out.append(Record(channel.topic, schema.name if schema else "", message.log_time,
                          message.publish_time, json.loads(message.data)))  # fmt: skip
    return out
