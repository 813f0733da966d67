// What the host and the CUDA builds of the C API share: checking the arguments of create and
// the model built from them, and the last error.
#pragma once

#include <stdarg.h>
#include <stdio.h>

#include "boomstate_pf.h"
#include "pf_filter.cuh"

namespace bs {

// a thread's last error (each calling thread reads its own)
inline char* error_buffer() {
    static thread_local char buf[512];
    return buf;
}

inline int fail(const char* fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(error_buffer(), 512, fmt, ap);
    va_end(ap);
    return -1;
}

const int MAX_PARTICLES = 1 << 24;

// the checks of bs_pf_create; 0 or -1 (error set)
inline int check_create(int n, int filters, int np, int method, double threshold,
                        double rough) {
    if (n < 16 || n > MAX_PARTICLES)
        return fail("particle count %d out of [16, %d]", n, MAX_PARTICLES);
    if (filters < 1) return fail("filter count %d: at least 1", filters);
    if ((double)n * filters > 4.0e8) return fail("%d filters x %d particles: too many", filters, n);
    if (np < NP_USED) return fail("parameter vector of %d values: the model reads %d", np, NP_USED);
    if (method < EULER || method > RK4) return fail("unknown integrator %d", method);
    if (!(threshold > 0.0) || threshold > 1.0)
        return fail("resample threshold %g out of (0, 1]", threshold);
    if (!(rough >= 0.0)) return fail("roughening %g: must be >= 0", rough);
    return 0;
}

inline PfModel make_model(const double* p, int n, const double* qsd, const double* rinv,
                          const double* bnd, int method, double threshold, double rough) {
    PfModel m;
    for (int a = 0; a < NP_USED; ++a) m.p[a] = p[a];  // np >= NP_USED: check_create
    m.n = n;
    m.method = method;
    m.threshold = threshold;
    m.rough = rough;
    for (int a = 0; a < 4; ++a) {
        m.qsd[a] = qsd[a];
        m.rinv[a] = rinv[a];
    }
    for (int a = 0; a < 9; ++a) m.bnd[a] = bnd[a];
    return m;
}

// doubles per particle in a filter's block of memory: X twice, G twice, lw, ew
const size_t PARTICLE_DOUBLES = 4 + 4 + NG + NG + 2;

// point s's arrays into `at` (n * PARTICLE_DOUBLES doubles)
inline void lay_out(PfState& s, double* at, size_t n) {
    s.X[0] = at;
    s.X[1] = at + 4 * n;
    s.G[0] = at + 8 * n;
    s.G[1] = at + (8 + NG) * n;
    s.lw = at + (8 + 2 * NG) * n;
    s.ew = s.lw + n;
}

// the scalars of a freshly reset filter (ParticleFilter.reset)
HD void reset_scalars(PfState& s, const double* x0, int n) {
    for (int a = 0; a < 5; ++a) s.st[a] = 0;
    s.fs[0] = log((double)n);
    for (int a = 0; a < 4; ++a) {
        s.fs[1 + a] = x0[a];
        s.fs[5 + a] = 0.0;
    }
    s.fs[9] = 1.0 / n;
}

}  // namespace bs
