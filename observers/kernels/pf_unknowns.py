"""The particle filter's augmented unknowns (observers.augment.NAMES): the lumped cylinder
forces, the payload and the gyro biases, in A (N, NA) per particle, in SI; the kernels of
observers.kernels.pf call these.

The forces and the payload are sampled (random walks and jumps: advance_unknowns). A gyro's
bias is not: it enters only its gyro's reading, linearly, so given a particle's trajectory it
is Gaussian, and each particle carries its conditional mean (Rao-Blackwellised). The
conditional variance is the same for every particle (the reading's gain on the bias is 1
whatever the state), so the filter keeps one per gyro (fs[FS_PB:]): each step it grows by the
bias's random walk, a particle's likelihood takes the reading's variance plus it, the
particle's mean moves by the Kalman gain times its residual, and it shrinks by that gain.
Sampled biases would have to be found by particles that happen to hold the right one; the
cloud collapses onto some value long before the angle sensor has shown which (measured: -1.6
against a true +3 mrad/s). A particle's mean is kept within BIAS_BOUND prior sigmas: a bias
that learns fast enough to follow the data otherwise takes up the rate error a wrong load
makes (a log gripped), and the gyro stops holding the rate (0.2 rad/s off on such runs).

What the cloud does not hold is added to what an estimate reports: the consider term of an
angle no sensor measures (report_consider) and what its drift leaves of its gyro's bias
(report_unresolved_biases).
"""

import math

from appliance.core.jit import inline_kernel, kernel, standalone_kernel
from observers.kernels.consider import balance_variance, bias_left_by_drift, raise_rates
from observers.kernels.mismatch import MC_FLOOR1, MC_FLOOR2, MC_TAU1, MC_TAU2, step_window
from observers.kernels.philox import (
    STREAM_AUG_JUMP,
    STREAM_AUG_PRIOR,
    STREAM_AUG_PROCESS,
    draw,
    normal,
    uniform,
)
from observers.model import layout as L

#: augmented unknowns (observers.augment.NAMES): force 1, force 2, payload, gyro biases 1, 2
NA = 5
A_F1, A_F2, A_MP, A_B1, A_B2 = range(NA)
#: qa: the random walks' sqrt densities (NA), the jumps' rate (per second), the priors'
#: sigmas (NA; 0 for an unknown not estimated): a force's or the payload's jumps draw from
#: it, a gyro bias is bounded by BIAS_BOUND of it; then the payload's jumps' rate while the
#: payload-step detector is raised (fs[FS_STEP:]; 0: the rate before)
QA_JUMP, QA_SD, QA_STEP_JUMP, NQA = NA, NA + 1, 2 * NA + 1, 2 * NA + 2
BIAS_BOUND = 4.0
# fs: [lwc, last estimate (4), pending roughening (4), 1 / total], then for the unknowns
FS_AUG = 10        # NA: their last estimate
FS_PAYR = 15       # the payload's pending roughening jitter (pf_run.set_roughening)
FS_PB = 16         # 2: the gyro biases' conditional variance (shared: see the note above)
FS_GAIN = 18       # 2: this step's Kalman gain of each gyro bias (0: not updated)
FS_UT = 20         # 2: seconds each gyro bias has been learnt with its angle unmeasured
FS_UI = 22         # 2: the integral of its angle's consider variance over those (rad^2 s)
# and then for the whole filter
FS_MON = 24        # 2: the consistency monitor's state (kernels.mismatch)
FS_WIDEN = 26      # 4: the variance the next step adds to the crane's states (mismatch raised)
FS_CV = 30         # 2: each unmeasured angle's consider variance as last reported (rad^2)
FS_STEP = 32       # 2: the payload-step detector's state (kernels.mismatch.step_window)
NFS = 34
#: how long (s) an unmeasured angle's consider variance takes to fall by e where the balance
#: steepens (report_consider)
CONSIDER_MEMORY_S = 5.0
#: the lightest payload a particle's gravity torques are given, as a share of the jib's mass
#: (as the UKF's, ukf_sigma.PAYLOAD_FLOOR): a jib lighter than the nominal one shows so
PAYLOAD_FLOOR = -0.5


@inline_kernel
def process_sd(qsd, qa, fs, dt, sd):
    """This step's noise sigmas, the same for every particle: sd[0:4] for the crane's states
    (process noise qsd sqrt(dt), the pending roughening jitter fs[5:9], the monitor's widening
    fs[FS_WIDEN:], a variance: one draw of their summed variance), sd[4:7] for the sampled
    unknowns (random walks, the payload's jitter fs[FS_PAYR]). One normal per component a
    particle-step: the generator is most of what a particle costs beyond the model."""
    for a in range(4):
        sd[a] = math.sqrt(qsd[a] * qsd[a] * dt + fs[5 + a] * fs[5 + a] + fs[FS_WIDEN + a])
    for a in range(A_B1):
        r = fs[FS_PAYR] if a == A_MP else 0.0
        sd[4 + a] = math.sqrt(qa[a] * qa[a] * dt + r * r)


