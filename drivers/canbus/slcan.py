"""python-can's slcan interface with a reader that keeps up with a 1 kHz crane.

python-can's slcan bus reads its serial port one byte per call (pyserial's read(1): a
select and a read each). At the crane's three frames a millisecond, about 66 kB/s of ASCII,
that is most of a core of Python on a small computer, and the reading falls behind once
anything else takes the GIL for a while: the adapter's buffer overruns and cycles are lost
(bench --faults found 60% lost after an adapter came back). This reader takes what has
arrived in one call and splits it at the line ends, so a frame costs a slice, not 22 calls.
"""

from __future__ import annotations

import serial
from can.exceptions import error_check
from can.interfaces.slcan import slcanBus


class BufferedSlcanBus(slcanBus):
    """slcanBus whose ``_read`` reads everything waiting at once (what it returns is the
    same: the next line without its end, or None when ``timeout`` passes without one)."""

    def _read(self, timeout: float | None) -> str | None:
        buf = self._buffer
        deadline = serial.Timeout(timeout)
        while True:
            line = self._take_line()
            if line is not None:
                return line
            port = self.serialPortOrig
            with error_check("Could not read from serial device"):
                data = port.read(max(1, port.in_waiting))
            if data:
                buf.extend(data)
            elif deadline.expired():
                return None

    def _take_line(self) -> str | None:
        buf = self._buffer
        ends = [i for i in (buf.find(self._OK), buf.find(self._ERROR)) if i >= 0]
        if not ends:
            return None
        i = min(ends)
        line = buf[:i + 1].decode(errors="replace")  # with its end, as python-can's own
        del buf[:i + 1]
        return line
