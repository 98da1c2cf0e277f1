"""The swarmtrack recording file: an MCAP file (https://mcap.dev) of bus samples; write and read it.

File format (profile ``swarmtrack``, ``format`` 2 in the ``swarmtrack.recording`` metadata), made
so that Foxglove (and any MCAP tool) decodes every channel as it is:
- a JSON data topic (``detections``, ``points``, ``tracks``, ``truth``): one channel per zenoh key,
  topic the exact key, message encoding ``json``, schema ``jsonschema`` (the pydantic JSON schema
  of the message), each message's data the payload exactly as received. The zenoh attachment
  is not stored: replay derives it from the body (``derived_attachment``); the recorder checks,
  sample by sample, that the derived one equals the received one byte for byte;
- every other sample is kept raw, byte-exact: the frames (``<key>``) and any JSON-topic sample
  that does not decode strictly or whose attachment is not the derived one (``<key>/raw``), in
  channels of message encoding ``protobuf`` and schema ``swarmtrack.ZenohSample``
  (``payload`` bytes, ``attachment`` bytes, ``has_attachment`` bool): Foxglove shows their
  fields, replay puts them back as received;
- views (``swarmtrack.role: view`` in the channel metadata): Foxglove's well-known messages
  built from the samples (camera images as ``foxglove.CompressedImage``, boxes as
  ``foxglove.ImageAnnotations``, tracks as a ``foxglove.SceneUpdate``, the rig as
  ``foxglove.FrameTransform`` and ``foxglove.CameraCalibration``; see ``views``), protobuf with
  the schemas foxglove-sdk carries. Replay and ``messages()`` skip them;
- every data channel's metadata holds ``{"key": <key>, "topic": <topic name>}`` and its schema's
  name is the message kind for JSON topics;
- ``log_time``: the receive time (ns since the epoch, monotonic within one recording: the wall
  clock at the start plus monotonic time since), so file order is receive order; a view has its
  sample's; ``publish_time``: the message's capture time (``t`` of a JSON message's attachment,
  ``capture_time_s`` of a FrameHeader; the receive time when the attachment has none);
  ``sequence``: the message's number on its key (raw and JSON channels of one key count together);
- metadata ``swarmtrack.recording`` (rig selector, topics, start time, zenoh version, format) and
  ``swarmtrack.rigs`` (rig id -> the StereoRig JSON its camera served when its first frame was
  recorded), written when the recording is finished.

Format 1 recordings (before Foxglove support) are still read: their channels have message
encoding ``swarmtrack.zenoh.v1`` (``u32 little-endian attachment length`` (0xFFFFFFFF: none),
the attachment bytes, then the payload bytes; see ``pack``/``unpack``).

The topics and their keys are in ``topics``.
"""

from __future__ import annotations

import itertools
import json
import math
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from swarmtrack_shared import schemas

from .topics import JSON_TOPICS, TOPICS, json_schema, parse_topics, topic_model

