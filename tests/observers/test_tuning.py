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
    ("payload_angles_measured_kg2_per_s = 3.0e2", "payload_angles_measured_kg2_per_s = -3",
     r"'ukf\.augment\.process_noise\.payload_angles_measured_kg2_per_s' must be >= 0"),
    ("q_omega2_angles_measured_rad2_per_s3 = 3.0e-4",
     "q_omega2_angles_measured_rad2_per_s3 = \"low\"",
     r"'ukf\.process_noise\.q_omega2_angles_measured_rad2_per_s3' must be a number"),
    ("payload_kg2_per_s = 9.0e4", "payload_kg2_per_s = -1.0",
     r"'ukf\.augment\.payload_step\.payload_kg2_per_s' must be >= 0"),
    ("hold_nis = 5.0", "hold_nis = -1.0",
     r"'ukf\.augment\.payload_step\.hold_nis' must be >= 0"),
    ("clear_nis = 1.2", "clear_nis = 2.5",
     r"\[ukf\.augment\.payload_step\] needs clear_nis < raise_nis"),
    ("[ukf.augment.payload_step]", "[ukf.augment.step]",
     r"missing table \[ukf\.augment\.payload_step\]"),
])
def test_bad_tuning_names_the_key(tmp_path, old, new, message):
    with pytest.raises(ConfigError, match=message):
        load_tuning(edited(tmp_path, old, new))


@pytest.mark.parametrize("old,new,message", [
    ("jump_per_s = 300.0", "jump_per_s = -1.0",
     r"'pf\.augment\.payload_step\.jump_per_s' must be >= 0"),
    ("[pf.augment.payload_step]", "[pf.augment.step]",
     r"missing table \[pf\.augment\.payload_step\]"),
])
def test_bad_particle_filter_tuning_names_the_key(tmp_path, old, new, message):
    from observers.tuning import load_pf_tuning

    with pytest.raises(ConfigError, match=message):
        load_pf_tuning(edited(tmp_path, old, new))


def test_the_payload_step_detectors_settings_reach_both_filters():
    """The shipped tables: the UKF's walk and the particle filter's jumps while raised, the
    window and its levels in the kernels' settings (kernels.mismatch.MC_STEP_*), the jumps'
    rate in the particle filter's qa where both angles are measured (0 elsewhere)."""
    import numpy as np

    from observers.augment import NAMES
    from observers.kernels import mismatch as M
    from observers.kernels.pf_unknowns import QA_STEP_JUMP
    from observers.model.params import load_params
    from observers.pf import ParticleFilter
    from observers.tuning import load_pf_tuning
    from observers.ukf import Ukf

    u, f = load_tuning(), load_pf_tuning()
    assert u.payload_step == (0.05, 2.0, 1.2, 9.0e4) and f.payload_step == (0.05, 2.0, 1.2, 300.0)
    ukf, pf = Ukf(load_params(), u), ParticleFilter(load_params(), f, 64)
    assert list(ukf.mcfg[M.MC_STEP_WEIGHT:M.MC_STEP_Q + 1]) == [0.05, 2.0, 1.2, 9.0]  # (kg/100)^2
    assert list(pf.mcfg[M.MC_STEP_WEIGHT:M.MC_STEP_Q + 1]) == [0.05, 2.0, 1.2, 0.0]
    for mask, jumps in [((1, 1, 1, 1), 300.0), ((1, 1, 0, 0), 300.0), ((0, 1, 1, 0), 0.0),
                        ((0, 0, 1, 1), 0.0), ((0, 1, 1, 1), 0.0), (None, 0.0)]:
        m = None if mask is None else np.array(mask, dtype=bool)
        assert f.aug_noise(NAMES, m)[0][QA_STEP_JUMP] == jumps, mask  # both angles measured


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


def test_the_start_up_schedule_quickens_only_the_walks_of_biases_whose_angle_is_measured():
    """In the first seconds after start the quick walk is quicker still ([pf.augment.start]);
    a slow bias, and every other unknown, walks as it does while the crane runs; a schedule
    of no duration changes nothing."""
    import numpy as np

    from observers.augment import NAMES
    from observers.kernels.pf_unknowns import A_B1, A_B2
    from observers.tuning import load_pf_tuning

    t = load_pf_tuning()
    duration, q_start = t.aug_bias_start
    assert duration == 3.0 and q_start > t.aug_q_bias_angle_measured
    for m in [(1, 1, 1, 1), (1, 0, 1, 1), (0, 1, 1, 1), (0, 0, 1, 1), None]:
        mask = None if m is None else np.array(m, dtype=bool)
        running, start = t.aug_noise(NAMES, mask)[0], t.aug_noise(NAMES, mask, start=True)[0]
        quick = [i for i in (A_B1, A_B2) if running[i] == t.aug_q_bias_angle_measured ** 0.5]
        assert len(quick) == {(1, 1, 1, 1): 2, (1, 0, 1, 1): 1}.get(m, 0), m
        for i in range(running.size):
            assert start[i] == (q_start ** 0.5 if i in quick else running[i]), (m, i)
        off = t.with_values(aug_bias_start=(0.0, q_start))
        assert np.array_equal(off.aug_noise(NAMES, mask, start=True)[0], running), m


