import math
from pathlib import Path

import pytest

from appliance.core.errors import ConfigError
from observers.model import layout as L
from observers.model.params import load_params
from tests.files import edited_copy

SHIPPED = Path(__file__).resolve().parents[2] / "observers" / "model" / "patu655.toml"


def edited(tmp_path, old, new):
    return edited_copy(SHIPPED, tmp_path, old, new)


def test_units_are_converted_to_si(params):
    assert params["cylinders.bore"] == pytest.approx(0.1)
    assert params["hydraulics.supply_pressure"] == pytest.approx(16e6)
    assert params["valve.nominal_flow_lift"] == pytest.approx(24e-3 / 60)
    assert params["sensors.gyro_noise"] == pytest.approx(math.radians(0.1))


def test_every_value_states_a_source(params):
    assert all(params.sources[k].strip() for k in params.values)


def test_derived_vector_matches_the_spec(p):
    # crane-model section 3.1, 4.1, 4.5
    assert p[L.LA] == pytest.approx(1.0720, abs=1e-4)
    assert math.degrees(p[L.ALPHA]) == pytest.approx(-75.96, abs=0.01)
    assert p[L.LB] == pytest.approx(0.3202, abs=1e-4)
    assert math.degrees(p[L.BETA]) == pytest.approx(-19.14, abs=0.01)
    assert p[L.ROCKER] == pytest.approx(0.2585, abs=1e-4)
    assert p[L.DC2] == pytest.approx(1.4429, abs=1e-4)
    assert p[L.M1] == pytest.approx(163.08, abs=0.01)
    assert (p[L.C1X], p[L.C1Y]) == pytest.approx((1.403, 0.048), abs=1e-3)
    assert p[L.I1] == pytest.approx(103.6, abs=0.1)
    assert p[L.AREA_A] == pytest.approx(7.854e-3, rel=1e-4)
    assert p[L.AREA_B] == pytest.approx(5.391e-3, rel=1e-3)
    assert p[L.KV1] == pytest.approx(2.138e-7, rel=1e-3)
    assert p[L.KV2] == pytest.approx(4.009e-7, rel=1e-3)


def test_payload_is_folded_into_the_jib(params):
    p0, p2 = params.vector(), params.with_payload(200.0).vector()
    assert p2[L.M2] == pytest.approx(p0[L.M2] + 200.0)
    # the COM moves towards the tip point T, the inertia about the new COM grows
    assert p0[L.CM2X] < p2[L.CM2X] < p0[L.TX]
    assert p2[L.I2] > p0[L.I2]
    assert p2[L.M1] == p0[L.M1]


def test_params_are_frozen(params):
    with pytest.raises(AttributeError):
        params.payload_kg = 3.0
    v = params.vector()
    v[0] = -1.0
    assert params.vector()[0] != -1.0


def test_missing_key_names_it(tmp_path):
    f = edited(tmp_path, 'jib_mass = { value = 157.87, unit = "kg", source = "[K-PC] body '
               'TiltBoom+ExtensionBoom" }\n', "")
    with pytest.raises(ConfigError, match=r"patu655\.toml: missing parameter 'bodies\.jib_mass'"):
        load_params(f)


def test_negative_mass_names_the_key(tmp_path):
    f = edited(tmp_path, "boom_mass = { value = 143.66", "boom_mass = { value = -143.66")
    with pytest.raises(ConfigError, match=r"'bodies\.boom_mass' must be > 0"):
        load_params(f)


def test_lift_cylinder_that_cannot_reach_its_pins(tmp_path):
    # one source's 0.585 m stroke passes the geometric maximum of 1.392 m
    f = edited(tmp_path, "lift_stroke = { value = 0.535", "lift_stroke = { value = 0.585")
    with pytest.raises(ConfigError, match=r"lift cylinder .* cannot reach its pins.*lift_stroke"):
        load_params(f)


def test_tilt_cylinder_that_cannot_reach(tmp_path):
    f = edited(tmp_path, "tilt_stroke = { value = 0.780", "tilt_stroke = { value = 0.95")
    with pytest.raises(ConfigError, match=r"tilt cylinder .* cannot reach"):
        load_params(f)


def test_four_bar_that_cannot_close(tmp_path):
    f = edited(tmp_path, "bracket2 = { value = 0.480", "bracket2 = { value = 0.05")
    with pytest.raises(ConfigError, match=r"four-bar does not close"):
        load_params(f)


@pytest.mark.parametrize("old,new,message", [
    ('unit = "kg", source = "[K-EX]/[K-PC] CAD" }', 'unit = "lb", source = "x" }',
     r"'bodies\.boom_mass' has unknown unit 'lb'"),
    ('value = 9.81, unit = "m/s^2", source = "standard gravity (rounded)"',
     'value = 9.81, unit = "m/s^2", source = ""', r"'model\.gravity' has no 'source'"),
    ("O1 = { value = [-0.0900, 1.4261]", "O1 = { value = [-0.0900]",
     r"'geometry\.O1' must be a pair"),
    ("bore = { value = 100.0", 'bore = { value = "wide"', r"'cylinders\.bore' must be a finite"),
    ("[geometry]", "[geometry", r"not valid TOML"),
])
def test_bad_values_name_the_key(tmp_path, old, new, message):
    with pytest.raises(ConfigError, match=message):
        load_params(edited(tmp_path, old, new))


def test_unreadable_file(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml: cannot read"):
        load_params(tmp_path / "nope.toml")
