"""The crane's parameters: loaded from a TOML file with units and sources, validated, frozen.

Every leaf of the file is ``{ value = ..., unit = "...", source = "..." }``. Values are converted
to SI here, once; kernels see only the flat SI vector returned by :meth:`CraneParams.vector`.
"""

from __future__ import annotations

import ast
import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from appliance.core.errors import ConfigError
from observers.model import layout as L

#: factor to SI for each unit the parameter file may use
UNITS = {
    "-": 1.0, "m": 1.0, "mm": 1e-3, "kg": 1.0, "kg m^2": 1.0, "m/s^2": 1.0, "N": 1.0,
    "N/m": 1.0, "N s/m": 1.0, "mm/s": 1e-3, "m/s": 1.0, "m^3": 1.0, "Pa": 1.0, "bar": 1e5,
    "MPa": 1e6, "l/min": 1e-3 / 60.0, "m^3/(s Pa)": 1.0, "s": 1.0, "deg": math.pi / 180,
    "deg/s": math.pi / 180, "rad": 1.0, "rad/s": 1.0,
}

#: (section, key, kind) for every value the model needs; kind: "pos" > 0, "nonneg" >= 0,
#: "vec" a 2-vector, "int" a positive integer, "real" any finite number, "text"
SCHEMA = [
    ("model", "gravity", "pos"),
    *[("geometry", k, "vec") for k in ("O1", "A1", "B1", "C2", "D", "O2", "E", "T")],
    ("geometry", "bracket1", "pos"), ("geometry", "bracket2", "pos"),
    ("bodies", "boom_mass", "pos"), ("bodies", "boom_com", "vec"),
    ("bodies", "boom_inertia", "pos"), ("bodies", "jib_mass", "pos"),
    ("bodies", "jib_com", "vec"), ("bodies", "jib_inertia", "pos"),
    ("bodies", "bracket1_mass", "nonneg"), ("bodies", "bracket2_mass", "nonneg"),
    ("cylinders", "bore", "pos"), ("cylinders", "rod", "pos"),
    ("cylinders", "lift_min_length", "pos"), ("cylinders", "lift_stroke", "pos"),
    ("cylinders", "tilt_min_length", "pos"), ("cylinders", "tilt_stroke", "pos"),
    ("cylinders", "end_stop_stiffness", "nonneg"), ("cylinders", "end_stop_damping", "nonneg"),
    ("friction", "coulomb", "nonneg"), ("friction", "static", "nonneg"),
    ("friction", "viscous", "nonneg"), ("friction", "stribeck_velocity", "pos"),
    ("hydraulics", "line_volume_lift", "pos"), ("hydraulics", "line_volume_tilt", "pos"),
    ("hydraulics", "bulk_modulus_oil", "pos"), ("hydraulics", "bulk_modulus_hose", "pos"),
    ("hydraulics", "leakage", "nonneg"), ("hydraulics", "supply_pressure", "pos"),
    ("hydraulics", "tank_pressure", "nonneg"), ("hydraulics", "min_pressure", "nonneg"),
    ("valve", "nominal_flow_lift", "pos"), ("valve", "nominal_flow_tilt", "pos"),
    ("valve", "nominal_pressure_drop", "pos"), ("valve", "laminar_transition", "pos"),
    ("valve", "spool_time_constant", "nonneg"),
    ("sensors", "position_noise", "nonneg"), ("sensors", "position_resolution", "nonneg"),
    ("sensors", "gyro_noise", "nonneg"), ("sensors", "gyro_bias", "nonneg"),
    ("sensors", "pressure_noise", "nonneg"), ("sensors", "pressure_bias", "nonneg"),
    ("sensors", "pressure_full_scale", "pos"), ("sensors", "pressure_bits", "int"),
]

DEFAULT_FILE = "patu655.toml"
#: the optional calibration (``boomstate tare``): the jib's mass beyond bodies.jib_mass, at its
#: centre of mass, found from what the empty crane reads as payload; negative for a jib lighter
#: than its model (the jib's mass is the model's largest stated uncertainty, +-10 %)
TARE_KEY = "calibration.jib_mass_offset"
#: a tare beyond this share of the jib's own mass is no model correction (a load was held)
MAX_TARE_SHARE = 0.5


