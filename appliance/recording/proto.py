"""The protobuf messages of the appliance's recordings (format 2), their schemas, and a fast
codec for the 1 kHz ones.

Every topic of a format-2 recording has a schema in the file, so Foxglove (or any MCAP tool
with protobuf) decodes it as it is: ``boomstate.Sample`` per decoded sample,
``boomstate.Estimate`` per estimation step, ``boomstate.RawDatagrams`` / ``boomstate.RawCanFrames``
per batch of frames as received (a tenth of a second: a message of its own per frame cost 16
bytes of MCAP message index each, a sixth of the recording).

A Sample and an Estimate hold fixed-size fields only (sfixed64, double, float, fixed32), all
always written, so every such message has the same bytes layout: a numpy structured dtype of
(tag, value) pairs. A block of rows is then encoded, and a topic's messages decoded, as one
array: no per-row Python on the 1 kHz path. Any other valid encoding of the same message (a
tool that drops zero fields, reorders them) is decoded by protobuf itself, field by field.
"""

from __future__ import annotations

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from appliance.core.channels import CHANNELS, STATE_NAMES

PACKAGE = "boomstate"
FILE = "boomstate/recording.proto"
F = descriptor_pb2.FieldDescriptorProto
#: field kind: (protobuf type, wire type, numpy dtype)
KINDS = {"sfixed64": (F.TYPE_SFIXED64, 1, "<i8"), "double": (F.TYPE_DOUBLE, 1, "<f8"),
         "float": (F.TYPE_FLOAT, 5, "<f4"), "fixed32": (F.TYPE_FIXED32, 5, "<u4"),
         "bytes": (F.TYPE_BYTES, 2, None), "string": (F.TYPE_STRING, 2, None)}
REPEATED = "repeated "

#: message name: [(field, kind, description)], field numbers in order from 1
MESSAGES = {
    "Sample": [("t_ns", "sfixed64", "sensor time (ns)"),
               ("seq", "sfixed64", "the sensor frame's sequence number"),
               ("recv_ns", "sfixed64", "receive time, the appliance's monotonic clock (ns)"),
               *[(c, "double", "NaN: absent") for c in CHANNELS]],
    "Estimate": [("t_ns", "sfixed64", "sensor time of the step (ns)"),
                 ("seq", "sfixed64", "the step's sample"),
                 *[(s, "float", "estimate (float32: the CRC proves the float64)")
                   for s in STATE_NAMES],
                 *[(f"sigma_{s}", "float", "standard deviation") for s in STATE_NAMES],
                 ("nis", "float", "normalised innovation squared (NaN: nothing measured)"),
                 ("flags", "fixed32", "observer flags (observers.protocol FLAG_*)"),
                 ("mask", "fixed32", "bit i: measurement channel i used"),
                 ("latency_us", "fixed32", "receipt to estimate"),
                 ("compute_ns", "fixed32", "the step's own time (to 100 ns)"),
                 ("crc", "fixed32", "CRC-32 of the float64 state and covariance"),
                 ("payload_kg", "float", "the payload at the tip (NaN: not estimated)"),
                 ("sigma_payload_kg", "float", "its standard deviation")],
    "PoseReading": [("t_ns", "sfixed64", "sensor time (ns)"),
                    ("theta1", "double", "from s1 (NaN: not read)"),
                    ("theta2", "double", "from s2 (NaN: not read)")],
    "RawDatagrams": [("recv_ns", "repeated sfixed64", "receive times (ns, monotonic)"),
                     ("data", "repeated bytes", "the datagrams as received"),
                     ("sender", "repeated string", "host:port of each")],
    "RawCanFrames": [("recv_ns", "repeated sfixed64", "receive times (ns, monotonic)"),
                     ("id", "repeated fixed32", "arbitration ids"),
                     ("data", "repeated bytes", "payloads"),
                     ("arrival_ns", "repeated sfixed64",
                      "the interface's timestamp of each (ns, its own clock; 0: none)")],
}


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    fd = descriptor_pb2.FileDescriptorProto(name=FILE, package=PACKAGE, syntax="proto3")
    for name, fields in MESSAGES.items():
        m = fd.message_type.add(name=name)
        for number, (field, kind, _) in enumerate(fields, start=1):
            many = kind.startswith(REPEATED)
            m.field.add(name=field, number=number, type=KINDS[kind.removeprefix(REPEATED)][0],
                        label=F.LABEL_REPEATED if many else F.LABEL_OPTIONAL)
    return fd


FILE_DESCRIPTOR = _file_descriptor()
_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(FILE_DESCRIPTOR)
#: message name: its generated class
CLASSES = {name: message_factory.GetMessageClass(_POOL.FindMessageTypeByName(f"{PACKAGE}.{name}"))
           for name in MESSAGES}


def schema_data() -> bytes:
    """The serialised FileDescriptorSet every boomstate schema record carries."""
    return descriptor_pb2.FileDescriptorSet(file=[FILE_DESCRIPTOR]).SerializeToString()


def _varint(v: int) -> bytes:
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        out.append(b | (0x80 if v else 0))
        if not v:
            return bytes(out)


def _layout(name: str) -> tuple[np.dtype, dict[str, bytes]]:
    """The fixed message's structured dtype (tag bytes, value) per field, and the tags."""
    parts, tags = [], {}
    for number, (field, kind, _) in enumerate(MESSAGES[name], start=1):
        _, wire, dtype = KINDS[kind]
        tag = _varint(number << 3 | wire)
        tags[field] = tag
        parts += [(f"_tag_{field}", f"{len(tag)}u1"), (field, dtype)]
    return np.dtype(parts), tags


LAYOUTS = {name: _layout(name) for name in ("Sample", "Estimate")}


def encode_rows(name: str, columns: dict[str, np.ndarray]) -> list[bytes]:
    """One message per row of ``columns`` (each field's values, n rows), all in the fixed
    layout."""
    dtype, tags = LAYOUTS[name]
    n = len(next(iter(columns.values())))
    a = np.empty(n, dtype)
    for field, tag in tags.items():
        a[f"_tag_{field}"] = np.frombuffer(tag, np.uint8)
        a[field] = columns[field]
    data, size = a.tobytes(), dtype.itemsize
    return [data[i:i + size] for i in range(0, n * size, size)]


def decode_rows(name: str, messages: list[bytes]) -> dict[str, np.ndarray]:
    """The fields of ``messages`` as columns: one array copy where every message has the
    fixed layout, protobuf's own parser otherwise; raises ValueError on a message that is
    not one."""
    dtype, tags = LAYOUTS[name]
    fields = list(tags)
    if not messages:
        return {f: np.zeros(0, dtype[f]) for f in fields}
    if all(len(m) == dtype.itemsize for m in messages):
        a = np.frombuffer(b"".join(messages), dtype)
        if all((a[f"_tag_{f}"] == np.frombuffer(t, np.uint8)).all() for f, t in tags.items()):
            return {f: a[f].copy() for f in fields}
    cls = CLASSES[name]
    out = {f: np.zeros(len(messages), dtype[f]) for f in fields}
    for i, data in enumerate(messages):
        m = cls()
        try:
            m.ParseFromString(data)
        except Exception as e:  # protobuf's DecodeError, and what upb raises on garbage
            raise ValueError(f"message {i} is not a {PACKAGE}.{name}: {e}") from None
        for f in fields:
            out[f][i] = getattr(m, f)
    return out
