// The particle filter on an NVIDIA GPU: the C API of boomstate_pf.h.
//
// Two ways to run steps (bs_pf_set_path):
//  - block: one thread block per filter runs the whole batch of steps with the time loop inside
//    the kernel (pf_filter.cuh's pf_step on a BlockTeam); a fleet of B filters is one launch of
//    B blocks. For N up to a few thousand per filter, and for the live per-sample call.
//  - graph: for one filter with a large N, each step is eight kernels over the whole GPU
//    (weigh, combine, recover, combine, moments with a block scan, combine with the scan of the
//    block totals, resample, finish), captured once as a CUDA graph and replayed per step; the
//    step's inputs are read on the device at a step counter, so the graph never changes.
// Inputs and outputs go through pinned host buffers and one stream.
#include <cuda_runtime.h>
#include <stdlib.h>
#include <string.h>

#include <vector>

#include "pf_common.h"
#include "team.cuh"

using namespace bs;

namespace {

const int BLOCK_THREADS = 256;     // team size of the block path
const int GRAPH_THREADS = 256;     // threads per block of the graph path's particle kernels
const int GRAPH_PER_THREAD = 4;    // particles per thread there
const int COMBINE_THREADS = 1024;  // the single-block combining kernels
const int BLOCK_PATH_MAX_N = 4096;  // auto: the block path up to here (and for fleets)

// columns of a graph-path block's row of partial sums
enum { C_ACC = 0, C_MAX = 15, C_MO = 16, C_TOTAL = 31, C_RANGE = 32, NCOLS = 40 };

#define CUDA_TRY(call)                                                                      \
    do {                                                                                    \
        cudaError_t e_ = (call);                                                            \
        if (e_ != cudaSuccess) return fail("%s: %s", #call, cudaGetErrorString(e_));       \
    } while (0)

// what the graph path's kernels share between them, in device memory
struct Ctl {
    int t;               // step within the run
    int recover, equal, resample;
    uint8_t flags;
    double mx, total, u0;
};

struct RunIO {  // device arrays of a run of k steps (filters, k, ...)
    const double *u_hold, *u_now, *z, *dt;
    const uint8_t* mask;
    double *x, *P, *innov, *nis, *ess, *derived;
    uint8_t* flags;
};

__device__ inline PfIn input_at(const RunIO& io, size_t r) {
    PfIn in = {&io.u_hold[4 * r], &io.z[4 * r], &io.mask[4 * r], io.dt[r]};
    return in;
}

__device__ inline PfOut output_at(const RunIO& io, size_t r) {
    PfOut out = {&io.x[4 * r], &io.P[16 * r], &io.innov[4 * r], &io.nis[r], &io.ess[r],
                 &io.flags[r]};
    return out;
}

// ---- block path ----

__global__ void __launch_bounds__(BLOCK_THREADS)
prior_kernel(PfModel m, PfState* states, const double* x0, const double* sd0) {
    PfState& s = states[blockIdx.x];
    const int per = (m.n + blockDim.x - 1) / blockDim.x;
    const int lo = min(m.n, (int)threadIdx.x * per), hi = min(m.n, lo + per);
    prior_range(m, s, &x0[4 * blockIdx.x], &sd0[4 * blockIdx.x], lo, hi);
    if (threadIdx.x == 0) reset_scalars(s, &x0[4 * blockIdx.x], m.n);
}

// two blocks per SM at least (<= 128 registers a thread): a fleet fills the GPU in waves
__global__ void __launch_bounds__(BLOCK_THREADS, 2)
block_run_kernel(PfModel m, PfState* states, int k, RunIO io) {
    __shared__ TeamShared sh;
    BlockTeam team = {&sh};
    PfState& s = states[blockIdx.x];
    for (int t = 0; t < k; ++t) {
        size_t r = (size_t)blockIdx.x * k + t;
        PfOut out = output_at(io, r);
        pf_step(team, m, s, input_at(io, r), out);
        if (threadIdx.x == 0) derived(out.x, &io.u_now[4 * r], m.p, &io.derived[ND * r]);
    }
}

// ---- graph path: one filter over the whole GPU ----

__device__ inline void segment(int n, int* lo, int* hi) {
    int i0 = (blockIdx.x * blockDim.x + threadIdx.x) * GRAPH_PER_THREAD;
    *lo = min(n, i0);
    *hi = min(n, i0 + GRAPH_PER_THREAD);
}

__global__ void __launch_bounds__(GRAPH_THREADS)
g_weigh(PfModel m, PfState* sp, Ctl* ctl, RunIO io, double* blk) {
    __shared__ TeamShared sh;
    BlockTeam team = {&sh};
    PfState& s = *sp;
    PfIn in = input_at(io, ctl->t);
    int lo, hi;
    segment(m.n, &lo, &hi);
    double* X = s.X[s.st[4]];
    double* G = s.G[s.st[4]];
    double acc[16] = {0};
    double mx = -INFINITY, lwc = s.fs[0], wscale = s.fs[9];
    for (int i = lo; i < hi; ++i) {
        if (in.dt > 0.0) advance(m, s, &X[4 * i], &G[NG * i], (uint32_t)i, in.u, in.dt);
        double d[4];
        double ll = residuals(m, &X[4 * i], &G[NG * i], in, d);
        double lp = s.lw[i] - lwc;
        if (is_finite(ll) && lp > -INFINITY) {
            double w = s.ew[i] * wscale;
            acc[0] += w;
            for (int a = 0; a < 4; ++a) {
                acc[1 + a] += w * d[a];
                for (int c = 0; c <= a; ++c) acc[5 + tri(a, c)] += w * d[a] * d[c];
            }
            s.lw[i] = lp + ll;
        } else {
            s.lw[i] = -INFINITY;
        }
        mx = fmax(mx, s.lw[i]);
    }
    team.sum(acc, 15);
    team.max(&mx, 1);
    if (threadIdx.x == 0) {
        for (int c = 0; c < 15; ++c) blk[NCOLS * blockIdx.x + C_ACC + c] = acc[c];
        blk[NCOLS * blockIdx.x + C_MAX] = mx;
    }
}

// the single-block combination of nb rows: column c0..c0+k-1 by op
template <class Op>
__device__ void combine_rows(BlockTeam& team, const double* blk, int nb, int c0, int k,
                             double* v, Op op, double identity) {
    for (int a = 0; a < k; ++a) v[a] = identity;
    for (int b = threadIdx.x; b < nb; b += blockDim.x)
        for (int a = 0; a < k; ++a) v[a] = op(v[a], blk[NCOLS * b + c0 + a]);
    team.reduce(v, k, op, identity);
}

__global__ void __launch_bounds__(COMBINE_THREADS)
g_combine_weights(PfModel m, PfState* sp, Ctl* ctl, RunIO io, const double* blk, int nb) {
    __shared__ TeamShared sh;
    BlockTeam team = {&sh};
    double acc[15], mx;
    combine_rows(team, blk, nb, C_ACC, 15, acc, SumOp(), 0.0);
    combine_rows(team, blk, nb, C_MAX, 1, &mx, MaxOp(), -INFINITY);
    if (threadIdx.x == 0) {
        PfIn in = input_at(io, ctl->t);
        PfOut out = output_at(io, ctl->t);
        *out.nis = innovation_nis(acc, m, in, out.innov);
        ctl->mx = mx;
        ctl->recover = !(mx >= LOG_TINY);
        ctl->equal = 0;
        ctl->flags = in.mask[0] || in.mask[1] || in.mask[2] || in.mask[3] ? 0 : FLAG_PREDICT_ONLY;
    }
}

__global__ void __launch_bounds__(GRAPH_THREADS)
g_recover(PfModel m, PfState* sp, Ctl* ctl, RunIO io, double* blk) {
    if (!ctl->recover) return;
    __shared__ TeamShared sh;
    BlockTeam team = {&sh};
    PfState& s = *sp;
    PfIn in = input_at(io, ctl->t);
    int lo, hi;
    segment(m.n, &lo, &hi);
    double* X = s.X[s.st[4]];
    double* G = s.G[s.st[4]];
    double mx = -INFINITY;
    for (int i = lo; i < hi; ++i) {
        s.lw[i] = recover(m, s, &X[4 * i], &G[NG * i], (uint32_t)i, in);
        mx = fmax(mx, s.lw[i]);
    }
    team.max(&mx, 1);
    if (threadIdx.x == 0) blk[NCOLS * blockIdx.x + C_MAX] = mx;
}

__global__ void __launch_bounds__(COMBINE_THREADS)
g_combine_recovered(PfState* sp, Ctl* ctl, const double* blk, int nb) {
    if (!ctl->recover) return;
    __shared__ TeamShared sh;
    BlockTeam team = {&sh};
    double mx;
    combine_rows(team, blk, nb, C_MAX, 1, &mx, MaxOp(), -INFINITY);
    if (threadIdx.x == 0) {
        ctl->flags |= FLAG_RECOVERED;
        sp->st[2] += 1;
        ctl->equal = !(mx > -INFINITY);
        ctl->mx = ctl->equal ? 0.0 : mx;
    }
}

__global__ void __launch_bounds__(GRAPH_THREADS)
g_moments(PfModel m, PfState* sp, Ctl* ctl, double* blk, double* tscan) {
    __shared__ TeamShared sh;
    BlockTeam team = {&sh};
    PfState& s = *sp;
    int lo, hi;
    segment(m.n, &lo, &hi);
    const double* X = s.X[s.st[4]];
    const double mx = ctl->mx;
    double mo[15] = {0}, mine = 0.0;
    for (int i = lo; i < hi; ++i) {
        if (ctl->equal) s.lw[i] = 0.0;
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
    team.sum(mo, 15);
    const double* off = team.scan(mine);
    tscan[(size_t)(blockDim.x + 1) * blockIdx.x + threadIdx.x] = off[threadIdx.x];
    if (threadIdx.x == 0) {
        tscan[(size_t)(blockDim.x + 1) * blockIdx.x + blockDim.x] = off[blockDim.x];
        for (int c = 0; c < 15; ++c) blk[NCOLS * blockIdx.x + C_MO + c] = mo[c];
        blk[NCOLS * blockIdx.x + C_TOTAL] = off[blockDim.x];
    }
}

__global__ void __launch_bounds__(COMBINE_THREADS)
g_estimate(PfModel m, PfState* sp, Ctl* ctl, RunIO io, const double* blk, int nb,
           double* boff) {
    __shared__ TeamShared sh;
    BlockTeam team = {&sh};
    PfState& s = *sp;
    double mo[15];
    combine_rows(team, blk, nb, C_MO, 15, mo, SumOp(), 0.0);
    // block offsets: each thread a run of blocks, then the scan of the runs
    const int per = (nb + blockDim.x - 1) / blockDim.x;
    const int b0 = min(nb, (int)threadIdx.x * per), b1 = min(nb, b0 + per);
    double mine = 0.0;
    for (int b = b0; b < b1; ++b) mine += blk[NCOLS * b + C_TOTAL];
    const double* off = team.scan(mine);
    double c = off[threadIdx.x];
    for (int b = b0; b < b1; ++b) {
        boff[b] = c;
        c += blk[NCOLS * b + C_TOTAL];
    }
    if (threadIdx.x == 0) boff[nb] = off[blockDim.x];
    if (threadIdx.x != 0) return;
    const double total = off[blockDim.x];
    PfOut out = output_at(io, ctl->t);
    double ess = total * total / mo[0];
    bool ok = total > 0.0;
    double xhat[4];
    for (int a = 0; a < 4; ++a) {
        double ma = mo[1 + a] / total;
        xhat[a] = s.fs[1 + a] + ma;
        ok = ok && is_finite(xhat[a]);
        for (int cc = 0; cc <= a; ++cc) {
            double v = mo[5 + tri(a, cc)] / total - ma * (mo[1 + cc] / total);
            if (a == cc) v = fmax(v, 0.0);
            out.P[4 * a + cc] = v;
            out.P[4 * cc + a] = v;
            ok = ok && is_finite(v);
        }
    }
    if (!ok) {
        ctl->flags |= FLAG_DIVERGED;
        s.st[3] += 1;
    }
    for (int a = 0; a < 4; ++a) {
        out.x[a] = ok ? xhat[a] : s.fs[1 + a];
        if (ok) s.fs[1 + a] = xhat[a];
        s.fs[5 + a] = 0.0;
    }
    *out.ess = ess;
    s.fs[0] = ctl->mx + log(total);
    s.fs[9] = 1.0 / total;
    ctl->total = total;
    ctl->resample = m.threshold >= 1.0 || ess < m.threshold * m.n || !(ess >= 1.0);
    ctl->u0 = uniform(draw(s.seed, (uint64_t)s.st[0], 0, STREAM_RESAMPLE).w[0]);
    derived(out.x, &io.u_now[4 * ctl->t], m.p, &io.derived[ND * ctl->t]);
}

__global__ void __launch_bounds__(GRAPH_THREADS)
g_resample(PfModel m, PfState* sp, const Ctl* ctl, double* blk, const double* tscan,
           const double* boff, int nb) {
    if (!ctl->resample) return;
    __shared__ TeamShared sh;
    BlockTeam team = {&sh};
    PfState& s = *sp;
    const int n = m.n, cur = (int)s.st[4];
    int lo, hi;
    segment(n, &lo, &hi);
    const double* X = s.X[cur];
    const double* G = s.G[cur];
    double* Xn = s.X[1 - cur];
    double* Gn = s.G[1 - cur];
    const double scale = n / ctl->total, u0 = ctl->u0;
    const double* ts = &tscan[(size_t)(blockDim.x + 1) * blockIdx.x];
    const double base = boff[blockIdx.x];
    const bool first = blockIdx.x == 0 && threadIdx.x == 0;
    const bool last_in_block = threadIdx.x + 1 == blockDim.x;
    double start = base + ts[threadIdx.x];
    double end = last_in_block ? boff[blockIdx.x + 1] : base + ts[threadIdx.x + 1];
    int j_lo = first ? 0 : offspring_bound(start * scale - u0, 0, n);
    int j_end = hi >= n ? n : offspring_bound(end * scale - u0, 0, n);
    double rng[8] = {INFINITY, INFINITY, INFINITY, INFINITY,
                     -INFINITY, -INFINITY, -INFINITY, -INFINITY};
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
        j_lo = max(j_lo, j_hi);
    }
    for (int j = lo; j < hi; ++j) {
        s.lw[j] = 0.0;
        s.ew[j] = 1.0;
    }
    team.min(rng, 4);
    team.max(rng + 4, 4);
    if (threadIdx.x == 0)
        for (int a = 0; a < 8; ++a) blk[NCOLS * blockIdx.x + C_RANGE + a] = rng[a];
}

__global__ void __launch_bounds__(COMBINE_THREADS)
g_finish(PfModel m, PfState* sp, Ctl* ctl, RunIO io, const double* blk, int nb) {
    __shared__ TeamShared sh;
    BlockTeam team = {&sh};
    PfState& s = *sp;
    if (ctl->resample) {
        double lo[4], hi[4];
        combine_rows(team, blk, nb, C_RANGE, 4, lo, MinOp(), INFINITY);
        combine_rows(team, blk, nb, C_RANGE + 4, 4, hi, MaxOp(), -INFINITY);
        if (threadIdx.x == 0) {
            s.st[4] = 1 - s.st[4];
            s.fs[0] = log((double)m.n);
            s.fs[9] = 1.0 / m.n;
            s.st[1] += 1;
            if (m.rough > 0.0) {
                double k = m.rough * pow((double)m.n, -0.25);
                for (int a = 0; a < 4; ++a) s.fs[5 + a] = k * (hi[a] - lo[a]);
            }
            ctl->flags |= FLAG_RESAMPLED;
        }
    }
    if (threadIdx.x == 0) {
        io.flags[ctl->t] = ctl->flags;
        s.st[0] += 1;
        ctl->t += 1;
    }
}

int device_count() {
    int n = 0;
    if (cudaGetDeviceCount(&n) != cudaSuccess) {
        cudaGetLastError();  // no driver or no device: clear the sticky error
        return 0;
    }
    return n;
}

}  // namespace

struct bs_pf {
    int n, filters, path;
    PfModel model;        // model.p points to device memory
    double* d_p = nullptr;
    PfState* d_states = nullptr;
    std::vector<PfState> states;  // host copies of the device pointers
    double* d_particles = nullptr;
    cudaStream_t stream = nullptr;
    // run buffers (device and pinned), for up to cap steps per filter
    size_t cap = 0;
    double *d_in = nullptr, *h_in = nullptr;      // u_hold, u_now, z, dt
    double *d_out = nullptr, *h_out = nullptr;    // x, P, innov, nis, ess, derived
    uint8_t *d_bytes = nullptr, *h_bytes = nullptr;  // mask, flags
    // graph path
    int nb = 0;
    double *d_blk = nullptr, *d_tscan = nullptr, *d_boff = nullptr;
    Ctl* d_ctl = nullptr;
    cudaGraphExec_t graph = nullptr;
    size_t graph_cap = 0;  // the step count the graph was captured for
};

namespace {

const int IN_DOUBLES = 4 + 4 + 4 + 1, OUT_DOUBLES = 4 + 16 + 4 + 1 + 1 + ND, BYTES = 4 + 1;

void free_run_buffers(bs_pf* pf) {
    cudaFree(pf->d_in);
    cudaFree(pf->d_out);
    cudaFree(pf->d_bytes);
    cudaFreeHost(pf->h_in);
    cudaFreeHost(pf->h_out);
    cudaFreeHost(pf->h_bytes);
    pf->d_in = pf->d_out = pf->h_in = pf->h_out = nullptr;
    pf->d_bytes = pf->h_bytes = nullptr;
    pf->cap = 0;
}

int ensure_capacity(bs_pf* pf, size_t k) {
    if (k <= pf->cap) return 0;
    free_run_buffers(pf);
    size_t rows = k * pf->filters;
    CUDA_TRY(cudaMalloc(&pf->d_in, rows * IN_DOUBLES * sizeof(double)));
    CUDA_TRY(cudaMalloc(&pf->d_out, rows * OUT_DOUBLES * sizeof(double)));
    CUDA_TRY(cudaMalloc(&pf->d_bytes, rows * BYTES));
    CUDA_TRY(cudaMallocHost(&pf->h_in, rows * IN_DOUBLES * sizeof(double)));
    CUDA_TRY(cudaMallocHost(&pf->h_out, rows * OUT_DOUBLES * sizeof(double)));
    CUDA_TRY(cudaMallocHost(&pf->h_bytes, rows * BYTES));
    pf->cap = k;
    if (pf->graph) {  // captured with the old buffers
        cudaGraphExecDestroy(pf->graph);
        pf->graph = nullptr;
        pf->graph_cap = 0;
    }
    return 0;
}

RunIO device_io(bs_pf* pf, size_t k) {
    size_t rows = k * pf->filters;
    RunIO io;
    double* in = pf->d_in;
    io.u_hold = in;
    io.u_now = in + 4 * rows;
    io.z = in + 8 * rows;
    io.dt = in + 12 * rows;
    double* out = pf->d_out;
    io.x = out;
    io.P = out + 4 * rows;
    io.innov = out + 20 * rows;
    io.nis = out + 24 * rows;
    io.ess = out + 25 * rows;
    io.derived = out + 26 * rows;
    io.mask = pf->d_bytes;
    io.flags = pf->d_bytes + 4 * rows;
    return io;
}

int build_graph(bs_pf* pf, size_t k) {
    if (pf->graph && pf->graph_cap == k) return 0;
    if (pf->graph) cudaGraphExecDestroy(pf->graph);
    pf->graph = nullptr;
    RunIO io = device_io(pf, k);
    const PfModel m = pf->model;
    const int nb = pf->nb;
    cudaGraph_t g;
    CUDA_TRY(cudaStreamBeginCapture(pf->stream, cudaStreamCaptureModeThreadLocal));
    g_weigh<<<nb, GRAPH_THREADS, 0, pf->stream>>>(m, pf->d_states, pf->d_ctl, io, pf->d_blk);
    g_combine_weights<<<1, COMBINE_THREADS, 0, pf->stream>>>(m, pf->d_states, pf->d_ctl, io,
                                                              pf->d_blk, nb);
    g_recover<<<nb, GRAPH_THREADS, 0, pf->stream>>>(m, pf->d_states, pf->d_ctl, io, pf->d_blk);
    g_combine_recovered<<<1, COMBINE_THREADS, 0, pf->stream>>>(pf->d_states, pf->d_ctl,
                                                                pf->d_blk, nb);
    g_moments<<<nb, GRAPH_THREADS, 0, pf->stream>>>(m, pf->d_states, pf->d_ctl, pf->d_blk,
                                                     pf->d_tscan);
    g_estimate<<<1, COMBINE_THREADS, 0, pf->stream>>>(m, pf->d_states, pf->d_ctl, io,
                                                       pf->d_blk, nb, pf->d_boff);
    g_resample<<<nb, GRAPH_THREADS, 0, pf->stream>>>(m, pf->d_states, pf->d_ctl, pf->d_blk,
                                                      pf->d_tscan, pf->d_boff, nb);
    g_finish<<<1, COMBINE_THREADS, 0, pf->stream>>>(m, pf->d_states, pf->d_ctl, io, pf->d_blk,
                                                     nb);
    CUDA_TRY(cudaStreamEndCapture(pf->stream, &g));
    cudaError_t e = cudaGraphInstantiate(&pf->graph, g, 0);
    cudaGraphDestroy(g);
    if (e != cudaSuccess) return fail("cudaGraphInstantiate: %s", cudaGetErrorString(e));
    pf->graph_cap = k;
    return 0;
}

int resolve_path(const bs_pf* pf) {
    if (pf->path != 0) return pf->path;
    return pf->filters > 1 || pf->n <= BLOCK_PATH_MAX_N ? 1 : 2;
}

}  // namespace

extern "C" {

int bs_pf_api_version(void) { return BS_PF_API_VERSION; }
const char* bs_pf_backend(void) { return "cuda"; }
int bs_pf_device_count(void) { return device_count(); }

const char* bs_pf_device_name(void) {
    static char name[256];
    cudaDeviceProp prop;
    if (device_count() < 1 || cudaGetDeviceProperties(&prop, 0) != cudaSuccess) return "";
    snprintf(name, sizeof(name), "%s", prop.name);
    return name;
}

const char* bs_pf_last_error(void) { return error_buffer(); }

void bs_pf_destroy(bs_pf* pf) {
    if (!pf) return;
    if (pf->graph) cudaGraphExecDestroy(pf->graph);
    free_run_buffers(pf);
    cudaFree(pf->d_p);
    cudaFree(pf->d_states);
    cudaFree(pf->d_particles);
    cudaFree(pf->d_blk);
    cudaFree(pf->d_tscan);
    cudaFree(pf->d_boff);
    cudaFree(pf->d_ctl);
    if (pf->stream) cudaStreamDestroy(pf->stream);
    delete pf;
}

static bs_pf* create_or_null(bs_pf* pf, int rc) {
    if (rc == 0) return pf;
    bs_pf_destroy(pf);
    return nullptr;
}

static int create_device(bs_pf* pf, const double* p, int np, const uint64_t* seeds) {
    if (device_count() < 1) return fail("no CUDA device (or no driver) on this machine");
    CUDA_TRY(cudaStreamCreateWithFlags(&pf->stream, cudaStreamNonBlocking));
    CUDA_TRY(cudaMalloc(&pf->d_p, np * sizeof(double)));
    CUDA_TRY(cudaMemcpy(pf->d_p, p, np * sizeof(double), cudaMemcpyHostToDevice));
    pf->model.p = pf->d_p;
    const size_t n = pf->n, per_filter = n * (4 + 4 + NG + NG + 2);
    CUDA_TRY(cudaMalloc(&pf->d_particles, per_filter * pf->filters * sizeof(double)));
    CUDA_TRY(cudaMemset(pf->d_particles, 0, per_filter * pf->filters * sizeof(double)));
    pf->states.resize(pf->filters);
    for (int f = 0; f < pf->filters; ++f) {
        PfState& s = pf->states[f];
        double* at = pf->d_particles + per_filter * f;
        s.X[0] = at; at += 4 * n;
        s.X[1] = at; at += 4 * n;
        s.G[0] = at; at += NG * n;
        s.G[1] = at; at += NG * n;
        s.lw = at; at += n;
        s.ew = at;
        s.seed = seeds[f];
        double zero[4] = {0, 0, 0, 0};
        reset_scalars(s, zero, pf->n);
    }
    CUDA_TRY(cudaMalloc(&pf->d_states, sizeof(PfState) * pf->filters));
    CUDA_TRY(cudaMemcpy(pf->d_states, pf->states.data(), sizeof(PfState) * pf->filters,
                        cudaMemcpyHostToDevice));
    if (pf->filters == 1) {  // the graph path's work arrays
        const int per_block = GRAPH_THREADS * GRAPH_PER_THREAD;
        pf->nb = (pf->n + per_block - 1) / per_block;
        CUDA_TRY(cudaMalloc(&pf->d_blk, sizeof(double) * NCOLS * pf->nb));
        CUDA_TRY(cudaMalloc(&pf->d_tscan, sizeof(double) * (GRAPH_THREADS + 1) * pf->nb));
        CUDA_TRY(cudaMalloc(&pf->d_boff, sizeof(double) * (pf->nb + 1)));
        CUDA_TRY(cudaMalloc(&pf->d_ctl, sizeof(Ctl)));
    }
    return ensure_capacity(pf, 64);
}

bs_pf* bs_pf_create(int n, int filters, const double* p, int np, const double* qsd,
                    const double* rinv, const double* bnd, int method, double threshold,
                    double rough, const uint64_t* seeds) {
    if (check_create(n, filters, np, method, threshold, rough)) return nullptr;
    bs_pf* pf = new bs_pf;
    pf->n = n;
    pf->filters = filters;
    pf->path = 0;
    pf->model = make_model(nullptr, n, qsd, rinv, bnd, method, threshold, rough);
    return create_or_null(pf, create_device(pf, p, np, seeds));
}

int bs_pf_reset(bs_pf* pf, const double* x0, const double* sd0) {
    double* d = nullptr;
    const size_t bytes = sizeof(double) * 4 * pf->filters;
    CUDA_TRY(cudaMalloc(&d, 2 * bytes));
    CUDA_TRY(cudaMemcpyAsync(d, x0, bytes, cudaMemcpyHostToDevice, pf->stream));
    CUDA_TRY(cudaMemcpyAsync(d + 4 * pf->filters, sd0, bytes, cudaMemcpyHostToDevice,
                             pf->stream));
    prior_kernel<<<pf->filters, BLOCK_THREADS, 0, pf->stream>>>(pf->model, pf->d_states, d,
                                                                d + 4 * pf->filters);
    cudaError_t e = cudaStreamSynchronize(pf->stream);
    cudaFree(d);
    if (e != cudaSuccess) return fail("prior: %s", cudaGetErrorString(e));
    CUDA_TRY(cudaGetLastError());
    return 0;
}

int bs_pf_run(bs_pf* pf, int k, const double* u_hold, const double* u_now, const double* z,
              const uint8_t* mask, const double* dt, double* x, double* P, double* innov,
              double* nis, double* ess, double* derived_out, uint8_t* flags) {
    if (k < 0) return fail("negative step count %d", k);
    if (k == 0) return 0;
    if (ensure_capacity(pf, k)) return -1;
    const size_t rows = (size_t)k * pf->filters;
    // inputs into the pinned buffer, one copy up
    memcpy(pf->h_in, u_hold, rows * 4 * sizeof(double));
    memcpy(pf->h_in + 4 * rows, u_now, rows * 4 * sizeof(double));
    memcpy(pf->h_in + 8 * rows, z, rows * 4 * sizeof(double));
    memcpy(pf->h_in + 12 * rows, dt, rows * sizeof(double));
    memcpy(pf->h_bytes, mask, rows * 4);
    CUDA_TRY(cudaMemcpyAsync(pf->d_in, pf->h_in, rows * IN_DOUBLES * sizeof(double),
                             cudaMemcpyHostToDevice, pf->stream));
    CUDA_TRY(cudaMemcpyAsync(pf->d_bytes, pf->h_bytes, rows * 4, cudaMemcpyHostToDevice,
                             pf->stream));
    RunIO io = device_io(pf, k);
    if (resolve_path(pf) == 1) {
        block_run_kernel<<<pf->filters, BLOCK_THREADS, 0, pf->stream>>>(pf->model,
                                                                        pf->d_states, k, io);
        CUDA_TRY(cudaGetLastError());
    } else {
        if (build_graph(pf, k)) return -1;
        CUDA_TRY(cudaMemsetAsync(&pf->d_ctl->t, 0, sizeof(int), pf->stream));
        for (int t = 0; t < k; ++t) CUDA_TRY(cudaGraphLaunch(pf->graph, pf->stream));
    }
    CUDA_TRY(cudaMemcpyAsync(pf->h_out, pf->d_out, rows * OUT_DOUBLES * sizeof(double),
                             cudaMemcpyDeviceToHost, pf->stream));
    CUDA_TRY(cudaMemcpyAsync(pf->h_bytes + 4 * rows, pf->d_bytes + 4 * rows, rows,
                             cudaMemcpyDeviceToHost, pf->stream));
    CUDA_TRY(cudaStreamSynchronize(pf->stream));
    const double* o = pf->h_out;
    memcpy(x, o, rows * 4 * sizeof(double));
    memcpy(P, o + 4 * rows, rows * 16 * sizeof(double));
    memcpy(innov, o + 20 * rows, rows * 4 * sizeof(double));
    memcpy(nis, o + 24 * rows, rows * sizeof(double));
    memcpy(ess, o + 25 * rows, rows * sizeof(double));
    memcpy(derived_out, o + 26 * rows, rows * ND * sizeof(double));
    memcpy(flags, pf->h_bytes + 4 * rows, rows);
    return 0;
}

int bs_pf_state(bs_pf* pf, int filter, int64_t* st, double* fs) {
    if (filter < 0 || filter >= pf->filters) return fail("no filter %d", filter);
    PfState s;
    CUDA_TRY(cudaMemcpy(&s, pf->d_states + filter, sizeof(PfState), cudaMemcpyDeviceToHost));
    memcpy(st, s.st, sizeof(s.st));
    memcpy(fs, s.fs, sizeof(s.fs));
    return 0;
}

int bs_pf_particles(bs_pf* pf, int filter, double* X, double* lw) {
    if (filter < 0 || filter >= pf->filters) return fail("no filter %d", filter);
    PfState s;
    CUDA_TRY(cudaMemcpy(&s, pf->d_states + filter, sizeof(PfState), cudaMemcpyDeviceToHost));
    CUDA_TRY(cudaMemcpy(X, s.X[s.st[4]], sizeof(double) * 4 * pf->n, cudaMemcpyDeviceToHost));
    CUDA_TRY(cudaMemcpy(lw, s.lw, sizeof(double) * pf->n, cudaMemcpyDeviceToHost));
    return 0;
}

int bs_pf_set_path(bs_pf* pf, int path) {
    if (path < 0 || path > 2) return fail("unknown path %d", path);
    if (path == 2 && pf->filters > 1) return fail("the graph path runs one filter, not a fleet");
    pf->path = path;
    return 0;
}

int bs_pf_path(bs_pf* pf) { return resolve_path(pf); }

}  // extern "C"
