"""MCAP writing and reading, free of the bus: one JSON channel per topic (the project's own
messages) beside the Foxglove channels of `shared.foxglove_view` (protobuf, Foxglove's SDK
schemas), so Foxglove opens a recording as it is.

Log time is the `LogClock`'s: sim time when a simulator drives the clock (so 31 s of simulation
play back as 31 s), else the recorder's wall clock at receipt. Publish time is the message's own
`stamp_ns` (its publisher's clock: sim time for the vehicle's services, the wall clock for a shore
service that runs on it). `flush()` ends the chunk in progress, so a crash loses only what arrived
since the last flush.
"""

from __future__ import annotations

import json
import logging
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from google.protobuf.json_format import MessageToDict
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory

from shared import keys
from shared.foxglove_view import Sample, own_sample
from shared.wire import Message

log = logging.getLogger("uvla.recorder")
IMAGE_SUFFIX = "/image"  # a topic's image channel is `<topic>/image` (shared/foxglove_view.py)


class McapLog:
    """Appends messages to an MCAP file; schemas and channels are registered on first use."""

    def __init__(self, path: Path, metadata: dict[str, str] | None = None) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._fh: IO[bytes] = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._fh, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        self._w.start(profile="", library="uvla-recorder")
        if metadata:
            self._w.add_metadata("mission", dict(metadata))
        self._schemas: dict[tuple[str, str], int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}
        self.messages = 0

    def _channel(self, s: Sample) -> int:
        ch = self._channels.get(s.topic)
        if ch is None:
            sid = self._schemas.get((s.schema_name, s.schema_encoding))
            if sid is None:
                sid = self._w.register_schema(s.schema_name, s.schema_encoding, s.schema_data)
                self._schemas[(s.schema_name, s.schema_encoding)] = sid
            ch = self._w.register_channel(s.topic, s.message_encoding, sid)
            self._channels[s.topic] = ch
        return ch

    def write_sample(self, s: Sample) -> None:
        ch = self._channel(s)
        seq = self._seq.get(ch, 0)
        self._seq[ch] = seq + 1
        self._w.add_message(ch, log_time=s.log_ns, publish_time=s.publish_ns, data=s.data, sequence=seq)
        self.messages += 1

    def write(self, topic: str, msg: Message, log_ns: int) -> None:
        """The message on its own JSON channel (its images go on the Foxglove channels)."""
        self.write_sample(own_sample(topic, msg, log_ns))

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
    factory = DecoderFactory()  # caches message classes by schema id: one per file
    decoders: dict[int, Callable[[bytes], Any] | None] = {}
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        if channel.message_encoding == "protobuf":
            if channel.id not in decoders:
                decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            decoder = decoders[channel.id]
            if decoder is None:
                continue
            data = MessageToDict(
                decoder(message.data),
                preserving_proto_field_name=True,
                always_print_fields_with_no_presence=True,
            )
        else:
            data = json.loads(message.data)
        out.append(
            Record(channel.topic, schema.name if schema else "", message.log_time, message.publish_time, data)
        )
    return out


def read_metadata(path: Path) -> dict[str, str]:
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        try:
            for m in reader.iter_metadata():
                if m.name == "mission":
                    return dict(m.metadata)
        except (McapError, EOFError, struct.error):  # a truncated file has no summary section
            return {}
    return {}
