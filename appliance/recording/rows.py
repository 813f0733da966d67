"""Format 2 of the appliance's recordings: the loop's column blocks as one protobuf message
per row (appliance.recording.proto), and back.

An Estimate holds the state in float32 (1e-7 relative, far below any sigma), sigma and NIS in
float32 kept to MANTISSA_BITS_2 bits (the dropped bits are noise that zstd cannot compress),
the step's compute time as an integer of ns (a float's noise cost 2 bytes a step), and
the CRC-32 of that step's full-precision state and covariance, so a replay proves it
reproduced the live filter bit for bit (appliance.replay.report.compare). float64 states
took 16 bytes a step more after compression (11.7 against 10 MB a minute in all).
"""

from __future__ import annotations

import zlib

import numpy as np

from appliance.core.channels import CHANNELS, STATE_NAMES
from appliance.recording.blocks import round_mantissa
from appliance.recording.proto import decode_rows, encode_rows

FORMAT = 2
#: sigma and NIS kept to 10 mantissa bits (1/1024 relative; format 1 kept 12): 2 bytes a
#: step less after compression
MANTISSA_BITS_2 = 10
#: the payload's estimate and sigma to 12 and 8 bits (0.06 kg and 0.4 % at 250 kg): both at
#: float32's 23 the recording grew by 0.5 MB a minute, past its 10
PAYLOAD_BITS = (12, 8)
UINT32_MAX = (1 << 32) - 1


def encode_samples(block: dict[str, np.ndarray]) -> list[bytes]:
    """A block of SAMPLE_COLUMNS as Sample messages."""
    v = block["values"]
    return encode_rows("Sample", {"t_ns": block["t_ns"], "seq": block["seq"],
                                  "recv_ns": block["recv_ns"],
                                  **{c: v[:, i] for i, c in enumerate(CHANNELS)}})


def decode_samples(messages: list[bytes]) -> dict[str, np.ndarray]:
    """Sample messages as SAMPLE_COLUMNS."""
    r = decode_rows("Sample", messages)
    return {"recv_ns": r["recv_ns"], "t_ns": r["t_ns"], "seq": r["seq"],
            "values": np.column_stack([r[c] for c in CHANNELS]) if messages
            else np.zeros((0, len(CHANNELS)))}


def step_crcs(x: np.ndarray, P: np.ndarray) -> np.ndarray:  # noqa: N803
    """CRC-32 of each step's float64 state, then covariance."""
    x, P = np.ascontiguousarray(x, np.float64), np.ascontiguousarray(P, np.float64)
    return np.array([zlib.crc32(P[k].tobytes(), zlib.crc32(x[k].tobytes()))
                     for k in range(len(x))], np.uint32)


def encode_estimates(block: dict[str, np.ndarray]) -> list[bytes]:
    """A block of ESTIMATE_COLUMNS as Estimate messages."""
    x, sig = block["x"], block["sigma"].astype(np.float32)
    sig = round_mantissa(sig, MANTISSA_BITS_2)
    nis = round_mantissa(block["nis"].astype(np.float32), MANTISSA_BITS_2)
    return encode_rows("Estimate", {
        "t_ns": block["t_ns"], "seq": block["seq"],
        **{s: x[:, i] for i, s in enumerate(STATE_NAMES)},
        **{f"sigma_{s}": sig[:, i] for i, s in enumerate(STATE_NAMES)},
        "nis": nis, "flags": block["flags"], "mask": block["mask"],
        "latency_us": np.clip(block["latency_us"], 0, UINT32_MAX),
        "compute_ns": np.clip(block["compute_us10"] * 100, 0, UINT32_MAX),
        "crc": step_crcs(x, block["P"]),
        "payload_kg": round_mantissa(block["payload"][:, 0].astype(np.float32),
                                     PAYLOAD_BITS[0]),
        "sigma_payload_kg": round_mantissa(_sigma(block["payload"][:, 1]), PAYLOAD_BITS[1])})


def _sigma(var: np.ndarray) -> np.ndarray:
    """float32 standard deviations; NaN where a variance is negative or NaN."""
    return np.sqrt(np.where(var >= 0.0, var, np.nan)).astype(np.float32)


def decode_estimates(messages: list[bytes]) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Estimate messages as ESTIMATE_COLUMNS (P left out: only its CRC is stored; the payload
    as payload_kg and sigma_payload_kg), and the per-step CRCs."""
    r = decode_rows("Estimate", messages)
    n = len(messages)

    def stack(names, dtype):
        return np.column_stack([r[k] for k in names]).astype(dtype) if n \
            else np.zeros((0, len(names)), dtype)

    cols = {"t_ns": r["t_ns"], "seq": r["seq"],
            "latency_us": r["latency_us"].astype(np.int64),
            "compute_us10": r["compute_ns"].astype(np.int64) // 100,
            "x": stack(STATE_NAMES, np.float64),
            "sigma": stack([f"sigma_{s}" for s in STATE_NAMES], np.float64),
            "nis": r["nis"].astype(np.float64), "flags": r["flags"].astype(np.int64),
            "mask": r["mask"].astype(np.int64),
            "payload_kg": r["payload_kg"].astype(np.float64),
            "sigma_payload_kg": r["sigma_payload_kg"].astype(np.float64)}
    return cols, r["crc"]


def as_stored(block: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """A block as a format-2 recording gives it back: what a replay compares."""
    return decode_estimates(encode_estimates(block))
