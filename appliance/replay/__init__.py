"""Replay: a recording fed through the live appliance's own code path (``session``, with its
report in ``report`` and the terminal UI in ``tui``), and the twin played in real time to a
live appliance (``player``).

May import: anything of the project but ``bench`` and ``cli``.
"""
