"""Recordings: the files boomstate reads and writes, and the recorder that writes them live.

``files`` (``open_recording``, the one way in for every reader of a file, and ``save``),
``mcap_read`` (any MCAP file through mcap's own reader, a decoder per encoding),
``json_decode`` (the JSON decoder), ``json_mcap`` (samples as JSON MCAP: the twin's and
``convert``'s files, written, and their fast decoder), ``recorder`` (the live recorder
thread), ``rows``, ``blocks`` (its protobuf rows; format 1's column blocks), ``csvfile``,
``estimates`` (estimate tables as CSV or MCAP), ``summary`` (``boomstate info``),
``simulation`` (a twin run as a recording); ``json_rows``, ``mcap_scan``, ``csv_splice``: the
numba fast paths of the readers and writers.

May import: ``appliance.core``, ``observers`` and ``drivers`` (a simulated recording runs the
twin); not ``appliance.live``, ``replay``, ``bench`` or ``cli``.
"""