@dataclass(frozen=True)
class CraneParams:
    """The crane's parameters in SI units, keyed ``"section.key"``; immutable.

    ``payload_kg`` is a mass at the tip point T, folded into the jib by the parallel-axis rule.
    The observer model always uses the nominal crane (no payload). A tared crane's file adds
    ``calibration.jib_mass_offset`` (:data:`TARE_KEY`): the jib's mass as this crane has it,
    measured with the grapple empty.
    """

    values: dict[str, float | tuple[float, float]]
    sources: dict[str, str]
    origin: str
    payload_kg: float = 0.0
    _vector: np.ndarray = field(default=None, repr=False, compare=False)

    def __getitem__(self, key: str):
        return self.values[key]

    def with_payload(self, payload_kg: float) -> CraneParams:
        """The same crane carrying ``payload_kg`` at the tip point T."""
        if not (payload_kg >= 0 and math.isfinite(payload_kg)):
            raise ConfigError(f"payload must be a finite mass >= 0 kg, got {payload_kg!r}")
        return replace(self, payload_kg=float(payload_kg), _vector=None)

    @property
    def tare_kg(self) -> float:
        """The calibration's jib mass offset (kg); 0 for an untared crane."""
        return float(self.values.get(TARE_KEY, 0.0))

    def with_tare(self, tare_kg: float, source: str) -> CraneParams:
        """The same crane with its calibration's jib mass offset set to ``tare_kg``."""
        values, sources = dict(self.values), dict(self.sources)
        values[TARE_KEY], sources[TARE_KEY] = float(tare_kg), source
        out = replace(self, values=values, sources=sources, _vector=None)
        _validate(out)
        return out

    def with_values(self, **changes: float) -> CraneParams:
        """A copy with some values replaced; keys are ``section__key`` (SI units)."""
        new = dict(self.values)
        for k, v in changes.items():
            key = k.replace("__", ".")
            if key not in new:
                raise ConfigError(f"unknown parameter {key!r}")
            new[key] = v
        out = replace(self, values=new, _vector=None)
        _validate(out)
        return out

    def vector(self) -> np.ndarray:
        """The flat float64 parameter vector the kernels take (layout in kernels/layout.py)."""
        if self._vector is None:
            object.__setattr__(self, "_vector", _build_vector(self))
        return self._vector.copy()

    def as_metadata(self) -> dict[str, str]:
        """All values (SI) and the payload, as strings, for a recording's metadata record."""
        out = {k: repr(v) for k, v in sorted(self.values.items())}
        out["payload_kg"] = repr(self.payload_kg)
        out["origin"] = self.origin
        return out


def params_from_metadata(meta: dict[str, str], origin: str) -> CraneParams:
    """The parameters a recording's metadata holds (:meth:`CraneParams.as_metadata`: every value
    as its repr, so the vector is the recorded one to the bit); ConfigError names a missing or
    unreadable value."""
    values: dict[str, float | tuple[float, float]] = {}
    keys = [f"{sec}.{key}" for sec, key, _ in SCHEMA] + ([TARE_KEY] if TARE_KEY in meta else [])
    for name in keys:
        try:
            v = ast.literal_eval(meta[name])
        except KeyError:
            raise ConfigError(f"{origin}: the recorded crane has no '{name}'") from None
        except (ValueError, SyntaxError):
            raise ConfigError(f"{origin}: the recorded crane's '{name}' is not a number: "
                              f"{meta[name]!r}") from None
        if isinstance(v, tuple):
            v = (float(v[0]), float(v[1]))
        elif isinstance(v, int | float) and not isinstance(v, bool):
            v = float(v)
        else:
            raise ConfigError(f"{origin}: the recorded crane's '{name}' is not a number: "
                              f"{meta[name]!r}")
        values[name] = v
    sources = {k: f"recorded ({meta.get('origin', '?')})" for k in values}
    try:
        payload = float(meta.get("payload_kg", "0.0"))
    except ValueError:
        raise ConfigError(f"{origin}: the recorded crane's payload_kg is not a number") from None
    params = CraneParams(values=values, sources=sources,
                         origin=f"{origin} (recorded: {meta.get('origin', '?')})",
                         payload_kg=payload)
    _validate(params)
    return params