def test_the_ukfs_payload_walks_slower_where_both_angles_are_measured():
    """With s1 and s2 measured the payload takes its slower walk, elsewhere (and before a
    sensor set is named) the quicker one; switching sets switches the walk, and 0 in the
    tuning means the quicker one everywhere."""
    import dataclasses

    import numpy as np

    from observers.model.params import load_params
    from observers.ukf import Ukf

    t = load_tuning()
    assert 0 < t.aug_q_payload_angles_measured < t.aug_q[1]
    ukf = Ukf(load_params(), t)

    def walk(mask):
        ukf.use_sensors(np.array(mask, dtype=bool))
        i = 4 + ukf.names.index("payload_kg")
        return ukf.Q[i, i] * ukf.unit[i - 4] ** 2

    for mask, q in [((1, 1, 1, 1), t.aug_q_payload_angles_measured),
                    ((1, 1, 0, 0), t.aug_q_payload_angles_measured), ((0, 1, 1, 0), t.aug_q[1]),
                    ((1, 0, 1, 1), t.aug_q[1]), ((0, 0, 1, 1), t.aug_q[1]),
                    ((1, 1, 1, 0), t.aug_q_payload_angles_measured)]:
        assert walk(mask) == pytest.approx(q), mask
    no_wear = Ukf(load_params(), dataclasses.replace(t, estimate_wear=False))
    no_wear.use_sensors(np.ones(4, dtype=bool))
    names = no_wear.names
    no_wear.use_sensors(np.array([0, 1, 1, 1], dtype=bool))  # the same unknowns, s1 off
    i = 4 + names.index("payload_kg")
    assert no_wear.names == names and no_wear.Q[i, i] * no_wear.unit[i - 4] ** 2 == \
        pytest.approx(t.aug_q[1])
    alike = Ukf(load_params(), dataclasses.replace(t, aug_q_payload_angles_measured=0.0))
    alike.use_sensors(np.ones(4, dtype=bool))
    i = 4 + alike.names.index("payload_kg")
    assert alike.Q[i, i] * alike.unit[i - 4] ** 2 == pytest.approx(t.aug_q[1])


def test_the_ukfs_rates_take_the_lower_noise_where_their_angle_but_not_their_gyro_is_measured():
    """A rate whose angle its cylinder measures (omega1: s1; omega2: s2) and whose gyro is
    not measured (omega1: gyro1; omega2: gyro2, which reads the jib's absolute rate) takes
    q_*_angles_measured; elsewhere, and before a sensor set is named, the default value;
    switching sets switches it, and 0 in the tuning means the default everywhere."""
    import dataclasses

    import numpy as np

    from observers.model.params import load_params
    from observers.ukf import Ukf

    t = load_tuning()
    low1, low2 = t.q_rates_angles_measured
    assert 0 < low1 < t.q[1] and 0 < low2 < t.q[3]
    ukf = Ukf(load_params(), t)
    assert (ukf.Q[1, 1], ukf.Q[3, 3]) == (t.q[1], t.q[3])
    for mask, q in [((1, 1, 0, 0), (low1, low2)), ((1, 1, 1, 1), (t.q[1], t.q[3])),
                    ((1, 1, 1, 0), (t.q[1], low2)), ((1, 1, 0, 1), (low1, t.q[3])),
                    ((0, 1, 1, 0), (t.q[1], low2)), ((1, 0, 0, 1), (low1, t.q[3])),
                    ((0, 0, 1, 1), (t.q[1], t.q[3])), ((0, 1, 0, 0), (t.q[1], low2)),
                    ((1, 0, 1, 1), (t.q[1], t.q[3])), ((1, 1, 0, 0), (low1, low2))]:
        ukf.use_sensors(np.array(mask, dtype=bool))
        assert (ukf.Q[1, 1], ukf.Q[3, 3]) == q, mask
    alike = Ukf(load_params(), dataclasses.replace(t, q_rates_angles_measured=(0.0, 0.0)))
    alike.use_sensors(np.array([1, 1, 0, 0], dtype=bool))
    assert (alike.Q[1, 1], alike.Q[3, 3]) == (t.q[1], t.q[3])
