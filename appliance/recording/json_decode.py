"""The JSON decoder of the recording reader: a topic's JSON messages (the twin's ``/sensors``
and ``/truth``, or any tool's JSON messages of the same fields) into a structured array, in one
orjson parse; an error names the message and the field."""

from __future__ import annotations

import operator

import numpy as np
import orjson

from appliance.core.errors import RecordingError


def decode_json_rows(messages: list[bytes], dtype: np.dtype, topic: str,
                     origin: str) -> np.ndarray:
    """One JSON object per message -> rows of ``dtype`` (null -> NaN in a float field)."""
    try:
        rows = orjson.loads(b"[" + b",".join(messages) + b"]")
    except orjson.JSONDecodeError as e:
        raise RecordingError(f"{origin}: {topic} holds a message that is not JSON") from e
    if len(rows) != len(messages):
        raise RecordingError(f"{origin}: {topic} holds a message that is not one JSON object")
    out = np.zeros(len(rows), dtype=dtype)
    ints = [n for n in dtype.names if dtype[n].kind == "i"]
    floats = [n for n in dtype.names if dtype[n].kind == "f"]
    try:
        for names in (ints, floats):
            table = np.array(list(map(operator.itemgetter(*names), rows)),
                             dtype=dtype[names[0]]).reshape(len(rows), len(names))
            for j, n in enumerate(names):
                out[n] = table[:, j]
    except (KeyError, TypeError, ValueError, OverflowError, IndexError):
        _explain(rows, dtype, topic, origin)
        raise RecordingError(f"{origin}: {topic} holds messages of the wrong shape") from None
    return out


def _explain(rows: list, dtype: np.dtype, topic: str, origin: str) -> None:
    """Find the first bad message and field (the slow path, only after a failure)."""
    for i, r in enumerate(rows):
        if not isinstance(r, dict):
            raise RecordingError(f"{origin}: {topic} message {i} is not an object")
        for name in dtype.names:
            if name not in r:
                raise RecordingError(f"{origin}: {topic} message {i} has no field '{name}'")
            x = r[name]
            ok = (isinstance(x, int) and not isinstance(x, bool)
                  and (dtype[name].kind == "f" or -(2**63) <= x < 2**63)
                  or dtype[name].kind == "f" and (x is None or isinstance(x, float)))
            if not ok:
                raise RecordingError(f"{origin}: {topic} message {i} field '{name}' is not a "
                                     f"number: {x!r}")
