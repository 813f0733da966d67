"""Sensor sources: each reads one kind of input into the sample ring.

``base`` (what every source shares: thread, stop, counters, sequence bookkeeping), ``udp/``
(msgpack datagrams), ``canbus/`` (python-can frames through the DBC layout), ``twin/`` (the
digital twin: plant, work cycle, sensor models), ``replay`` (recorded frames as a live source).

May import: ``appliance.core``; the twin also imports the crane model (``observers.model``),
so that the physics exist once. Never the rest of ``observers``, ``tui`` or of ``appliance``.
"""
