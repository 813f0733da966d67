// A CUDA thread block as the particle filter's team (pf_filter.cuh): all-reductions over the
// block by warp shuffles and one shared row per warp (sums and largest values in one pass),
// and the scan of the members' totals into one shared table of offsets (with sums beside it).
// The block size must be a multiple of 32, at most 1024.
#pragma once

#include "pf_filter.cuh"

namespace bs {

const int TEAM_MAX_VALUES = 16;
const int TEAM_ROWS = 33 * TEAM_MAX_VALUES;  // a row per warp, then the result row
const unsigned FULL_MASK = 0xffffffffu;

// v[a] + w for a < nsum (a sum), the larger of the two after (a largest): one all-reduce
// for both kinds (the smallest is the largest of the negated values)
__device__ __forceinline__ double mixed(int a, int nsum, double v, double w) {
    return a < nsum ? v + w : fmax(v, w);
}

// shared memory of one team
struct TeamShared {
    double red[TEAM_ROWS];
    double warp_sum[32];
    double off[1025];
};

// An all-reduce takes two barriers and needs no third after its result is read: the next
// call's members write only the warps' rows before its first barrier (which warp 0 read
// before this call's second), and warp 0 writes the result row only after that first barrier,
// which a member still reading this result has not reached. A scan's table is read by all
// after its third barrier, as the next scan writes it only after its second.
struct BlockTeam {
    TeamShared* sh;

    __device__ int rank() const { return threadIdx.x; }
    __device__ int size() const { return blockDim.x; }
    __device__ void sync() { __syncthreads(); }

    // the k (<= TEAM_MAX_VALUES) values of v over the block's members, in place: the sum for
    // a < nsum, the largest after
    __device__ void all_reduce(double* v, int k, int nsum) {
        const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5;
        const int warps = (blockDim.x + 31) >> 5;
        double* red = sh->red;
        for (int a = 0; a < k; ++a) {
            double x = v[a];
            for (int o = 16; o > 0; o >>= 1)
                x = mixed(a, nsum, x, __shfl_down_sync(FULL_MASK, x, o));
            if (lane == 0) red[warp * TEAM_MAX_VALUES + a] = x;
        }
        __syncthreads();
        if (warp == 0) combine_warps(red, k, nsum, warps, lane);
        __syncthreads();
        for (int a = 0; a < k; ++a) v[a] = red[32 * TEAM_MAX_VALUES + a];
    }

    // off[0..size]: exclusive prefix of the members' totals, off[size] the grand total
    __device__ const double* scan(double mine) { return scan_sum(mine, nullptr, 0); }

    // scan(mine), and the sums of v[0..k) over the members in place, in the same barriers
    __device__ const double* scan_sum(double mine, double* v, int k) {
        const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5;
        const int warps = (blockDim.x + 31) >> 5;
        double* red = sh->red;
        double x = mine;
        for (int o = 1; o < 32; o <<= 1) {
            double y = __shfl_up_sync(FULL_MASK, x, o);
            if (lane >= o) x += y;
        }
        for (int a = 0; a < k; ++a) {
            double t = v[a];
            for (int o = 16; o > 0; o >>= 1) t += __shfl_down_sync(FULL_MASK, t, o);
            if (lane == 0) red[warp * TEAM_MAX_VALUES + a] = t;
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
            combine_warps(red, k, k, warps, lane);
        }
        __syncthreads();
        sh->off[threadIdx.x + 1] = (warp > 0 ? sh->warp_sum[warp - 1] : 0.0) + x;
        if (threadIdx.x == 0) sh->off[0] = 0.0;
        for (int a = 0; a < k; ++a) v[a] = red[32 * TEAM_MAX_VALUES + a];
        __syncthreads();  // every member's off is written
        return sh->off;
    }

   private:
    // warp 0: the warps' rows into the result row
    __device__ static void combine_warps(double* red, int k, int nsum, int warps, int lane) {
        for (int a = 0; a < k; ++a) {
            double x = lane < warps ? red[lane * TEAM_MAX_VALUES + a]
                                    : (a < nsum ? 0.0 : -INFINITY);
            for (int o = 16; o > 0; o >>= 1)
                x = mixed(a, nsum, x, __shfl_down_sync(FULL_MASK, x, o));
            if (lane == 0) red[32 * TEAM_MAX_VALUES + a] = x;
        }
    }
};

}  // namespace bs
