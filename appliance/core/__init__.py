"""The shared vocabulary of boomstate: what drivers, observers, the UI and the appliance all speak.

Channels and dtypes (``channels``), the one error tree (``errors``), the sample ring (``ring``),
the control protocol's framing (``framing``) and typed messages (``messages``), and the one
numba decorator (``jit``).

May import: the standard library, numpy, numba, msgpack. Nothing else of the project (a leaf:
every other package may import it).
"""
