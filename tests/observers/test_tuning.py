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
    ("estimate_wear = true", "estimate_wear = 1", r"'ukf\.augment\.estimate_wear' must be true"),
    ("wear_per_s = 1.0e-4", "wear_per_s = -1.0",
     r"'ukf\.augment\.process_noise\.wear_per_s' must be >= 0"),
])
def test_bad_tuning_names_the_key(tmp_path, old, new, message):
    with pytest.raises(ConfigError, match=message):
        load_tuning(edited(tmp_path, old, new))


def test_a_gyro_bias_walks_quickly_only_where_its_angle_is_measured():
    """gyro1's bias takes the quick walk where s1 is measured, gyro2's (the jib's absolute
    rate) where s1 and s2 are; elsewhere, and with no sensor set given, the slow one."""
    import numpy as np

    from observers.augment import NAMES
    from observers.kernels.pf_unknowns import A_B1, A_B2
    from observers.tuning import load_pf_tuning

    t = load_pf_tuning()
    slow, quick = t.aug_q[2] ** 0.5, t.aug_q_bias_angle_measured ** 0.5
    assert quick > 5 * slow
    for mask, b1, b2 in [((1, 1, 1, 1), quick, quick), ((1, 0, 1, 1), quick, slow),
                         ((0, 1, 1, 1), slow, slow), ((0, 0, 1, 1), slow, slow),
                         (None, slow, slow)]:
        qa = t.aug_noise(NAMES, None if mask is None else np.array(mask, dtype=bool))[0]
        assert (qa[A_B1], qa[A_B2]) == pytest.approx((b1, b2)), mask
