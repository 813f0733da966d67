from pathlib import Path

import pytest

from appliance.core.errors import ConfigError
from observers.tuning import load_tuning
from tests.files import edited_copy

SHIPPED = Path(__file__).resolve().parents[2] / "observers" / "observers.toml"


def edited(tmp_path, old, new):
    return edited_copy(SHIPPED, tmp_path, old, new)


def test_shipped_tuning_loads():
    t = load_tuning()
    assert t.integrator == "euler" and len(t.q) == 4 and t.R()[0, 0] == pytest.approx(1e-8)
    w = t.weights()
    assert w[0] + 8 * w[2] == pytest.approx(1.0)  # the mean weights sum to one


@pytest.mark.parametrize("old,new,message", [
    ('integrator = "euler"', 'integrator = "midpoint"', r"'ukf\.integrator' must be one of"),
    ("q_omega1_rad2_per_s3 = 1.0e-4", "q_omega1_rad2_per_s3 = -1.0",
     r"'ukf\.process_noise\.q_omega1_rad2_per_s3' must be > 0"),
    ("alpha = 1.0", "alpha = 2.0", r"'ukf\.alpha' must be in \(0, 1\]"),
    ("sigma_s1_m = 1.0e-4", "sigma_s1_m = \"small\"",
     r"'ukf\.measurement_noise\.sigma_s1_m' must be a number"),
    ("[ukf.initial_sigma]", "[ukf.initial]", r"missing table \[ukf\.initial_sigma\]"),
    ("[ukf]", "[ukf", "not valid TOML"),
])
def test_bad_tuning_names_the_key(tmp_path, old, new, message):
    with pytest.raises(ConfigError, match=message):
        load_tuning(edited(tmp_path, old, new))
