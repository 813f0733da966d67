"""What a replay says: its estimates against the recorded ones (bit for bit, the first
difference named), its report, and its estimates written as CSV or MCAP."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from appliance.core.errors import RecordingError
from appliance.recording.blocks import ESTIMATE_COLUMNS, decode_block, encode_block
from appliance.recording.mcap_read import LiveRecording
from appliance.recording.rows import as_stored
from observers.factory import describe_text

#: columns that a replay must reproduce (latency and compute time are the machine's, not
#: the filter's)
COMPARED = ("seq", "t_ns", "x", "sigma", "nis", "flags", "mask")


def compare(rec: LiveRecording, blocks: list[dict], partial: bool = False) -> dict:
    """The replayed blocks, encoded as the recorder of the recording's format would, against
    the recorded ones: the same rows and bytes of every compared column, and the same CRC of
    x and P per block (format 1) or step (format 2). ``partial`` (a file cut off): only the
    steps both hold are compared."""
    if rec.format == 1:
        mine = [decode_block(encode_block(b, ESTIMATE_COLUMNS), ESTIMATE_COLUMNS)
                for b in blocks]
        crcs_mine = [(int(b["seq"][0]), len(b["seq"]), b["crc"]) for b in mine if len(b["seq"])]
    else:
        stored = [as_stored(b) for b in blocks]
        mine = [cols for cols, _ in stored]
        crcs_mine = [(int(s), 1, int(c)) for cols, crc in stored
                     for s, c in zip(cols["seq"], crc, strict=True)]
    compared = COMPARED if rec.format == 1 else COMPARED + ("payload_kg", "sigma_payload_kg")
    got = {k: np.concatenate([b[k] for b in mine]) if mine else np.zeros(0) for k in compared}
    want = {k: rec.estimates[k] for k in compared}
    n = min(len(got["seq"]), len(want["seq"]))
    out = {"recorded_steps": int(len(want["seq"])), "replayed_steps": int(len(got["seq"])),
           "identical": True, "first_difference": None}
    for k in compared:
        a, b = np.ascontiguousarray(got[k][:n]), np.ascontiguousarray(want[k][:n])
        same = (a.view(np.uint8).reshape(n, -1) == b.view(np.uint8).reshape(n, -1)).all(axis=1)
        if not same.all():
            i = int(np.argmin(same))
            out["identical"] = False
            d = out["first_difference"]
            if d is None or i < d["step"]:
                out["first_difference"] = {"step": i, "seq": int(want["seq"][i]), "column": k,
                                           "recorded": np.asarray(b[i]).tolist(),
                                           "replayed": np.asarray(a[i]).tolist()}
    for i, (x, y) in enumerate(zip(crcs_mine, rec.estimate_crcs, strict=False)):
        if x[:2] != y[:2]:  # a block cut short (a truncated file): nothing more to compare
            break
        if x[2] != y[2] and out["identical"]:
            out["identical"] = False
            out["first_difference"] = {"block" if rec.format == 1 else "step": i, "seq": x[0],
                                       "column": "full-precision x or P (CRC)"}
            break
    out["compared_steps"] = n
    if len(got["seq"]) != len(want["seq"]) and out["identical"] and not partial:
        out["identical"] = False
        out["first_difference"] = {"step": n, "column": "number of steps"}
    return out


def format_replay(r: dict) -> str:
    what = "samples" if r["source"] == "samples" else f"{r['source']} frames"
    lines = [f"{r['recording']}: {r['frames']} {what}, {r['steps']} steps, "
             f"observer {describe_text(r['observer_settings'])}, sensors {r['sensors']}",
             f"  read {r['read_s']:.3f} s, replay {r['calc_s']:.3f} s for "
             f"{r['recorded_span_s']:.1f} s recorded ({r['realtime_factor']:.1f}x real time; "
             f"kernel start-up {r['startup_s']:.2f} s before)"]
    c = r.get("compare")
    if c is not None:
        if c["identical"]:
            lines.append(f"  identical: the {c['replayed_steps']} replayed estimates are the "
                         "recorded ones, bit for bit")
        else:
            lines.append(f"  DIFFERENT from the recording: first at {c['first_difference']}")
    return "\n".join(lines)


def write_estimates(out: Path, r: dict) -> None:
    """The replayed estimates as CSV (t_ns, seq, flags, mask, states, sigmas, nis: integers
    first, as the estimate CSV) or as an MCAP column-block topic like the appliance's."""
    e = r["estimates"]
    suffix = out.suffix.lower()
    if suffix == ".csv":
        from appliance.core.channels import STATE_NAMES
        from appliance.recording.estimates import write_blocks_csv

        ints = ["t_ns", "seq", "flags", "mask"]
        floats = [*STATE_NAMES, *(f"sigma_{s}" for s in STATE_NAMES), "nis"]
        if e:
            int_block = np.column_stack([e[k] for k in ints])
            float_block = np.column_stack([e["x"], e["sigma"], e["nis"]])
        else:
            int_block, float_block = np.zeros((0, 4), np.int64), np.zeros((0, 9))
        write_blocks_csv(out, ints, int_block, floats, float_block)
    elif suffix == ".mcap":
        from appliance.recording.recorder import Recorder

        rec = Recorder(out.parent, {"replay": {"of": r["recording"]}}, fsync=False)
        rec.start()
        for k in range(0, len(e.get("seq", [])), 100):
            rec.put("estimates", {n: v[k:k + 100] for n, v in e.items()})
        rec.stop()
        Path(rec.files[-1]).rename(out)
    else:
        raise RecordingError(f"{out}: unknown output type '{out.suffix}' (use .csv or .mcap)")
