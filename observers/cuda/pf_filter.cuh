// One SIR step of the particle filter of observers/kernels/pf.py and pf_run.py, written once
// for a "team" of threads that share one filter: a CUDA thread block on the GPU (team.cuh) or
// a single host thread (pf_host.cpp, which the parity tests run against the numba filter).
//
// The algorithm, the random streams and the flags are the CPU filter's: propagate (Euler on
// the carried geometry, process noise and the pending roughening jitter in one draw from
// STREAM_PROCESS (pf.process_sd), end stops, rate bounds), weigh with the Gaussian likelihood
// of the present channels, innovation and NIS from the prior-weighted predicted measurements,
// recovery from a weight collapse (STREAM_RECOVER), the weighted mean and covariance shifted
// by the last estimate, ESS, systematic resampling with u0 from STREAM_RESAMPLE and
// roughening. What
// differs is the order of the sums (a tree instead of blocks of 256 in sequence), so the two
// agree to rounding per step and statistically over a run, not bit for bit.
//
// Each team thread owns a contiguous segment of particles. Systematic resampling gives
// particle i the offspring j in [ceil(N C_{i-1} / S - u0), ceil(N C_i / S - u0)) where C is the
// running sum of the weights; a segment's two ends are read from one shared table of
// segment offsets (the team's scan), so the segments' ranges tile 0..N-1 exactly whatever
// the rounding.
#pragma once

#include "philox.cuh"

namespace bs {

enum { FLAG_DIVERGED = 2, FLAG_PREDICT_ONLY = 4, FLAG_RESAMPLED = 8, FLAG_RECOVERED = 16 };
enum { NG = 8, G_C1 = 0, G_S1, G_L1, G_J1, G_C2, G_S2, G_L2, G_J2 };
const double LOG_TINY = -745.0;
const double ROTATE_MAX = 1e-2;
const double RECOVER_RATE_SPREAD = 0.05;  // pf.RECOVER_RATE_SPREAD

// what does not change from step to step. Passed to every kernel by value (as
// __grid_constant__): the crane's parameters sit in the launch's constant bank, read as
// operands of the instructions that use them, not loaded from global memory into registers
// (ptxas, sm_90: g_weigh 178 registers to 128 with no spill, block_run_kernel's spills 290 to
// 58 bytes). A __constant__ array would be one per process: the handles of cranes with other
// parameters, on streams of their own, would share it.
struct PfModel {
    double p[NP_USED];
    double qsd[4], rinv[4], bnd[9];  // start.joint_bounds
    int method, n;
    double threshold, rough;
};

// one filter's particle set and running values (device or host memory)
struct PfState {
    double* X[2];   // (n, 4) two buffers: resampling copies from one into the other
    double* G[2];   // (n, 8) geometry at the current angles
    double* lw;     // (n) log weights up to the offset lwc
    double* ew;     // (n) exp(lw - max lw) of the last step
    double fs[10];  // lwc, last estimate (4), pending roughening jitter (4), 1 / last total
    int64_t st[5];  // step, resamples, recoveries, divergences, current buffer
    uint64_t seed;
};

struct PfIn { const double* u; const double* z; const uint8_t* mask; double dt; };

struct PfOut {
    double* x; double* P; double* innov; double* nis; double* ess; uint8_t* flags;
};

HD int tri(int i, int j) { return i * (i + 1) / 2 + j; }

HD V4 end_stops(V4 x, const double* b) {
    if (x.a < b[0]) { x.a = b[0]; x.b = fmax(x.b, 0.0); }
    else if (x.a > b[1]) { x.a = b[1]; x.b = fmin(x.b, 0.0); }
    if (x.c < b[2]) { x.c = b[2]; x.d = fmax(x.d, 0.0); }
    else if (x.c > b[3]) { x.c = b[3]; x.d = fmin(x.d, 0.0); }
    return x;
}

// Heun's or RK4's push past a stroke's nominal end taken out of the rates (dynamics.stop_hold)
HD V4 stop_hold(V4 old, V4 x, const double* b) {
    if (pushed_into_stop(old.a, x.b - old.b, b, 0)) x.b = old.b;
    if (pushed_into_stop(old.c, x.d - old.d, b, 2)) x.d = old.d;
    return x;
}

HD V4 constrain(V4 x, const double* b) {
    x = end_stops(x, b);
    x.b = fmin(fmax(x.b, -b[4]), b[4]);
    x.d = fmin(fmax(x.d, -b[4]), b[4]);
    return x;
}

// cos, sin of (angle of (c, s)) + d by a small rotation (pf.rotate), else afresh
HD void rotate(double c, double s, double d, double theta, double* co, double* so) {
    if (fabs(d) > ROTATE_MAX) {
        *co = cos(theta);
        *so = sin(theta);
        return;
    }
    double d2 = d * d;
    double cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0));
    double sd = d * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0)));
    double cn = c * cd - s * sd, sn = s * cd + c * sd;
    double g = 1.5 - 0.5 * (cn * cn + sn * sn);
    *co = cn * g;
    *so = sn * g;
}

