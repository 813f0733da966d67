"""Philox4x32-10, the counter-based random number generator of Salmon et al. (SC'11).

A draw is a pure function of a 128-bit counter and a 64-bit key: no state to carry, so every
particle of every step gets its own numbers in any order, on any number of threads, and a
GPU implementation of the same function draws the very same bits.

Keying used by the particle filter: key = the run's seed (low word, high word); counter =
(step low word, step high word, particle, stream), one stream per use (prior, process noise
with the roughening jitter, resampling, recovery; stream 3 was the roughening's own). Each
call gives four 32-bit words.

All words are held in uint64 (numba has no unsigned 32-bit product high half); every
constant is a uint64 so that no mixed signed/unsigned expression turns into a float.
"""

import math

import numpy as np

from appliance.core.jit import inline_kernel

M0 = np.uint64(0xD2511F53)
M1 = np.uint64(0xCD9E8D57)
W0 = np.uint64(0x9E3779B9)
W1 = np.uint64(0xBB67AE85)
MASK32 = np.uint64(0xFFFFFFFF)
SHIFT32 = np.uint64(32)
ROUNDS = 10
#: 2^-32: a word w maps to the open interval (0, 1) as (w + 0.5) 2^-32
TWO_M32 = 2.3283064365386963e-10

# streams (the counter's last word)
STREAM_PRIOR, STREAM_PROCESS, STREAM_RESAMPLE, STREAM_RECOVER = 0, 1, 2, 4
# the particle filter's augmented unknowns (the CUDA library does not carry them)
STREAM_AUG_PRIOR, STREAM_AUG_PROCESS, STREAM_AUG_JUMP = 5, 6, 8


@inline_kernel
def philox4x32(c0, c1, c2, c3, k0, k1):
    """The four output words of Philox4x32-10 for counter (c0..c3) and key (k0, k1).

    Arguments are uint64 holding 32-bit values; so are the results.
    """
    for _ in range(ROUNDS):
        p0 = M0 * c0
        p1 = M1 * c2
        c0, c1, c2, c3 = ((p1 >> SHIFT32) ^ c1 ^ k0, p1 & MASK32,
                          (p0 >> SHIFT32) ^ c3 ^ k1, p0 & MASK32)
        k0 = (k0 + W0) & MASK32
        k1 = (k1 + W1) & MASK32
    return c0, c1, c2, c3


@inline_kernel
def draw(seed, step, particle, stream):
    """Philox words keyed by (seed, step, particle, stream); seed and step are uint64."""
    return philox4x32(step & MASK32, step >> SHIFT32, np.uint64(particle), np.uint64(stream),
                      seed & MASK32, seed >> SHIFT32)


@inline_kernel
def uniform(word):
    """A 32-bit word as a double in the open interval (0, 1)."""
    return (np.float64(word) + 0.5) * TWO_M32


# Wichura's AS241 (PPND16) rational approximations of the inverse normal CDF, relative
# error about 1e-16: the central region |u - 0.5| <= 0.425, and the tail with
# r = sqrt(-log(min(u, 1 - u))) <= 5. A 32-bit uniform is at least 2^-33, so r <= 4.8:
# AS241's far-tail branch (r > 5) cannot be reached and is left out.
_A = (3.3871328727963666080e0, 1.3314166789178437745e2, 1.9715909503065514427e3,
      1.3731693765509461125e4, 4.5921953931549871457e4, 6.7265770927008700853e4,
      3.3430575583588128105e4, 2.5090809287301226727e3)
_B = (1.0, 4.2313330701600911252e1, 6.8718700749205790830e2, 5.3941960214247511077e3,
      2.1213794301586595867e4, 3.9307895800092710610e4, 2.8729085735721942674e4,
      5.2264952788528545610e3)
_C = (1.42343711074968357734e0, 4.63033784615654529590e0, 5.76949722146069140550e0,
      3.64784832476320460504e0, 1.27045825245236838258e0, 2.41780725177450611770e-1,
      2.27238449892691845833e-2, 7.74545014278341407640e-4)
_D = (1.0, 2.05319162663775882187e0, 1.67638483018380384940e0, 6.89767334985100004550e-1,
      1.48103976427480074590e-1, 1.51986665636164571966e-2, 5.47593808499534494600e-4,
      1.05075007164441684324e-9)


@inline_kernel
def _poly7(c, x):
    return (((((((c[7] * x + c[6]) * x + c[5]) * x + c[4]) * x + c[3]) * x + c[2]) * x
             + c[1]) * x + c[0])


@inline_kernel
def normal(word):
    """A standard normal from one 32-bit word: the inverse CDF of its uniform (AS241).
    One word per normal (four per Philox call), no rejection, the same on any device."""
    u = uniform(word)
    q = u - 0.5
    if abs(q) <= 0.425:
        r = 0.180625 - q * q
        return q * _poly7(_A, r) / _poly7(_B, r)
    r = math.sqrt(-math.log(u if q < 0.0 else 1.0 - u)) - 1.6
    x = _poly7(_C, r) / _poly7(_D, r)
    return -x if q < 0.0 else x
