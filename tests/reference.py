"""Slow, obviously correct numpy versions of the crane model, for cross-checks in tests."""

import numpy as np

from observers.model import layout as L


def rot(a):
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def com_positions(theta1, theta2, p):
    """World positions of the two links' centres of mass."""
    o1 = np.array([p[L.O1X], p[L.O1Y]])
    c1 = o1 + rot(theta1) @ np.array([p[L.C1X], p[L.C1Y]])
    o2 = o1 + rot(theta1) @ np.array([p[L.O2X], p[L.O2Y]])
    c2 = o2 + rot(theta1 + theta2) @ np.array([p[L.CM2X], p[L.CM2Y]])
    return c1, c2


def potential_energy(theta1, theta2, p):
    c1, c2 = com_positions(theta1, theta2, p)
    return p[L.GRAV] * (p[L.M1] * c1[1] + p[L.M2] * c2[1])


def kinetic_energy(theta1, theta2, omega1, omega2, p, eps=1e-7):
    """From COM velocities (finite differences of positions) and the links' own inertias."""
    c1a, c2a = com_positions(theta1 - eps * omega1, theta2 - eps * omega2, p)
    c1b, c2b = com_positions(theta1 + eps * omega1, theta2 + eps * omega2, p)
    v1, v2 = (c1b - c1a) / (2 * eps), (c2b - c2a) / (2 * eps)
    return 0.5 * (p[L.M1] * v1 @ v1 + p[L.M2] * v2 @ v2 + p[L.I1] * omega1**2
                  + p[L.I2] * (omega1 + omega2) ** 2)


def fourbar_points(theta2, p):
    """E and F by brute-force circle intersection (both solutions), boom frame."""
    o2, d = np.array([p[L.O2X], p[L.O2Y]]), np.array([p[L.DX], p[L.DY]])
    e = o2 + rot(theta2) @ np.array([p[L.EX], p[L.EY]])
    a, b = p[L.CRANK], p[L.COUPLER]
    dist = np.linalg.norm(e - d)
    k = (a * a - b * b + dist * dist) / (2 * dist)
    u = (e - d) / dist
    n = np.array([-u[1], u[0]])
    h = np.sqrt(a * a - k * k)
    return e, d + k * u + h * n, d + k * u - h * n


def ukf_step_numpy(f, h, x, P, Q, R, z, mask, alpha, beta, kappa):
    """A plain numpy UKF step (redrawn sigma points, H rebuilt from the mask), for cross-checks.

    f(x) -> x+, h(x) -> all four channels; Q is the per-step process noise.
    """
    n = x.shape[0]
    lam = alpha**2 * (n + kappa) - n
    wm = np.full(2 * n + 1, 1 / (2 * (n + lam)))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = wm[0] + 1 - alpha**2 + beta

    def points(x, P):
        L = np.linalg.cholesky((n + lam) * P)
        return np.vstack([x, x + L.T, x - L.T])

    X = np.array([f(s) for s in points(x, P)])
    x = wm @ X
    P = (wc[:, None] * (X - x)).T @ (X - x) + Q
    if not mask.any():
        return x, P
    X = points(x, P)
    Z = np.array([h(s)[mask] for s in X])
    zh = wm @ Z
    S = (wc[:, None] * (Z - zh)).T @ (Z - zh) + R[np.ix_(mask, mask)]
    Pxz = (wc[:, None] * (X - x)).T @ (Z - zh)
    K = Pxz @ np.linalg.inv(S)
    x = x + K @ (z[mask] - zh)
    P = P - K @ S @ K.T
    return x, P