HD void store_geometry(double* g, double c1, double s1, double c2, double s2, const double* p) {
    double l1, j1, l2, j2;
    lift_length_cs(c1, s1, p, &l1, &j1);
    tilt_length_cs(c2, s2, p, &l2, &j2);
    g[G_C1] = c1; g[G_S1] = s1; g[G_L1] = l1; g[G_J1] = j1;
    g[G_C2] = c2; g[G_S2] = s2; g[G_L2] = l2; g[G_J2] = j2;
}

HD V4 load4(const double* x) { V4 r = {x[0], x[1], x[2], x[3]}; return r; }
HD void save4(double* x, V4 v) { x[0] = v.a; x[1] = v.b; x[2] = v.c; x[3] = v.d; }

// propagate particle i over dt (pf.advance)
HD void advance(const PfModel& m, const PfState& s, double* x, double* g, uint32_t i,
                const double* u, double dt) {
    V4 old = load4(x), v;
    if (m.method == EULER) {
        V4 d = deriv_cs(g[G_C1], g[G_S1], g[G_J1], g[G_C2], g[G_S2], g[G_J2], old.b, old.d,
                        u[0], u[1], u[2], u[3], m.p, old.a, old.c, m.bnd);
        v = axpy(old, dt, d);
    } else {
        v = stop_hold(old, step(old, u, dt, m.p, m.method), m.bnd);
    }
    uint64_t stepno = (uint64_t)s.st[0];
    U4 r = draw(s.seed, stepno, i, STREAM_PROCESS);
    // the process noise and the roughening jitter are independent Gaussians: one draw of
    // their summed variance, as pf.process_sd (the same expression, so the same bits)
    double sd[4];
    for (int a = 0; a < 4; ++a)
        sd[a] = sqrt(m.qsd[a] * m.qsd[a] * dt + s.fs[5 + a] * s.fs[5 + a]);
    if (sd[0] > 0.0) v.a += sd[0] * normal(r.w[0]);
    if (sd[1] > 0.0) v.b += sd[1] * normal(r.w[1]);
    if (sd[2] > 0.0) v.c += sd[2] * normal(r.w[2]);
    if (sd[3] > 0.0) v.d += sd[3] * normal(r.w[3]);
    v = constrain(v, m.bnd);
    double c1, s1, c2, s2;
    rotate(g[G_C1], g[G_S1], v.a - old.a, v.a, &c1, &s1);
    rotate(g[G_C2], g[G_S2], v.c - old.c, v.c, &c2, &s2);
    store_geometry(g, c1, s1, c2, s2, m.p);
    save4(x, v);
}

// d = h(x) - z on the present channels (0 elsewhere); returns the log-likelihood
HD double residuals(const PfModel& m, const double* x, const double* g, const PfIn& in,
                    double* d) {
    double h[4] = {g[G_L1], g[G_L2], x[1], x[1] + x[3]};
    double ll = 0.0;
    for (int a = 0; a < 4; ++a) d[a] = in.mask[a] ? h[a] - in.z[a] : 0.0;
    ll = -0.5 * (d[0] * d[0] * m.rinv[0] + d[1] * d[1] * m.rinv[1] + d[2] * d[2] * m.rinv[2]
                 + d[3] * d[3] * m.rinv[3]);
    return ll;
}

