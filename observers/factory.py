"""The one place observers are built: by kind from the parameter and tuning files, warmed up, and
named for reports. ``estimate``, the live appliance, replay and the benchmarks all build here."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from appliance.core.channels import MEASUREMENT_CHANNELS, PRESSURE_CHANNELS, SENSOR_DTYPE
from appliance.core.errors import ConfigError
from observers.estimate import prepare
from observers.kernels.consider import pose_posterior
from observers.model.params import CraneParams, load_params
from observers.pf import ParticleFilter
from observers.protocol import Observer
from observers.tuning import PfTuning, UkfTuning, load_pf_tuning, load_tuning
from observers.ukf import Ukf

KINDS = ("ukf", "pf")


def make_observer(kind: str, params_path: Path | str | None = None,
                  tuning_path: Path | str | None = None, particles: int | None = None,
                  seed: int | None = None, backend: str | None = None,
                  params: CraneParams | None = None,
                  tuning: UkfTuning | PfTuning | None = None) -> Observer:
    """The UKF ('ukf') or the particle filter ('pf'), from the parameter and tuning files (the
    shipped ones when None); particles, seed and backend are the particle filter's. ``params``
    (loaded already, e.g. a crane tared in memory) stands for ``params_path``, and ``tuning``
    (the observer's own, loaded already) for ``tuning_path``."""
    if params is not None and params_path is not None:
        raise ConfigError("make_observer takes a parameter file or loaded parameters, not both")
    if tuning is not None and tuning_path is not None:
        raise ConfigError("make_observer takes a tuning file or a loaded tuning, not both")
    params = params if params is not None else load_params(params_path)
    if kind == "ukf":
        if particles is not None or seed is not None or backend is not None:
            raise ConfigError("--particles, --seed and --backend are particle filter options "
                              "(use --observer pf)")
        return Ukf(params, tuning if tuning is not None else load_tuning(tuning_path))
    if kind == "pf":
        t = tuning if tuning is not None else load_pf_tuning(tuning_path)
        return ParticleFilter(params, t, particles, seed, backend)
    raise ConfigError(f"unknown observer {kind!r}: {' or '.join(KINDS)}")


def warm_up(obs: Observer) -> None:
    """Load (or compile) every kernel the whole-run and the per-sample call use, on a small
    copy of the filter, so that neither a timing nor the first live sample pays for it."""
    s = np.zeros(3, dtype=SENSOR_DTYPE)
    s["t_ns"] = [0, 1_000_000, 2_000_000]
    for c in MEASUREMENT_CHANNELS:
        s[c] = np.nan
    s["s1"], s["s2"] = 1.0, 1.5
    for c in PRESSURE_CHANNELS:
        s[c] = 4e6
    probe = obs.probe()
    u_hold, u_now, z, present, dt = prepare(s, np.ones(4, dtype=np.bool_))
    probe.start(z[0], present[0], u_now[0])
    probe.run(u_hold, u_now, z, present, dt)
    probe.step(u_hold[1], z[1], present[1], dt[1])
    # a start with neither angle measured (the gyros alone), on a grid of one point
    grid = np.zeros(1)
    pose_posterior(u_now[0], probe.p, 1.0, 1.0, 1.0, grid, grid, grid, 1.0, np.empty(8))


def describe_text(d: dict) -> str:
    """'ukf', or 'pf (1024 particles, seed 0, systematic resampling, parallel on 2 threads)'
    from an observer's ``describe()``."""
    if d["observer"] != "pf":
        return d["observer"]
    where = (f"on {d.get('device') or 'the GPU'}" if d["backend"] == "cuda" else
             f"on {d['threads']} thread{'s' if d['threads'] > 1 else ''}")
    return (f"pf ({d['particles']} particles, seed {d['seed']}, {d['resampling']} "
            f"resampling, {d['backend']} {where})")
