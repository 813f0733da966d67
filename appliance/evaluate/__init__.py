"""``boomstate evaluate``: observers judged on a Monte Carlo suite of cranes they were not tuned
on (``suite``: seeds x payload schedules x wear x parameter perturbation), with the figures
that say whether an estimate and its sigma can be trusted (``metrics``: RMSE, NEES coverage,
NIS, settling after a payload step, divergences), run on every core (``runner``).

May import: anything of the project but ``cli``.
"""
