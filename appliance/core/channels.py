"""The shared vocabulary: column layouts of sensor samples and true states.

A sample's channels are SI: cylinder lengths in m, gyro rates in rad/s, pressures in Pa. An
absent channel (dropout, sensor off) is NaN. Times are integer nanoseconds.
"""

import numpy as np

from appliance.core.errors import ConfigError

MEASUREMENT_CHANNELS = ("s1", "s2", "gyro1", "gyro2")
PRESSURE_CHANNELS = ("p1a", "p1b", "p2a", "p2b")
CHANNELS = MEASUREMENT_CHANNELS + PRESSURE_CHANNELS
CHANNEL_UNITS = {"s1": "m", "s2": "m", "gyro1": "rad/s", "gyro2": "rad/s",
                 "p1a": "Pa", "p1b": "Pa", "p2a": "Pa", "p2b": "Pa"}

#: one row per 1 kHz sample: sensor timestamp, sequence number, every channel
SENSOR_DTYPE = np.dtype([("t_ns", np.int64), ("seq", np.int64)]
                        + [(c, np.float64) for c in CHANNELS])

STATE_NAMES = ("theta1", "omega1", "theta2", "omega2")
STATE_UNITS = {"theta1": "rad", "omega1": "rad/s", "theta2": "rad", "omega2": "rad/s"}

#: the twin's true states at each sample: joint states, chamber pressures, spool commands
TRUTH_DTYPE = np.dtype([("t_ns", np.int64)]
                       + [(s, np.float64) for s in STATE_NAMES]
                       + [(c, np.float64) for c in PRESSURE_CHANNELS]
                       + [("u1", np.float64), ("u2", np.float64)])

DERIVED_NAMES = ("stroke1_m", "stroke2_m", "stroke1_rate_mps", "stroke2_rate_mps",
                 "force1_n", "force2_n", "tip_x_m", "tip_y_m")

#: one row per estimation step: state, its standard deviations, NIS, flags, derived outputs and
#: the innovations of the measured channels (NaN where a channel was not used)
ESTIMATE_DTYPE = np.dtype([("t_ns", np.int64)]
                          + [(s, np.float64) for s in STATE_NAMES]
                          + [(f"sigma_{s}", np.float64) for s in STATE_NAMES]
                          + [("nis", np.float64), ("flags", np.int64)]
                          + [(d, np.float64) for d in DERIVED_NAMES]
                          + [(f"innov_{c}", np.float64) for c in MEASUREMENT_CHANNELS])


def parse_sensor_set(text: str) -> np.ndarray:
    """'gyro1,s2' -> mask of the measurement channels (s1, s2, gyro1, gyro2); 'all', 'none'."""
    text = text.strip()
    if text == "all":
        return np.ones(4, dtype=np.bool_)
    mask = np.zeros(4, dtype=np.bool_)
    if text in ("", "none"):
        return mask
    for name in text.split(","):
        name = name.strip()
        if name not in MEASUREMENT_CHANNELS:
            raise ConfigError(f"unknown sensor {name!r}: choose from "
                              f"{', '.join(MEASUREMENT_CHANNELS)} (or all, none)")
        mask[MEASUREMENT_CHANNELS.index(name)] = True
    return mask


def format_sensor_set(mask: np.ndarray) -> str:
    names = [c for c, on in zip(MEASUREMENT_CHANNELS, mask, strict=True) if on]
    return ",".join(names) if names else "none"
