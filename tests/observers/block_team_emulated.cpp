// team.cuh's BlockTeam (the reductions and scans a CUDA block of the particle filter runs) on
// host threads, so that its logic is tested where no GPU is: one host thread per CUDA thread,
// __syncthreads a barrier of the whole block, a warp shuffle an exchange through memory between
// two barriers of the warp, members now and then giving up their core so that they drift
// apart. Each round runs the team's calls back to back, as pf_step does, with no barrier
// between them but their own, on integer values (every order of the sums is exact), and every
// member checks every result.
//
// usage: block_team_emulated THREADS ROUNDS; prints "ok CHECKS" or the first mismatches.
#include <atomic>
#include <barrier>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <thread>
#include <vector>

struct Dim { unsigned x; };
static thread_local Dim threadIdx;
static Dim blockDim;

struct Emulation {
    std::barrier<>* block = nullptr;
    std::vector<std::barrier<>*> warp;
    std::vector<double> slot;
};
static Emulation emu;
static thread_local uint64_t jitter = 1;

// now and then a member gives up its core before it writes: members drift apart
static void drift() {
    jitter = jitter * 6364136223846793005ull + 1442695040888963407ull;
    const unsigned d = jitter >> 58;  // 0..63
    if (d == 0) std::this_thread::sleep_for(std::chrono::microseconds(20));
    else if (d < 8) std::this_thread::yield();
}

#define __device__
#define __host__
#define __forceinline__ inline

static void __syncthreads() {
    drift();
    emu.block->arrive_and_wait();
}

static double shuffle_from(double x, unsigned src) {
    const unsigned t = threadIdx.x, w = t >> 5;
    drift();
    emu.slot[t] = x;
    emu.warp[w]->arrive_and_wait();
    double y = emu.slot[src];
    emu.warp[w]->arrive_and_wait();
    return y;
}

static double __shfl_down_sync(unsigned, double x, int o) {
    const unsigned lane = threadIdx.x & 31;
    return shuffle_from(x, lane + o < 32 ? threadIdx.x + o : threadIdx.x);
}

static double __shfl_up_sync(unsigned, double x, int o) {
    const unsigned lane = threadIdx.x & 31;
    return shuffle_from(x, lane >= (unsigned)o ? threadIdx.x - o : threadIdx.x);
}

#include "team.cuh"

using bs::BlockTeam;
using bs::TeamShared;

// the value of member t in round r, slot a: small integers, some negative
static double value(int r, int t, int a) {
    uint64_t h = (uint64_t)r * 0x9E3779B97F4A7C15ull ^ (uint64_t)t * 0xBF58476D1CE4E5B9ull ^
                 (uint64_t)a * 0x94D049BB133111EBull;
    h ^= h >> 31;
    h *= 0xD6E9F1A7C3B54A1Bull;
    h ^= h >> 29;
    return (double)((int64_t)(h % 2001) - 1000);
}

int main(int argc, char** argv) {
    const int size = argc > 1 ? atoi(argv[1]) : 256, rounds = argc > 2 ? atoi(argv[2]) : 4;
    if (size < 32 || size > 1024 || size % 32) {
        fprintf(stderr, "THREADS: a multiple of 32 in [32, 1024]\n");
        return 2;
    }
    blockDim.x = size;
    std::barrier<> block(size);
    emu.block = &block;
    for (int w = 0; w < size / 32; ++w) emu.warp.push_back(new std::barrier<>(32));
    emu.slot.assign(size, 0.0);
    TeamShared sh;
    std::atomic<long> checks{0}, wrong{0};

    auto body = [&](int t) {
        threadIdx.x = t;
        jitter = 0x1234567ull + t;
        BlockTeam team = {&sh};
        auto expect = [&](double got, double want, const char* what, int r, int a) {
            checks.fetch_add(1, std::memory_order_relaxed);
            if (got == want) return;
            if (wrong.fetch_add(1) < 10)
                printf("member %d round %d %s[%d]: %.17g, want %.17g\n", t, r, what, a, got,
                       want);
        };
        for (int r = 0; r < rounds; ++r) {
            // 15 sums and a largest (pf_step's weights)
            double v[16], want[16];
            for (int a = 0; a < 16; ++a) {
                v[a] = value(r, t, a);
                want[a] = a < 15 ? 0.0 : -INFINITY;
                for (int m = 0; m < size; ++m)
                    want[a] = a < 15 ? want[a] + value(r, m, a) : fmax(want[a], value(r, m, a));
            }
            team.all_reduce(v, 16, 15);
            for (int a = 0; a < 16; ++a) expect(v[a], want[a], "sum_max", r, a);
            // the smallest 4 by the largest of the negated, and the largest 4 (the bounds)
            double b[8], lo_hi[8];
            for (int a = 0; a < 8; ++a) {
                b[a] = value(r, t, 20 + a);
                lo_hi[a] = a < 4 ? INFINITY : -INFINITY;
                for (int m = 0; m < size; ++m)
                    lo_hi[a] = a < 4 ? fmin(lo_hi[a], value(r, m, 20 + a))
                                     : fmax(lo_hi[a], value(r, m, 20 + a));
            }
            bs::bounds_reduce(team, b);
            for (int a = 0; a < 8; ++a) expect(b[a], lo_hi[a], "bounds", r, a);
            // the scan of each member's total with 15 sums beside it (the moments)
            double mine = value(r, t, 40) + 1000.0, before = 0.0, total = 0.0;
            for (int m = 0; m < size; ++m) {
                double x = value(r, m, 40) + 1000.0;
                if (m < t) before += x;
                total += x;
            }
            double mo[15];
            for (int a = 0; a < 15; ++a) mo[a] = value(r, t, 50 + a);
            const double* off = team.scan_sum(mine, mo, 15);
            expect(off[t], before, "scan_sum off", r, t);
            expect(off[t + 1], before + mine, "scan_sum off", r, t + 1);
            expect(off[size], total, "scan_sum total", r, size);
            for (int a = 0; a < 15; ++a) {
                double s = 0.0;
                for (int m = 0; m < size; ++m) s += value(r, m, 50 + a);
                expect(mo[a], s, "scan_sum sums", r, a);
            }
            // a scan alone, and a single largest (a recovery's)
            off = team.scan(1.0);
            expect(off[t], (double)t, "scan", r, t);
            expect(off[size], (double)size, "scan total", r, size);
            double mx = (double)((t * 37 + r) % size);
            team.all_reduce(&mx, 1, 0);
            expect(mx, (double)(size - 1), "largest", r, 0);
        }
    };
    std::vector<std::thread> members;
    for (int t = 0; t < size; ++t) members.emplace_back(body, t);
    for (std::thread& m : members) m.join();
    for (std::barrier<>* w : emu.warp) delete w;
    if (wrong.load()) {
        printf("%ld of %ld results wrong\n", wrong.load(), checks.load());
        return 1;
    }
    printf("ok %ld\n", checks.load());
    return 0;
}
