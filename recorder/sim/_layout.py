"""Index layout of the arrays the kernel shares with Python (parameters, controller,
state, outputs). numba freezes these module-level integers as compile-time constants."""

from __future__ import annotations

# --- packed parameter vector (see pack_params) ----------------------------------------
P_FULL = 0  # 1: full plant (eqs 1–14), 0: reduced (eqs 16, 20)
P_DELAY_MODEL = 1  # 0 pure, 1 compliance, 2 none, 3 backlash
P_KM_DEG = 2
P_C0 = 3
P_C1 = 4
P_ALPHA = 5
P_BETA = 6
P_GAMMA = 7
P_DELAY_UP = 8
P_DELAY_DOWN = 9
P_HYST_DEG = 10
P_K_SUP = 11
P_C_SUP = 12
P_TRANSPORT = 13
P_R = 14
P_L = 15
P_I = 16
P_BL = 17
P_C = 18
P_FC = 19
P_FS = 20
P_KP = 21  # mean pump flow at nominal speed [m³/s]
P_RPM_NOM = 22
P_ACC_CONST = 23
P_KAPPA = 24
P_DUCT_W = 25
P_DUCT_Z = 26
P_RELIEF_PA = 27
P_RELIEF_G = 28  # relief conductance [m³/(s·Pa)]
P_RET_B = 29
P_X1_ZERO = 30
P_RET_MIN = 31
P_RN = 32
P_SQRT_EPS = 33
P_DT_SUB = 34
P_NSUB = 35
P_DT_TICK = 36
P_WINDUP_DEG = 37
P_MSUB = 38  # RK2 motor steps per hydraulic sub-step (compliance model)
P_EXACT = 39  # 1: the motor/ball is integrated exactly (linear between events)
P_L1 = 40  # eigenvalues of the sliding motor/ball matrix M [1/s]
P_L2 = 41
P_V = 42  # eigenvectors V (4 entries, row major), then V⁻¹ (4), then M⁻¹ (4)
P_VI = 46
P_MI = 50
P_E1 = 54  # exp(λ·dt) and (exp(λ·dt) − 1)/λ for one hydraulic sub-step
P_E2 = 55
P_G1 = 56
P_G2 = 57
P_DECAY = 58  # exp(−dt·R/L): the current of a stuck motor over one sub-step
P_TRANSPORT_DOWN = 59  # extra transport delay while the valve last moved down [s]
P_GAP_F = 60  # backlash: Coulomb friction of the motor alone in the play [N·m]
P_GAP_C_AFTER_UP = 61  # backlash: extra damping in the play after an up motion [N·m·s/rad]
P_GAP_C_AFTER_DOWN = 62  # ... after a down motion
P_GAP_K_AFTER_UP = 63  # reduced plant: speed factor in the play after an up motion
P_GAP_K_AFTER_DOWN = 64
P_BACKLASH_EXACT = 65  # 1: the backlash phases are integrated exactly (see motor.py)
N_PARAMS = 66

# --- packed controller vector ---------------------------------------------------------
C_KIND = 0  # 0 smc, 1 pid, 2 open loop
C_E = 1
C_A = 2
C_HHAT_TICKS = 3
C_SIGN_ZERO = 4  # value of sign(0): 0.0 or 1.0
C_UMAX = 5
C_UD = 6
C_KP = 7
C_KI = 8
C_KD = 9
C_INNER = 10
C_DFILT = 11
N_CTRL = 12

# --- float state ------------------------------------------------------------------------
S_I = 0  # motor current [A]
S_X1 = 1  # ball (valve) angle [rad]
S_V1 = 2  # ball speed [rad/s]
S_PHI = 3  # twist of the motor support [rad] (compliance); motor angle [rad] (reduced)
S_X3 = 4  # valve pressure [Pa]
S_D1 = 5  # duct output y [Pa]
S_D2 = 6  # its derivative [Pa/s]
S_PUMP = 7  # pump shaft phase [rad]
S_XHAT = 8  # observer x̂1 [°]
S_PID_I = 9  # PID integral [V]
S_PID_D = 10  # filtered pressure derivative [bar/s]
S_EXT = 11  # extreme angle since the last reversal [°]
S_YPREV = 12  # previous measured pressure [bar]
S_VM = 13  # motor speed while it crosses the backlash gap [rad/s] (0: held there)
N_STATE = 14

# --- integer state ----------------------------------------------------------------------
I_STUCK = 0
I_SLIDE_DIR = 1
I_DIR = 2  # direction of the last macroscopic motion (+1 up / −1 down)
I_LAG = 3  # current delay in sub-steps
I_XW = 4  # write index into the angle ring
I_HW = 5  # write index into the observer ring
I_TICK = 6
I_ENGAGED = 7  # backlash: +1/−1 the motor pushes the ball that way, 0 in the gap
N_ISTATE = 8

# --- per-tick outputs -----------------------------------------------------------------
O_P_MEAS = 0
O_SETPOINT = 1
O_VOLT = 2
O_XHAT = 3
O_X1MEAS = 4
O_SLIDING = 5
O_ANGLE = 6
O_DELAY = 7
O_P_VALVE = 8
O_CURRENT = 9
O_Q_PUMP = 10
O_Q_RET = 11
O_Q_NOZ = 12
N_OUT = 13
