"""Kinematics of the crane: cylinder lengths and moment arms <-> joint angles, tip position.

Symbols: la, lb, alpha, beta (lift triangle at O1), a = crank D-F, b = coupler F-E,
c = rocker O2-E, J = ds/dtheta (m/rad). Points C2, D, O2 are in the boom frame, E and T in the
jib frame. z x v = (-v_y, v_x).
"""

import math

from appliance.core.jit import kernel
from observers.model import layout as L


@kernel
def lift_length_cs(c1, s1, p):
    """:func:`lift_length` from cos(theta1), sin(theta1): the trig is shared with the dynamics."""
    la, lb = p[L.LA], p[L.LB]
    cg = c1 * p[L.COS_BA] - s1 * p[L.SIN_BA]  # cos(theta1 + beta - alpha)
    sg = s1 * p[L.COS_BA] + c1 * p[L.SIN_BA]
    s = math.sqrt(la * la + lb * lb - 2.0 * la * lb * cg)
    return s, la * lb * sg / s


@kernel
def lift_length(theta1, p):
    """Lift cylinder pin-to-pin length s1 (m) and its moment arm J1 = ds1/dtheta1 (m/rad)."""
    return lift_length_cs(math.cos(theta1), math.sin(theta1), p)


@kernel
def lift_angle(s1, p):
    """Inverse of :func:`lift_length`: theta1 (rad) from s1 (m); NaN outside the triangle."""
    la, lb = p[L.LA], p[L.LB]
    c = (la * la + lb * lb - s1 * s1) / (2.0 * la * lb)
    if c > 1.0 or c < -1.0:
        return math.nan
    return math.acos(c) - p[L.BETA] + p[L.ALPHA]


@kernel
def fourbar(theta2, p):
    """Jib four-bar at theta2: pins E and F (boom frame) and the crank rate ratio w3/dtheta2.

    Returns (ex, ey, fx, fy, ratio); NaNs when the linkage cannot close.
    """
    return fourbar_cs(math.cos(theta2), math.sin(theta2), p)


@kernel
def fourbar_cs(c, s, p):
    """:func:`fourbar` from cos(theta2), sin(theta2)."""
    ex = p[L.O2X] + c * p[L.EX] - s * p[L.EY]
    ey = p[L.O2Y] + s * p[L.EX] + c * p[L.EY]
    dx, dy = ex - p[L.DX], ey - p[L.DY]
    dist = math.sqrt(dx * dx + dy * dy)
    ux, uy = dx / dist, dy / dist
    a, b = p[L.CRANK], p[L.COUPLER]
    k = (a * a - b * b + dist * dist) / (2.0 * dist)
    h2 = a * a - k * k
    if h2 < 0.0:
        return math.nan, math.nan, math.nan, math.nan, math.nan
    h = math.sqrt(h2)
    # F to the left of D->E: D + k u + h (z x u)
    fx = p[L.DX] + k * ux - h * uy
    fy = p[L.DY] + k * uy + h * ux
    # rigid coupler: (vF - vE) . (F - E) = 0 with vE = w2 z x (E - O2), vF = w3 z x (F - D)
    cfx, cfy = fx - ex, fy - ey
    num = -(ey - p[L.O2Y]) * cfx + (ex - p[L.O2X]) * cfy
    den = -(fy - p[L.DY]) * cfx + (fx - p[L.DX]) * cfy
    return ex, ey, fx, fy, num / den


@kernel
def tilt_length(theta2, p):
    """Tilt cylinder length s2 (m) and moment arm J2 = ds2/dtheta2 (m/rad) through the four-bar."""
    return tilt_length_cs(math.cos(theta2), math.sin(theta2), p)


@kernel
def tilt_length_cs(c2, s2, p):
    """:func:`tilt_length` from cos(theta2), sin(theta2)."""
    _, _, fx, fy, ratio = fourbar_cs(c2, s2, p)
    rx, ry = fx - p[L.C2X], fy - p[L.C2Y]
    s = math.sqrt(rx * rx + ry * ry)
    # dF/dw3 = z x (F - D); ds2 = (F - C2)/s2 . dF
    j = ratio * (rx * (-(fy - p[L.DY])) + ry * (fx - p[L.DX])) / s
    return s, j


