"""Recordings: the files boomstate reads and writes, and the recorder that writes them live.

``json_mcap`` (samples as JSON MCAP: the twin's and ``convert``'s files), ``block_mcap`` (the
appliance recorder's files), ``recorder`` (the live recorder thread), ``blocks`` (their column
blocks), ``csvfile``, ``estimates`` (estimate tables as CSV or MCAP), ``files`` (open or save
by file name), ``summary`` (``boomstate info``), ``simulation`` (a twin run as a recording);
``json_rows``, ``mcap_scan``, ``csv_splice``: the numba fast paths of the readers and writers.

May import: ``appliance.core``, ``observers`` and ``drivers`` (a simulated recording runs the
twin); not ``appliance.live``, ``replay``, ``bench`` or ``cli``.
"""
