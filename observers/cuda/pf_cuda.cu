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

#include <mutex>
#include <vector>

#include "pf_common.h"
#include "pf_graph.cuh"
#include "team.cuh"

using namespace bs;

namespace {

const int BLOCK_THREADS = 256;     // team size of the block path
const int GRAPH_THREADS = 256;     // threads per block of the graph path's particle kernels
const int COMBINE_THREADS = 1024;  // the single-block combining kernels
const int BLOCK_PATH_MAX_N = 4096;  // auto: the block path up to here (and for fleets)

#define CUDA_TRY(call)                                                                      \
    do {                                                                                    \
        cudaError_t e_ = (call);                                                            \
        if (e_ != cudaSuccess) return fail("%s: %s", #call, cudaGetErrorString(e_));       \
    } while (0)

// CUDA_TRY once copies are queued on the handle's stream: the stream is drained before the
// error returns, so that no copy still reads or writes the pinned buffers the next call fills
#define STREAM_TRY(pf, call)                                                                \
    do {                                                                                    \
        cudaError_t e_ = (call);                                                            \
        if (e_ != cudaSuccess) {                                                            \
            fail("%s: %s", #call, cudaGetErrorString(e_));                                  \
            cudaStreamSynchronize((pf)->stream);                                            \
            return -1;                                                                      \
        }                                                                                   \
    } while (0)

// every kernel takes the model by value, read in place in the launch's constant bank (taking
// its address, as the shared code's references do, makes no copy of it)
#define MODEL const __grid_constant__ PfModel

// ---- block path ----

__global__ void __launch_bounds__(BLOCK_THREADS)
prior_kernel(MODEL m, PfState* states, const double* __restrict__ x0,
             const double* __restrict__ sd0) {
    PfState& s = states[blockIdx.x];
    const int per = (m.n + blockDim.x - 1) / blockDim.x;
    const int lo = min(m.n, (int)threadIdx.x * per), hi = min(m.n, lo + per);
    prior_range(m, s, &x0[4 * blockIdx.x], &sd0[4 * blockIdx.x], lo, hi);
    if (threadIdx.x == 0) reset_scalars(s, &x0[4 * blockIdx.x], m.n);
}

// two blocks per SM at least (<= 128 registers a thread): a fleet fills the GPU in waves
__global__ void __launch_bounds__(BLOCK_THREADS, 2)
block_run_kernel(MODEL m, PfState* states, int k, RunIO io) {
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

// ---- graph path: one filter over the whole GPU (the phases of pf_graph.cuh) ----

#define PARTICLE_KERNEL __global__ void __launch_bounds__(GRAPH_THREADS)
#define COMBINE_KERNEL __global__ void __launch_bounds__(COMBINE_THREADS)
#define TEAM __shared__ TeamShared sh; BlockTeam team = {&sh}

// two blocks per SM as well: without the bound ptxas gave it 178 registers, one block of 8
// warps an SM to hide the latencies of its trigonometry and divisions
__global__ void __launch_bounds__(GRAPH_THREADS, 2)
g_weigh(MODEL m, PfState* s, Ctl* ctl, RunIO io, double* blk) {
    TEAM;
    graph_weigh(team, blockIdx.x, m, *s, *ctl, io, blk);
}

COMBINE_KERNEL g_combine_weights(MODEL m, Ctl* ctl, RunIO io,
                                 const double* __restrict__ blk, int nb) {
    TEAM;
    graph_combine_weights(team, m, *ctl, io, blk, nb);
}

PARTICLE_KERNEL g_recover(MODEL m, PfState* s, Ctl* ctl, RunIO io, double* blk) {
    if (!ctl->recover) return;
    TEAM;
    graph_recover(team, blockIdx.x, m, *s, *ctl, io, blk);
}

COMBINE_KERNEL g_combine_recovered(PfState* s, Ctl* ctl, const double* __restrict__ blk,
                                   int nb) {
    if (!ctl->recover) return;
    TEAM;
    graph_combine_recovered(team, *s, *ctl, blk, nb);
}

PARTICLE_KERNEL g_moments(MODEL m, PfState* s, Ctl* ctl, double* blk, double* tscan) {
    TEAM;
    graph_moments(team, blockIdx.x, m, *s, *ctl, blk, tscan);
}

COMBINE_KERNEL g_estimate(MODEL m, PfState* s, Ctl* ctl, RunIO io, const double* blk,
                          int nb, double* boff) {
    TEAM;
    graph_estimate(team, m, *s, *ctl, io, blk, nb, boff);
}

PARTICLE_KERNEL g_resample(MODEL m, PfState* s, Ctl* ctl, double* blk, const double* tscan,
                           const double* boff) {
    if (!ctl->resample) return;
    TEAM;
    graph_resample(team, blockIdx.x, m, *s, *ctl, blk, tscan, boff);
}

COMBINE_KERNEL g_finish(MODEL m, PfState* s, Ctl* ctl, RunIO io, const double* blk,
                        int nb) {
    TEAM;
    graph_finish(team, m, *s, *ctl, io, blk, nb);
}

// GPUs seen, 0 when none (or no driver), or when this build holds no code the device can run
// (an architecture older than the build's PTX): then `auto` stays on the CPU
int device_count() {
    int n = 0;
    cudaError_t e = cudaGetDeviceCount(&n);
    if (e != cudaSuccess) {
        cudaGetLastError();  // no driver or no device: cleared, and said
        fail("no usable CUDA device: %s", cudaGetErrorString(e));
        return 0;
    }
    cudaFuncAttributes attr;
    if (n > 0 && (e = cudaFuncGetAttributes(&attr, block_run_kernel)) != cudaSuccess) {
        cudaGetLastError();
        fail("this build holds no code the GPU can run: %s", cudaGetErrorString(e));
        return 0;
    }
    return n;
}

}  // namespace

struct bs_pf {
    std::mutex mu;        // one call on the handle at a time
    int n, filters, path;
    PfModel model;        // the parameters by value: every launch's constant bank
    PfState* d_states = nullptr;
    std::vector<PfState> states;  // host copies of the device pointers
    std::vector<PfState> read;    // the filters' states as last read back (bs_pf_states)
    double* d_particles = nullptr;
    cudaStream_t stream = nullptr;
    // run buffers (device and pinned), for up to cap steps per filter
    size_t cap = 0;
    // packed so that a run makes one copy each way (up_bytes, down_bytes): up, u_hold, u_now,
    // z, dt and then the mask's bytes; down, x, P, innov, nis, ess, derived and the flags
    double *d_in = nullptr, *h_in = nullptr;
    double *d_out = nullptr, *h_out = nullptr;
    // graph path
    int nb = 0;
    double *d_blk = nullptr, *d_tscan = nullptr, *d_boff = nullptr;
    Ctl* d_ctl = nullptr;
    cudaGraphExec_t graph = nullptr;
    size_t graph_cap = 0;  // the step count the graph was captured for
};

namespace {

const int IN_DOUBLES = 4 + 4 + 4 + 1, OUT_DOUBLES = 4 + 16 + 4 + 1 + 1 + ND;

size_t up_bytes(size_t rows) { return rows * (IN_DOUBLES * sizeof(double) + 4); }
size_t down_bytes(size_t rows) { return rows * (OUT_DOUBLES * sizeof(double) + 1); }
// the mask after a run's doubles going up, the flags after those coming down
uint8_t* mask_of(double* in, size_t rows) { return (uint8_t*)(in + rows * IN_DOUBLES); }
uint8_t* flags_of(double* out, size_t rows) { return (uint8_t*)(out + rows * OUT_DOUBLES); }

void free_run_buffers(bs_pf* pf) {
    cudaFree(pf->d_in);
    cudaFree(pf->d_out);
    cudaFreeHost(pf->h_in);
    cudaFreeHost(pf->h_out);
    pf->d_in = pf->d_out = pf->h_in = pf->h_out = nullptr;
    pf->cap = 0;
}

int ensure_capacity(bs_pf* pf, size_t k) {
    if (k <= pf->cap) return 0;
    free_run_buffers(pf);
    size_t rows = k * pf->filters;
    CUDA_TRY(cudaMalloc(&pf->d_in, up_bytes(rows)));
    CUDA_TRY(cudaMalloc(&pf->d_out, down_bytes(rows)));
    CUDA_TRY(cudaMallocHost(&pf->h_in, up_bytes(rows)));
    CUDA_TRY(cudaMallocHost(&pf->h_out, down_bytes(rows)));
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
    io.mask = mask_of(pf->d_in, rows);
    io.flags = flags_of(pf->d_out, rows);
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
    cudaStream_t st = pf->stream;
    PfState* s = pf->d_states;
    g_weigh<<<nb, GRAPH_THREADS, 0, st>>>(m, s, pf->d_ctl, io, pf->d_blk);
    g_combine_weights<<<1, COMBINE_THREADS, 0, st>>>(m, pf->d_ctl, io, pf->d_blk, nb);
    g_recover<<<nb, GRAPH_THREADS, 0, st>>>(m, s, pf->d_ctl, io, pf->d_blk);
    g_combine_recovered<<<1, COMBINE_THREADS, 0, st>>>(s, pf->d_ctl, pf->d_blk, nb);
    g_moments<<<nb, GRAPH_THREADS, 0, st>>>(m, s, pf->d_ctl, pf->d_blk, pf->d_tscan);
    g_estimate<<<1, COMBINE_THREADS, 0, st>>>(m, s, pf->d_ctl, io, pf->d_blk, nb, pf->d_boff);
    g_resample<<<nb, GRAPH_THREADS, 0, st>>>(m, s, pf->d_ctl, pf->d_blk, pf->d_tscan,
                                             pf->d_boff);
    g_finish<<<1, COMBINE_THREADS, 0, st>>>(m, s, pf->d_ctl, io, pf->d_blk, nb);
    cudaError_t launched = cudaGetLastError();  // a launch the capture refused
    cudaError_t ended = cudaStreamEndCapture(pf->stream, &g);  // ends it in any case
    if (launched != cudaSuccess || ended != cudaSuccess) {
        if (ended == cudaSuccess) cudaGraphDestroy(g);
        return fail("capturing the graph path: %s",
                    cudaGetErrorString(launched != cudaSuccess ? launched : ended));
    }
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
    { std::lock_guard<std::mutex> hold(pf->mu); }  // a call still running on it ends first
    if (pf->stream) cudaStreamSynchronize(pf->stream);
    if (pf->graph) cudaGraphExecDestroy(pf->graph);
    free_run_buffers(pf);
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

static int create_device(bs_pf* pf, const uint64_t* seeds) {
    if (device_count() < 1) return fail("no CUDA device (or no driver) on this machine");
    CUDA_TRY(cudaStreamCreateWithFlags(&pf->stream, cudaStreamNonBlocking));
    const size_t n = pf->n, per_filter = n * PARTICLE_DOUBLES;
    CUDA_TRY(cudaMalloc(&pf->d_particles, per_filter * pf->filters * sizeof(double)));
    CUDA_TRY(cudaMemsetAsync(pf->d_particles, 0, per_filter * pf->filters * sizeof(double),
                             pf->stream));
    pf->states.resize(pf->filters);
    pf->read.resize(pf->filters);
    for (int f = 0; f < pf->filters; ++f) {
        PfState& s = pf->states[f];
        lay_out(s, pf->d_particles + per_filter * f, n);
        s.seed = seeds[f];
        double zero[4] = {0, 0, 0, 0};
        reset_scalars(s, zero, pf->n);
    }
    CUDA_TRY(cudaMalloc(&pf->d_states, sizeof(PfState) * pf->filters));
    CUDA_TRY(cudaMemcpyAsync(pf->d_states, pf->states.data(), sizeof(PfState) * pf->filters,
                             cudaMemcpyHostToDevice, pf->stream));
    if (pf->filters == 1) {  // the graph path's work arrays
        pf->nb = graph_teams(pf->n);
        CUDA_TRY(cudaMalloc(&pf->d_blk, sizeof(double) * NCOLS * pf->nb));
        CUDA_TRY(cudaMalloc(&pf->d_tscan, sizeof(double) * (GRAPH_THREADS + 1) * pf->nb));
        CUDA_TRY(cudaMalloc(&pf->d_boff, sizeof(double) * (pf->nb + 1)));
        CUDA_TRY(cudaMalloc(&pf->d_ctl, sizeof(Ctl)));
    }
    CUDA_TRY(cudaStreamSynchronize(pf->stream));  // before the host's states may change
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
    pf->model = make_model(p, n, qsd, rinv, bnd, method, threshold, rough);
    return create_or_null(pf, create_device(pf, seeds));
}

int bs_pf_reset(bs_pf* pf, const double* x0, const double* sd0) {
    std::lock_guard<std::mutex> hold(pf->mu);
    double* d = nullptr;
    const size_t bytes = sizeof(double) * 4 * pf->filters;
    CUDA_TRY(cudaMalloc(&d, 2 * bytes));
    // whatever fails, the stream is drained and the prior's buffer freed before returning
    cudaError_t e = cudaMemcpyAsync(d, x0, bytes, cudaMemcpyHostToDevice, pf->stream);
    if (e == cudaSuccess)
        e = cudaMemcpyAsync(d + 4 * pf->filters, sd0, bytes, cudaMemcpyHostToDevice,
                            pf->stream);
    if (e == cudaSuccess) {
        prior_kernel<<<pf->filters, BLOCK_THREADS, 0, pf->stream>>>(pf->model, pf->d_states,
                                                                    d, d + 4 * pf->filters);
        e = cudaGetLastError();
    }
    cudaError_t done = cudaStreamSynchronize(pf->stream);
    cudaFree(d);
    if (e != cudaSuccess || done != cudaSuccess)
        return fail("prior: %s", cudaGetErrorString(e != cudaSuccess ? e : done));
    return 0;
}

int bs_pf_run(bs_pf* pf, int k, const double* u_hold, const double* u_now, const double* z,
              const uint8_t* mask, const double* dt, double* x, double* P, double* innov,
              double* nis, double* ess, double* derived_out, uint8_t* flags) {
    std::lock_guard<std::mutex> hold(pf->mu);
    if (k < 0) return fail("negative step count %d", k);
    if (k == 0) return 0;
    if (ensure_capacity(pf, k)) return -1;
    const size_t rows = (size_t)k * pf->filters;
    // inputs into the pinned buffer, one copy up and one down (up_bytes, down_bytes)
    memcpy(pf->h_in, u_hold, rows * 4 * sizeof(double));
    memcpy(pf->h_in + 4 * rows, u_now, rows * 4 * sizeof(double));
    memcpy(pf->h_in + 8 * rows, z, rows * 4 * sizeof(double));
    memcpy(pf->h_in + 12 * rows, dt, rows * sizeof(double));
    memcpy(mask_of(pf->h_in, rows), mask, rows * 4);
    STREAM_TRY(pf, cudaMemcpyAsync(pf->d_in, pf->h_in, up_bytes(rows), cudaMemcpyHostToDevice,
                                   pf->stream));
    RunIO io = device_io(pf, k);
    if (resolve_path(pf) == 1) {
        block_run_kernel<<<pf->filters, BLOCK_THREADS, 0, pf->stream>>>(pf->model,
                                                                        pf->d_states, k, io);
        STREAM_TRY(pf, cudaGetLastError());
    } else {
        if (build_graph(pf, k)) {
            cudaStreamSynchronize(pf->stream);
            return -1;
        }
        STREAM_TRY(pf, cudaMemsetAsync(&pf->d_ctl->t, 0, sizeof(int), pf->stream));
        for (int t = 0; t < k; ++t) STREAM_TRY(pf, cudaGraphLaunch(pf->graph, pf->stream));
    }
    STREAM_TRY(pf, cudaMemcpyAsync(pf->h_out, pf->d_out, down_bytes(rows),
                                   cudaMemcpyDeviceToHost, pf->stream));
    CUDA_TRY(cudaStreamSynchronize(pf->stream));
    const double* o = pf->h_out;
    memcpy(x, o, rows * 4 * sizeof(double));
    memcpy(P, o + 4 * rows, rows * 16 * sizeof(double));
    memcpy(innov, o + 20 * rows, rows * 4 * sizeof(double));
    memcpy(nis, o + 24 * rows, rows * sizeof(double));
    memcpy(ess, o + 25 * rows, rows * sizeof(double));
    memcpy(derived_out, o + 26 * rows, rows * ND * sizeof(double));
    memcpy(flags, flags_of(pf->h_out, rows), rows);
    return 0;
}

int bs_pf_state(bs_pf* pf, int filter, int64_t* st, double* fs) {
    std::lock_guard<std::mutex> hold(pf->mu);
    if (filter < 0 || filter >= pf->filters) return fail("no filter %d", filter);
    PfState s;
    STREAM_TRY(pf, cudaMemcpyAsync(&s, pf->d_states + filter, sizeof(PfState),
                                   cudaMemcpyDeviceToHost, pf->stream));
    CUDA_TRY(cudaStreamSynchronize(pf->stream));
    memcpy(st, s.st, sizeof(s.st));
    memcpy(fs, s.fs, sizeof(s.fs));
    return 0;
}

int bs_pf_states(bs_pf* pf, int64_t* st, double* fs) {
    std::lock_guard<std::mutex> hold(pf->mu);
    STREAM_TRY(pf, cudaMemcpyAsync(pf->read.data(), pf->d_states,
                                   sizeof(PfState) * pf->filters, cudaMemcpyDeviceToHost,
                                   pf->stream));
    CUDA_TRY(cudaStreamSynchronize(pf->stream));
    for (int f = 0; f < pf->filters; ++f) {
        memcpy(&st[5 * f], pf->read[f].st, sizeof(pf->read[f].st));
        memcpy(&fs[10 * f], pf->read[f].fs, sizeof(pf->read[f].fs));
    }
    return 0;
}

int bs_pf_particles(bs_pf* pf, int filter, double* X, double* lw) {
    std::lock_guard<std::mutex> hold(pf->mu);
    if (filter < 0 || filter >= pf->filters) return fail("no filter %d", filter);
    PfState s;
    STREAM_TRY(pf, cudaMemcpyAsync(&s, pf->d_states + filter, sizeof(PfState),
                                   cudaMemcpyDeviceToHost, pf->stream));
    CUDA_TRY(cudaStreamSynchronize(pf->stream));
    STREAM_TRY(pf, cudaMemcpyAsync(X, s.X[s.st[4]], sizeof(double) * 4 * pf->n,
                                   cudaMemcpyDeviceToHost, pf->stream));
    STREAM_TRY(pf, cudaMemcpyAsync(lw, s.lw, sizeof(double) * pf->n, cudaMemcpyDeviceToHost,
                                   pf->stream));
    CUDA_TRY(cudaStreamSynchronize(pf->stream));
    return 0;
}

int bs_pf_set_bounds(bs_pf* pf, const double* bnd) {
    std::lock_guard<std::mutex> hold(pf->mu);
    // the kernels take the model by value at each launch; the graph captured it, so it goes
    for (int a = 0; a < 9; ++a) pf->model.bnd[a] = bnd[a];
    if (pf->graph) {
        cudaGraphExecDestroy(pf->graph);
        pf->graph = nullptr;
        pf->graph_cap = 0;
    }
    return 0;
}

int bs_pf_set_path(bs_pf* pf, int path) {
    std::lock_guard<std::mutex> hold(pf->mu);
    if (path < 0 || path > 2) return fail("unknown path %d", path);
    if (path == 2 && pf->filters > 1) return fail("the graph path runs one filter, not a fleet");
    pf->path = path;
    return 0;
}

int bs_pf_path(bs_pf* pf) {
    std::lock_guard<std::mutex> hold(pf->mu);
    return resolve_path(pf);
}

}  // extern "C"
