"""Foxglove's own message schemas in the recordings: the events as ``foxglove.Log``.

The schemas come from foxglove-schemas-protobuf; their FileDescriptorSet (with the files they
import) goes into the recording, so Foxglove decodes them without knowing boomstate.
"""

from __future__ import annotations

import json

from foxglove_schemas_protobuf.Log_pb2 import Log
from google.protobuf.descriptor_pb2 import FileDescriptorSet


def descriptor_set(message_class) -> bytes:
    """The serialised FileDescriptorSet of a generated protobuf class and its imports."""
    out, seen = FileDescriptorSet(), set()

    def add(fd) -> None:
        for dep in fd.dependencies:
            if dep.name not in seen:
                add(dep)
        if fd.name not in seen:
            seen.add(fd.name)
            fd.CopyToProto(out.file.add())

    add(message_class.DESCRIPTOR.file)
    return out.SerializeToString()


LOG_SCHEMA = descriptor_set(Log)
#: events a person should notice: shown as warnings
WARNING_EVENTS = frozenset({"model_mismatch", "sensor_timeout", "restart", "reset"})


def log_message(event: dict, t_ns: int) -> bytes:
    """An event (as recorded on /events) as a foxglove.Log at sensor time ``t_ns``."""
    name = str(event.get("event", "event"))
    level = Log.WARNING if name in WARNING_EVENTS and event.get("raised", True) else Log.INFO
    text = json.dumps({k: v for k, v in event.items() if k not in ("event", "recv_ns")},
                      default=repr)
    m = Log(level=level, name=name, message=f"{name} {text}")
    m.timestamp.FromNanoseconds(int(t_ns))
    return m.SerializeToString()
