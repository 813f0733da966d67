// Philox4x32-10 and the normal draws of observers/kernels/philox.py, for host and device: the
// same counter (step low, step high, particle, stream) and key (seed low, seed high) give the
// same 128 bits on both, so the GPU particle filter draws exactly the CPU one's numbers.
#pragma once

#include "crane.cuh"

namespace bs {

// stream 3 was the roughening jitter's own: it is drawn with the process noise now
enum { STREAM_PRIOR = 0, STREAM_PROCESS = 1, STREAM_RESAMPLE = 2, STREAM_RECOVER = 4 };

struct U4 { uint32_t w[4]; };

HD uint32_t mulhi32(uint32_t a, uint32_t b) {
#ifdef __CUDA_ARCH__
    return __umulhi(a, b);
#else
    return (uint32_t)(((uint64_t)a * b) >> 32);
#endif
}

HD U4 philox4x32(uint32_t c0, uint32_t c1, uint32_t c2, uint32_t c3, uint32_t k0,
                 uint32_t k1) {
    for (int r = 0; r < 10; ++r) {
        uint32_t hi0 = mulhi32(0xD2511F53u, c0), lo0 = 0xD2511F53u * c0;
        uint32_t hi1 = mulhi32(0xCD9E8D57u, c2), lo1 = 0xCD9E8D57u * c2;
        uint32_t n0 = hi1 ^ c1 ^ k0, n2 = hi0 ^ c3 ^ k1;
        c0 = n0; c1 = lo1; c2 = n2; c3 = lo0;
        k0 += 0x9E3779B9u;
        k1 += 0xBB67AE85u;
    }
    U4 out = {{c0, c1, c2, c3}};
    return out;
}

HD U4 draw(uint64_t seed, uint64_t step, uint32_t particle, uint32_t stream) {
    return philox4x32((uint32_t)step, (uint32_t)(step >> 32), particle, stream,
                      (uint32_t)seed, (uint32_t)(seed >> 32));
}

// a 32-bit word as a double in the open interval (0, 1)
HD double uniform(uint32_t word) { return ((double)word + 0.5) * 2.3283064365386963e-10; }

HD double poly7(const double* c, double x) {
    return (((((((c[7] * x + c[6]) * x + c[5]) * x + c[4]) * x + c[3]) * x + c[2]) * x
             + c[1]) * x + c[0]);
}

// a standard normal from one word: Wichura's AS241 inverse normal CDF (central and tail
// regions; the far tail cannot be reached from a 32-bit uniform)
HD double normal(uint32_t word) {
    const double A[8] = {3.3871328727963666080e0, 1.3314166789178437745e2,
                         1.9715909503065514427e3, 1.3731693765509461125e4,
                         4.5921953931549871457e4, 6.7265770927008700853e4,
                         3.3430575583588128105e4, 2.5090809287301226727e3};
    const double B[8] = {1.0, 4.2313330701600911252e1, 6.8718700749205790830e2,
                         5.3941960214247511077e3, 2.1213794301586595867e4,
                         3.9307895800092710610e4, 2.8729085735721942674e4,
                         5.2264952788528545610e3};
    const double C[8] = {1.42343711074968357734e0, 4.63033784615654529590e0,
                         5.76949722146069140550e0, 3.64784832476320460504e0,
                         1.27045825245236838258e0, 2.41780725177450611770e-1,
                         2.27238449892691845833e-2, 7.74545014278341407640e-4};
    const double D[8] = {1.0, 2.05319162663775882187e0, 1.67638483018380384940e0,
                         6.89767334985100004550e-1, 1.48103976427480074590e-1,
                         1.51986665636164571966e-2, 5.47593808499534494600e-4,
                         1.05075007164441684324e-9};
    double u = uniform(word);
    double q = u - 0.5;
    if (fabs(q) <= 0.425) {
        double r = 0.180625 - q * q;
        return q * poly7(A, r) / poly7(B, r);
    }
    double r = sqrt(-log(q < 0.0 ? u : 1.0 - u)) - 1.6;
    double x = poly7(C, r) / poly7(D, r);
    return q < 0.0 ? -x : x;
}

}  // namespace bs
