// The host build of the shared particle filter code: the C API of boomstate_pf.h on one CPU
// thread (a team of one), and the model, likelihood and Philox functions one by one. The
// tests load it to check the code the GPU runs against the numba kernels; it is not a fast
// CPU backend (that is observers/kernels/pf_run.py).
#include <stdlib.h>
#include <string.h>

#include <barrier>
#include <mutex>
#include <thread>
#include <vector>

#include "pf_common.h"
#include "pf_graph.cuh"

using namespace bs;

namespace {

struct HostTeam {
    double off[2];
    int rank() const { return 0; }
    int size() const { return 1; }
    void sync() {}
    void all_reduce(double*, int, int) {}
    const double* scan(double mine) {
        off[0] = 0.0;
        off[1] = mine;
        return off;
    }
    const double* scan_sum(double mine, double*, int) { return scan(mine); }
};

// a team of host threads, as a CUDA block is one: the tests run it to check the team logic
// (segments, the scan's offsets and the resampling's tiling, rank 0's writes between syncs)
// with more than one member, which one thread cannot
struct TeamHub {
    explicit TeamHub(int n) : size(n), bar(n), red(16 * n), off(n + 1) {}
    int size;
    std::barrier<> bar;
    std::vector<double> red;  // a row of 16 per member
    std::vector<double> off;
};

struct ThreadTeam {
    TeamHub* hub;
    int r;
    int rank() const { return r; }
    int size() const { return hub->size; }
    void sync() { hub->bar.arrive_and_wait(); }

    // the sum of v[a] for a < nsum, the largest after
    void all_reduce(double* v, int k, int nsum) {
        for (int a = 0; a < k; ++a) hub->red[16 * r + a] = v[a];
        sync();
        for (int a = 0; a < k; ++a) {  // every member adds in the same order: the same sum
            double acc = hub->red[a];
            for (int m = 1; m < hub->size; ++m) {
                double x = hub->red[16 * m + a];
                acc = a < nsum ? acc + x : fmax(acc, x);
            }
            v[a] = acc;
        }
        sync();  // all have read the rows before they are written again
    }
    const double* scan(double mine) { return scan_sum(mine, nullptr, 0); }
    // scan(mine) and the sums of v[0..k) (k <= 15) over the members
    const double* scan_sum(double mine, double* v, int k) {
        hub->red[16 * r] = mine;
        for (int a = 0; a < k; ++a) hub->red[16 * r + 1 + a] = v[a];
        sync();
        if (r == 0) {
            hub->off[0] = 0.0;
            for (int m = 0; m < hub->size; ++m) hub->off[m + 1] = hub->off[m] + hub->red[16 * m];
        }
        for (int a = 0; a < k; ++a) {
            double acc = hub->red[1 + a];
            for (int m = 1; m < hub->size; ++m) acc += hub->red[16 * m + 1 + a];
            v[a] = acc;
        }
        sync();
        return hub->off.data();
    }
};

}  // namespace

struct bs_pf {
    std::mutex mu;  // one call on the handle at a time
    int n, filters, path;
    int team = 1;  // host threads per filter (bsh_set_team)
    std::vector<double> p;
    PfModel model;
    std::vector<PfState> states;
    std::vector<std::vector<double>> mem;  // per filter: X0, X1, G0, G1, lw, ew
};

namespace {

// run `body(team)` on pf->team host threads as one team (or on this thread)
template <class Body>
void on_team(int size, Body body) {
    if (size == 1) {
        HostTeam team;
        body(team);
        return;
    }
    TeamHub hub(size);
    std::vector<std::thread> members;
    for (int m = 0; m < size; ++m)
        members.emplace_back([&, m] {
            ThreadTeam team = {&hub, m};
            body(team);
        });
    for (std::thread& t : members) t.join();
}

// the graph path's phases (pf_graph.cuh) as the GPU runs them, team after team, with a sync
// where a kernel would end
void run_graph_path(bs_pf* pf, PfState& s, int k, const double* u_hold, const double* u_now,
                    const double* z, const uint8_t* mask, const double* dt, double* x, double* P,
                    double* innov, double* nis, double* ess, double* derived_out,
                    uint8_t* flags) {
    const int nb = graph_teams(pf->n), size = pf->team;
    std::vector<double> blk((size_t)NCOLS * nb), tscan((size_t)(size + 1) * nb), boff(nb + 1);
    Ctl ctl = {};
    RunIO io = {u_hold, u_now, z, dt, mask, x, P, innov, nis, ess, derived_out, flags};
    const PfModel& m = pf->model;
    on_team(size, [&](auto& team) {
        for (int t = 0; t < k; ++t) {
            for (int b = 0; b < nb; ++b) graph_weigh(team, b, m, s, ctl, io, blk.data());
            team.sync();
            graph_combine_weights(team, m, ctl, io, blk.data(), nb);
            team.sync();
            for (int b = 0; b < nb; ++b) graph_recover(team, b, m, s, ctl, io, blk.data());
            team.sync();
            graph_combine_recovered(team, s, ctl, blk.data(), nb);
            team.sync();
            for (int b = 0; b < nb; ++b) graph_moments(team, b, m, s, ctl, blk.data(),
                                                       tscan.data());
            team.sync();
            graph_estimate(team, m, s, ctl, io, blk.data(), nb, boff.data());
            team.sync();
            for (int b = 0; b < nb; ++b)
                graph_resample(team, b, m, s, ctl, blk.data(), tscan.data(), boff.data());
            team.sync();
            graph_finish(team, m, s, ctl, io, blk.data(), nb);
            team.sync();
        }
    });
}

}  // namespace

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
        m.assign((size_t)n * PARTICLE_DOUBLES, 0.0);
        PfState& s = pf->states[f];
        lay_out(s, m.data(), n);
        s.seed = seeds[f];
        double zero[4] = {0, 0, 0, 0};
        reset_scalars(s, zero, n);
    }
    return pf;
}

