// A CUDA thread block as the particle filter's team (pf_filter.cuh): all-reductions over the
// block by warp shuffles and one shared row per warp, and the scan of the members' totals
// into one shared table of offsets. The block size must be a multiple of 32, at most 1024.
#pragma once

#include "pf_filter.cuh"

namespace bs {

const int TEAM_MAX_VALUES = 16;
const unsigned FULL_MASK = 0xffffffffu;

struct SumOp { __device__ double operator()(double a, double b) const { return a + b; } };
struct MaxOp { __device__ double operator()(double a, double b) const { return fmax(a, b); } };
struct MinOp { __device__ double operator()(double a, double b) const { return fmin(a, b); } };

// shared memory of one team
struct TeamShared {
    double red[33 * TEAM_MAX_VALUES];  // a row per warp, then the result row
    double warp_sum[32];
    double off[1025];
};

struct BlockTeam {
    TeamShared* sh;

    __device__ int rank() const { return threadIdx.x; }
    __device__ int size() const { return blockDim.x; }
    __device__ void sync() { __syncthreads(); }

    template <class Op>
    __device__ void reduce(double* v, int k, Op op, double identity) {
        const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5;
        const int warps = (blockDim.x + 31) >> 5;
        for (int a = 0; a < k; ++a) {
            double x = v[a];
            for (int o = 16; o > 0; o >>= 1) x = op(x, __shfl_down_sync(FULL_MASK, x, o));
            if (lane == 0) sh->red[warp * TEAM_MAX_VALUES + a] = x;
        }
        __syncthreads();
        if (warp == 0) {
            for (int a = 0; a < k; ++a) {
                double x = lane < warps ? sh->red[lane * TEAM_MAX_VALUES + a] : identity;
                for (int o = 16; o > 0; o >>= 1) x = op(x, __shfl_down_sync(FULL_MASK, x, o));
                if (lane == 0) sh->red[32 * TEAM_MAX_VALUES + a] = x;
            }
        }
        __syncthreads();
        for (int a = 0; a < k; ++a) v[a] = sh->red[32 * TEAM_MAX_VALUES + a];
        __syncthreads();  // the rows may be written again
    }

    __device__ void sum(double* v, int k) { reduce(v, k, SumOp(), 0.0); }
    __device__ void max(double* v, int k) { reduce(v, k, MaxOp(), -INFINITY); }
    __device__ void min(double* v, int k) { reduce(v, k, MinOp(), INFINITY); }

    // off[0..size]: exclusive prefix of the members' totals, off[size] the grand total
    __device__ const double* scan(double mine) {
        const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5;
        const int warps = (blockDim.x + 31) >> 5;
        double x = mine;
        for (int o = 1; o < 32; o <<= 1) {
            double y = __shfl_up_sync(FULL_MASK, x, o);
            if (lane >= o) x += y;
        }
        if (lane == 31) sh->warp_sum[warp] = x;
        __syncthreads();
        if (warp == 0) {
            double w = lane < warps ? sh->warp_sum[lane] : 0.0;
            for (int o = 1; o < 32; o <<= 1) {
                double y = __shfl_up_sync(FULL_MASK, w, o);
                if (lane >= o) w += y;
            }
            sh->warp_sum[lane] = w;
        }
        __syncthreads();
        sh->off[threadIdx.x + 1] = (warp > 0 ? sh->warp_sum[warp - 1] : 0.0) + x;
        if (threadIdx.x == 0) sh->off[0] = 0.0;
        __syncthreads();
        return sh->off;
    }
};

}  // namespace bs
