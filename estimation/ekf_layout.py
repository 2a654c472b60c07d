"""Where each number of the EKF sits: the state arrays' layout, the parameters', the counters'.

The filter's state is two arrays, ``F`` (float64, ``N_F``) and ``N`` (int64, ``N_N``); its
parameters one more, ``prm`` (float64, ``N_PRM``). :class:`~footfall.estimation.ekf.Ekf` holds
them and names views of them; the compiled tick (:mod:`footfall.estimation.ekf_kernel`) reads
and writes them. Every offset is defined here and nowhere else.

F (float64):
    XN    nominal state: position p 0:3, velocity v 3:6 (world), feet 6:18 (world, leg order),
          gyro bias 18:21, accelerometer bias 21:24
    QUAT  orientation, unit quaternion (x, y, z, w), base -> world
    ROT   its rotation matrix R (3x3, row-major)
    COV   error-state covariance P (NX x NX; error state order below)
    INP   last good inputs: gyro w 0:3, accelerometer a 3:6, joint q 6:18, dq 18:30
    KIN   legs: foot centres fb 0:12 (base frame), measured points fm 12:24 (centre less the
          rolling offset), rolling offsets roll_w 24:36 (world axes), Jacobians J 36:72 (4x3x3,
          base axes), J J^T 72:108, measurement noise Rm4 108:144 (4x3x3, world axes)
    FLT   low-passed specific force 0:3, last NIS 3, output: world angular velocity 4:7, feet 7:19
N (int64):
    IST   gated run per leg 0:4, ticks since the Jacobians 4, updates since P was symmetrised 5,
          leg set of the last update 6 (bit mask; -1: none), measurement noise fresh 7, then the
          divergence tests' ``I_RUN`` ...
    CNT   counters, in ``COUNTERS`` order
    STANCE, LEG_OK  per leg, 0 / 1: in stance; joint readings usable this tick

Error state (NX = 27): dp ``IP``, dv ``IV``, dtheta ``ITH`` (world frame), df_LF..df_RH ``IF``,
db_g ``IBG``, db_a ``IBA``.
"""
from __future__ import annotations

NX = 27
IP, IV, ITH, IF, IBG, IBA = 0, 3, 6, 9, 21, 24

# F
XN = 0
QUAT = XN + 24
ROT = QUAT + 4
COV = ROT + 9
INP = COV + NX * NX
KIN = INP + 30
FLT = KIN + 144
N_F = FLT + 19

# N
IST = 0
I_JAGE, I_NSYM, I_USEKEY, I_RMFRESH = 4, 5, 6, 7  # after the gated runs 0:4
# the divergence tests' part of IST: rejection run (ns), legs re-anchored and touched down
# during it (bit masks), longest run (ns), fault code (F_*), where (the offending index)
I_RUN, I_MASK, I_TOUCHED, I_RUN_MAX, I_FAULT, I_WHERE = 8, 9, 10, 11, 12, 13
N_IST = 14
CNT = IST + N_IST
COUNTERS = ("ticks", "imu_rejected", "joints_rejected", "stamp_rejected", "stamp_gaps", "gated",
            "touchdowns", "reanchored", "not_positive_definite", "diverged")
C_IMU, C_JOINTS, C_GATED, C_TOUCH, C_REANCHOR, C_NOT_PD = 1, 2, 5, 6, 7, 8
STANCE = CNT + len(COUNTERS)
LEG_OK = STANCE + 4
N_N = LEG_OK + 4

# divergence fault codes (N[I_FAULT])
F_REJECTED, F_POSITION, F_VELOCITY, F_ATTITUDE, F_COVARIANCE, F_STATE = 1, 2, 3, 4, 5, 6

# prm: ranges, noise, update settings, the joints' accepted band (mid, half width; 12 each),
# then the divergence tests' (on, window ns, min stance legs, position / velocity / attitude
# variance bounds)
K_GR, K_AR, K_AND, K_GND, K_GBRW, K_ABRW, K_FST, K_FSW, K_SK, K_SE = range(10)
K_JEVERY, K_GATE, K_REANCHOR, K_FALPHA, K_RFOOT = range(10, 15)
K_QMID, K_QHALF = 15, 27
K_DIV = 39
K_DIV_ON, K_DIV_WIN, K_DIV_MINST, K_DIV_P2, K_DIV_V2, K_DIV_TH2 = range(K_DIV, K_DIV + 6)
N_PRM = 45

# scratch of one tick (wk): the prediction's and update's products, then the legs' chain
# kinematics (footfall.robots.chains.FK_SCRATCH)
WK_FK = 1500
WK_SIZE = 3000