PROFILE = "swarmtrack"
FORMAT = "2"
MCAP_MAGIC = b"\x89MCAP0\r\n"
MESSAGE_ENCODING = "swarmtrack.zenoh.v1"  # format 1: length-prefixed attachment + payload
JSON_ENCODING = "json"
RAW_ENCODING = "protobuf"
RAW_SCHEMA = "swarmtrack.ZenohSample"
ROLE = "swarmtrack.role"  # channel metadata: "data" (JSON), "raw" or "view"
NO_ATTACHMENT = 0xFFFFFFFF
_PREFIX = struct.Struct("<I")
RECORDING_METADATA = "swarmtrack.recording"
RIGS_METADATA = "swarmtrack.rigs"
COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def _raw_descriptor() -> tuple[bytes, type]:
    """The ``swarmtrack.ZenohSample`` protobuf schema (a FileDescriptorSet) and its message class."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    proto = descriptor_pb2.FileDescriptorProto(name="swarmtrack/zenoh_sample.proto", package="swarmtrack",
                                               syntax="proto3")
    message = proto.message_type.add(name="ZenohSample")
    field = descriptor_pb2.FieldDescriptorProto
    for number, (name, kind) in enumerate((("payload", field.TYPE_BYTES), ("attachment", field.TYPE_BYTES),
                                           ("has_attachment", field.TYPE_BOOL)), start=1):
        message.field.add(name=name, number=number, type=kind, label=field.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(proto)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("swarmtrack.ZenohSample"))
    return descriptor_pb2.FileDescriptorSet(file=[proto]).SerializeToString(), cls


RAW_SCHEMA_DATA, _ZenohSample = _raw_descriptor()


def encode_raw(payload: bytes, attachment: bytes | None) -> bytes:
    """(payload, attachment) -> a ``swarmtrack.ZenohSample`` protobuf message."""
    return _ZenohSample(payload=payload, attachment=attachment or b"",
                        has_attachment=attachment is not None).SerializeToString()


def decode_raw(data: bytes) -> tuple[bytes, bytes | None]:
    sample = _ZenohSample()
    try:
        sample.ParseFromString(data)
    except Exception as exc:  # protobuf's DecodeError
        raise RecordingError(f"malformed raw sample: {exc}") from None
    return sample.payload, (sample.attachment if sample.has_attachment else None)


def _json_object(data: bytes) -> dict | None:
    """``data`` parsed as a JSON object; None when it is not one."""
    try:
        value = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        return None
    return value if isinstance(value, dict) else None


def derived_attachment(topic: str, payload: bytes) -> bytes | None:
    """The attachment ``schemas.encode`` gives the JSON message ``payload`` of ``topic``; None when
    the payload is not such a message."""
    body = _json_object(payload)
    if body is None:
        return None
    return schemas.json_attachment(body.get("schema_version"), topic_model(topic).kind, body.get("seq"),
                                   body.get("capture_time_s"), body.get("producer", ""))


def json_storable(topic: str, payload: bytes, attachment: bytes | None) -> bool:
    """Whether a sample goes to its key's ``json`` channel: it decodes strictly and its attachment
    is exactly the derived one (so replay gives back the same bytes)."""
    if topic not in JSON_TOPICS or attachment is None:
        return False
    try:
        schemas.decode(topic_model(topic), payload, attachment)
    except schemas.DecodeError:
        return False
    return derived_attachment(topic, payload) == attachment


class RecordingError(RuntimeError):
    """A recording that cannot be written or read (missing, truncated, corrupt, foreign)."""


def pack(payload: bytes, attachment: bytes | None) -> bytes:
    """(payload, attachment) -> the MCAP message data of this format."""
    if attachment is None:
        return _PREFIX.pack(NO_ATTACHMENT) + payload
    if len(attachment) >= NO_ATTACHMENT:
        raise ValueError("attachment too large to record")
    return _PREFIX.pack(len(attachment)) + attachment + payload


def unpack(data: bytes) -> tuple[bytes, bytes | None]:
    """MCAP message data -> (payload, attachment); RecordingError when it is malformed."""
    if len(data) < _PREFIX.size:
        raise RecordingError(f"message of {len(data)} bytes is shorter than its length prefix")
    (length,) = _PREFIX.unpack_from(data)
    if length == NO_ATTACHMENT:
        return data[_PREFIX.size:], None
    end = _PREFIX.size + length
    if end > len(data):
        raise RecordingError(f"attachment length {length} runs past the message's {len(data)} bytes")
    return data[end:], data[_PREFIX.size:end]


def capture_time_s(attachment: bytes | None) -> float | None:
    """Capture time from an attachment: ``t`` (JSON messages) or ``capture_time_s`` (frames)."""
    meta = _json_object(attachment) if attachment else None
    if meta is None:
        return None
    value = meta.get("t", meta.get("capture_time_s"))
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    return None


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    key: str
    topic: str
    kind: str  # schema name: the message kind
    receive_time_ns: int
    capture_time_ns: int
    sequence: int  # number of the message on its channel (key), from 0
    payload: bytes
    attachment: bytes | None


# ---- writing --------------------------------------------------------------------------------
class RecordingWriter:
    """Writes one recording file: ``open``, ``add`` each sample in receive order, ``finish``.

    Not thread-safe: one thread writes (the recorder's writer thread).
    """

    def __init__(self, path: str | Path, compression: str = "zstd") -> None:
        if compression not in COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(COMPRESSION)}")
        self.path, self._compression = Path(path), COMPRESSION[compression]
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[tuple[str, str], int] = {}  # (key, role) -> channel id
        self._schema_ids: dict[str, int] = {}  # topic, RAW_SCHEMA or a view schema's name -> schema id
        self._sequences: dict[str, itertools.count] = {}  # key -> its message numbers
        self._views: dict[tuple[str, str], int] = {}  # (view topic, schema name) -> channel id
        self._view_sequences: dict[int, itertools.count] = {}

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    def open(self, metadata: dict[str, str]) -> None:
        """Create the file and write the header and the ``swarmtrack.recording`` metadata."""
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(f"cannot write recording {self.path}: {exc}") from None
        self._writer = Writer(self._file, compression=self._compression)
        self._writer.start(profile=PROFILE, library="swarmtrack")
        self._writer.add_metadata(RECORDING_METADATA, {**metadata, "format": FORMAT})

    def has_channel(self, key: str) -> bool:
        return key in self._sequences

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        if name not in self._schema_ids:
            self._schema_ids[name] = self._writer.register_schema(name, encoding, data)
        return self._schema_ids[name]

    def _channel(self, topic: str, key: str, role: str) -> int:
        if (key, role) not in self._channels:
            if role == "data":
                schema_id = self._schema(topic_model(topic).kind, "jsonschema", json_schema(topic))
                channel_topic, encoding = key, JSON_ENCODING
            else:
                schema_id = self._schema(RAW_SCHEMA, "protobuf", RAW_SCHEMA_DATA)
                channel_topic, encoding = (key if topic == "frames" else f"{key}/raw"), RAW_ENCODING
            self._channels[(key, role)] = self._writer.register_channel(
                channel_topic, encoding, schema_id, {"key": key, "topic": topic, ROLE: role})
        return self._channels[(key, role)]

    def add(self, topic: str, key: str, receive_ns: int, payload: bytes, attachment: bytes | None) -> None:
        """One sample: to its key's ``json`` channel when it may (``json_storable``), else raw."""
        if json_storable(topic, payload, attachment):
            channel, data = self._channel(topic, key, "data"), payload
        else:
            channel, data = self._channel(topic, key, "raw"), encode_raw(payload, attachment)
        sequence = self._sequences.setdefault(key, itertools.count())
        t = capture_time_s(attachment)
        capture_ns = receive_ns if t is None else int(round(t * 1e9))
        self._writer.add_message(channel, log_time=receive_ns, data=data,
                                 publish_time=max(capture_ns, 0), sequence=next(sequence))

    def add_view(self, view, receive_ns: int) -> None:
        """One viewer message (a ``views.ViewMessage``), at its sample's receive time."""
        schema = view.schema
        ident = (view.topic, schema.name)
        if ident not in self._views:
            schema_id = self._schema(schema.name, schema.encoding, schema.data)
            self._views[ident] = self._writer.register_channel(view.topic, view.message_encoding, schema_id,
                                                               {ROLE: "view"})
            self._view_sequences[self._views[ident]] = itertools.count()
        channel = self._views[ident]
        self._writer.add_message(channel, log_time=receive_ns, data=view.data, publish_time=receive_ns,
                                 sequence=next(self._view_sequences[channel]))

    def finish(self, rigs: dict[str, str]) -> None:
        """Write the ``swarmtrack.rigs`` metadata and the summary (indexes); close the file."""
        try:
            self._writer.add_metadata(RIGS_METADATA, rigs)
            self._writer.finish()
        finally:
            self.close()

    def close(self) -> None:
        """Close the file without finishing it (after a failure: readers will call it truncated)."""
        if self._file is not None:
            self._file.close()
        self._file, self._writer = None, None


# ---- reading --------------------------------------------------------------------------------
@dataclass(frozen=True)
class ChannelInfo:
    key: str  # the zenoh key (a view: its topic)
    topic: str  # frames, detections, ...; "" for a view
    kind: str  # the schema's name
    messages: int
    encoding: str = MESSAGE_ENCODING
    role: str = "data"  # data, raw (byte-exact samples) or view (Foxglove messages)


def _role(channel: Channel) -> str:
    if channel.message_encoding == MESSAGE_ENCODING:
        return "data"
    return channel.metadata.get(ROLE, "")


def _kind(channel: Channel, schema: Schema | None) -> str:
    """The message kind of a data channel (a raw channel's schema is the envelope's)."""
    topic = channel.metadata.get("topic", "")
    if _role(channel) == "raw" and topic in TOPICS:
        return topic_model(topic).kind
    return schema.name if schema else ""


def iter_records(handle: IO[bytes]) -> Iterator[object]:
    """The file's records in order, each chunk's CRC checked before its records come out.

    Not the data section's CRC as well (``StreamReader(validate_crcs=True)`` computes both): it
    runs over the same bytes again and is compared only at the end of the file, after every message
    was handed out; for a replay of raw HD frames the second pass cost 3.9 ms a frame.
    """
    for record in StreamReader(handle, emit_chunks=True).records:
        if isinstance(record, Chunk):
            yield from breakup_chunk(record, validate_crc=True)
        else:
            yield record


class RecordingReader:
    """Opens a recording and checks that it is a complete swarmtrack MCAP file.

    Opening reads the header and the summary at the end of the file: a file cut short (a
    recorder killed before it finished) has no summary and is refused here with a clear error;
    corruption inside the data is found while reading messages (chunk CRCs are checked).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingError(f"recording not found: {self.path}")
        self._check_magic()
        try:
            with self.path.open("rb") as handle:
                reader = SeekingReader(handle, validate_crcs=True)
                header = reader.get_header()
                summary = reader.get_summary()
                metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except RecordingError:
            raise
        except Exception as exc:  # any failure to parse the frame of the file means a bad file
            raise RecordingError(f"{self.path} is not a complete MCAP recording (truncated or corrupt?): "
                                 f"{type(exc).__name__}: {exc}") from None
        if header.profile != PROFILE:
            raise RecordingError(f"{self.path} is an MCAP file of profile {header.profile!r}, "
                                 f"not a swarmtrack recording")
        if summary is None:
            raise RecordingError(f"{self.path} has no summary: the recording was not finished (truncated?)")
        self.metadata: dict[str, dict[str, str]] = metadata
        counts = summary.statistics.channel_message_counts if summary.statistics else {}
        self.channels: list[ChannelInfo] = []  # one per key of the bus samples (what replay publishes)
        self.views: list[ChannelInfo] = []  # Foxglove's messages built from them
        for channel_id, channel in sorted(summary.channels.items()):
            schema = summary.schemas.get(channel.schema_id)
            role = _role(channel)
            if role == "view":
                self.views.append(ChannelInfo(channel.topic, "", schema.name if schema else "",
                                              counts.get(channel_id, 0), channel.message_encoding, role))
                continue
            expected = {"data": (MESSAGE_ENCODING, JSON_ENCODING), "raw": (RAW_ENCODING,)}.get(role, ())
            if channel.message_encoding not in expected or (role == "raw" and (schema is None or schema.name != RAW_SCHEMA)):
                raise RecordingError(f"{self.path}: channel {channel.topic!r} has message encoding "
                                     f"{channel.message_encoding!r} (role {role!r}), not one of a swarmtrack "
                                     f"recording ({MESSAGE_ENCODING!r}, {JSON_ENCODING!r}, {RAW_ENCODING!r})")
            key = channel.metadata.get("key", channel.topic)
            info = ChannelInfo(key, channel.metadata.get("topic", ""), _kind(channel, schema),
                               counts.get(channel_id, 0), channel.message_encoding, role)
            previous = next((i for i, c in enumerate(self.channels) if c.key == key), None)
            if previous is None:
                self.channels.append(info)
            else:  # a key's JSON and raw channels are one line: its messages together
                first = self.channels[previous]
                self.channels[previous] = ChannelInfo(key, first.topic, first.kind, first.messages + info.messages,
                                                      first.encoding, "+".join(sorted({first.role, role})))
        self.message_count = summary.statistics.message_count if summary.statistics else 0
        stats = summary.statistics
        self.duration_s = (stats.message_end_time - stats.message_start_time) / 1e9 if stats and stats.message_count else 0.0

    def _check_magic(self) -> None:
        size = self.path.stat().st_size
        with self.path.open("rb") as handle:
            head = handle.read(len(MCAP_MAGIC))
            handle.seek(max(0, size - len(MCAP_MAGIC)))
            tail = handle.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise RecordingError(f"{self.path} is not an MCAP file (it does not start with the MCAP magic)")
        if tail != MCAP_MAGIC or size < 2 * len(MCAP_MAGIC):
            raise RecordingError(f"{self.path} is truncated: it does not end with the MCAP magic "
                                 f"(the recorder did not finish the file, or it was cut short)")

    @property
    def rigs(self) -> dict[str, str]:
        """Rig id -> StereoRig JSON as served by the camera when recording started."""
        return self.metadata.get(RIGS_METADATA, {})

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RecordedMessage]:
        """Every message in file (= receive) order, optionally only some topics."""
        wanted = None if topics is None else set(parse_topics(topics))
        schemas_by_id: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            with self.path.open("rb") as handle:
                for record in iter_records(handle):
                    if isinstance(record, Schema):
                        schemas_by_id[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        channel = channels.get(record.channel_id)
                        if channel is None:
                            raise RecordingError(f"message on unknown channel {record.channel_id}")
                        role = _role(channel)
                        topic = channel.metadata.get("topic", "")
                        if role == "view" or (wanted is not None and topic not in wanted):
                            continue
                        if channel.message_encoding == MESSAGE_ENCODING:
                            payload, attachment = unpack(record.data)
                        elif channel.message_encoding == JSON_ENCODING:
                            payload = record.data
                            attachment = derived_attachment(topic, payload) if topic in JSON_TOPICS else None
                            if attachment is None:
                                raise RecordingError(f"message {record.sequence} on {channel.topic!r} is not "
                                                     f"a {topic} message")
                        else:
                            payload, attachment = decode_raw(record.data)
                        schema = schemas_by_id.get(channel.schema_id)
                        yield RecordedMessage(channel.metadata.get("key", channel.topic), topic,
                                              _kind(channel, schema), record.log_time,
                                              record.publish_time, record.sequence, payload, attachment)
        except RecordingError as exc:
            raise RecordingError(f"{self.path}: {exc}") from None
        except Exception as exc:  # a chunk that fails its CRC or does not decompress: a corrupt file
            raise RecordingError(f"{self.path} is corrupt: {type(exc).__name__}: {exc}") from None
