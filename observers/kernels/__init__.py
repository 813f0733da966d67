"""Pure numba kernels of the crane model: geometry, dynamics, measurement, derived outputs."""