HD bool is_finite(double v) { return v - v == 0.0; }

// ceil(x) clamped to [lo, hi] (lo for NaN): an end of a particle's offspring range
HD int offspring_bound(double x, int lo, int hi) {
    double v = ceil(x);
    if (!(v >= lo)) return lo;
    return v > hi ? hi : (int)v;
}

// innovation z - E[h] and NIS with S = Cov[h] + R over the present channels (innovation_nis)
HD double innovation_nis(const double* sums, const PfModel& m, const PfIn& in, double* innov) {
    double pw = sums[0], dbar[4], L[10];
    int present = 0;
    for (int a = 0; a < 4; ++a) {
        dbar[a] = in.mask[a] ? sums[1 + a] / pw : 0.0;
        innov[a] = in.mask[a] ? -dbar[a] : NAN;
        present += in.mask[a] ? 1 : 0;
    }
    if (present == 0 || !(pw > 0.0)) return NAN;
    for (int a = 0; a < 4; ++a)
        for (int c = 0; c <= a; ++c) {
            double v;
            if (in.mask[a] && in.mask[c]) {
                v = sums[5 + tri(a, c)] / pw - dbar[a] * dbar[c];
                if (a == c) v += 1.0 / m.rinv[a];
            } else {
                v = a == c ? 1.0 : 0.0;
            }
            L[tri(a, c)] = v;
        }
    for (int j = 0; j < 4; ++j) {
        double v = L[tri(j, j)];
        for (int q = 0; q < j; ++q) v -= L[tri(j, q)] * L[tri(j, q)];
        if (!(v > 0.0)) return NAN;
        double dj = sqrt(v);
        L[tri(j, j)] = dj;
        for (int i = j + 1; i < 4; ++i) {
            double t = L[tri(i, j)];
            for (int q = 0; q < j; ++q) t -= L[tri(i, q)] * L[tri(j, q)];
            L[tri(i, j)] = t / dj;
        }
    }
    double nis = 0.0, v[4];
    for (int i = 0; i < 4; ++i) {
        double t = -dbar[i];
        for (int q = 0; q < i; ++q) t -= L[tri(i, q)] * v[q];
        v[i] = t / L[tri(i, i)];
        nis += v[i] * v[i];
    }
    return nis;
}

// the prior N(x0, diag(sd0^2)) for particles [lo, hi) (pf.prior_block); equal weights
HD void prior_range(const PfModel& m, PfState& s, const double* x0, const double* sd0,
                    int lo, int hi) {
    for (int i = lo; i < hi; ++i) {
        U4 r = draw(s.seed, 0, (uint32_t)i, STREAM_PRIOR);
        V4 v = {x0[0] + sd0[0] * normal(r.w[0]), x0[1] + sd0[1] * normal(r.w[1]),
                x0[2] + sd0[2] * normal(r.w[2]), x0[3] + sd0[3] * normal(r.w[3])};
        v = constrain(v, m.bnd);
        save4(&s.X[0][4 * i], v);
        store_geometry(&s.G[0][NG * i], cos(v.a), sin(v.a), cos(v.c), sin(v.c), m.p);
        s.lw[i] = 0.0;
        s.ew[i] = 1.0;
    }
}

