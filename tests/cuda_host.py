"""The host build of the CUDA particle filter library, for the tests that run its C API on the
CPU: `make` builds it; a test run without `make` builds it here (g++ only, no nvcc)."""

import subprocess

from observers.cuda import binding


def host_library():
    """The path of the host build, made first if it is not there."""
    if not binding.HOST_LIBRARY.exists():
        subprocess.run(["make", "-C", str(binding.HOST_LIBRARY.parents[1]), "host"],
                       check=True, capture_output=True)
    return binding.HOST_LIBRARY
