"""The tare: what the empty crane reads as a payload at the tip, measured over a work cycle with
the grapple empty, and kept in the crane's parameter file as its calibration, the jib's mass as
this crane has it (``[calibration] jib_mass_offset``, ``boomstate tare``).

The payload is the filter's reading of a torque on the jib that its model does not explain. On a
crane whose own masses differ from the model's (the jib's is known to +-10 %: 16 kg) the empty
crane reads as carrying something, -12 to +13 kg at the tip on the evaluation suite's perturbed
plants, and a log's estimate carries that offset. The tare is the jib's mass that makes the
model read the empty cycle as empty: a jib mass error acts on both joints as the jib does,
where a point at the tip that balanced joint 2 would misplace joint 1's share (the jib's mass
also hangs at the boom's tip), and the angle that only joint 1's balance pins (s1 unmeasured)
would take it up.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from appliance.core.channels import MEASUREMENT_CHANNELS, format_sensor_set
from appliance.core.errors import ConfigError, RecordingError
from observers.estimate import estimate
from observers.factory import make_observer
from observers.model import params as crane_params
from observers.model.params import MAX_TARE_SHARE, TARE_KEY, CraneParams, load_params

#: the reading starts this long after the recording's start (the filter's payload settling)
SETTLE_S = 3.0
#: the least length of the reading after that (a work cycle's poses, not one)
MIN_READING_S = 10.0


@dataclass(frozen=True)
class Tare:
    """One tare measurement: the first reading (the median payload over the cycle, kg at the
    tip, with the crane's tare before in the model), the jib mass offset found (``tare_kg``),
    the offset before, and the tared model's own reading of the same cycle (its median, 10th
    and 90th percentiles: what the tare leaves), the filter's median sigma, the passes, the
    seconds read, the sensors."""

    reading_kg: float
    tare_kg: float
    previous_kg: float
    residual_kg: float
    p10_kg: float
    p90_kg: float
    sigma_kg: float
    passes: int
    seconds: float
    sensors: str

    def as_dict(self) -> dict:
        return asdict(self)


#: the tare is refined until the tared model reads the cycle within this (kg at the tip)
RESIDUAL_KG = 0.2
MAX_PASSES = 8
#: the first pass's step from a reading (kg at the tip) to the jib's mass (kg): a jib 1 kg
#: heavier reads as about 0.5 kg at the tip with all four sensors (the filter fuses joint 2's
#: balance, where 1 kg at the jib's centre is 0.33 kg at the tip, with joint 1's, where the
#: jib also hangs at the boom's tip: 0.7); the secant through the passes does the rest
FIRST_STEP = 2.0


def _read(sensors, have, keep, crane, tuning_path):
    obs = make_observer("ukf", tuning_path=tuning_path, params=crane)
    got = estimate(obs, sensors, have).unknown("payload_kg")
    if got is None:
        raise ConfigError("the UKF did not estimate the payload (its tuning's [ukf.augment] "
                          "mode is 'off'?): the tare is the payload's reading")
    return got[0][keep], got[1][keep]


def measure_tare(sensors: np.ndarray, params: CraneParams,
                 tuning_path: Path | str | None = None) -> Tare:
    """The tare of a crane from sensor rows (SENSOR_DTYPE) of a cycle with the grapple empty:
    the UKF with every measured channel the rows hold (both cylinder positions needed: the
    payload is read from the torque balance of both joints), from SETTLE_S after the start.
    The jib's mass is moved by FIRST_STEP times the reading, the cycle read again with it, and
    the offset refined by the secant through the last two passes until the tared model reads
    the cycle as empty (within RESIDUAL_KG; after MAX_PASSES the last pass's tare, its residual
    reported)."""
    have = np.array([bool(np.isfinite(sensors[c]).any()) for c in MEASUREMENT_CHANNELS])
    missing = [c for c in ("s1", "s2") if not have[MEASUREMENT_CHANNELS.index(c)]]
    if missing:
        raise RecordingError(f"the tare needs both cylinder positions; the recording has no "
                             f"{' or '.join(missing)} readings")
    t = (sensors["t_ns"] - sensors["t_ns"][0]) * 1e-9
    if t[-1] - SETTLE_S < MIN_READING_S:
        raise RecordingError(f"the tare needs {SETTLE_S + MIN_READING_S:g} s of the empty crane "
                             f"at work; the recording holds {t[-1]:.1f} s")
    keep = t >= SETTLE_S
    limit = MAX_TARE_SHARE * params["bodies.jib_mass"]
    tares, readings = [params.tare_kg], []
    while True:
        crane = params if len(readings) == 0 else params.with_tare(tares[-1], "boomstate tare")
        est, sigma = _read(sensors, have, keep, crane, tuning_path)
        readings.append(float(np.median(est)))
        if abs(readings[-1]) <= RESIDUAL_KG or len(readings) == MAX_PASSES:
            break
        if len(readings) == 1 or readings[-1] == readings[-2]:
            step = FIRST_STEP * readings[-1]
        else:  # the secant: where the last two passes' readings cross zero
            step = -readings[-1] * (tares[-1] - tares[-2]) / (readings[-1] - readings[-2])
        tares.append(tares[-1] + step)
        if not abs(tares[-1]) <= limit:
            raise RecordingError(
                f"the empty crane reads {readings[0]:.1f} kg at the tip (a jib {tares[-1]:+.1f} "
                f"kg off its model): beyond +-{limit:.1f} kg, half the jib's mass, that is no "
                "error of the model: was the grapple empty?")
    return Tare(readings[0], tares[-1], params.tare_kg, readings[-1],
                float(np.percentile(est, 10)), float(np.percentile(est, 90)),
                float(np.median(sigma)), len(readings), float(t[-1] - SETTLE_S),
                format_sensor_set(have))


_TABLE = re.compile(r"^\s*\[([^\]]*)\]")


def without_table(text: str, name: str) -> str:
    """The TOML text less the table ``[name]`` (its header to the next table's)."""
    out, inside = [], False
    for line in text.splitlines(keepends=True):
        m = _TABLE.match(line)
        if m:
            inside = m.group(1).strip() == name
        if not inside:
            out.append(line)
    return "".join(out)


def write_tare(params_path: Path | str | None, out: Path, tare: Tare, source: str) -> None:
    """The parameter file (the shipped one when None) with its calibration's jib mass offset set
    to the tare, written to ``out``: whole, checked by loading it, then renamed over the
    target."""
    if params_path is None:
        text = resources.files(crane_params.__package__).joinpath(
            crane_params.DEFAULT_FILE).read_text()
    else:
        try:
            text = Path(params_path).read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"{params_path}: cannot read: {e}") from e
    section, key = TARE_KEY.split(".")
    text = without_table(text, section).rstrip("\n") + (
        f"\n\n[{section}]\n"
        "# the jib's mass beyond bodies.jib_mass, at its centre of mass (boomstate tare): what\n"
        "# makes the empty crane read as empty, so that the payload reads what is in the grapple\n"
        f"{key} = {{ value = {tare.tare_kg:.2f}, unit = \"kg\", source = {json.dumps(source)} }}\n")
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        tmp.write_text(text)
        got = load_params(tmp)
        if abs(got.tare_kg - round(tare.tare_kg, 2)) > 1e-9:
            raise ConfigError(f"{out}: the written tare reads back as {got.tare_kg} kg")
        os.replace(tmp, out)
    except OSError as e:
        raise ConfigError(f"{out}: cannot write: {e.strerror or e}") from e
    finally:
        tmp.unlink(missing_ok=True)
