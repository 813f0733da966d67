"""The filters' pure numba kernels: the UKF (``ukf``), the particle filter (``pf``, ``pf_run``),
resampling (``resample``) and the counter-based generator (``philox``).

May import: ``appliance.core`` and ``observers.model``.
"""
