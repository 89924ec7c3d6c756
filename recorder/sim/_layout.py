"""The kernel's codes, its numba decorators and the index layout of the arrays it shares
with Python (parameters, controller, float and integer state, per-tick outputs).

Each array's slots are declared once below, in order, each with its size: a slot's index
is the running total of the sizes before it (:class:`Slots`), never a number typed by
hand, and the array's length is the total. They are plain module-level ``int``s, which
numba reads once when it compiles a function and folds as constants (a global is frozen
at compile time, never looked up at run time), so ``p[P_V + b]`` costs what ``p[42 + b]``
did. The codes are ``IntEnum``s: numba types a member as an integer constant, and
compares it with the ``int`` read out of a packed vector.

numba's on-disk cache does not see a change here: ``kernel.DEPENDENCY_STAMP`` must
(tests/test_sim_cache_stamp.py).
"""

from __future__ import annotations

from collections.abc import Callable
from enum import IntEnum
from typing import Any, Final, TypeVar, cast

from numba import njit

_F = TypeVar("_F", bound=Callable[..., Any])
# ``_nrt`` is numba's switch for its runtime (not in its type stubs)
_NJIT: Final[dict[str, Any]] = {"cache": True, "_nrt": False}


def kernel_jit(func: _F) -> _F:
    """numba's ``njit`` as every function of the kernel takes it: cached, and compiled
    without numba's runtime (the kernel allocates nothing, so numba then counts no
    references to its array arguments: 64 calls a tick with the helpers inlined)."""
    return cast(_F, njit(**_NJIT)(func))


def kernel_jit_inline(func: _F) -> _F:
    """:func:`kernel_jit` for a helper inlined into its one caller (``inline="always"``:
    its array arguments would cost a compiled call their copying)."""
    return cast(_F, njit(**_NJIT, inline="always")(func))


class DelayModel(IntEnum):
    """The models of the direction-dependent "delay" between motor and valve
    (``PlantParams.delay_model``; the plan names them by :attr:`label`)."""

    #: The paper's literal transport delay on x1 (eq 5), by direction.
    PURE = 0
    #: No transport delay; the motor support turns on rubber pins and winds up first.
    COMPLIANCE = 1
    #: No delay at all (the ideal plant of the observer).
    NONE = 2
    #: A free play between motor and ball, crossed at a direction-dependent speed.
    BACKLASH = 3

    @property
    def label(self) -> str:
        """The name a plan uses: ``"pure"``, ``"compliance"``, ``"none"``, ``"backlash"``."""
        return self.name.lower()


class ControllerKind(IntEnum):
    """The controllers of the kernel (a plan's ``controller.kind``, by :attr:`label`)."""

    SMC = 0
    PID = 1
    OPEN_LOOP = 2

    @property
    def label(self) -> str:
        """The name a plan uses: ``"smc"``, ``"pid"``, ``"open_loop"``."""
        return self.name.lower()


class Slots:
    """Consecutive slots of one array: :meth:`take` returns the next index."""

    def __init__(self) -> None:
        self._size = 0
        self._closed = False

    def take(self, size: int = 1) -> int:
        """The index of the next ``size`` slots."""
        if self._closed or size < 1:
            raise RuntimeError("a layout takes slots of size >= 1 until it is closed")
        index = self._size
        self._size += size
        return index

    def close(self) -> int:
        """The array's length; no slot may be taken after it."""
        self._closed = True
        return self._size


# --- one direction's linear system of the motor alone in the play (motor._gap_motion) --
# w' = A·w + b for (i, w), with what its closed form e^{At} needs that does not depend on
# t, and e^{A·dt} for one whole hydraulic sub-step, so that a sub-step without an event
# needs no exp, sin or cos. Offsets within a block P_GAP_UP or P_GAP_DOWN.
_g = Slots()
G_A11: Final = _g.take()
G_A12: Final = _g.take()
G_A21: Final = _g.take()
G_A22: Final = _g.take()
G_S: Final = _g.take()  # tr A / 2
G_Q: Final = _g.take()  # √|disc|, disc = ((a11 − a22)/2)² + a12·a21
G_DISC: Final = _g.take()  # sign of disc: −1 complex eigenvalues (cos, sin), +1 real, 0
G_DET: Final = _g.take()
G_E: Final = _g.take(4)  # e^{A·dt} for dt = P_DT_SUB (row major)
# the equilibrium −A⁻¹·b, b = (u/L, −Fg·dir/I): i_eq = G_IEQ_U·u + G_IEQ_F·dir, w_eq alike
G_IEQ_U: Final = _g.take()
G_IEQ_F: Final = _g.take()
G_WEQ_U: Final = _g.take()
G_WEQ_F: Final = _g.take()
N_GAP: Final = _g.close()

