import math

import numpy as np
import pytest

from observers.model import dynamics as m
from observers.model import layout as L
from observers.model.geometry import lift_length, tilt_length
from tests.reference import kinetic_energy, potential_energy

START = (math.radians(15.0), math.radians(-100.0))


def no_friction(p):
    q = p.copy()
    q[L.FC] = q[L.FS] = q[L.SIGMA2] = 0.0
    return q


def test_mass_matrix_at_the_start_posture(p):
    m11, m12, m22, *_ = m.rigid_body(*START, 0.0, 0.0, p)
    assert (m11, m12, m22) == pytest.approx((1997, 204, 146), abs=0.8)


def test_gravity_is_the_gradient_of_the_potential(p):
    h = 1e-6
    for t1, t2 in [(0.1, -1.5), (0.4, -0.7), (-0.2, -2.0)]:
        *_, g1, g2 = m.rigid_body(t1, t2, 0.0, 0.0, p)
        d1 = (potential_energy(t1 + h, t2, p) - potential_energy(t1 - h, t2, p)) / (2 * h)
        d2 = (potential_energy(t1, t2 + h, p) - potential_energy(t1, t2 - h, p)) / (2 * h)
        assert (g1, g2) == pytest.approx((d1, d2), rel=1e-7)


def test_kinetic_energy_from_com_velocities(p):
    t1, t2, w1, w2 = 0.2, -1.3, 0.15, -0.3
    m11, m12, m22, *_ = m.rigid_body(t1, t2, w1, w2, p)
    t = 0.5 * (m11 * w1 * w1 + 2 * m12 * w1 * w2 + m22 * w2 * w2)
    assert t == pytest.approx(kinetic_energy(t1, t2, w1, w2, p), rel=1e-7)


def test_static_forces_known_answer(params):
    # crane-model section 6.1: the Exudyn start posture, absolute jib angle -1.582 deg
    t1, t2 = math.radians(-1.227), math.radians(-1.582 + 1.227)
    f1, f2 = m.holding_forces(t1, t2, params.vector())
    assert f1 == pytest.approx(25.40e3, abs=10)
    assert f2 == pytest.approx(-4.22e3, abs=10)
    p46 = params.with_values(geometry__bracket2=0.46).vector()
    f1, f2 = m.holding_forces(t1, t2, p46)
    assert f2 == pytest.approx(-3.89e3, abs=10)
    assert tilt_length(t2, p46)[0] == pytest.approx(1.0668, abs=1e-4)


def test_holding_pressures_keep_the_model_at_rest(p):
    for t1, t2 in [START, (math.radians(40), math.radians(-60)), (0.0, math.radians(-140))]:
        f1, f2 = m.holding_forces(t1, t2, p)
        pb1, pa2 = 30e5, 30e5
        u = ((f1 + pb1 * p[L.AREA_B]) / p[L.AREA_A], pb1, pa2,
             (pa2 * p[L.AREA_A] - f2) / p[L.AREA_B])
        x = (t1, 0.0, t2, 0.0)
        assert max(map(abs, m.deriv(*x, *u, p))) < 1e-9
        for _ in range(1000):
            x = m.step_scalar(*x, *u, 1e-3, p, m.RK4)
        assert np.allclose(x, (t1, 0.0, t2, 0.0), atol=1e-9)


def energy(x, f1, f2, s0, p):
    t1, w1, t2, w2 = x
    work = f1 * (lift_length(t1, p)[0] - s0[0]) + f2 * (tilt_length(t2, p)[0] - s0[1])
    return kinetic_energy(t1, t2, w1, w2, p) + potential_energy(t1, t2, p) - work


