// The particle filter step of pf_filter.cuh split into eight phases over many teams, for one
// filter with a large N on the whole GPU (pf_cuda.cu replays them as a CUDA graph). Each
// "particle" phase runs on nb teams (CUDA blocks), team b owning particles [b B, (b + 1) B)
// with B = GRAPH_BLOCK_PARTICLES, in segments per member; each "combine" phase runs on one
// team over the nb rows of partial sums. The host build runs the same phases, team after team
// (pf_host.cpp), so that the tests check this path as well.
//
// What pf_step does in registers between its syncs, this path keeps in device memory: Ctl (the
// step's scalars), blk (nb, NCOLS) partial sums, tscan (nb, team size + 1) the members' scan
// within each team, boff (nb + 1) the teams' offsets. The resampling ranges tile 0..N-1
// exactly for the same reason as in pf_step: every end is read from one table.
#pragma once

#include "pf_filter.cuh"

namespace bs {

const int GRAPH_BLOCK_PARTICLES = 1024;
// columns of a team's row of partial sums
// (C_ACC's sums, then C_MAX: one all-reduce; C_RANGE holds the smallest values negated, then
// the largest: one all-reduce of the largest)
enum { C_ACC = 0, C_MAX = 15, C_MO = 16, C_TOTAL = 31, C_RANGE = 32, NCOLS = 40 };

struct Ctl {
    int t;  // step within the run
    int recover, equal, resample;
    uint8_t flags;
    double mx, total, u0;
};

struct RunIO {  // arrays of a run of k steps (filters, k, ...)
    const double *u_hold, *u_now, *z, *dt;
    const uint8_t* mask;
    double *x, *P, *innov, *nis, *ess, *derived;
    uint8_t* flags;
};

HD PfIn input_at(const RunIO& io, size_t r) {
    PfIn in = {&io.u_hold[4 * r], &io.z[4 * r], &io.mask[4 * r], io.dt[r]};
    return in;
}

HD PfOut output_at(const RunIO& io, size_t r) {
    PfOut out = {&io.x[4 * r], &io.P[16 * r], &io.innov[4 * r], &io.nis[r], &io.ess[r],
                 &io.flags[r]};
    return out;
}

// the particles of member `rank` of team b
template <class Team>
HD void member_segment(const Team& team, int n, int b, int* lo, int* hi) {
    const int base = b * GRAPH_BLOCK_PARTICLES;
    const int per = (GRAPH_BLOCK_PARTICLES + team.size() - 1) / team.size();
    const int a = base + team.rank() * per;
    const int end = base + GRAPH_BLOCK_PARTICLES < n ? base + GRAPH_BLOCK_PARTICLES : n;
    *lo = a < end ? a : end;
    *hi = a + per < end ? a + per : end;
}

HD int graph_teams(int n) { return (n + GRAPH_BLOCK_PARTICLES - 1) / GRAPH_BLOCK_PARTICLES; }

// v[a] over the nb rows of column c0 + a (a < k), on one team, in one all-reduce: the sum for
// a < nsum, the largest after
template <class Team>
HD void combine_rows(Team& team, const double* blk, int nb, int c0, int k, int nsum, double* v) {
    for (int a = 0; a < k; ++a) v[a] = a < nsum ? 0.0 : -INFINITY;
    for (int b = team.rank(); b < nb; b += team.size())
        for (int a = 0; a < k; ++a) {
            double x = blk[NCOLS * b + c0 + a];
            v[a] = a < nsum ? v[a] + x : fmax(v[a], x);
        }
    team.all_reduce(v, k, nsum);
}

// 1. propagate and weigh team b's particles; its prior-weighted sums and largest log weight
template <class Team>
HD void graph_weigh(Team& team, int b, const PfModel& m, PfState& s, const Ctl& ctl,
                    const RunIO& io, double* blk) {
    PfIn in = input_at(io, ctl.t);
    int lo, hi;
    member_segment(team, m.n, b, &lo, &hi);
    double* X = s.X[s.st[4]];
    double* G = s.G[s.st[4]];
    double acc[16] = {0};  // the sums, then the largest log weight (C_ACC .. C_MAX)
    acc[15] = -INFINITY;
    weigh_range(m, s, X, G, in, lo, hi, acc, &acc[15]);
    team.all_reduce(acc, 16, 15);
    if (team.rank() == 0)
        for (int c = 0; c < 16; ++c) blk[NCOLS * b + C_ACC + c] = acc[c];
}

// 2. innovation, NIS, the largest log weight; a collapse to recover from
template <class Team>
HD void graph_combine_weights(Team& team, const PfModel& m, Ctl& ctl, const RunIO& io,
                              const double* blk, int nb) {
    double acc[16];
    combine_rows(team, blk, nb, C_ACC, 16, 15, acc);
    const double mx = acc[15];
    team.sync();  // every member has read ctl.t before rank 0 writes ctl
    if (team.rank() == 0) {
        PfIn in = input_at(io, ctl.t);
        PfOut out = output_at(io, ctl.t);
        *out.nis = innovation_nis(acc, m, in, out.innov);
        ctl.mx = mx;
        ctl.recover = !(mx >= LOG_TINY);
        ctl.equal = 0;
        ctl.flags = in.mask[0] || in.mask[1] || in.mask[2] || in.mask[3] ? 0 : FLAG_PREDICT_ONLY;
    }
}

// 3. after a collapse: redraw team b's particles around the measurement
template <class Team>
HD void graph_recover(Team& team, int b, const PfModel& m, PfState& s, const Ctl& ctl,
                      const RunIO& io, double* blk) {
    if (!ctl.recover) return;
    PfIn in = input_at(io, ctl.t);
    int lo, hi;
    member_segment(team, m.n, b, &lo, &hi);
    double* X = s.X[s.st[4]];
    double* G = s.G[s.st[4]];
    double mx = -INFINITY;
    recover_range(m, s, X, G, in, lo, hi, &mx);
    team.all_reduce(&mx, 1, 0);
    if (team.rank() == 0) blk[NCOLS * b + C_MAX] = mx;
}

// 4. the largest log weight after a recovery
template <class Team>
HD void graph_combine_recovered(Team& team, PfState& s, Ctl& ctl, const double* blk, int nb) {
    if (!ctl.recover) return;
    double mx;
    combine_rows(team, blk, nb, C_MAX, 1, 0, &mx);
    if (team.rank() == 0) {
        ctl.flags |= FLAG_RECOVERED;
        s.st[2] += 1;
        ctl.equal = !(mx > -INFINITY);
        ctl.mx = ctl.equal ? 0.0 : mx;
    }
}

// 5. team b's weights relative to the largest, their moments, the scan of its members' sums
template <class Team>
HD void graph_moments(Team& team, int b, const PfModel& m, PfState& s, const Ctl& ctl,
                      double* blk, double* tscan) {
    int lo, hi;
    member_segment(team, m.n, b, &lo, &hi);
    const double* X = s.X[s.st[4]];
    double mo[15] = {0};
    double mine = moments_range(s, X, lo, hi, ctl.mx, ctl.equal, mo);
    const double* off = team.scan_sum(mine, mo, 15);
    const int size = team.size();
    double* ts = &tscan[(size_t)(size + 1) * b];
    ts[team.rank()] = off[team.rank()];
    if (team.rank() == 0) {
        ts[size] = off[size];
        for (int c = 0; c < 15; ++c) blk[NCOLS * b + C_MO + c] = mo[c];
        blk[NCOLS * b + C_TOTAL] = off[size];
    }
}

// 6. the estimate, ESS and the resampling decision; the teams' offsets
template <class Team>
HD void graph_estimate(Team& team, const PfModel& m, PfState& s, Ctl& ctl, const RunIO& io,
                       const double* blk, int nb, double* boff) {
    double mo[15];
    combine_rows(team, blk, nb, C_MO, 15, 15, mo);
    const int per = (nb + team.size() - 1) / team.size();
    const int b0 = team.rank() * per < nb ? team.rank() * per : nb;
    const int b1 = b0 + per < nb ? b0 + per : nb;
    double mine = 0.0;
    for (int b = b0; b < b1; ++b) mine += blk[NCOLS * b + C_TOTAL];
    const double* off = team.scan(mine);
    double c = off[team.rank()];
    for (int b = b0; b < b1; ++b) {
        boff[b] = c;
        c += blk[NCOLS * b + C_TOTAL];
    }
    const double total = off[team.size()];
    team.sync();  // every member has read s.fs and ctl before rank 0 writes them
    if (team.rank() != 0) return;
    boff[nb] = total;
    PfOut out = output_at(io, ctl.t);
    double ess = total * total / mo[0];
    double xhat[4];
    bool ok = estimate_from(mo, total, &s.fs[1], xhat, out.P);
    if (!ok) {
        ctl.flags |= FLAG_DIVERGED;
        s.st[3] += 1;
    }
    for (int a = 0; a < 4; ++a) {
        out.x[a] = ok ? xhat[a] : s.fs[1 + a];
        if (ok) s.fs[1 + a] = xhat[a];
        s.fs[5 + a] = 0.0;  // a pending roughening jitter is spent
    }
    *out.ess = ess;
    s.fs[0] = ctl.mx + log(total);
    s.fs[9] = 1.0 / total;
    ctl.total = total;
    ctl.resample = resample_due(m, ess);
    ctl.u0 = uniform(draw(s.seed, (uint64_t)s.st[0], 0, STREAM_RESAMPLE).w[0]);
    derived(out.x, &io.u_now[4 * ctl.t], m.p, &io.derived[ND * ctl.t]);
}

// 7. systematic resampling of team b's particles into the other buffer
template <class Team>
HD void graph_resample(Team& team, int b, const PfModel& m, PfState& s, const Ctl& ctl,
                       double* blk, const double* tscan, const double* boff) {
    if (!ctl.resample) return;
    const int n = m.n, cur = (int)s.st[4], rank = team.rank(), size = team.size();
    int lo, hi;
    member_segment(team, n, b, &lo, &hi);
    const double scale = n / ctl.total, u0 = ctl.u0;
    const double* ts = &tscan[(size_t)(size + 1) * b];
    const double start = boff[b] + ts[rank];
    const double end = rank + 1 == size ? boff[b + 1] : boff[b] + ts[rank + 1];
    const int j_lo = b == 0 && rank == 0 ? 0 : offspring_bound(start * scale - u0, 0, n);
    const int j_end = hi >= n ? n : offspring_bound(end * scale - u0, 0, n);
    double rng[8];
    resample_range(s, cur, lo, hi, start, j_lo, j_end, scale, u0, rng);
    for (int a = 0; a < 4; ++a) rng[a] = -rng[a];  // the smallest as the largest negated
    team.all_reduce(rng, 8, 0);
    if (rank == 0)
        for (int a = 0; a < 8; ++a) blk[NCOLS * b + C_RANGE + a] = rng[a];
}

// 8. the resampled set's scalars and roughening; the flags; the next step
template <class Team>
HD void graph_finish(Team& team, const PfModel& m, PfState& s, Ctl& ctl, const RunIO& io,
                     const double* blk, int nb) {
    double rng[8];  // -lo, hi
    if (ctl.resample) {
        combine_rows(team, blk, nb, C_RANGE, 8, 0, rng);
        for (int a = 0; a < 4; ++a) rng[a] = -rng[a];
    }
    team.sync();  // every member has read ctl before rank 0 changes it
    if (team.rank() != 0) return;
    if (ctl.resample) {
        after_resampling(m, s, rng, rng + 4);
        ctl.flags |= FLAG_RESAMPLED;
    }
    io.flags[ctl.t] = ctl.flags;
    s.st[0] += 1;
    ctl.t += 1;
}

}  // namespace bs
