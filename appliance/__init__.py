"""boomstate: a virtual-sensor appliance for hydraulically actuated cranes.

``appliance`` is the composition root: it wires the drivers, the observers and the terminal UI
into the live appliance, its recordings, replay, benchmarks and the ``boomstate`` command.

- ``core/``: the vocabulary every package shares (channels and dtypes, errors, the ring, the
  control protocol and its typed messages, the jit decorator); imports nothing else of the
  project, and is the only part of ``appliance`` that drivers, observers and tui import.
- ``live/``: the running appliance (loop, runtime wiring, control server, outputs, watchdog).
- ``recording/``: recording files (readers, writers, CSV, summaries) and the recorder.
- ``replay/``: recordings and the twin played through the live path.
- ``bench/``: ``boomstate bench``.  ``cli/``: the ``boomstate`` command, one module a command.
- ``config.py``: the appliance's one configuration tree (defaults < TOML file < flags).

The packages other than ``core`` may import anything of the project.
"""

__version__ = "0.1.0"