@inline_kernel
def loads(i, A, fs, p):
    """(d1, d2, mp, mpi) of particle i for deriv_cs: its lumped forces, its payload in the
    gravity torques and the last estimate's in the inertia, never below zero there (as the
    UKF's sigma points: see dynamics.rigid_body_load); zeros without unknowns."""
    if A.shape[1] == 0:
        return 0.0, 0.0, 0.0, 0.0
    mp = max(A[i, A_MP], PAYLOAD_FLOOR * p[L.M2])
    return A[i, A_F1], A[i, A_F2], mp, payload_inertia(fs)


@inline_kernel
def payload_inertia(fs):
    """The payload every particle's inertia takes: the last estimate, never below zero (the
    step folds the jib with it once: kernels.pf_run.step_terms)."""
    return max(fs[FS_AUG + A_MP], 0.0)


@inline_kernel
def forces_carried(qa):
    """Whether the filter samples the lumped forces (their priors' sigmas; none where an angle
    is unmeasured: observers.augment.choose_sampled)."""
    return qa[QA_SD + A_F1] > 0.0 or qa[QA_SD + A_F2] > 0.0


@inline_kernel
def advance_unknowns(i, A, qa, sd, fs, dt, p, seed, step):
    """The sampled unknowns of particle i over a step (the forces, the payload): random walks
    (sd[4:7], process_sd, the payload's with its roughening jitter: 0 for one not
    estimated); the payload kept above the gravity floor, where its value no longer matters.

    The payload and the forces also jump: with probability qa[QA_JUMP] dt a step each, a
    particle's payload is drawn afresh around the last estimate, or its pair of forces from
    their prior, with the prior's sigma (qa[QA_SD:]). A log gripped or let go changes the
    payload in an instant, and a worn seal's friction flips with the motion; a random walk
    takes seconds to follow such a step, and by then the particles' rates have been flung to
    their bounds by the model's wrong load. A few fresh particles a step are there when it
    comes. The forces' jumps come from their prior, not from the estimate: a lumped force
    stays within the model-error budget (pressure biases, a worn seal), and jumps around a
    drifting estimate carried it along the balance's ridge with a wrong payload (10 kN off).
    While the payload-step detector is raised (a log gripped or let go: fs[FS_STEP + 1]) the
    payload jumps at qa[QA_STEP_JUMP] instead, so that the cloud finds the new load within
    tenths of a second (at 5 a second the cloud stayed sure of a wrong load for seconds).
    The walk's draw has a word to spare, which decides the jump; only a jump draws again."""
    jump = qa[QA_JUMP] * dt
    jp = qa[QA_STEP_JUMP] * dt if fs[FS_STEP + 1] != 0.0 and qa[QA_STEP_JUMP] > 0.0 else jump
    jmp, jf = qa[QA_SD + A_MP] > 0.0, forces_carried(qa)
    if not (sd[4 + A_F1] > 0.0 or sd[4 + A_F2] > 0.0 or sd[4 + A_MP] > 0.0
            or ((jump > 0.0 or jp > 0.0) and (jmp or jf))):
        return
    r = draw(seed, step, i, STREAM_AUG_PROCESS)
    for a in range(A_B1):  # the sampled ones (a gyro's bias is not: see the module note)
        if sd[4 + a] > 0.0:
            A[i, a] += sd[4 + a] * normal(r[a])
    if jump > 0.0 or jp > 0.0:
        u = uniform(r[3])
        if jmp and u < jp:
            A[i, A_MP] = fs[FS_AUG + A_MP] + qa[QA_SD + A_MP] * normal(
                draw(seed, step, i, STREAM_AUG_JUMP)[0])
        elif jf and jp <= u < jp + jump:
            j = draw(seed, step, i, STREAM_AUG_JUMP)
            A[i, A_F1] = qa[QA_SD + A_F1] * normal(j[0])
            A[i, A_F2] = qa[QA_SD + A_F2] * normal(j[1])
    A[i, A_MP] = max(A[i, A_MP], PAYLOAD_FLOOR * p[L.M2])