# --- packed parameter vector (source.pack_params) ---------------------------------------
_p = Slots()
P_FULL: Final = _p.take()  # 1: full plant (eqs 1–14), 0: reduced (eqs 16, 20)
P_DELAY_MODEL: Final = _p.take()  # a DelayModel
P_KM_DEG: Final = _p.take()
P_C0: Final = _p.take()
P_C1: Final = _p.take()
P_ALPHA: Final = _p.take()
P_BETA: Final = _p.take()
P_GAMMA: Final = _p.take()
P_DELAY_UP: Final = _p.take()
P_DELAY_DOWN: Final = _p.take()
P_HYST_DEG: Final = _p.take()
P_K_SUP: Final = _p.take()
P_C_SUP: Final = _p.take()
P_TRANSPORT: Final = _p.take()
P_R: Final = _p.take()
P_L: Final = _p.take()
P_I: Final = _p.take()
P_BL: Final = _p.take()
P_C: Final = _p.take()
P_FC: Final = _p.take()
P_FS: Final = _p.take()
P_KP: Final = _p.take()  # mean pump flow at nominal speed [m³/s]
P_RPM_NOM: Final = _p.take()
P_ACC_CONST: Final = _p.take()
P_KAPPA: Final = _p.take()
P_DUCT_W: Final = _p.take()
P_DUCT_Z: Final = _p.take()
P_RELIEF_PA: Final = _p.take()
P_RELIEF_G: Final = _p.take()  # relief conductance [m³/(s·Pa)]
P_RET_B: Final = _p.take()
P_X1_ZERO: Final = _p.take()
P_RET_MIN: Final = _p.take()
P_RN: Final = _p.take()
P_SQRT_EPS: Final = _p.take()
P_DT_SUB: Final = _p.take()
P_NSUB: Final = _p.take()
P_DT_TICK: Final = _p.take()
P_WINDUP_DEG: Final = _p.take()
P_MSUB: Final = _p.take()  # RK2 motor steps per hydraulic sub-step (compliance model)
P_EXACT: Final = _p.take()  # 1: the motor/ball is integrated exactly (linear between events)
P_L1: Final = _p.take()  # eigenvalues of the sliding motor/ball matrix M [1/s]
P_L2: Final = _p.take()
P_V: Final = _p.take(4)  # eigenvectors V (row major)
P_VI: Final = _p.take(4)  # V⁻¹ (row major)
P_MI: Final = _p.take(4)  # M⁻¹ (row major)
P_E1: Final = _p.take()  # exp(λ·dt) and (exp(λ·dt) − 1)/λ for one hydraulic sub-step
P_E2: Final = _p.take()
P_G1: Final = _p.take()
P_G2: Final = _p.take()
P_DECAY: Final = _p.take()  # exp(−dt·R/L): the current of a stuck motor over one sub-step
P_TRANSPORT_DOWN: Final = _p.take()  # extra transport delay while the valve last moved down [s]
P_GAP_F: Final = _p.take()  # backlash: Coulomb friction of the motor alone in the play [N·m]
P_GAP_C_AFTER_UP: Final = _p.take()  # backlash: extra damping in the play after an up motion
P_GAP_C_AFTER_DOWN: Final = _p.take()  # ... after a down motion [N·m·s/rad]
P_GAP_K_AFTER_UP: Final = _p.take()  # reduced plant: speed factor in the play after an up motion
P_GAP_K_AFTER_DOWN: Final = _p.take()
P_BACKLASH_EXACT: Final = _p.take()  # 1: the backlash phases are integrated exactly (motor.py)
P_TAU_E: Final = _p.take()  # L/R [s], packed so the exact motor step divides once per trial
P_I_STICK: Final = _p.take()  # Fs/Bl [A]: the current at which a stuck ball breaks away
P_GAP_UP: Final = _p.take(N_GAP)  # backlash: the play's linear system after an up motion
P_GAP_DOWN: Final = _p.take(N_GAP)  # ... after a down motion
P_GAP_I_S: Final = _p.take()  # Fg/Bl [A]: the current at which the held motor breaks away
P_GAP_F_I: Final = _p.take()  # Fg/I [rad/s²]: the motor's friction as an acceleration
P_HALF_PLAY_RAD: Final = _p.take()  # backlash: half the play [rad]
N_PARAMS: Final = _p.close()

