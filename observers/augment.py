"""What the UKF estimates beyond the crane's state, per sensor set.

The unknowns that make a real crane differ from the nominal model (observers.observability's
DEFAULT_EXTRA): a lumped force on each cylinder (pressure-sensor biases), the payload at the
tip, the two gyro biases and each cylinder's wear (its friction's scale beyond the nominal,
which flips with the rod's motion as a worn seal's does). Augmenting the filter with one the
sensor set cannot see gains nothing and costs a state, so ``choose`` takes only those the
observability analysis sees with that set: ``boomstate observability`` over the reference
cycle (2 s windows) finds the forces, the payload and the wear seen by every set (the wear
taken only where both angles are measured: see ``choose``), a gyro's bias seen where that
gyro is measured and nothing else (a bias of an unmeasured gyro keeps its prior: ratio 1).
tests/observers/test_augment.py checks this rule against the analysis on a twin run for every
set.
"""

from __future__ import annotations

import numpy as np

from observers.kernels import ukf_work as W
from observers.model import layout as L

#: the unknowns in the order of the kernel's ``aug`` (ukf_work.A_F1 ...), with their units
NAMES = ("force_1", "force_2", "payload_kg", "bias_gyro1", "bias_gyro2", "wear_1", "wear_2")
UNITS = ("N", "N", "kg", "rad/s", "rad/s", "1", "1")

#: what each unknown is, for reports
WHY = {
    "force_1": "the lift cylinder's lumped force (pressure biases)",
    "force_2": "the tilt cylinder's lumped force",
    "payload_kg": "the payload at the tip",
    "bias_gyro1": "gyro1's bias (gyro1 measured)",
    "bias_gyro2": "gyro2's bias (gyro2 measured)",
    "wear_1": "the lift cylinder's wear: its friction is the nominal x (1 + wear) (s1, s2)",
    "wear_2": "the tilt cylinder's wear (s1, s2)",
}


def choose(mask: np.ndarray) -> tuple[str, ...]:
    """The unknowns the sensor set ``mask`` (s1, s2, gyro1, gyro2) can observe: the cylinder
    forces and the payload with any channel measured, each measured gyro's bias, and the
    cylinders' wear where both angles are measured (in the order of NAMES).

    The analysis sees the wear with every set, but without an angle sensor the angle is known
    only through the torque balance, along whose ridge a friction that runs with the motion
    trades off with the angle's gravity torque and the payload: with gyro1,s2 a 400 kg log
    on a boom driven onto its stop (tests/observers/test_end_stops.py) took the lift's wear
    to -2.4 (a friction pushing the rod), its lumped force to 3.3 kN and the payload 30 kg
    off after the log was let go; on the suite gyro1,s2's theta1 went from 0.032 to 0.033
    rad and the gyros alone's from 0.149 to 0.165."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return ()
    out = ["force_1", "force_2", "payload_kg"]
    if mask[L.GYRO1]:
        out.append("bias_gyro1")
    if mask[L.GYRO2]:
        out.append("bias_gyro2")
    if mask[L.S1] and mask[L.S2]:
        out += ["wear_1", "wear_2"]
    return tuple(out)


def choose_sampled(mask: np.ndarray) -> tuple[str, ...]:
    """What the particle filter carries for the sensor set ``mask``: :func:`choose`, less the
    cylinders' wear (not carried by a particle) and, unless both angles are measured (s1 and
    s2), less the lumped cylinder forces.

    Without an angle sensor a joint's angle is known only through the torque balance, in
    which the lumped forces and the angle's gravity torque trade off (the mass matrix couples
    the joints, so both forces do): sampled, they spread the cloud along that ridge, where
    1,024 particles cannot hold it. Measured on four of the suite's cranes with gyro1,s2
    (the reference and seed 101 ideal, biased, worst): theta1 0.05-0.40 rad with both forces
    sampled, 0.05-0.42 rad (omega2 up to 0.7 rad/s) with force_2 alone, 0.02-0.08 rad with
    neither. The consider term of the torque error ([pf.model_error]) stands for the forces
    in the reported sigma instead. With both angles measured the forces are what holds the
    rates (s1,s2 diverged without them: omega 0.9 rad/s). A measured gyro's bias enters its
    reading linearly and is Rao-Blackwellised, so it costs no such spread."""
    mask = np.asarray(mask, dtype=bool)
    both = bool(mask[L.S1] and mask[L.S2])
    return tuple(n for n in choose(mask)
                 if not n.startswith("wear_") and (both or not n.startswith("force_")))


def payload_consider_variance(p: np.ndarray, torque_joint2_n_m: float) -> float:
    """The variance (kg^2) every report of the payload adds to the filter's own: the jib's
    torque budget ([*.model_error] torque_joint2_n_m: the jib's mass +-10 %, the tilt seal)
    as a mass at the tip's reach from the jib's joint, (tau2 / (g |T|))^2, 9.6 kg for 200 N m.
    A torque error of the jib's model is, to the data, a payload: a constant of the crane that
    the filter learns as one, and its own sigma cannot cover (the suite with all four sensors,
    the UKF on the perturbed plants: 12 to 21 kg off with a sigma of 4 kg; coverage 0.00 to
    0.41 on seven of those eighteen runs)."""
    reach = float(np.hypot(p[L.TX], p[L.TY]))
    return (torque_joint2_n_m / (p[L.GRAV] * reach)) ** 2


def index_map(names: tuple[str, ...]) -> np.ndarray:
    """The kernel's ``aug`` (NA,): each unknown's index in the state (after the crane's 4),
    -1 where it is not estimated."""
    unknown = [n for n in names if n not in NAMES]
    if unknown:
        raise ValueError(f"unknown augmented state {unknown[0]!r}: one of {', '.join(NAMES)}")
    aug = np.full(W.NA, -1, dtype=np.int64)
    for i, n in enumerate(sorted(names, key=NAMES.index)):
        aug[NAMES.index(n)] = W.N + i
    return aug
