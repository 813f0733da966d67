/* The particle filter's C API, the same for the CUDA library (libboomstate_pf.so) and its
 * host build (libboomstate_pf_host.so, the tests' reference of the shared code).
 *
 * Arrays are C-ordered doubles. A handle holds `filters` independent filters of n particles
 * (a fleet: one per crane) on the same model and tuning, each with its own seed. Inputs of a
 * run of k steps: u_hold, u_now, z (filters, k, 4), mask (filters, k, 4) bytes 0/1, dt
 * (filters, k); outputs x (filters, k, 4), P (filters, k, 4, 4), innov (filters, k, 4), nis,
 * ess (filters, k), derived (filters, k, 8), flags (filters, k) bytes. Every call returns 0 on
 * success, else -1 with bs_pf_last_error() saying why. A handle's calls are serialised by a
 * lock of its own (a caller may release its interpreter lock around them); its work on a GPU
 * runs on the handle's one stream. */
#ifndef BOOMSTATE_PF_H
#define BOOMSTATE_PF_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define BS_PF_API_VERSION 3

typedef struct bs_pf bs_pf;

int bs_pf_api_version(void);
/* "cuda" or "host" */
const char* bs_pf_backend(void);
/* GPUs this library can use (0: none, or no driver, bs_pf_last_error() saying why); the host
 * build: 0 */
int bs_pf_device_count(void);
/* name of device 0 (empty without one) */
const char* bs_pf_device_name(void);
const char* bs_pf_last_error(void);

bs_pf* bs_pf_create(int n, int filters, const double* p, int np, const double* qsd4,
                    const double* rinv4, const double* bnd9, int method, double threshold,
                    double rough, const uint64_t* seeds);
/* draw each filter's prior N(x0, diag(sd0^2)) (x0, sd0: (filters, 4)) and restart its steps */
int bs_pf_reset(bs_pf* pf, const double* x0, const double* sd0);
int bs_pf_run(bs_pf* pf, int k, const double* u_hold, const double* u_now, const double* z,
              const uint8_t* mask, const double* dt, double* x, double* P, double* innov,
              double* nis, double* ess, double* derived, uint8_t* flags);
/* st: step, resamples, recoveries, divergences, current buffer; fs: see pf_filter.cuh */
int bs_pf_state(bs_pf* pf, int filter, int64_t* st5, double* fs10);
/* the same for every filter at once, in one copy from the GPU: st (filters, 5), fs (filters,
 * 10) */
int bs_pf_states(bs_pf* pf, int64_t* st, double* fs);
/* the current particle set of one filter: X (n, 4), log weights lw (n) */
int bs_pf_particles(bs_pf* pf, int filter, double* X, double* lw);
/* the joint bounds (9, start.joint_bounds: end stops, rate bound, nominal ends) from the next
 * run on, as the sensor set gives them */
int bs_pf_set_bounds(bs_pf* pf, const double* bnd9);
/* how steps run: 0 auto, 1 one thread block per filter with the time loop inside the kernel,
 * 2 per-step kernels over the whole GPU replayed as a CUDA graph (one filter, large n) */
int bs_pf_set_path(bs_pf* pf, int path);
int bs_pf_path(bs_pf* pf);
void bs_pf_destroy(bs_pf* pf);

#ifdef __cplusplus
}
#endif
#endif