def test_energy_is_conserved_without_friction(p):
    q = no_friction(p)
    u = (60e5, 30e5, 40e5, 60e5)  # off-equilibrium: both booms swing
    f1 = u[0] * q[L.AREA_A] - u[1] * q[L.AREA_B]
    f2 = u[2] * q[L.AREA_A] - u[3] * q[L.AREA_B]
    x = (START[0], 0.0, START[1], 0.0)
    s0 = (lift_length(x[0], q)[0], tilt_length(x[2], q)[0])
    e0 = energy(x, f1, f2, s0, q)
    swing, drift = 0.0, 0.0
    for _ in range(1000):
        x = m.step_scalar(*x, *u, 1e-3, q, m.RK4)
        swing = max(swing, kinetic_energy(x[0], x[2], x[1], x[3], q))
        drift = max(drift, abs(energy(x, f1, f2, s0, q) - e0))
    assert swing > 100.0  # joules: the test exercises real motion
    assert drift < 1e-6 * swing  # finite-difference KE limits this, not the integrator


def test_friction_dissipates(p):
    u = (60e5, 30e5, 40e5, 60e5)
    x_f = x_n = (START[0], 0.0, START[1], 0.0)
    q = no_friction(p)
    for _ in range(300):
        x_f = m.step_scalar(*x_f, *u, 1e-3, p, m.RK4)
        x_n = m.step_scalar(*x_n, *u, 1e-3, q, m.RK4)
    assert kinetic_energy(x_f[0], x_f[2], x_f[1], x_f[3], p) < kinetic_energy(
        x_n[0], x_n[2], x_n[1], x_n[3], p)


@pytest.mark.parametrize("method,order", [(m.EULER, 1), (m.HEUN, 2), (m.RK4, 4)])
def test_step_converges_at_its_order(p, method, order):
    u = (60e5, 30e5, 40e5, 60e5)
    x0 = (START[0], 0.05, START[1], -0.1)
    horizon = 0.064

    def run(dt, meth):
        x = x0
        for _ in range(int(round(horizon / dt))):
            x = m.step_scalar(*x, *u, dt, p, meth)
        return np.array(x)

    ref = run(1e-5, m.RK4)
    errs = [np.abs(run(dt, method) - ref).max() for dt in (4e-3, 2e-3, 1e-3)]
    rates = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(abs(r - order) < 0.3 for r in rates), (errs, rates)


def test_array_step_equals_scalar_step(p):
    x, u, out = np.array([0.2, 0.01, -1.4, 0.02]), np.array([50e5, 31e5, 32e5, 49e5]), np.empty(4)
    m.step(x, u, 1e-3, p, m.HEUN, out)
    assert np.array_equal(out, m.step_scalar(*x, *u, 1e-3, p, m.HEUN))


def test_measurement_function(p):
    x, z = np.array([0.2, 0.01, -1.4, 0.02]), np.empty(4)
    m.measure(x, p, z)
    assert z[L.S1] == lift_length(0.2, p)[0] and z[L.S2] == tilt_length(-1.4, p)[0]
    assert z[L.GYRO1] == 0.01 and z[L.GYRO2] == pytest.approx(0.03)


def test_derived_outputs(p):
    x, u = np.array([0.2, 0.01, -1.4, 0.02]), np.array([50e5, 31e5, 32e5, 49e5])
    out = np.empty(m.ND)
    m.derived(x, u, p, out)
    s1, j1 = lift_length(0.2, p)
    s2, j2 = tilt_length(-1.4, p)
    d = dict(zip(m.DERIVED_NAMES, out, strict=True))
    assert d["stroke1_m"] == pytest.approx(s1 - 0.820) and d["stroke2_m"] == pytest.approx(
        s2 - 1.050)
    assert d["stroke1_rate_mps"] == pytest.approx(j1 * 0.01)
    assert d["stroke2_rate_mps"] == pytest.approx(j2 * 0.02)
    assert d["force1_n"] == pytest.approx(50e5 * p[L.AREA_A] - 31e5 * p[L.AREA_B])
    assert d["force2_n"] == pytest.approx(32e5 * p[L.AREA_A] - 49e5 * p[L.AREA_B])
    assert 3.0 < d["tip_x_m"] < 5.0