// redraw the measured states of particle i around the measurement, spread an unmeasured
// rate (pf.recover_block)
HD double recover(const PfModel& m, PfState& s, double* x, double* g, uint32_t i,
                  const PfIn& in) {
    U4 r = draw(s.seed, (uint64_t)s.st[0], i, STREAM_RECOVER);
    double n0 = normal(r.w[0]), n1 = normal(r.w[1]), n2 = normal(r.w[2]),
           n3 = normal(r.w[3]);
    if (in.mask[0]) {
        double t = lift_angle(in.z[0] + n0 / sqrt(m.rinv[0]), m.p);
        if (is_finite(t)) x[0] = t;
    }
    if (in.mask[1]) {
        double t = tilt_angle(in.z[1] + n1 / sqrt(m.rinv[1]), m.p);
        if (is_finite(t)) x[2] = t;
    }
    if (in.mask[2]) x[1] = in.z[2] + n2 / sqrt(m.rinv[2]);
    else x[1] += RECOVER_RATE_SPREAD * m.bnd[4] * n2;
    if (in.mask[3]) x[3] = in.z[3] + n3 / sqrt(m.rinv[3]) - x[1];
    else x[3] += RECOVER_RATE_SPREAD * m.bnd[4] * n3;
    save4(x, constrain(load4(x), m.bnd));
    store_geometry(g, cos(x[0]), sin(x[0]), cos(x[2]), sin(x[2]), m.p);
    double d[4];
    double ll = residuals(m, x, g, in, d);
    return is_finite(ll) ? ll : -INFINITY;
}

// ---- the pieces of a step on a range of particles, shared by pf_step and pf_graph.cuh ----

// propagate and weigh particles [lo, hi): acc[15] += the prior-weighted sums of d and d d^T
// (d = h(x) - z), mx = max(mx, the new log weights)
HD void weigh_range(const PfModel& m, PfState& s, double* X, double* G, const PfIn& in, int lo,
                    int hi, double* acc, double* mx) {
    const double lwc = s.fs[0], wscale = s.fs[9];
    for (int i = lo; i < hi; ++i) {
        double* x = &X[4 * i];
        double* g = &G[NG * i];
        if (in.dt > 0.0) advance(m, s, x, g, (uint32_t)i, in.u, in.dt);
        double d[4];
        double ll = residuals(m, x, g, in, d);
        double lp = s.lw[i] - lwc;
        if (is_finite(ll) && lp > -INFINITY) {
            double w = s.ew[i] * wscale;  // = exp(lp)
            acc[0] += w;
            for (int a = 0; a < 4; ++a) {
                acc[1 + a] += w * d[a];
                for (int c = 0; c <= a; ++c) acc[5 + tri(a, c)] += w * d[a] * d[c];
            }
            s.lw[i] = lp + ll;
        } else {
            s.lw[i] = -INFINITY;
        }
        *mx = fmax(*mx, s.lw[i]);
    }
}

// after a weight collapse: redraw [lo, hi) around the measurement; mx = max(mx, log weights)
HD void recover_range(const PfModel& m, PfState& s, double* X, double* G, const PfIn& in,
                      int lo, int hi, double* mx) {
    for (int i = lo; i < hi; ++i) {
        s.lw[i] = recover(m, s, &X[4 * i], &G[NG * i], (uint32_t)i, in);
        *mx = fmax(*mx, s.lw[i]);
    }
}

// e = exp(lw - mx) of [lo, hi) into ew (lw set to 0 first when `equal`); mo[15] += sum e^2,
// sum e dx, sum e dx dx^T with dx = x - the last estimate; returns sum e
HD double moments_range(PfState& s, const double* X, int lo, int hi, double mx, bool equal,
                        double* mo) {
    double mine = 0.0;
    for (int i = lo; i < hi; ++i) {
        if (equal) s.lw[i] = 0.0;
        double e = mx > -INFINITY ? exp(s.lw[i] - mx) : 0.0;
        s.ew[i] = e;
        mine += e;
        if (e > 0.0) {
            mo[0] += e * e;
            double dx[4] = {X[4 * i] - s.fs[1], X[4 * i + 1] - s.fs[2], X[4 * i + 2] - s.fs[3],
                            X[4 * i + 3] - s.fs[4]};
            for (int a = 0; a < 4; ++a) {
                mo[1 + a] += e * dx[a];
                for (int c = 0; c <= a; ++c) mo[5 + tri(a, c)] += e * dx[a] * dx[c];
            }
        }
    }
    return mine;
}

