"""mcap's Writer with ``add_messages``: many messages of one channel, all of one size (the
recorder's Samples and Estimates), written as one block of records.

mcap's own ``add_message`` builds a record object and packs six fields per message, about
15 us of Python each: at 2,000 messages a second, half the recorder's time. The batch writes
the very same bytes (tests/appliance/test_recorder.py checks a file against add_message's)
through the writer's chunk builder, its message index and statistics (a chunk that passes
the chunk size closes after the batch, not within it; the recorder closes its chunks by
flushing every second, long before its 4 MB). Those are private to
mcap's Writer: where a version lacks them, the batch falls back to add_message.
"""

from __future__ import annotations

import numpy as np
from mcap.records import MessageIndex
from mcap.writer import Writer

MESSAGE_OPCODE = 0x05
#: a Message record's header after the opcode and length: channel id, sequence, log time,
#: publish time
HEADER_BYTES = 2 + 4 + 8 + 8


class BatchWriter(Writer):
    def add_messages(self, channel_id: int, log_times: np.ndarray, data: list[bytes]) -> None:
        """Messages ``data`` on ``channel_id`` at ``log_times`` (ns; published at the same
        time, sequence 0), in order."""
        n = len(data)
        size = len(data[0]) if n else 0
        builder = getattr(self, "_Writer__chunk_builder", None)
        stats = getattr(self, "_Writer__statistics", None)
        if n == 0 or builder is None or stats is None or any(len(d) != size for d in data):
            for t, d in zip(log_times.tolist(), data, strict=True):
                self.add_message(channel_id, log_time=t, publish_time=t, data=d)
            return
        t = np.asarray(log_times, np.uint64)
        rec = np.zeros(n, np.dtype([("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"),
                                    ("log", "<u8"), ("pub", "<u8"), ("data", f"V{size}")]))
        rec["op"], rec["len"], rec["ch"] = MESSAGE_OPCODE, HEADER_BYTES + size, channel_id
        rec["log"] = rec["pub"] = t
        rec["data"] = np.frombuffer(b"".join(data), f"V{size}")
        first = builder.count
        offsets = first + np.arange(n, dtype=np.int64) * rec.dtype.itemsize
        lo, hi = int(t.min()), int(t.max())
        if builder.num_messages == 0:
            builder.message_start_time = lo
        else:
            builder.message_start_time = min(builder.message_start_time, lo)
        builder.message_end_time = max(builder.message_end_time, hi)
        index = builder.message_indices.get(channel_id)
        if not index:
            index = builder.message_indices[channel_id] = MessageIndex(channel_id=channel_id,
                                                                       records=[])
        index.records.extend(zip(t.tolist(), offsets.tolist(), strict=True))
        builder.num_messages += n
        builder.record_writer.write(rec.tobytes())
        stats.message_start_time = lo if stats.message_count == 0 \
            else min(stats.message_start_time, lo)
        stats.message_end_time = max(stats.message_end_time, hi)
        stats.channel_message_counts[channel_id] += n
        stats.message_count += n
        self._Writer__maybe_finalize_chunk()