@kernel
def tilt_angle(s2, p):
    """Inverse of :func:`tilt_length`: theta2 (rad) from s2 (m), closed form; NaN if unreachable."""
    a, b, c, dc = p[L.CRANK], p[L.COUPLER], p[L.ROCKER], p[L.DC2]
    cp = (a * a + dc * dc - s2 * s2) / (2.0 * a * dc)
    if cp > 1.0 or cp < -1.0:
        return math.nan
    psi = math.acos(cp)
    ux, uy = (p[L.C2X] - p[L.DX]) / dc, (p[L.C2Y] - p[L.DY]) / dc
    cs, sn = math.cos(psi), math.sin(psi)
    fx = p[L.DX] + a * (cs * ux + sn * uy)  # D + a R(-psi) u
    fy = p[L.DY] + a * (-sn * ux + cs * uy)
    ox, oy = fx - p[L.O2X], fy - p[L.O2Y]
    of = math.sqrt(ox * ox + oy * oy)
    cc = (c * c + of * of - b * b) / (2.0 * c * of)
    if cc > 1.0 or cc < -1.0:
        return math.nan
    chi = math.acos(cc)
    cs, sn = math.cos(chi), math.sin(chi)
    ex = cs * ox + sn * oy  # direction of E - O2 = R(-chi) (F - O2); length irrelevant
    ey = -sn * ox + cs * oy
    th = math.atan2(ey, ex) - math.atan2(p[L.EY], p[L.EX])
    if th > math.pi:
        th -= 2.0 * math.pi
    elif th <= -math.pi:
        th += 2.0 * math.pi
    return th


@kernel
def transmission_angle(theta2, p):
    """Angle at F between crank D-F and coupler F-E (rad); pi/2 is ideal, 0 or pi is a toggle."""
    ex, ey, fx, fy, _ = fourbar(theta2, p)
    ax, ay, bx, by = p[L.DX] - fx, p[L.DY] - fy, ex - fx, ey - fy
    cosang = (ax * bx + ay * by) / (math.sqrt(ax * ax + ay * ay) * math.sqrt(bx * bx + by * by))
    return math.acos(min(1.0, max(-1.0, cosang)))


@kernel
def tip_position(theta1, theta2, p):
    """World position (m) of the tip point T: p_O2 = O1 + R(theta1) O2, p_T = p_O2 + R(phi2) T."""
    return tip_position_cs(math.cos(theta1), math.sin(theta1), math.cos(theta1 + theta2),
                           math.sin(theta1 + theta2), p)


@kernel
def tip_position_cs(c1, s1, cphi, sphi, p):
    """:func:`tip_position` from cos and sin of theta1 and of phi2 = theta1 + theta2."""
    ox = p[L.O1X] + c1 * p[L.O2X] - s1 * p[L.O2Y]
    oy = p[L.O1Y] + s1 * p[L.O2X] + c1 * p[L.O2Y]
    return ox + cphi * p[L.TX] - sphi * p[L.TY], oy + sphi * p[L.TX] + cphi * p[L.TY]


@kernel
def angle_readouts(s1, s2, p, out):
    """Joint angles and tip position from cylinder lengths, per sample: out (n, 4) =
    [theta1 (rad), theta2 (rad), tip x (m), tip y (m)]; NaN where a length is absent."""
    for k in range(s1.shape[0]):
        t1, t2 = lift_angle(s1[k], p), tilt_angle(s2[k], p)
        out[k, 0], out[k, 1] = t1, t2
        out[k, 2], out[k, 3] = tip_position(t1, t2, p)


@kernel
def tip_path(theta1, theta2, p, out):
    """Tip positions (m) for arrays of joint angles: out (n, 2) = [x, y]."""
    for k in range(theta1.shape[0]):
        out[k, 0], out[k, 1] = tip_position(theta1[k], theta2[k], p)