def read_toml(path: str | Path | None, shipped: str, package: str = __package__
              ) -> tuple[dict, str]:
    """A TOML file as (document, name for messages); the file ``shipped`` of ``package`` when
    ``path`` is None."""
    if path is None:
        return tomllib.loads(resources.files(package).joinpath(shipped).read_text()), shipped
    origin = str(path)
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{origin}: cannot read: {getattr(e, 'strerror', None) or e}") from e
    try:
        return tomllib.loads(text), origin
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{origin}: not valid TOML: {e}") from e


def load_params(path: str | Path | None = None) -> CraneParams:
    """Load and validate a parameter file (the shipped PATU 655 set when ``path`` is None)."""
    doc, origin = read_toml(path, DEFAULT_FILE)
    values: dict[str, float | tuple[float, float]] = {}
    sources: dict[str, str] = {}
    for section, key, kind in SCHEMA:
        name = f"{section}.{key}"
        values[name], sources[name] = _read_leaf(doc, section, key, kind, origin)
    section, key = TARE_KEY.split(".")
    if key in doc.get(section, {}):
        values[TARE_KEY], sources[TARE_KEY] = _read_leaf(doc, section, key, "real", origin)
    params = CraneParams(values=values, sources=sources, origin=origin)
    _validate(params)
    return params


def _read_leaf(doc: dict, section: str, key: str, kind: str, origin: str):
    name = f"{section}.{key}"
    leaf = doc.get(section, {}).get(key)
    if leaf is None:
        raise ConfigError(f"{origin}: missing parameter '{name}'")
    if not isinstance(leaf, dict) or "value" not in leaf or "unit" not in leaf:
        raise ConfigError(f"{origin}: '{name}' must be a table with 'value', 'unit' and 'source'")
    if not leaf.get("source"):
        raise ConfigError(f"{origin}: '{name}' has no 'source' (write \"assumed\" if it is)")
    unit = leaf["unit"]
    if unit not in UNITS:
        raise ConfigError(f"{origin}: '{name}' has unknown unit {unit!r}")
    scale = UNITS[unit]
    raw = leaf["value"]
    if kind == "vec":
        if (not isinstance(raw, list) or len(raw) != 2
                or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in raw)):
            raise ConfigError(f"{origin}: '{name}' must be a pair of numbers [x, y], got {raw!r}")
        return (float(raw[0]) * scale, float(raw[1]) * scale), leaf["source"]
    if not isinstance(raw, int | float) or isinstance(raw, bool) or not math.isfinite(raw):
        raise ConfigError(f"{origin}: '{name}' must be a finite number, got {raw!r}")
    if kind == "pos" and raw <= 0:
        raise ConfigError(f"{origin}: '{name}' must be > 0, got {raw!r} {unit}")
    if kind == "nonneg" and raw < 0:
        raise ConfigError(f"{origin}: '{name}' must be >= 0, got {raw!r} {unit}")
    if kind == "int" and (not isinstance(raw, int) or raw <= 0):
        raise ConfigError(f"{origin}: '{name}' must be a positive integer, got {raw!r}")
    return float(raw) * scale, leaf["source"]


