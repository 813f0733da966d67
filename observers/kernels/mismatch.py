"""The consistency monitor both filters run: a windowed NIS test that says when the model no
longer explains the data, and by how much each filter widens what it believes then.

mon (2,) is its state: the windowed NIS per measured channel and whether the mismatch is
raised. mcfg (MC_SIZE,) its settings: the window (s), the level that raises the mismatch, the
level that clears it, the largest covariance widening per step; then the torque error (N m)
the model may make on each joint whose angle is not measured (0 where it is: the consider
term, kernels.consider), which the filters keep in the same array; then the floor of the
reported variance of each angle (rad^2; 0: none) where no cylinder sensor measures either
angle (observers.start.pose_from_pressures: the spread of the poses the pressures allow); then
the prior sigma of a gyro bias (rad/s; the UKF's report of an unresolved one,
kernels.ukf_consistency.report_unresolved_biases); then the payload's consider variance
(kg^2, observers.augment.payload_consider_variance), which every report of the payload adds;
then the payload-step detector's window (s), the NIS per channel that raises and clears it
(step_window), and the UKF's payload walk while it is raised (in the kernel's unit squared per
second; kernels.ukf_consistency.follow_payload_step: 0 on the particle filter, whose particles'
payloads jump more often instead, kernels.pf_unknowns.advance_unknowns); then the UKF's NIS per
channel above which a step's update holds the lumped forces and the wear (as it does while the
detector is raised; 0: never, and on the particle filter; ukf_work.correct_holding).
"""

import math

from appliance.core.jit import kernel

#: the flag both filters raise with it (observers.protocol.FLAG_MISMATCH)
FLAG_MISMATCH = 32
MON_NIS, MON_RAISED = 0, 1
MC_WEIGHT, MC_RAISE, MC_CLEAR, MC_WIDEN, MC_TAU1, MC_TAU2 = 0, 1, 2, 3, 4, 5
MC_FLOOR1, MC_FLOOR2, MC_BIAS_SD, MC_PAYLOAD_VAR = 6, 7, 8, 9
MC_STEP_WEIGHT, MC_STEP_RAISE, MC_STEP_CLEAR, MC_STEP_Q, MC_HOLD_NIS = 10, 11, 12, 13, 14
MC_SIZE = 15


@kernel
def nis_window(st, i, weight, raise_, clear, nis, mask, dt):
    """st[i]: an exponential window of ``weight`` s of the NIS per channel over the channels
    in mask, after a step of dt (s) with NIS nis; st[i + 1]: whether it is raised (above
    raise_, until below clear). A step without a channel or a finite NIS leaves both.
    Returns whether it is raised."""
    m = 0
    for c in range(4):
        if mask[c]:
            m += 1
    if m > 0 and math.isfinite(nis):
        st[i] += min(dt / weight, 1.0) * (nis / m - st[i])
        if st[i] > raise_:
            st[i + 1] = 1.0
        elif st[i] < clear:
            st[i + 1] = 0.0
    return st[i + 1] != 0.0


@kernel
def mismatch_widening(mon, mcfg, nis, mask, dt):
    """Update the monitor with a step of dt (s) and its NIS over the channels in mask: an
    exponential window of mcfg[MC_WEIGHT] s of the NIS per channel (about 1 where the model
    explains the data). Above mcfg[MC_RAISE] the mismatch is raised, below mcfg[MC_CLEAR] it
    clears. Returns 0.0 while it is not raised, else the factor to widen the covariance by this
    step: the window's excess over the raising level, at most mcfg[MC_WIDEN] (below 1 as the
    window falls towards the clearing level: no widening then, the mismatch still raised)."""
    if not nis_window(mon, MON_NIS, mcfg[MC_WEIGHT], mcfg[MC_RAISE], mcfg[MC_CLEAR], nis, mask,
                      dt):
        return 0.0
    return min(mon[MON_NIS] / mcfg[MC_RAISE], mcfg[MC_WIDEN])


@kernel
def step_window(st, i, mcfg, nis, mask, dt):
    """The payload-step detector's window (nis_window) at st[i:i + 2]: mcfg[MC_STEP_WEIGHT] s
    (tens of ms, where the mismatch's is half a second), raised above mcfg[MC_STEP_RAISE]
    until below mcfg[MC_STEP_CLEAR]. Returns whether it is raised."""
    return nis_window(st, i, mcfg[MC_STEP_WEIGHT], mcfg[MC_STEP_RAISE], mcfg[MC_STEP_CLEAR],
                      nis, mask, dt)
