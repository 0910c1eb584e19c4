"""The gains of every law: their names, ranges and default values (one source), and `diag_gain`.

Light on purpose (numpy, no pinocchio): the configuration schema (`hil.config`) is built from
these tables without loading the dynamics model. The laws themselves are in `controller.laws`
(the paper's four) and `controller.robust`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controller.errors import GainError
from description.params import N_ARM

Matrix = NDArray[np.float64]

#: The paper's law names, in its order of presentation.
LAW_NAMES: tuple[str, ...] = ("pfl", "com-only", "pfl-pd", "proposed")

#: The law built on ``proposed`` for real platforms (`controller.robust`), not in the paper.
ROBUST_LAW = "robust"

#: Every law a configuration may name: the paper's four, then the robust one.
ALL_LAW_NAMES: tuple[str, ...] = (*LAW_NAMES, ROBUST_LAW)

#: The robust law's gains: the proposed law's five (number or pair), then scalars.
PROPOSED_PART: tuple[str, ...] = ("D", "D_c", "K_c", "D_m", "K_m")

#: The robust law's scalar gains: name -> (unit, lower bound (exclusive), upper bound (inclusive)).
SCALAR_GAINS: dict[str, tuple[str, float, float]] = {
    "tau_b": ("s", 0.0, 1e4),
    "integral_ratio": ("1", 0.0, 0.99),
    "integral_limit": ("1", 0.0, 1.0),
    "integral_band": ("rad", 0.0, 10.0),
    "est_attitude_noise": ("rad", 0.0, 1.0),
    "est_rate_noise": ("rad/s", 0.0, 10.0),
    "est_accel_noise": ("rad/s^2/sqrt(Hz)", 0.0, 1e3),
    "est_disturbance_rate": ("rad/s^3/sqrt(Hz)", 0.0, 1e3),
    "accel_limit": ("m/s^2", 0.0, 1e3),
    "deadband": ("m", -1e-12, 1.0),
    "deadband_exit": ("m", -1e-12, 1.0),
    "swing_filter": ("1/s", 0.0, 100.0),
    "shaping": ("1", -1e-12, 1.0),
    "swing_enter": ("m", 0.0, 10.0),
    "swing_exit": ("m", 0.0, 10.0),
    "swing_speed": ("m/s", 0.0, 10.0),
    "swing_omega": ("rad/s", 0.0, 100.0),
    "swing_ratio": ("m/m", 0.0, 1e3),
    "arm_omega": ("rad/s", 0.0, 100.0),
    "arm_dob_tau": ("s", -1e-12, 10.0),
    "mass_dob_tau": ("s", -1e-12, 10.0),
    "payload_omega": ("rad/s", 0.0, 100.0),
}

#: What each scalar gain of the robust law does (docs/control.md, "Flying a real platform").
SCALAR_GAIN_DOCS: dict[str, str] = {
    "tau_b": "balance-offset estimator time constant",
    "integral_ratio": "K_i = ratio * D * K per output (yaw; masses, arm with their observer off)",
    "integral_limit": "integral torque within this share of each actuator's limit",
    "integral_band": "integrate only while |error| is below this",
    "est_attitude_noise": "attitude noise the observer is designed for (1 sigma)",
    "est_rate_noise": "gyro noise the observer is designed for (1 sigma)",
    "est_accel_noise": "unmodelled roll/pitch acceleration",
    "est_disturbance_rate": "how fast the model's error may change",
    "accel_limit": "largest mass acceleration the law asks for",
    "deadband": "CoM swings above this amplitude are damped (0: always)",
    "deadband_exit": "... and below this one left alone again (<= deadband)",
    "swing_filter": "bandwidth of the narrow-band swing estimate the switches read",
    "shaping": "1: yaw and arm move through a ZVD input shaper; 0: off",
    "swing_enter": "swing amplitude of x_c above which the swing mode runs",
    "swing_exit": "... and below which the linear law takes over again (< swing_enter)",
    "swing_speed": "x_c speed over which the swing mode's push saturates",
    "swing_omega": "how hard the masses track the swing mode's target",
    "swing_ratio": "the swing mode's stroke per metre of CoM swing (up to the whole stroke)",
    "arm_omega": "every arm joint's PD at least this natural frequency (critically damped)",
    "arm_dob_tau": "the arm's disturbance observer's time constant (0: off, the integral learns)",
    "mass_dob_tau": "the masses' disturbance observer's time constant (0: off, integral learns)",
    "payload_omega": "how fast the masses follow the CoM shift of a weight the arm picks up",
}

#: The gains each law takes, by law name.
LAW_GAIN_NAMES: dict[str, tuple[str, ...]] = {
    "pfl": ("D_phi", "K_phi"),
    "com-only": ("D_c", "K_c"),
    "pfl-pd": ("D_phi", "K_phi", "D_m", "K_m"),
    "proposed": PROPOSED_PART,
    ROBUST_LAW: (*PROPOSED_PART, *SCALAR_GAINS),
}

#: Largest matrix gain (number or pair entry) a configuration may give [the gain's unit].
MAX_GAIN = 1e6

#: Default gains of the five laws: the output of `hil tune` (see `controller.tuning`),
#: rounded to two significant digits; the robust law's from `hil analyze`.
DEFAULT_LAW_GAINS: dict[str, dict[str, float | list[float]]] = {
    "pfl": {"D_phi": 6340.0, "K_phi": 4530.0},
    "com-only": {"D_c": 250.0, "K_c": 10600.0},
    "pfl-pd": {"D_phi": 6340.0, "K_phi": 4530.0, "D_m": 6.4, "K_m": 1.4},
    "proposed": {"D": 1.9, "D_c": 130.0, "K_c": 5500.0, "D_m": 6.4, "K_m": 1.4},
    "robust": {
        "D": 1.0,
        "D_c": [46.0, 23.0],
        "K_c": 50.0,
        "D_m": 1.0,
        "K_m": 0.41,
        "tau_b": 10.0,
        "integral_ratio": 0.1,
        "integral_limit": 0.3,
        "integral_band": 3.2,
        "est_attitude_noise": 1.5e-3,
        "est_rate_noise": 3e-3,
        "est_accel_noise": 0.01,
        "est_disturbance_rate": 0.01,
        "accel_limit": 10.0,
        "deadband": 3e-3,
        "deadband_exit": 2.5e-3,
        "swing_filter": 0.3,
        "shaping": 1.0,
        "swing_enter": 0.006,
        "swing_exit": 0.0025,
        "swing_speed": 0.003,
        "swing_omega": 5.0,
        "swing_ratio": 30.0,
        "arm_omega": 2.0,
        "arm_dob_tau": 0.1,
        "mass_dob_tau": 0.1,
        "payload_omega": 3.0,
    },
}

#: Natural frequency of the yaw PD [rad/s] (critically damped: D = 2 w, K = w^2).
YAW_OMEGA = 1.0
#: Natural frequency of each arm joint's PD [rad/s]: 1 for joints 1 and 2, which carry the
#: arm's weight out (a slow swing keeps the masses' transient off the end stops), 5 for
#: joints 3-7 (held stiff, so that the torque resolution leaves them no dead band).
ARM_OMEGA: tuple[float, ...] = (1.0, 1.0, 5.0, 5.0, 5.0, 5.0, 5.0)


def pd_for(omega: float) -> tuple[float, float]:
    """Critically damped (D [1/s], K [1/s^2]) for natural frequency `omega` [rad/s]."""
    return 2.0 * omega, omega**2


#: Default yaw damping D_gamma [1/s] and stiffness K_gamma [1/s^2].
DEFAULT_D_GAMMA, DEFAULT_K_GAMMA = pd_for(YAW_OMEGA)
#: Default arm damping D_r (7,) [1/s] and stiffness K_r (7,) [1/s^2].
DEFAULT_D_R: tuple[float, ...] = tuple(pd_for(w)[0] for w in ARM_OMEGA)
DEFAULT_K_R: tuple[float, ...] = tuple(pd_for(w)[1] for w in ARM_OMEGA)


def diag_gain(value: Any, name: str, size: int = 2, positive: bool = True) -> Matrix:
    """Diagonal gain (size, size) from a number or `size` finite numbers; names `name` on error.

    Each entry must be positive (``positive``) or non-negative, and finite.
    """
    shape_error = GainError(f"{name} must be a number or a list of {size} numbers, got {value!r}")
    if isinstance(value, int | float) and not isinstance(value, bool):
        values = [float(value)] * size
    elif isinstance(value, Sequence) and not isinstance(value, str):
        if len(value) != size or any(
            isinstance(v, bool) or not isinstance(v, int | float) for v in value
        ):
            raise shape_error
        values = [float(v) for v in value]
    else:
        raise shape_error
    if not all(math.isfinite(v) and (v > 0 if positive else v >= 0) for v in values):
        need = "positive" if positive else "non-negative"
        raise GainError(f"{name} must be {need} and finite, got {value!r}")
    return np.diag(values)


def check_gains(law: str, gains: Mapping[str, Any], where: str = "gains") -> dict[str, Matrix]:
    """Check the gains of law `law` (a name of `LAW_GAIN_NAMES`); name the bad one on error.

    Every gain of the law must be there and no other; a matrix gain is a positive number or
    pair (`diag_gain`), a scalar gain of the robust law is within its `SCALAR_GAINS` range.
    Rules between gains: the proposed law's ``min(D_c, K_c) > max(D_m, K_m)`` (Theorem 2's
    time-scale separation), the robust law's ``swing_exit < swing_enter``.

    Returns
    -------
    dict
        The matrix gains (2, 2) by name (the scalar gains are left out).

    Raises
    ------
    GainError
        One line naming ``where.gain``.
    """
    names = LAW_GAIN_NAMES[law]
    unknown = sorted(set(gains) - set(names))
    if unknown:
        raise GainError(
            f"{where}.{unknown[0]}: not a gain of law {law!r} (takes {', '.join(names)})"
        )
    missing = [n for n in names if n not in gains]
    if missing:
        raise GainError(f"{where}.{missing[0]}: missing, law {law!r} needs it")
    mats = {n: diag_gain(gains[n], f"{where}.{n}") for n in names if n not in SCALAR_GAINS}
    scalars: dict[str, float] = {}
    for n in names:
        if n in SCALAR_GAINS:
            unit, lo, hi = SCALAR_GAINS[n]
            v = gains[n]
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise GainError(f"{where}.{n} must be a number [{unit}], got {str(v)[:80]!r}")
            if not (math.isfinite(v) and lo < v <= hi):
                raise GainError(f"{where}.{n} must be in ({lo:g}, {hi:g}] {unit}, got {v:g}")
            scalars[n] = float(v)
    if law == "proposed":
        slow = max(float(np.max(np.diag(mats["D_m"]))), float(np.max(np.diag(mats["K_m"]))))
        fast = min(float(np.min(np.diag(mats["D_c"]))), float(np.min(np.diag(mats["K_c"]))))
        if fast <= slow:
            raise GainError(
                f"{where}: the proposed law needs D_c, K_c >> D_m, K_m (Theorem 2); "
                f"got min(D_c, K_c) = {fast:g} <= max(D_m, K_m) = {slow:g}"
            )
    if law == ROBUST_LAW and scalars["deadband_exit"] > scalars["deadband"]:
        raise GainError(
            f"{where}: deadband_exit ({scalars['deadband_exit']:g} m) must not be above "
            f"deadband ({scalars['deadband']:g} m)"
        )
    if law == ROBUST_LAW and scalars["swing_exit"] >= scalars["swing_enter"]:
        raise GainError(
            f"{where}: swing_exit ({scalars['swing_exit']:g} m) must be below swing_enter "
            f"({scalars['swing_enter']:g} m)"
        )
    return mats


@dataclass(frozen=True)
class ArmSwingConfig:
    """The mode's settings (the default law's config maps onto these).

    Attributes
    ----------
    enabled
        The mode may run (the operator's switch in the config).
    joints
        The arm joints it moves, 0-based indices into q_r (joints 2 and 4: (1, 3)).
    enter, exit
        CoM swing amplitude above which the mode runs, and below which it stops [m].
    stroke : one per joint
        How far each joint may move either side of its target [rad], within its limits less
        `limit_margin`.
    stroke_ratio
        The stroke's half-width per metre of CoM swing amplitude [rad/m], up to the whole.
    limit_margin
        The stroke and the guard stay this far inside each joint's limit [rad].
    accel_limit : one per joint
        Largest reference acceleration A of each joint [rad/s^2] (eq. 4).
    omega
        Bandwidth w of the approach to the stroke's end [rad/s] (eq. 4).
    speed
        CoM speed v_s over which the push saturates [m/s] (eq. 3).
    lead
        The drive is read this far ahead on the harmonic swing [s] (eq. 2): about half the
        joint's transfer time ``2 sqrt(2 half / A)``.
    brake
        Deceleration b the joint-limit guard plans with [rad/s^2] (eq. 5).
    guard_tau
        Time constant tau_g of the guard's velocity correction [s] (eq. 5).
    fade
        Time constant of the share's blend in and out [s].
    """

    enabled: bool = True
    joints: tuple[int, ...] = (1, 3)
    enter: float = 0.05
    exit: float = 0.005
    stroke: tuple[float, ...] = (1.6, 1.6)
    stroke_ratio: float = 30.0
    limit_margin: float = 0.05
    accel_limit: tuple[float, ...] = (12.0, 12.0)
    omega: float = 8.0
    speed: float = 0.03
    lead: float = 0.45
    brake: float = 10.0
    guard_tau: float = 0.1
    fade: float = 1.0

    def __post_init__(self) -> None:
        n = len(self.joints)
        if n == 0 or len(set(self.joints)) != n or not all(0 <= j < N_ARM for j in self.joints):
            raise GainError(f"arm swing joints must be distinct indices 0..6, got {self.joints}")
        if len(self.stroke) != n or len(self.accel_limit) != n:
            raise GainError("arm swing stroke and accel_limit need one entry per joint")
        positive = {
            "enter": self.enter,
            "exit": self.exit,
            "omega": self.omega,
            "speed": self.speed,
            "brake": self.brake,
            "guard_tau": self.guard_tau,
            "fade": self.fade,
            "stroke_ratio": self.stroke_ratio,
        }
        for name, v in [*positive.items(), *(("stroke", s) for s in self.stroke)]:
            if not math.isfinite(v) or v <= 0:
                raise GainError(f"arm swing {name} must be positive, got {v!r}")
        for a in self.accel_limit:
            if not math.isfinite(a) or a <= 0:
                raise GainError(f"arm swing accel_limit must be positive, got {a!r}")
        if not 0 <= self.lead < 10 or not 0 <= self.limit_margin < 1:
            raise GainError("arm swing lead must be in [0, 10) s, limit_margin in [0, 1) rad")
        if self.exit >= self.enter:
            raise GainError(f"arm swing exit ({self.exit:g} m) must be below enter")