// the weighted mean and covariance from the shifted moments; false if not finite
HD bool estimate_from(const double* mo, double total, const double* last, double* xhat,
                      double* P) {
    bool ok = total > 0.0;
    for (int a = 0; a < 4; ++a) {
        double ma = mo[1 + a] / total;
        xhat[a] = last[a] + ma;
        ok = ok && is_finite(xhat[a]);
        for (int c = 0; c <= a; ++c) {
            double v = mo[5 + tri(a, c)] / total - ma * (mo[1 + c] / total);
            if (a == c) v = fmax(v, 0.0);  // a variance is never negative
            P[4 * a + c] = v;
            P[4 * c + a] = v;
            ok = ok && is_finite(v);
        }
    }
    // a state every particle holds alike (an angle clamped at its end stop) has no variance,
    // so no covariance either: rounding leaves ~1e-17 there, which would make P indefinite
    for (int a = 0; a < 4; ++a) {
        if (P[4 * a + a] == 0.0) {
            for (int c = 0; c < 4; ++c) {
                if (c != a) { P[4 * a + c] = 0.0; P[4 * c + a] = 0.0; }
            }
        }
    }
    return ok;
}

HD bool resample_due(const PfModel& m, double ess) {
    return m.threshold >= 1.0 || ess < m.threshold * m.n || !(ess >= 1.0);
}

// systematic resampling of [lo, hi) whose cumulative weight starts at `start`: offspring
// [j_lo, j_end) of the range, copied into the other buffer; rng[8] = the component minima
// and maxima of what was copied; lw, ew of [lo, hi) reset (each range reads only its own)
HD void resample_range(PfState& s, int cur, int lo, int hi, double start, int j_lo, int j_end,
                       double scale, double u0, double* rng) {
    const double* X = s.X[cur];
    const double* G = s.G[cur];
    double* Xn = s.X[1 - cur];
    double* Gn = s.G[1 - cur];
    for (int a = 0; a < 4; ++a) {
        rng[a] = INFINITY;
        rng[4 + a] = -INFINITY;
    }
    double c = start;
    for (int i = lo; i < hi; ++i) {
        c += s.ew[i];
        int j_hi = i == hi - 1 ? j_end : offspring_bound(c * scale - u0, 0, j_end);
        for (int j = j_lo; j < j_hi; ++j) {
            for (int a = 0; a < 4; ++a) {
                double v = X[4 * i + a];
                Xn[4 * j + a] = v;
                rng[a] = fmin(rng[a], v);
                rng[4 + a] = fmax(rng[4 + a], v);
            }
            for (int a = 0; a < NG; ++a) Gn[NG * j + a] = G[NG * i + a];
        }
        j_lo = j_hi > j_lo ? j_hi : j_lo;
    }
    for (int j = lo; j < hi; ++j) {
        s.lw[j] = 0.0;
        s.ew[j] = 1.0;
    }
}

// the scalars of a resampled set (equal weights) and the roughening jitter for the next step
HD void after_resampling(const PfModel& m, PfState& s, const double* lo, const double* hi) {
    s.st[4] = 1 - s.st[4];
    s.fs[0] = log((double)m.n);
    s.fs[9] = 1.0 / m.n;
    s.st[1] += 1;
    if (m.rough > 0.0) {
        double k = m.rough * pow((double)m.n, -0.25);
        for (int a = 0; a < 4; ++a) s.fs[5 + a] = k * (hi[a] - lo[a]);
    }
}

// v[0..4) the smallest over the team, v[4..8) the largest, in one all-reduce: the smallest is
// the largest of the negated values (negation is exact, so are both)
template <class Team>
HD void bounds_reduce(Team& team, double* v) {
    for (int a = 0; a < 4; ++a) v[a] = -v[a];
    team.all_reduce(v, 8, 0);
    for (int a = 0; a < 4; ++a) v[a] = -v[a];
}