@kernel
def watch_payload_step(fs, qa, mcfg, nis, mask, dt):
    """The payload-step detector (kernels.mismatch.step_window on fs[FS_STEP:]) after a step
    with NIS nis, where the payload jumps faster while it is raised (advance_unknowns)."""
    if qa[QA_STEP_JUMP] > 0.0 and qa[QA_SD + A_MP] > 0.0:
        step_window(fs, FS_STEP, mcfg, nis, mask, dt)


@standalone_kernel
def draw_unknowns(A, sd, fs, p, seed, step):
    """The prior of the unknowns a sensor set has just made observable (sd[a] > 0; the others
    are kept): each particle's force or payload from N(0, sd[a]^2) (streams of step
    ``step``), a gyro's bias at mean 0 in every particle with the shared variance sd[a]^2."""
    if A.shape[1] == 0:
        return
    for j in range(2):
        if sd[A_B1 + j] > 0.0:
            fs[FS_PB + j] = sd[A_B1 + j] ** 2
            fs[FS_UT + j] = fs[FS_UI + j] = 0.0
    for i in range(A.shape[0]):
        r = draw(seed, step, i, STREAM_AUG_PRIOR)
        for a in range(A_B1):
            if sd[a] > 0.0:
                A[i, a] = sd[a] * normal(r[a])
        for a in range(A_B1, NA):
            if sd[a] > 0.0:
                A[i, a] = 0.0
        A[i, A_MP] = max(A[i, A_MP], PAYLOAD_FLOOR * p[L.M2])


@standalone_kernel
def rb_prepare(fs, qa, dt, mask, rinv, reff):
    """Before a step's weighing: each gyro bias's conditional variance grown by its random
    walk, reff = the inverse variances of the readings given a particle (a gyro's its own
    plus its bias's), and the gains its particles' means move by (fs[FS_GAIN:], 0 where the
    gyro is absent or its bias not estimated)."""
    for c in range(4):
        reff[c] = rinv[c]
    for j in range(2):
        a, c = A_B1 + j, L.GYRO1 + j
        fs[FS_GAIN + j] = 0.0
        if fs[FS_PB + j] > 0.0:
            fs[FS_PB + j] += qa[a] * qa[a] * dt
            if mask[c]:
                r = 1.0 / rinv[c]
                reff[c] = 1.0 / (r + fs[FS_PB + j])
                fs[FS_GAIN + j] = fs[FS_PB + j] / (r + fs[FS_PB + j])


@standalone_kernel
def rb_finish(fs):
    """After the weighing: each updated bias's conditional variance shrunk by its gain."""
    for j in range(2):
        fs[FS_PB + j] *= 1.0 - fs[FS_GAIN + j]


@inline_kernel
def learn_biases(i, A, fs, qa, d2, d3):
    """Particle i's gyro biases moved by this step's gains times its residuals (the
    conditional means: see the module note), each kept within BIAS_BOUND prior sigmas."""
    for j in range(2):
        g = fs[FS_GAIN + j]
        if g > 0.0:
            a = A_B1 + j
            bound = BIAS_BOUND * qa[QA_SD + a]
            A[i, a] = min(max(A[i, a] - g * (d2 if j == 0 else d3), -bound), bound)


@inline_kernel
def _smoothed(last, now, tau, dt):
    """An angle's consider variance over CONSIDER_MEMORY_S from its last value and this
    step's; each angle on its own: none while a sensor measures the angle (tau 0), and this
    step's as it stands where there was none before (the sensor switched off, or the run's
    start), so that the sigma is the balance's from the first step without it, not one that
    grows over seconds from zero (nor one that keeps a measured angle's doubt as long)."""
    if tau == 0.0:
        return 0.0
    if last > 0.0:
        return last + min(dt / CONSIDER_MEMORY_S, 1.0) * (now - last)
    return now


