"""A fleet worker's allocator keeps the memory a task frees (appliance.core.allocator)."""

import json
import os
import subprocess
import sys

import pytest

#: run in a fresh process started as dask's nanny starts a worker (a 64 KiB trim threshold):
#: the page faults of the third of three 16 MiB arrays, each filled and freed
FAULTS = """
import json, resource, sys
import numpy as np
from appliance.core.allocator import keep_freed_memory
kept = keep_freed_memory() if sys.argv[1] == "kept" else None
for _ in range(3):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    a = np.ones(2 * 1024 * 1024)
    del a
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
print(json.dumps({"kept": kept, "faults": faults}))
"""


def _faults(mode: str) -> dict:
    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "65536"}
    out = subprocess.run([sys.executable, "-c", FAULTS, mode], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out)


@pytest.mark.skipif(not sys.platform.startswith("linux"),
                    reason="not Linux: the machine's C library has no glibc mallopt")
def test_a_freed_block_is_used_again_instead_of_faulted_in_anew():
    fresh, kept = _faults("fresh"), _faults("kept")
    assert kept["kept"] is True
    # 16 MiB faulted in anew each time (numpy asks for huge pages where it can: 520 faults
    # here, 4,096 with small pages alone), against none where the block is kept
    assert fresh["faults"] > 100
    assert kept["faults"] < 10
