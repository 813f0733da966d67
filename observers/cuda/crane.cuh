// The observer's crane model as __host__ __device__ functions: the same equations, in the same
// order, as observers/kernels/{geometry,model}.py, so that the host build of this file agrees
// with the numba kernels to rounding (the parity tests check 1e-12) and the GPU runs the model
// the CPU particle filter runs.
//
// x = [theta1, omega1, theta2, omega2], u = [p1a, p1b, p2a, p2b] (Pa), p = the parameter vector
// of observers/params.py (indices below; tests/observers/test_cuda_host.py checks them against
// observers/kernels/layout.py).
#pragma once

#include <math.h>
#include <stdint.h>

#ifdef __CUDACC__
#define HD __host__ __device__ __forceinline__
#else
#define HD static inline
#endif

namespace bs {

// parameter vector indices (observers/kernels/layout.py)
enum {
    GRAV, O1X, O1Y, LA, LB, ALPHA, BETA, COS_BA, SIN_BA, C2X, C2Y, DX, DY, O2X, O2Y, EX, EY,
    CRANK, COUPLER, ROCKER, DC2, TX, TY, M1, C1X, C1Y, I1, M2, CM2X, CM2Y, I2, AREA_A, AREA_B,
    L1MIN, H1, L2MIN, H2, STOP_K, STOP_C, FC, FS, SIGMA2, VS, NP_USED
};
enum { EULER = 0, HEUN = 1, RK4 = 2 };
enum { ND = 8 };  // derived outputs (appliance.types.DERIVED_NAMES)
const double PI = 3.14159265358979323846;

struct V4 { double a, b, c, d; };

// ---- geometry (observers/kernels/geometry.py) ----

// lift cylinder length s1 and moment arm J1 from cos, sin of theta1
HD void lift_length_cs(double c1, double s1, const double* p, double* s, double* j) {
    double la = p[LA], lb = p[LB];
    double cg = c1 * p[COS_BA] - s1 * p[SIN_BA];
    double sg = s1 * p[COS_BA] + c1 * p[SIN_BA];
    double len = sqrt(la * la + lb * lb - 2.0 * la * lb * cg);
    *s = len;
    *j = la * lb * sg / len;
}

HD double lift_angle(double s1, const double* p) {
    double la = p[LA], lb = p[LB];
    double c = (la * la + lb * lb - s1 * s1) / (2.0 * la * lb);
    if (c > 1.0 || c < -1.0) return NAN;
    return acos(c) - p[BETA] + p[ALPHA];
}

// jib four-bar: pins E, F and the crank rate ratio; NaNs when it cannot close
HD void fourbar_cs(double c, double s, const double* p, double* ex, double* ey, double* fx,
                   double* fy, double* ratio) {
    double exx = p[O2X] + c * p[EX] - s * p[EY];
    double eyy = p[O2Y] + s * p[EX] + c * p[EY];
    double dx = exx - p[DX], dy = eyy - p[DY];
    double dist = sqrt(dx * dx + dy * dy);
    double ux = dx / dist, uy = dy / dist;
    double a = p[CRANK], b = p[COUPLER];
    double k = (a * a - b * b + dist * dist) / (2.0 * dist);
    double h2 = a * a - k * k;
    if (h2 < 0.0) {
        *ex = *ey = *fx = *fy = *ratio = NAN;
        return;
    }
    double h = sqrt(h2);
    double fxx = p[DX] + k * ux - h * uy;
    double fyy = p[DY] + k * uy + h * ux;
    double cfx = fxx - exx, cfy = fyy - eyy;
    double num = -(eyy - p[O2Y]) * cfx + (exx - p[O2X]) * cfy;
    double den = -(fyy - p[DY]) * cfx + (fxx - p[DX]) * cfy;
    *ex = exx; *ey = eyy; *fx = fxx; *fy = fyy; *ratio = num / den;
}

HD void tilt_length_cs(double c2, double s2, const double* p, double* s, double* j) {
    double ex, ey, fx, fy, ratio;
    fourbar_cs(c2, s2, p, &ex, &ey, &fx, &fy, &ratio);
    double rx = fx - p[C2X], ry = fy - p[C2Y];
    double len = sqrt(rx * rx + ry * ry);
    *s = len;
    *j = ratio * (rx * (-(fy - p[DY])) + ry * (fx - p[DX])) / len;
}

HD double tilt_angle(double s2, const double* p) {
    double a = p[CRANK], b = p[COUPLER], c = p[ROCKER], dc = p[DC2];
    double cp = (a * a + dc * dc - s2 * s2) / (2.0 * a * dc);
    if (cp > 1.0 || cp < -1.0) return NAN;
    double psi = acos(cp);
    double ux = (p[C2X] - p[DX]) / dc, uy = (p[C2Y] - p[DY]) / dc;
    double cs = cos(psi), sn = sin(psi);
    double fx = p[DX] + a * (cs * ux + sn * uy);
    double fy = p[DY] + a * (-sn * ux + cs * uy);
    double ox = fx - p[O2X], oy = fy - p[O2Y];
    double of = sqrt(ox * ox + oy * oy);
    double cc = (c * c + of * of - b * b) / (2.0 * c * of);
    if (cc > 1.0 || cc < -1.0) return NAN;
    double chi = acos(cc);
    cs = cos(chi);
    sn = sin(chi);
    double ex = cs * ox + sn * oy;
    double ey = -sn * ox + cs * oy;
    double th = atan2(ey, ex) - atan2(p[EY], p[EX]);
    if (th > PI) th -= 2.0 * PI;
    else if (th <= -PI) th += 2.0 * PI;
    return th;
}

HD void tip_position(double theta1, double theta2, const double* p, double* x, double* y) {
    double c1 = cos(theta1), s1 = sin(theta1);
    double ox = p[O1X] + c1 * p[O2X] - s1 * p[O2Y];
    double oy = p[O1Y] + s1 * p[O2X] + c1 * p[O2Y];
    double c2 = cos(theta1 + theta2), s2 = sin(theta1 + theta2);
    *x = ox + c2 * p[TX] - s2 * p[TY];
    *y = oy + s2 * p[TX] + c2 * p[TY];
}

// ---- dynamics (observers/kernels/model.py) ----

HD double friction_nominal(double v, const double* p) {
    return p[FC] * tanh(4.0 * v / p[VS]) + p[SIGMA2] * v;
}

// whether joint angle th (j = 0: theta1, 2: theta2) is on its stop and push drives it further
// (dynamics.pushed_into_stop)
HD bool pushed_into_stop(double th, double push, const double* b, int j) {
    return (b[j] < th && th <= b[5 + j] && push < 0.0)
           || (b[6 + j] <= th && th < b[j + 1] && push > 0.0);
}

// derivative of the 4-state model from the angles' cos, sin and moment arms; with the joint
// bounds b (9, start.joint_bounds) a joint at angle th1 (th2) on its stop is held there
// (dynamics.solve_held)
HD V4 deriv_cs(double c1, double s1, double j1, double c2, double s2, double j2, double om1,
               double om2, double pa1, double pb1, double pa2, double pb2, const double* p,
               double th1 = 0.0, double th2 = 0.0, const double* b = nullptr) {
    double aa = p[AREA_A], ab = p[AREA_B];
    double f1 = pa1 * aa - pb1 * ab - friction_nominal(j1 * om1, p);
    double f2 = pa2 * aa - pb2 * ab - friction_nominal(j2 * om2, p);
    // rigid_body_cs
    double m1 = p[M1], m2 = p[M2], g = p[GRAV];
    double ax = p[O2X], ay = p[O2Y];
    double cx = p[CM2X], cy = p[CM2Y];
    double rx = c2 * cx - s2 * cy, ry = s2 * cx + c2 * cy;
    double h = ax * rx + ay * ry;
    double hp = -ax * ry + ay * rx;
    double cc = cx * cx + cy * cy;
    double m22 = p[I2] + m2 * cc;
    double m12 = m22 + m2 * h;
    double m11 = (p[I1] + m1 * (p[C1X] * p[C1X] + p[C1Y] * p[C1Y]) + p[I2]
                  + m2 * (ax * ax + ay * ay + cc + 2.0 * h));
    double k1 = m2 * hp * (2.0 * om1 * om2 + om2 * om2);
    double k2 = -m2 * hp * om1 * om1;
    double cphi = c1 * c2 - s1 * s2, sphi = s1 * c2 + c1 * s2;
    double g2 = m2 * g * (cx * cphi - cy * sphi);
    double g1 = (m1 * g * (p[C1X] * c1 - p[C1Y] * s1) + m2 * g * (ax * c1 - ay * s1) + g2);
    double r1 = j1 * f1 - k1 - g1, r2 = j2 * f2 - k2 - g2;
    double det = m11 * m22 - m12 * m12;
    V4 out = {om1, (m22 * r1 - m12 * r2) / det, om2, (m11 * r2 - m12 * r1) / det};
    if (b) {
        bool held1 = pushed_into_stop(th1, out.b, b, 0);
        if (held1) { out.b = 0.0; out.d = r2 / m22; }
        if (pushed_into_stop(th2, out.d, b, 2)) {
            out.b = held1 ? 0.0 : r1 / m11;
            out.d = 0.0;
        }
    }
    return out;
}

HD V4 deriv(V4 x, const double* u, const double* p) {
    double c1 = cos(x.a), s1 = sin(x.a), c2 = cos(x.c), s2 = sin(x.c);
    double l1, j1, l2, j2;
    lift_length_cs(c1, s1, p, &l1, &j1);
    tilt_length_cs(c2, s2, p, &l2, &j2);
    return deriv_cs(c1, s1, j1, c2, s2, j2, x.b, x.d, u[0], u[1], u[2], u[3], p);
}

HD V4 axpy(V4 x, double h, V4 k) {
    V4 r = {x.a + h * k.a, x.b + h * k.b, x.c + h * k.c, x.d + h * k.d};
    return r;
}

// one discrete step of length dt with the inputs held (model.step_scalar)
HD V4 step(V4 x, const double* u, double dt, const double* p, int method) {
    V4 k1 = deriv(x, u, p);
    if (method == EULER) return axpy(x, dt, k1);
    if (method == HEUN) {
        V4 k2 = deriv(axpy(x, dt, k1), u, p);
        double hd = 0.5 * dt;
        V4 r = {x.a + hd * (k1.a + k2.a), x.b + hd * (k1.b + k2.b),
                x.c + hd * (k1.c + k2.c), x.d + hd * (k1.d + k2.d)};
        return r;
    }
    double hd = 0.5 * dt;
    V4 k2 = deriv(axpy(x, hd, k1), u, p);
    V4 k3 = deriv(axpy(x, hd, k2), u, p);
    V4 k4 = deriv(axpy(x, dt, k3), u, p);
    double w = dt / 6.0;
    V4 r = {x.a + w * (k1.a + 2.0 * k2.a + 2.0 * k3.a + k4.a),
            x.b + w * (k1.b + 2.0 * k2.b + 2.0 * k3.b + k4.b),
            x.c + w * (k1.c + 2.0 * k2.c + 2.0 * k3.c + k4.c),
            x.d + w * (k1.d + 2.0 * k2.d + 2.0 * k3.d + k4.d)};
    return r;
}

// virtual-sensor outputs (model.derived): strokes, stroke rates, cylinder forces, tip
HD void derived(const double* x, const double* u, const double* p, double* out) {
    double s1, j1, s2, j2;
    lift_length_cs(cos(x[0]), sin(x[0]), p, &s1, &j1);
    tilt_length_cs(cos(x[2]), sin(x[2]), p, &s2, &j2);
    out[0] = s1 - p[L1MIN];
    out[1] = s2 - p[L2MIN];
    out[2] = j1 * x[1];
    out[3] = j2 * x[3];
    out[4] = u[0] * p[AREA_A] - u[1] * p[AREA_B];
    out[5] = u[2] * p[AREA_A] - u[3] * p[AREA_B];
    tip_position(x[0], x[2], p, &out[6], &out[7]);
}

}  // namespace bs