@standalone_kernel
def report_consider(out_x, out_p, k, fs, na, u, p, mcfg, bnd, f, dt):
    """The consider term of the torque errors mcfg[MC_TAU1:] at estimate k (its unknowns'
    means, where carried), smoothed over CONSIDER_MEMORY_S (fs[FS_CV:]), added to the angle
    variances it reports; returns what each angle's takes (the floor's share included). The
    smoothing: the particles' angle is carried by the gyro and pulled to the balance only
    through the dynamics, so an error made where the balance is flat stays where it is steep
    (seed 103 of the suite with gyro1,s2: 0.16 rad off against an instant term of 0.03 rad
    there; the run's median sigma 0.12 rad without the smoothing, 0.15 with it, against an
    RMSE of 0.19). While the consistency monitor widens by f > 1, the next step's noise of
    each angle adds f - 1 times that too (fs[FS_WIDEN:]): a
    cloud settled on a wrong root of the torque balance is a few mrad wide (0.6 rad off on a
    perturbed crane of the suite with gyro1,s2), and widening it by its own spread never
    reaches the crane; so it spreads over the poses the balance allows, and the data pick."""
    d1, d2, mp = 0.0, 0.0, 0.0
    if na > 0:
        d1, d2, mp = fs[FS_AUG + A_F1], fs[FS_AUG + A_F2], fs[FS_AUG + A_MP]
    th1, th2 = out_x[k, 0], out_x[k, 2]
    v1, v2 = balance_variance(math.cos(th1), math.sin(th1), math.cos(th2), math.sin(th2), d1,
                              d2, mp, u, p, mcfg[MC_TAU1], mcfg[MC_TAU2], bnd)
    v1 = _smoothed(fs[FS_CV], v1, mcfg[MC_TAU1], dt)
    v2 = _smoothed(fs[FS_CV + 1], v2, mcfg[MC_TAU2], dt)
    fs[FS_CV], fs[FS_CV + 1] = v1, v2
    p1, p2 = out_p[k, 0, 0], out_p[k, 2, 2]
    out_p[k, 0, 0] = max(p1 + v1, mcfg[MC_FLOOR1])
    out_p[k, 2, 2] = max(p2 + v2, mcfg[MC_FLOOR2])
    v1, v2 = out_p[k, 0, 0] - p1, out_p[k, 2, 2] - p2
    if f > 1.0:
        fs[FS_WIDEN] += (f - 1.0) * v1
        fs[FS_WIDEN + 2] += (f - 1.0) * v2
    return v1, v2


@inline_kernel
def drift_left(fs, j, v, prior, dt):
    """The variance the drift of gyro j's angle leaves of its bias after this step (v: the
    angle's consider variance now; kernels.consider.bias_left_by_drift), the seconds it has
    been learnt so and their integral of v (fs[FS_UT + j], fs[FS_UI + j]) advanced here."""
    fs[FS_UT + j] += dt
    fs[FS_UI + j] += v * dt
    return bias_left_by_drift(fs[FS_UT + j], fs[FS_UI + j], prior)


@inline_kernel
def lift_to(out_aug, k, a, u):
    """Raises unknown a's reported variance at estimate k to u where it is less; returns by
    how much."""
    lift = u - out_aug[k, 1, a] if out_aug[k, 1, a] < u else 0.0
    out_aug[k, 1, a] += lift
    return lift


@standalone_kernel
def report_unresolved_biases(out_p, out_aug, k, fs, qa, v1, v2, dt):
    """What estimate k adds for a gyro bias whose angle no sensor measures (v1, v2: the
    consider variances of theta1 and theta2 this step, 0 where measured; gyro 1 integrates
    theta1, gyro 2 theta1 + theta2). Such a bias shows only through its angle's drift
    against the torque balance, whose error is a constant of the run (a mass, a seal), so
    two looks t apart tell it to sqrt(2 v) / t, v the balance's variance over the run (the
    mean of v since the bias was drawn: a stretch where the balance is steep does not tell
    more, as its error there is the same torque error's). The cloud cannot hold that: each
    particle's bias is the conditional mean given its own trajectory, its rates are pinned
    to the reading, and resampling keeps few trajectories, so the cloud's spread of the bias
    falls to 0.1 mrad/s within seconds against misses of 2 to 4 mrad/s (the suite with
    gyro1,s2). The bias's reported variance is raised to what the drift leaves (drift_left)
    where the cloud holds less (at first it holds the prior), and the rates its gyro gives
    take the same raise (kernels.consider.raise_rates). With theta2 measured and both gyros read,
    gyro2 - gyro1 tells b2 - b1 to the jib's rate's precision: b2 is then as unresolved as
    b1 (its variance raised to b1's) but omega2, which takes their difference, is not."""
    l1, l2, u1 = 0.0, 0.0, 0.0
    if fs[FS_PB] > 0.0 and v1 > 0.0 and qa[QA_SD + A_B1] > 0.0:
        u1 = drift_left(fs, 0, v1, qa[QA_SD + A_B1], dt)
        l1 = lift_to(out_aug, k, A_B1, u1)
    both = fs[FS_PB + 1] > 0.0
    tied = both and v2 <= 0.0 and fs[FS_PB] > 0.0  # b2 - b1 told by gyro2 - gyro1
    if tied and u1 > 0.0:
        lift_to(out_aug, k, A_B2, u1)
    elif both and not tied and qa[QA_SD + A_B2] > 0.0:
        l2 = lift_to(out_aug, k, A_B2, drift_left(fs, 1, v1 + v2, qa[QA_SD + A_B2], dt))
    raise_rates(out_p[k], l1, l2, both and not tied)
