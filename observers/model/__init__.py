"""The crane model: parameters (``params``, TOML with units and sources), the index layouts of
every vector (``layout``), geometry (``geometry``) and the 4-state dynamics and measurement
(``dynamics``), as pure numba kernels.

May import: ``appliance.core``; nothing else of the project (the twin and both filters build
on it).
"""