// One step for the team. Team provides: rank(), size(), sync(), all_reduce(v, k, nsum) (an
// all-reduce of k doubles in place: the sum of the first nsum, the largest of the rest),
// scan(total): offsets[0..size] = exclusive prefix of each member's total (offsets[size] =
// the grand total), visible to all, and scan_sum(total, v, k): scan(total) with the sums of
// v[0..k) in the same pass. Only rank 0 writes the outputs and the filter's scalars; every
// member computes them. A CUDA block's reductions cost two barriers each and its scan three:
// 7 a step, 9 with a resampling, 2 more with a recovery (a sum, a largest, a smallest and a
// scan apiece, three barriers each, took 14, 20 and 3 more).
template <class Team>
HD void pf_step(Team& team, const PfModel& m, PfState& s, const PfIn& in, const PfOut& out) {
    const int n = m.n, rank = team.rank(), size = team.size();
    const int per = (n + size - 1) / size;
    const int lo = rank * per < n ? rank * per : n;
    const int hi = lo + per < n ? lo + per : n;
    const int cur = (int)s.st[4];
    double* X = s.X[cur];
    double* G = s.G[cur];
    uint8_t flags = 0;
    if (!(in.mask[0] || in.mask[1] || in.mask[2] || in.mask[3])) flags |= FLAG_PREDICT_ONLY;

    // propagate and weigh; prior-weighted sums of d and d d^T
    double acc[16] = {0};  // the sums, then the largest log weight
    acc[15] = -INFINITY;
    weigh_range(m, s, X, G, in, lo, hi, acc, &acc[15]);
    team.all_reduce(acc, 16, 15);
    double mx = acc[15];
    double innov[4];
    double nis = innovation_nis(acc, m, in, innov);

    bool equal = false;
    if (!(mx >= LOG_TINY)) {  // weight collapse: redraw around the measurement
        mx = -INFINITY;
        recover_range(m, s, X, G, in, lo, hi, &mx);
        team.all_reduce(&mx, 1, 0);
        flags |= FLAG_RECOVERED;
        equal = !(mx > -INFINITY);  // nothing finite left: equal weights
        if (equal) mx = 0.0;
    }

    // weights relative to the largest, their moments (shifted by the last estimate)
    double mo[15] = {0};
    double mine = moments_range(s, X, lo, hi, mx, equal, mo);
    const double* off = team.scan_sum(mine, mo, 15);  // off[rank], off[rank + 1]
    double total = off[size];
    double ess = total * total / mo[0];
    double xhat[4], P[16];
    bool ok = estimate_from(mo, total, &s.fs[1], xhat, P);
    if (!ok) {
        flags |= FLAG_DIVERGED;
        for (int a = 0; a < 4; ++a) xhat[a] = s.fs[1 + a];
    }
    bool resample = resample_due(m, ess);
    team.sync();  // every member has read fs before rank 0 changes it
    if (rank == 0) {
        for (int a = 0; a < 4; ++a) {
            out.x[a] = xhat[a];
            out.innov[a] = innov[a];
            if (ok) s.fs[1 + a] = xhat[a];
            s.fs[5 + a] = 0.0;  // a pending roughening jitter is spent
        }
        for (int a = 0; a < 16; ++a) out.P[a] = P[a];
        *out.nis = nis;
        *out.ess = ess;
        s.fs[0] = mx + log(total);
        s.fs[9] = 1.0 / total;
        if (flags & FLAG_RECOVERED) s.st[2] += 1;
        if (!ok) s.st[3] += 1;
    }

    if (resample) {
        double u0 = uniform(draw(s.seed, (uint64_t)s.st[0], 0, STREAM_RESAMPLE).w[0]);
        double scale = n / total;
        int j_lo = rank == 0 ? 0 : offspring_bound(off[rank] * scale - u0, 0, n);
        int j_end = rank + 1 >= size || hi >= n
                        ? n : offspring_bound(off[rank + 1] * scale - u0, 0, n);
        double rng[8];
        resample_range(s, cur, lo, hi, off[rank], j_lo, j_end, scale, u0, rng);
        bounds_reduce(team, rng);
        if (rank == 0) after_resampling(m, s, rng, rng + 4);
        flags |= FLAG_RESAMPLED;
    }
    if (rank == 0) {
        *out.flags = flags;
        s.st[0] += 1;
    }
    team.sync();  // the next step reads what rank 0 wrote
}

}  // namespace bs
