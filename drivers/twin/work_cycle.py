"""The scripted 40 s work cycle: open-loop spool commands as trapezoids with 0.4 s ramps."""

import numpy as np

RAMP_S = 0.4
CYCLE_S = 39.992

#: (valve, start s, end s, amplitude); valve 0 = lift, 1 = tilt; +1 = full P->A (extends)
PHASES = (
    (1, 2.0, 7.5, -0.45), (0, 3.0, 8.0, -0.35),     # reach out: jib out, boom down to the log
    (0, 10.5, 16.0, 0.50), (1, 11.5, 16.5, 0.40),   # lift and bring in
    (1, 19.0, 24.0, -0.50), (0, 20.0, 25.0, -0.40),  # second reach
    (0, 27.0, 32.0, 0.40), (1, 27.5, 32.0, 0.40),   # return
    (0, 33.5, 36.5, -0.30), (1, 34.0, 35.5, 0.20),  # fine positioning
)


def trapezoid(t: np.ndarray, t0: float, t1: float, amplitude: float) -> np.ndarray:
    """amplitude * a trapezoid that ramps up over [t0, t0+0.4] and down over [t1-0.4, t1]."""
    up = np.clip((t - t0) / RAMP_S, 0.0, 1.0)
    down = np.clip((t1 - t) / RAMP_S, 0.0, 1.0)
    return amplitude * np.minimum(up, down)


def work_cycle_commands(t_s: np.ndarray) -> np.ndarray:
    """Spool commands (n, 2) in [-1, 1] at times t_s (s); zero outside the phases and after 40 s."""
    t = np.asarray(t_s, dtype=np.float64)
    out = np.zeros((t.shape[0], 2))
    for valve, t0, t1, amp in PHASES:
        out[:, valve] += trapezoid(t, t0, t1, amp)
    return out