int bs_pf_reset(bs_pf* pf, const double* x0, const double* sd0) {
    std::lock_guard<std::mutex> hold(pf->mu);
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
    std::lock_guard<std::mutex> hold(pf->mu);
    for (int f = 0; f < pf->filters; ++f) {
        PfState& s = pf->states[f];
        auto steps = [&](auto& team) {
            for (int t = 0; t < k; ++t) {
                size_t r = (size_t)f * k + t;
                PfIn in = {&u_hold[4 * r], &z[4 * r], &mask[4 * r], dt[r]};
                PfOut out = {&x[4 * r], &P[16 * r], &innov[4 * r], &nis[r], &ess[r], &flags[r]};
                pf_step(team, pf->model, s, in, out);
                if (team.rank() == 0)
                    derived(&x[4 * r], &u_now[4 * r], pf->model.p, &derived_out[ND * r]);
            }
        };
        if (pf->path == 2) {
            run_graph_path(pf, s, k, u_hold, u_now, z, mask, dt, x, P, innov, nis, ess,
                           derived_out, flags);
            continue;
        }
        on_team(pf->team, steps);
    }
    return 0;
}

int bs_pf_state(bs_pf* pf, int filter, int64_t* st, double* fs) {
    std::lock_guard<std::mutex> hold(pf->mu);
    if (filter < 0 || filter >= pf->filters) return fail("no filter %d", filter);
    memcpy(st, pf->states[filter].st, sizeof(int64_t) * 5);
    memcpy(fs, pf->states[filter].fs, sizeof(double) * 10);
    return 0;
}

int bs_pf_states(bs_pf* pf, int64_t* st, double* fs) {
    std::lock_guard<std::mutex> hold(pf->mu);
    for (int f = 0; f < pf->filters; ++f) {
        memcpy(&st[5 * f], pf->states[f].st, sizeof(int64_t) * 5);
        memcpy(&fs[10 * f], pf->states[f].fs, sizeof(double) * 10);
    }
    return 0;
}

int bs_pf_particles(bs_pf* pf, int filter, double* X, double* lw) {
    std::lock_guard<std::mutex> hold(pf->mu);
    if (filter < 0 || filter >= pf->filters) return fail("no filter %d", filter);
    const PfState& s = pf->states[filter];
    memcpy(X, s.X[s.st[4]], sizeof(double) * 4 * pf->n);
    memcpy(lw, s.lw, sizeof(double) * pf->n);
    return 0;
}

int bs_pf_set_bounds(bs_pf* pf, const double* bnd) {
    std::lock_guard<std::mutex> hold(pf->mu);
    for (int a = 0; a < 9; ++a) pf->model.bnd[a] = bnd[a];
    return 0;
}

int bs_pf_set_path(bs_pf* pf, int path) {
    std::lock_guard<std::mutex> hold(pf->mu);
    if (path < 0 || path > 2) return fail("unknown path %d", path);
    if (path == 2 && pf->filters > 1) return fail("the graph path runs one filter, not a fleet");
    pf->path = path == 0 ? 1 : path;  // auto: the block path (the host has no large-N path)
    return 0;
}

int bs_pf_path(bs_pf* pf) {
    std::lock_guard<std::mutex> hold(pf->mu);
    return pf->path;
}

void bs_pf_destroy(bs_pf* pf) {
    if (!pf) return;
    { std::lock_guard<std::mutex> hold(pf->mu); }  // a call still running on it ends first
    delete pf;
}

// ---- for the tests ----

// run the filters' steps on a team of `threads` host threads each (1: the plain loop)
int bsh_set_team(bs_pf* pf, int threads) {
    if (threads < 1 || threads > 64) return fail("team of %d threads: 1 to 64", threads);
    pf->team = threads;
    return 0;
}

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
    for (int a = 0; a < NP_USED; ++a) m.p[a] = p[a];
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
