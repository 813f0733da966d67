"""State observers of the crane and the crane model they share.

``model/`` (parameters, index layouts, geometry and dynamics kernels: the model both filters
and the twin use), ``kernels/`` (the filters' pure numba kernels: UKF, particle filter,
resampling, Philox), ``ukf``, ``pf`` (thin observer classes behind one ``Observer`` protocol,
``protocol``; built by ``factory``), ``cuda/`` (the optional CUDA C particle filter and its
binding), ``tuning`` (observers.toml), ``estimate`` (an observer over a recording's arrays),
``observability`` (what a sensor set can tell: the Gramian and its Cramer-Rao floor).

May import: ``appliance.core`` only, of the rest of the project; never ``drivers`` or ``tui``.
"""
