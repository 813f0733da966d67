import math

import numpy as np
import pytest

from observers.model import geometry as g
from observers.model import layout as L
from tests.reference import fourbar_points, rot

LIFT_RANGE = np.radians(np.linspace(-24.3, 91.5, 2001))
TILT_RANGE = np.radians(np.linspace(-170.0, -1.4, 2001))


def test_lift_round_trip_across_the_stroke(p):
    err = [abs(g.lift_angle(g.lift_length(t, p)[0], p) - t) for t in LIFT_RANGE]
    assert max(err) < 1e-12


def test_tilt_round_trip_across_the_range(p):
    err = [abs(g.tilt_angle(g.tilt_length(t, p)[0], p) - t) for t in TILT_RANGE]
    assert max(err) < 1e-12


@pytest.mark.parametrize("fn,grid", [(g.lift_length, LIFT_RANGE), (g.tilt_length, TILT_RANGE)])
def test_moment_arm_equals_finite_difference(p, fn, grid):
    h = 1e-6
    for t in grid[::50]:
        fd = (fn(t + h, p)[0] - fn(t - h, p)[0]) / (2 * h)
        assert fn(t, p)[1] == pytest.approx(fd, rel=1e-7, abs=1e-9)


def test_four_bar_closes(p):
    for t in TILT_RANGE[::25]:
        ex, ey, fx, fy, _ = g.fourbar(t, p)
        e, f = np.array([ex, ey]), np.array([fx, fy])
        assert np.linalg.norm(f - [p[L.DX], p[L.DY]]) == pytest.approx(p[L.CRANK], abs=1e-12)
        assert np.linalg.norm(f - e) == pytest.approx(p[L.COUPLER], abs=1e-12)
        assert np.linalg.norm(e - [p[L.O2X], p[L.O2Y]]) == pytest.approx(p[L.ROCKER], abs=1e-12)
        # F is the brute-force solution on the left of D->E (above the boom)
        e_ref, f_left, _ = fourbar_points(t, p)
        assert np.allclose(e, e_ref, atol=1e-12) and np.allclose(f, f_left, atol=1e-12)


def test_crank_rate_ratio_by_finite_difference(p):
    h = 1e-7
    d = np.array([p[L.DX], p[L.DY]])
    for t in TILT_RANGE[::100]:
        fa = np.array(g.fourbar(t - h, p)[2:4]) - d
        fb = np.array(g.fourbar(t + h, p)[2:4]) - d
        dphi = (math.atan2(fb[1], fb[0]) - math.atan2(fa[1], fa[0])) / (2 * h)
        assert g.fourbar(t, p)[4] == pytest.approx(dphi, rel=1e-6)


@pytest.mark.parametrize("deg,arm", [(-20, 0.246), (0, 0.307), (20, 0.319), (40, 0.295),
                                     (60, 0.245), (80, 0.177)])
def test_lift_moment_arm_known_answers(p, deg, arm):
    assert g.lift_length(math.radians(deg), p)[1] == pytest.approx(arm, abs=1e-3)


@pytest.mark.parametrize("deg,s2,j2,mu", [(-150, 1.7386, -0.148, 53), (-120, 1.6475, -0.202, 57),
                                          (-90, 1.5261, -0.263, 57), (-60, 1.3736, -0.317, 53),
                                          (-30, 1.2011, -0.332, 46), (-5, 1.0665, -0.269, 37)])
def test_tilt_known_answers(p, deg, s2, j2, mu):
    t = math.radians(deg)
    s, j = g.tilt_length(t, p)
    assert s == pytest.approx(s2, abs=1e-4)
    assert j == pytest.approx(j2, abs=1.5e-3)
    assert math.degrees(g.transmission_angle(t, p)) == pytest.approx(mu, abs=0.6)


def test_stroke_ends_map_to_the_spec_angles(p):
    assert math.degrees(g.lift_angle(0.820, p)) == pytest.approx(-24.4, abs=0.05)
    assert math.degrees(g.lift_angle(1.355, p)) == pytest.approx(91.5, abs=0.05)
    assert math.degrees(g.tilt_angle(1.050, p)) == pytest.approx(-1.4, abs=0.05)


def test_unreachable_lengths_give_nan(p):
    assert math.isnan(g.lift_angle(2.0, p))
    assert math.isnan(g.tilt_angle(0.5, p))
    assert math.isnan(g.lift_angle(math.nan, p))


def test_tip_position(p):
    t1, t2 = 0.3, -1.2
    o1 = np.array([p[L.O1X], p[L.O1Y]])
    want = (o1 + rot(t1) @ [p[L.O2X], p[L.O2Y]] + rot(t1 + t2) @ [p[L.TX], p[L.TY]])
    assert np.allclose(g.tip_position(t1, t2, p), want, atol=1e-14)
    out = np.empty((1, 2))
    g.tip_path(np.array([t1]), np.array([t2]), p, out)
    assert np.allclose(out[0], want, atol=1e-14)


def test_angle_readouts_invert_lengths(p):
    t1, t2 = np.radians([-10.0, 5.0, 25.0]), np.radians([-100.0, -60.0, -37.0])
    s1 = np.array([g.lift_length(t, p)[0] for t in t1])
    s2 = np.array([g.tilt_length(t, p)[0] for t in t2])
    s1[1] = np.nan
    out = np.empty((3, 4))
    g.angle_readouts(s1, s2, p, out)
    assert np.allclose(out[[0, 2], 0], t1[[0, 2]], atol=1e-12)
    assert np.allclose(out[:, 1], t2, atol=1e-12)
    assert np.isnan(out[1, 0]) and np.isnan(out[1, 2])