# --- packed controller vector (source.controller_vector) --------------------------------
_c = Slots()
C_KIND: Final = _c.take()  # a ControllerKind
C_E: Final = _c.take()
C_A: Final = _c.take()
C_HHAT_TICKS: Final = _c.take()
C_SIGN_ZERO: Final = _c.take()  # value of sign(0): 0.0 or 1.0
C_UMAX: Final = _c.take()
# the SMC's design model (eqs 21, 39): controller.design_* or, unset, the plant's values
C_UD: Final = _c.take()
C_KM_DEG: Final = _c.take()
C_C0: Final = _c.take()
C_C1: Final = _c.take()
C_KP: Final = _c.take()
C_KI: Final = _c.take()
C_KD: Final = _c.take()
C_INNER: Final = _c.take()
C_DFILT: Final = _c.take()
N_CTRL: Final = _c.close()

# --- float state ------------------------------------------------------------------------
_s = Slots()
S_I: Final = _s.take()  # motor current [A]
S_X1: Final = _s.take()  # ball (valve) angle [rad]
S_V1: Final = _s.take()  # ball speed [rad/s]
S_PHI: Final = _s.take()  # twist of the motor support [rad] (compliance); motor angle (reduced)
S_X3: Final = _s.take()  # valve pressure [Pa]
S_D1: Final = _s.take()  # duct output y [Pa]
S_D2: Final = _s.take()  # its derivative [Pa/s]
S_PUMP: Final = _s.take()  # pump shaft phase [rad]
S_XHAT: Final = _s.take()  # observer x̂1 [°]
S_PID_I: Final = _s.take()  # PID integral [V]
S_PID_D: Final = _s.take()  # filtered pressure derivative [bar/s]
S_EXT: Final = _s.take()  # extreme angle since the last reversal [°]
S_YPREV: Final = _s.take()  # previous measured pressure [bar]
S_VM: Final = _s.take()  # motor speed while it crosses the backlash gap [rad/s] (0: held)
N_STATE: Final = _s.close()

# --- integer state ----------------------------------------------------------------------
_i = Slots()
I_STUCK: Final = _i.take()
I_SLIDE_DIR: Final = _i.take()
I_DIR: Final = _i.take()  # direction of the last macroscopic motion (+1 up / −1 down)
I_LAG: Final = _i.take()  # current delay in sub-steps
I_XW: Final = _i.take()  # write index into the angle ring
I_HW: Final = _i.take()  # write index into the observer ring
I_TICK: Final = _i.take()
I_ENGAGED: Final = _i.take()  # backlash: +1/−1 the motor pushes the ball that way, 0 in the gap
N_ISTATE: Final = _i.close()

# --- per-tick outputs -------------------------------------------------------------------
_o = Slots()
O_P_MEAS: Final = _o.take()
O_SETPOINT: Final = _o.take()
O_VOLT: Final = _o.take()
O_XHAT: Final = _o.take()
O_X1MEAS: Final = _o.take()
O_SLIDING: Final = _o.take()
O_ANGLE: Final = _o.take()
O_DELAY: Final = _o.take()
O_P_VALVE: Final = _o.take()
O_CURRENT: Final = _o.take()
O_Q_PUMP: Final = _o.take()
O_Q_RET: Final = _o.take()
O_Q_NOZ: Final = _o.take()
N_OUT: Final = _o.close()
