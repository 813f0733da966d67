"""Conditions the twin can run under, so that an observer is judged on cranes it was not tuned
on: a payload schedule (a log gripped and released during the cycle), friction scales per
cylinder (wear), and a plant whose parameters are drawn away from the observer's nominal ones
within their stated uncertainty. A condition is a few keys of a TOML file (``[twin]``), so it
can be named and shared.

The observer always keeps the nominal crane: these change only the plant.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from appliance.core.errors import ConfigError
from observers.model.params import CraneParams, read_toml

#: the stated uncertainty of the plant parameters a perturbation draws (crane-model.md,
#: sections 0 and 5): key -> ("rel", relative sigma) for a normal relative error (cut at two
#: sigma), or ("range", lo, hi) for a value drawn uniformly in [lo, hi] (SI units)
UNCERTAINTY: dict[str, tuple] = {
    "bodies.boom_mass": ("rel", 0.07),          # 143.66 kg (CAD) against 124.6 kg elsewhere
    "bodies.boom_inertia": ("rel", 0.15),
    "bodies.jib_mass": ("rel", 0.10),
    "bodies.jib_inertia": ("range", 60.0, 90.0),  # a copied value in the source; 60 to 90
    "bodies.bracket1_mass": ("rel", 0.10),
    "bodies.bracket2_mass": ("rel", 0.10),
    "hydraulics.bulk_modulus_oil": ("rel", 0.25),  # 1650 MPa; 900 MPa in a newer model
    "hydraulics.bulk_modulus_hose": ("rel", 0.25),
    "hydraulics.line_volume_lift": ("rel", 0.20),
    "hydraulics.line_volume_tilt": ("rel", 0.20),
    "hydraulics.supply_pressure": ("rel", 0.10),
    "valve.nominal_flow_lift": ("rel", 0.15),
    "valve.nominal_flow_tilt": ("rel", 0.15),
}
#: the stream of the perturbation's draws: apart from the sensor models' (seeded by the seed)
PERTURB_STREAM = 0x9E3779B9
MAX_PAYLOAD_KG = 2000.0
#: the [twin] keys a condition file may set (TwinSettings fields)
CONDITION_KEYS = ("seed", "duration_s", "payload_kg", "payload_schedule", "friction_scale",
                  "noise_scale", "bias_scale", "dropout", "spool_lag", "perturbation",
                  "plant_seed")


def perturbed_params(params: CraneParams, scale: float, seed: int) -> CraneParams:
    """The plant's parameters: each of UNCERTAINTY drawn away from ``params`` (the nominal
    crane), ``scale`` times its stated uncertainty (0: the nominal crane itself)."""
    if scale == 0:
        return params
    rng = np.random.default_rng([seed, PERTURB_STREAM])
    changes = {}
    for key, spec in UNCERTAINTY.items():
        nominal = params[key]
        if spec[0] == "rel":
            e = float(np.clip(rng.normal(), -2.0, 2.0))
            value = nominal * (1.0 + scale * spec[1] * e)
        else:  # a range around the nominal value, widened or narrowed by the scale
            lo, hi = spec[1], spec[2]
            value = nominal + scale * (rng.uniform(lo, hi) - nominal)
        changes[key.replace(".", "__")] = max(value, 0.05 * nominal)
    return params.with_values(**changes)


def parse_schedule(text: str) -> tuple[tuple[float, float], ...]:
    """'8:250,30:0' -> ((8.0, 250.0), (30.0, 0.0)): payload steps as (time s, mass kg)."""
    steps = []
    for item in (s.strip() for s in text.split(",") if s.strip()):
        t, sep, kg = item.partition(":")
        try:
            steps.append((float(t), float(kg)))
        except ValueError:
            raise ConfigError(f"payload step {item!r} must be TIME_S:MASS_KG, e.g. 8:250") \
                from None
        if not sep:
            raise ConfigError(f"payload step {item!r} must be TIME_S:MASS_KG, e.g. 8:250")
    return check_schedule(steps)


def check_schedule(steps) -> tuple[tuple[float, float], ...]:
    """Payload steps as a sorted tuple; ConfigError names a bad one."""
    out = []
    for step in steps:
        try:
            t, kg = (float(v) for v in step)
        except (TypeError, ValueError):
            raise ConfigError(f"payload step {step!r} must be [time_s, mass_kg]") from None
        if not (t >= 0 and math.isfinite(t)):
            raise ConfigError(f"payload step at {t!r} s: the time must be >= 0")
        if not 0 <= kg <= MAX_PAYLOAD_KG:
            raise ConfigError(f"payload step at {t:g} s: {kg!r} kg is not in [0, "
                              f"{MAX_PAYLOAD_KG:g}] kg")
        out.append((t, kg))
    times = [t for t, _ in out]
    if len(set(times)) != len(times):
        raise ConfigError("payload steps: two steps at the same time")
    return tuple(sorted(out))


def payload_segments(payload_kg: float, schedule, t_ns: np.ndarray
                     ) -> list[tuple[int, int, float]]:
    """[(first sample, last sample, mass kg)]: the runs of samples with one payload. A step at
    t takes effect from the first sample at or after t (the one before is the last of the
    segment before, where the plant still steps with the old mass)."""
    n = len(t_ns)
    cuts, masses = [0], [payload_kg]
    for t, kg in schedule:
        k = int(np.searchsorted(t_ns, round(t * 1e9)))
        if 0 < k < n and kg != masses[-1]:
            if k == cuts[-1]:
                masses[-1] = kg
            else:
                cuts.append(k)
                masses.append(kg)
        elif k == 0:
            masses[-1] = kg
    ends = [*cuts[1:], n - 1]
    return list(zip(cuts, ends, masses, strict=True))


def payload_at(payload_kg: float, schedule, t_s: np.ndarray) -> np.ndarray:
    """The true payload (kg) at each time of ``t_s``."""
    out = np.full(np.shape(t_s), float(payload_kg))
    for t, kg in schedule:
        out[np.asarray(t_s) >= t] = kg
    return out


def read_condition(path: str | Path) -> dict:
    """The [twin] table of a condition file, checked: TwinSettings keyword arguments."""
    doc, origin = read_toml(path, "")
    extra = set(doc) - {"twin"}
    if extra or not isinstance(doc.get("twin"), dict):
        raise ConfigError(f"{origin}: a condition file holds one [twin] table"
                          + (f" (unknown: {', '.join(sorted(extra))})" if extra else ""))
    table = doc["twin"]
    unknown = set(table) - set(CONDITION_KEYS)
    if unknown:
        raise ConfigError(f"{origin}: [twin] {sorted(unknown)[0]}: unknown key (known: "
                          f"{', '.join(CONDITION_KEYS)})")
    out = dict(table)
    try:
        if "payload_schedule" in out:
            out["payload_schedule"] = check_schedule(out["payload_schedule"])
        if "friction_scale" in out:
            out["friction_scale"] = tuple(float(v) for v in out["friction_scale"])
    except (ConfigError, TypeError, ValueError) as e:
        raise ConfigError(f"{origin}: [twin] {e}") from None
    return out
