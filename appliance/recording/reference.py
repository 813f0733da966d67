"""The reference recording: the twin's 40 s work cycle, seed 1 (`make recording`), which
`bench`, `observability` and `warm` use when given no recording.

A source checkout carries it under recordings/. An installed package does not, so there it is
simulated once into the cache folder (jit.cache_base) and kept: the twin is deterministic, so
the file is the same recording (tests/appliance/test_recording.py checks that a simulation
reproduces the checked-in one).
"""

from __future__ import annotations

import os
from pathlib import Path

from appliance.core.jit import cache_base

NAME = "cycle-40s.mcap"
#: the checked-in copy, where the package runs from its source tree
SOURCE_TREE = Path(__file__).resolve().parents[2] / "recordings" / NAME
SEED, DURATION_S = 1, 40.0


def reference_recording() -> Path:
    """The reference recording's path: the source tree's, else the cached simulation
    (made on first use, written to a temporary name and renamed, so that a process stopped
    half-way leaves no partial file behind)."""
    if SOURCE_TREE.exists():
        return SOURCE_TREE
    path = cache_base() / "recordings" / NAME
    if not path.exists():
        from appliance.recording.files import save
        from appliance.recording.simulation import simulated_recording
        from drivers.twin.source import TwinSettings
        from observers.model.params import load_params

        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{NAME}.{os.getpid()}.mcap")
        try:
            save(tmp, simulated_recording(TwinSettings(seed=SEED, duration_s=DURATION_S),
                                          load_params()))
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
    return path