def _validate(p: CraneParams) -> None:
    """Checks that need several values: cylinders that reach their pins, a closable four-bar."""
    v, origin = p.values, p.origin
    for key in ("bodies.boom_mass", "bodies.jib_mass", "bodies.boom_inertia", "bodies.jib_inertia"):
        if not v[key] > 0:
            raise ConfigError(f"{origin}: '{key}' must be > 0, got {v[key]!r}")
    limit = MAX_TARE_SHARE * v["bodies.jib_mass"]
    if not abs(p.tare_kg) <= limit:
        raise ConfigError(
            f"{origin}: '{TARE_KEY}' must lie within +-{limit:.1f} kg (half the jib's mass), got "
            f"{p.tare_kg:.1f} kg: a larger one is no correction of the model (was the grapple "
            "empty when it was measured?)")
    if v["cylinders.rod"] >= v["cylinders.bore"]:
        raise ConfigError(f"{origin}: 'cylinders.rod' must be smaller than 'cylinders.bore'")
    la = math.dist(v["geometry.A1"], v["geometry.O1"])
    lb = math.hypot(*v["geometry.B1"])
    lo, hi = abs(la - lb), la + lb
    s_min, s_max = v["cylinders.lift_min_length"], v["cylinders.lift_min_length"] + v[
        "cylinders.lift_stroke"]
    if s_min < lo or s_max > hi:
        raise ConfigError(
            f"{origin}: the lift cylinder [{s_min:.4f}, {s_max:.4f}] m cannot reach its pins "
            f"A1, B1, which allow [{lo:.4f}, {hi:.4f}] m: check 'cylinders.lift_min_length' "
            "and 'cylinders.lift_stroke'")
    a = v["geometry.bracket1"]
    dc2 = math.dist(v["geometry.C2"], v["geometry.D"])
    lo, hi = abs(dc2 - a), dc2 + a
    s_min, s_max = v["cylinders.tilt_min_length"], v["cylinders.tilt_min_length"] + v[
        "cylinders.tilt_stroke"]
    if s_min < lo or s_max > hi:
        raise ConfigError(
            f"{origin}: the tilt cylinder [{s_min:.4f}, {s_max:.4f}] m cannot reach its pins "
            f"C2 and F (bracket 1 of {a:.4f} m around D), which allow [{lo:.4f}, {hi:.4f}] m: "
            "check 'cylinders.tilt_min_length' and 'cylinders.tilt_stroke'")
    b = v["geometry.bracket2"]
    c = math.hypot(*v["geometry.E"])
    for s in (s_min, s_max):
        # F from the cylinder length, then the rocker must reach it: |c - b| <= |O2F| <= c + b
        psi = math.acos((a * a + dc2 * dc2 - s * s) / (2 * a * dc2))
        dx, dy = (v["geometry.C2"][0] - v["geometry.D"][0]) / dc2, (
            v["geometry.C2"][1] - v["geometry.D"][1]) / dc2
        fx = v["geometry.D"][0] + a * (math.cos(psi) * dx + math.sin(psi) * dy)
        fy = v["geometry.D"][1] + a * (-math.sin(psi) * dx + math.cos(psi) * dy)
        of = math.dist((fx, fy), v["geometry.O2"])
        if not abs(c - b) <= of <= c + b:
            raise ConfigError(
                f"{origin}: the jib four-bar does not close at tilt length {s:.4f} m: "
                "check 'geometry.bracket1', 'geometry.bracket2', 'geometry.E', 'geometry.D'")


