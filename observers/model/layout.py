"""Index layouts shared by every kernel: state, input, measurement and parameter vectors.

Observer state x (4)            Inputs u (4), Pa              Measurements z (4)
 0 theta1  main boom angle, rad  0 p1a lift piston side        0 s1     lift cylinder length, m
 1 omega1  main boom rate, rad/s 1 p1b lift rod side           1 s2     tilt cylinder length, m
 2 theta2  jib angle rel., rad   2 p2a tilt piston side        2 gyro1  omega1, rad/s
 3 omega2  jib rate rel., rad/s  3 p2b tilt rod side           3 gyro2  omega1 + omega2, rad/s

Twin plant state (10): theta1, theta2, omega1, omega2, p1a, p1b, p2a, p2b (Pa), spool1, spool2.

The parameter vector ``p`` is built once by :mod:`observers.model.params`; all entries are SI.
"""

# observer state
TH1, OM1, TH2, OM2 = 0, 1, 2, 3
NX = 4
# inputs (chamber pressures)
P1A, P1B, P2A, P2B = 0, 1, 2, 3
NU = 4
# measurement channels
S1, S2, GYRO1, GYRO2 = 0, 1, 2, 3
NZ = 4

# twin plant state
Q_TH1, Q_TH2, Q_OM1, Q_OM2, Q_P1A, Q_P1B, Q_P2A, Q_P2B, Q_U1, Q_U2 = range(10)
NQ = 10

# parameter vector
(
    GRAV,
    O1X, O1Y,
    LA, LB, ALPHA, BETA, COS_BA, SIN_BA,
    C2X, C2Y, DX, DY, O2X, O2Y,
    EX, EY, CRANK, COUPLER, ROCKER, DC2,
    TX, TY,
    M1, C1X, C1Y, I1,
    M2, CM2X, CM2Y, I2,
    AREA_A, AREA_B,
    L1MIN, H1, L2MIN, H2,
    STOP_K, STOP_C,
    FC, FS, SIGMA2, VS,
    VH1, VH2, B_OIL, B_HOSE, LEAK, PS, PT, P_MIN,
    KV1, KV2, DP_TR, TAU_V,
    NP,
) = range(56)
