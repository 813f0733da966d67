"""``boomstate bench``: the UKF against filterpy (``ukf``), the particle filter (``pf``), the
live appliance (``live``), the CUDA device check (``gpu``); ``stats`` summarises timings.

May import: anything of the project but ``cli``.
"""