def _build_vector(p: CraneParams) -> np.ndarray:
    v = p.values
    x = np.zeros(L.NP)
    x[L.GRAV] = v["model.gravity"]
    x[L.O1X], x[L.O1Y] = v["geometry.O1"]
    ax, ay = (v["geometry.A1"][0] - v["geometry.O1"][0], v["geometry.A1"][1] - v["geometry.O1"][1])
    bx, by = v["geometry.B1"]
    x[L.LA], x[L.ALPHA] = math.hypot(ax, ay), math.atan2(ay, ax)
    x[L.LB], x[L.BETA] = math.hypot(bx, by), math.atan2(by, bx)
    # gamma = theta1 + (beta - alpha): its cos/sin follow from theta1's without more trig
    x[L.COS_BA], x[L.SIN_BA] = math.cos(x[L.BETA] - x[L.ALPHA]), math.sin(x[L.BETA] - x[L.ALPHA])
    x[L.C2X], x[L.C2Y] = v["geometry.C2"]
    x[L.DX], x[L.DY] = v["geometry.D"]
    x[L.O2X], x[L.O2Y] = v["geometry.O2"]
    x[L.EX], x[L.EY] = v["geometry.E"]
    x[L.CRANK], x[L.COUPLER] = v["geometry.bracket1"], v["geometry.bracket2"]
    x[L.ROCKER] = math.hypot(*v["geometry.E"])
    x[L.DC2] = math.dist(v["geometry.C2"], v["geometry.D"])
    x[L.TX], x[L.TY] = v["geometry.T"]
    # link 1: main boom with both brackets lumped at D (parallel-axis rule)
    mb, (cbx, cby), ib = v["bodies.boom_mass"], v["bodies.boom_com"], v["bodies.boom_inertia"]
    mk = v["bodies.bracket1_mass"] + v["bodies.bracket2_mass"]
    dx, dy = v["geometry.D"]
    m1 = mb + mk
    c1x, c1y = (mb * cbx + mk * dx) / m1, (mb * cby + mk * dy) / m1
    i1 = ib + mb * ((cbx - c1x) ** 2 + (cby - c1y) ** 2) + mk * ((dx - c1x) ** 2 + (dy - c1y) ** 2)
    x[L.M1], x[L.C1X], x[L.C1Y], x[L.I1] = m1, c1x, c1y, i1
    # link 2: jib (its mass as tared: the tare tells its static moment, not its inertia, which
    # stays the model's) plus the payload at T (parallel-axis rule)
    mj, (cjx, cjy), ij = (v["bodies.jib_mass"] + p.tare_kg, v["bodies.jib_com"],
                          v["bodies.jib_inertia"])
    ml, (tx, ty) = p.payload_kg, v["geometry.T"]
    m2 = mj + ml
    c2x, c2y = (mj * cjx + ml * tx) / m2, (mj * cjy + ml * ty) / m2
    i2 = ij + mj * ((cjx - c2x) ** 2 + (cjy - c2y) ** 2) + ml * ((tx - c2x) ** 2 + (ty - c2y) ** 2)
    x[L.M2], x[L.CM2X], x[L.CM2Y], x[L.I2] = m2, c2x, c2y, i2
    bore, rod = v["cylinders.bore"], v["cylinders.rod"]
    x[L.AREA_A] = math.pi / 4 * bore**2
    x[L.AREA_B] = x[L.AREA_A] - math.pi / 4 * rod**2
    x[L.L1MIN], x[L.H1] = v["cylinders.lift_min_length"], v["cylinders.lift_stroke"]
    x[L.L2MIN], x[L.H2] = v["cylinders.tilt_min_length"], v["cylinders.tilt_stroke"]
    x[L.STOP_K], x[L.STOP_C] = v["cylinders.end_stop_stiffness"], v["cylinders.end_stop_damping"]
    x[L.FC], x[L.FS] = v["friction.coulomb"], v["friction.static"]
    x[L.SIGMA2], x[L.VS] = v["friction.viscous"], v["friction.stribeck_velocity"]
    x[L.VH1], x[L.VH2] = v["hydraulics.line_volume_lift"], v["hydraulics.line_volume_tilt"]
    x[L.B_OIL], x[L.B_HOSE] = v["hydraulics.bulk_modulus_oil"], v["hydraulics.bulk_modulus_hose"]
    x[L.LEAK], x[L.PS], x[L.PT] = (v["hydraulics.leakage"], v["hydraulics.supply_pressure"],
                                   v["hydraulics.tank_pressure"])
    x[L.P_MIN] = v["hydraulics.min_pressure"]
    sq = math.sqrt(v["valve.nominal_pressure_drop"])
    x[L.KV1] = v["valve.nominal_flow_lift"] / sq
    x[L.KV2] = v["valve.nominal_flow_tilt"] / sq
    x[L.DP_TR], x[L.TAU_V] = v["valve.laminar_transition"], v["valve.spool_time_constant"]
    return x
