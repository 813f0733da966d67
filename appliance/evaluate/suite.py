"""The fixed Monte Carlo suite: 36 cranes the observers were not tuned on.

Every run is the 40 s work cycle on the twin with the default sensor models (per-run biases
drawn from the seed), under one combination of:

| axis | values |
|---|---|
| seed | 101, 102, 103 (sensor biases and noise; the perturbation's draw) |
| payload | none; a 250 kg log gripped at 8 s, released at 30 s; one held from the start |
|         | (the filter starts under load), released at 20 s |
| wear | as new; the lift cylinder's friction x3 |
| plant | nominal; masses, inertias, hydraulic constants drawn in their uncertainty |

3 x 3 x 2 x 2 = 36 runs. Each is estimated by each observer with each sensor set.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from drivers.twin.source import TwinSettings

SEEDS = (101, 102, 103)
PAYLOADS = {"none": (), "log 250 kg 8-30 s": ((8.0, 250.0), (30.0, 0.0)),
            "log 250 kg held, 0-20 s": ((0.0, 250.0), (20.0, 0.0))}
WEAR = {"new": (1.0, 1.0), "lift x3": (3.0, 1.0)}
PLANTS = {"nominal": 0.0, "perturbed": 1.0}
#: the sensor sets every observer is judged with
SENSOR_SETS = ("all", "gyro1,s2", "s1,s2", "gyro1,gyro2", "s2,gyro1,gyro2")
#: the paper's RMSE with gyro1,s2 (theta1, theta2, omega2), shown beside ours
PAPER = {"ukf": {"theta1": 0.2174, "theta2": 0.0203, "omega2": 0.1401},
         "pf": {"theta1": 0.2684, "theta2": 0.0212, "omega2": 0.1448}}


@dataclass(frozen=True)
class SuiteRun:
    """One crane of the suite: its name (the axes' values) and the twin's settings."""

    name: str
    settings: TwinSettings

    @property
    def payload_steps(self) -> list[float]:
        """The times of the payload's changes during the run (not a load held from its
        start: there is no time before it to settle back to)."""
        return [t for t, _ in self.settings.payload_schedule
                if 0.0 < t < self.settings.duration_s]


def suite(seeds: tuple[int, ...] = SEEDS, duration_s: float = 40.0) -> list[SuiteRun]:
    """The suite's runs, in a fixed order."""
    out = []
    for seed, (pn, sched), (wn, wear), (plant, k) in itertools.product(
            seeds, PAYLOADS.items(), WEAR.items(), PLANTS.items()):
        settings = TwinSettings(seed=seed, duration_s=duration_s, payload_schedule=sched,
                                friction_scale=wear, perturbation=k)
        out.append(SuiteRun(f"seed {seed}, payload {pn}, wear {wn}, {plant}", settings))
    return out
