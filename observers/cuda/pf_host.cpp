// The host build of the shared particle filter code: the C API of boomstate_pf.h on one CPU
// thread (a team of one), and the model, likelihood and Philox functions one by one. The
// tests load it to check the code the GPU runs against the numba kernels; it is not a fast
// CPU backend (that is observers/kernels/pf_run.py).
#include <stdlib.h>
#include <string.h>

#include <vector>

#include "pf_common.h"

using namespace bs;

namespace {

struct HostTeam {
    double off[2];
    int rank() const { return 0; }
    int size() const { return 1; }
    void sync() {}
    void sum(double*, int) {}
    void max(double*, int) {}
    void min(double*, int) {}
    const double* scan(double mine) {
        off[0] = 0.0;
        off[1] = mine;
        return off;
    }
};

}  // namespace

struct bs_pf {
    int n, filters, path;
    std::vector<double> p;
    PfModel model;
    std::vector<PfState> states;
    std::vector<std::vector<double>> mem;  // per filter: X0, X1, G0, G1, lw, ew
};

extern "C" {

int bs_pf_api_version(void) { return BS_PF_API_VERSION; }
const char* bs_pf_backend(void) { return "host"; }
int bs_pf_device_count(void) { return 0; }
const char* bs_pf_device_name(void) { return ""; }
const char* bs_pf_last_error(void) { return error_buffer(); }

bs_pf* bs_pf_create(int n, int filters, const double* p, int np, const double* qsd,
                    const double* rinv, const double* bnd, int method, double threshold,
                    double rough, const uint64_t* seeds) {
    if (check_create(n, filters, np, method, threshold, rough)) return nullptr;
    bs_pf* pf = new bs_pf;
    pf->n = n;
    pf->filters = filters;
    pf->path = 1;
    pf->p.assign(p, p + np);
    pf->model = make_model(pf->p.data(), n, qsd, rinv, bnd, method, threshold, rough);
    pf->states.resize(filters);
    pf->mem.resize(filters);
    for (int f = 0; f < filters; ++f) {
        std::vector<double>& m = pf->mem[f];
        m.assign((size_t)n * (4 + 4 + NG + NG + 2), 0.0);
        PfState& s = pf->states[f];
        double* at = m.data();
        s.X[0] = at; at += 4 * (size_t)n;
        s.X[1] = at; at += 4 * (size_t)n;
        s.G[0] = at; at += NG * (size_t)n;
        s.G[1] = at; at += NG * (size_t)n;
        s.lw = at; at += n;
        s.ew = at;
        s.seed = seeds[f];
        double zero[4] = {0, 0, 0, 0};
        reset_scalars(s, zero, n);
    }
    return pf;
}

int bs_pf_reset(bs_pf* pf, const double* x0, const double* sd0) {
    for (int f = 0; f < pf->filters; ++f) {
        PfState& s = pf->states[f];
        reset_scalars(s, &x0[4 * f], pf->n);
        prior_range(pf->model, s, &x0[4 * f], &sd0[4 * f], 0, pf->n);
    }
    return 0;
}

int bs_pf_run(bs_pf* pf, int k, const double* u_hold, const double* u_now, const double* z,
              const uint8_t* mask, const double* dt, double* x, double* P, double* innov,
              double* nis, double* ess, double* derived_out, uint8_t* flags) {
    HostTeam team;
    for (int f = 0; f < pf->filters; ++f) {
        PfState& s = pf->states[f];
        for (int t = 0; t < k; ++t) {
            size_t r = (size_t)f * k + t;
            PfIn in = {&u_hold[4 * r], &z[4 * r], &mask[4 * r], dt[r]};
            PfOut out = {&x[4 * r], &P[16 * r], &innov[4 * r], &nis[r], &ess[r], &flags[r]};
            pf_step(team, pf->model, s, in, out);
            derived(&x[4 * r], &u_now[4 * r], pf->model.p, &derived_out[ND * r]);
        }
    }
    return 0;
}

int bs_pf_state(bs_pf* pf, int filter, int64_t* st, double* fs) {
    if (filter < 0 || filter >= pf->filters) return fail("no filter %d", filter);
    memcpy(st, pf->states[filter].st, sizeof(int64_t) * 5);
    memcpy(fs, pf->states[filter].fs, sizeof(double) * 10);
    return 0;
}

int bs_pf_particles(bs_pf* pf, int filter, double* X, double* lw) {
    if (filter < 0 || filter >= pf->filters) return fail("no filter %d", filter);
    const PfState& s = pf->states[filter];
    memcpy(X, s.X[s.st[4]], sizeof(double) * 4 * pf->n);
    memcpy(lw, s.lw, sizeof(double) * pf->n);
    return 0;
}

int bs_pf_set_path(bs_pf* pf, int path) {
    if (path < 0 || path > 2) return fail("unknown path %d", path);
    pf->path = path == 0 ? 1 : path;  // one thread: every path is the same loop
    return 0;
}

int bs_pf_path(bs_pf* pf) { return pf->path; }

void bs_pf_destroy(bs_pf* pf) { delete pf; }

// ---- the shared functions one by one, for the parity tests ----

void bsh_philox(const uint32_t* c, const uint32_t* key, uint32_t* out) {
    U4 r = philox4x32(c[0], c[1], c[2], c[3], key[0], key[1]);
    memcpy(out, r.w, sizeof(r.w));
}

void bsh_draw(uint64_t seed, uint64_t step_no, uint32_t particle, uint32_t stream,
              uint32_t* out) {
    U4 r = draw(seed, step_no, particle, stream);
    memcpy(out, r.w, sizeof(r.w));
}

void bsh_normals(const uint32_t* words, int count, double* out) {
    for (int i = 0; i < count; ++i) out[i] = normal(words[i]);
}

// x (count, 4), u (count, 4) -> out (count, 4): one model step each
void bsh_step(const double* x, const double* u, int count, double dt, const double* p,
              int method, double* out) {
    for (int i = 0; i < count; ++i)
        save4(&out[4 * i], step(load4(&x[4 * i]), &u[4 * i], dt, p, method));
}

void bsh_deriv(const double* x, const double* u, int count, const double* p, double* out) {
    for (int i = 0; i < count; ++i) save4(&out[4 * i], deriv(load4(&x[4 * i]), &u[4 * i], p));
}

// geometry (count, 8) of each state's angles, as the filter carries it
void bsh_geometry(const double* x, int count, const double* p, double* out) {
    for (int i = 0; i < count; ++i)
        store_geometry(&out[NG * i], cos(x[4 * i]), sin(x[4 * i]), cos(x[4 * i + 2]),
                       sin(x[4 * i + 2]), p);
}

// log-likelihood of each state (count) against one measurement
void bsh_loglik(const double* x, int count, const double* z, const uint8_t* mask,
                const double* p, const double* rinv, double* out) {
    PfModel m;
    m.p = p;
    for (int a = 0; a < 4; ++a) m.rinv[a] = rinv[a];
    PfIn in = {nullptr, z, mask, 0.0};
    for (int i = 0; i < count; ++i) {
        double g[NG], d[4];
        store_geometry(g, cos(x[4 * i]), sin(x[4 * i]), cos(x[4 * i + 2]), sin(x[4 * i + 2]),
                       p);
        out[i] = residuals(m, &x[4 * i], g, in, d);
    }
}

void bsh_derived(const double* x, const double* u, int count, const double* p, double* out) {
    for (int i = 0; i < count; ++i) derived(&x[4 * i], &u[4 * i], p, &out[ND * i]);
}

void bsh_angles(const double* s1, const double* s2, int count, const double* p, double* out) {
    for (int i = 0; i < count; ++i) {
        out[2 * i] = lift_angle(s1[i], p);
        out[2 * i + 1] = tilt_angle(s2[i], p);
    }
}

}  // extern "C"
