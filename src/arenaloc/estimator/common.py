"""Pieces shared by the compiled filter and the reference filter."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..config import EstimatorConfig
from .rules import wrap_angle  # noqa: F401 - here for the callers that import it from this module


@dataclass(frozen=True)
class Diagnostic:
    """What the filter did with one reading.

    Attributes
    ----------
    t_s : float
        Time of the reading.
    kind : int
        Reading kind (:data:`arenaloc.estimator.state.KIND_NAMES`).
    sensor : int
        Sensor index within its kind (ToF 0..2; 0 otherwise; accelerometer axis 0/1).
    z : float
        The measurement after corrections (bias, scale, axis mapping).
    h : float
        Its prediction from the state before the update (NaN if not computed).
    S : float
        Innovation variance ``H P H^T + R`` (NaN if not computed).
    reason : int
        0 if applied, otherwise why not (:data:`arenaloc.estimator.state.REASON_NAMES`).
    """

    t_s: float
    kind: int
    sensor: int
    z: float
    h: float
    S: float
    reason: int

    @property
    def kind_name(self) -> str:
        """Name of the reading kind."""
        from .state import KIND_NAMES

        return KIND_NAMES[self.kind]

    @property
    def reason_name(self) -> str:
        """``accepted`` or why the reading was not applied."""
        from .state import REASON_NAMES

        return REASON_NAMES[self.reason]


def initial_covariance(cfg: EstimatorConfig, blind: bool = False) -> np.ndarray:
    """Diagonal initial covariance (10x10) from the config's initial standard deviations.

    With ``blind``, the frame offset is exactly 0 and the heading uncertain by
    ``init.blind_yaw_std_deg``. A blind run's start covariance is
    :func:`arenaloc.estimator.init.blind_start_covariance`, which builds on this one.
    """
    init = cfg.init
    pos = init.blind_position_std_m if blind else init.position_std_m
    yaw = math.radians(init.blind_yaw_std_deg if blind else init.yaw_std_deg)
    frame = 0.0 if blind else math.radians(init.frame_yaw_std_deg)
    std = np.array([pos, init.velocity_std_mps, init.accel_std_mps2,
                    pos, init.velocity_std_mps, init.accel_std_mps2,
                    yaw, init.yaw_rate_std_radps, frame, init.gyro_bias_std_radps])
    return np.diag(std**2)


def initial_state(cfg: EstimatorConfig, x0, P0: np.ndarray | None, frame_yaw_offset_rad: float):  # noqa: ANN001
    """Filter state (10,) and covariance (10, 10) from a pose ``(x, y, yaw)``, an 8-state or a full state.

    The frame offset comes from ``frame_yaw_offset_rad``; the gyro bias from ``cfg.gyro`` unless
    ``x0`` is a full state.
    """
    from .state import FRAME_YAW, GYRO_BIAS, N_FILTER, N_STATES, X, Y, YAW

    x = np.zeros(N_FILTER)
    x[GYRO_BIAS] = cfg.gyro.bias_radps
    x0 = np.asarray(x0, dtype=float)
    if x0.shape == (3,):
        x[X], x[Y], x[YAW] = x0
    elif x0.shape in ((N_STATES,), (N_FILTER,)):
        x[: x0.size] = x0
    else:
        raise ValueError(f"x0 must have 3 (x, y, yaw), {N_STATES} or {N_FILTER} values, got {x0.shape}")
    x[FRAME_YAW] = float(frame_yaw_offset_rad)
    if not np.all(np.isfinite(x)):
        raise ValueError("initial state is not finite")
    P = initial_covariance(cfg) if P0 is None else np.array(P0, dtype=float)
    if P.shape != (N_FILTER, N_FILTER):
        raise ValueError(f"P0 must be {N_FILTER}x{N_FILTER}, got {P.shape}")
    return x, P


#: sqrt of the machine epsilon Brent's bounded search takes (scipy's ``sqrt(2.2e-16)``).
_SQRT_EPS = math.sqrt(2.2e-16)
#: The golden section's smaller part, ``(3 - sqrt 5) / 2``.
_GOLDEN = 0.5 * (3.0 - math.sqrt(5.0))


def bounded_scalar_minimum(f: Callable[[float], float], lo: float, hi: float, xatol: float = 1e-5,
                           max_evaluations: int = 500) -> tuple[float, float]:
    """``(x, f(x))`` at a local minimum of ``f`` on ``[lo, hi]``: Brent's bounded search.

    Golden-section steps with parabolic interpolation, as in R. P. Brent, *Algorithms for
    Minimization without Derivatives* (1973), ch. 5 (``fminbnd``/``fmin``): the same operations
    in the same order as ``scipy.optimize.minimize_scalar(method="bounded")``, so the result is
    the same to the bit (checked against it in the tests), without importing ``scipy.optimize``
    (about 0.1-0.3 s of a short run's start-up).
    """
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ValueError(f"bounds ({lo}, {hi}) must be finite with lo <= hi")
    a, b = lo, hi
    v = w = x = a + _GOLDEN * (b - a)  # v, w: the previous two best points; x: the best
    fv = fw = fx = f(x)
    e = d = 0.0  # e: the step before last; d: the last step
    n = 1
    xm = 0.5 * (a + b)
    tol1 = _SQRT_EPS * abs(x) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(x - xm) > tol2 - 0.5 * (b - a):
        golden = True
        if abs(e) > tol1:  # try a parabola through (v, fv), (w, fw), (x, fx)
            golden = False
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            p = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r, e = e, d
            if abs(p) < abs(0.5 * q * r) and p > q * (a - x) and p < q * (b - x):
                d = (p + 0.0) / q
                u = x + d
                if (u - a) < tol2 or (b - u) < tol2:  # too close to a bound: a minimal step towards the middle
                    d = tol1 * _sign_or_one(xm - x)
            else:
                golden = True
        if golden:
            e = (a - x) if x >= xm else (b - x)
            d = _GOLDEN * e
        u = x + _sign_or_one(d) * max(abs(d), tol1)
        fu = f(u)
        n += 1
        if fu <= fx:
            if u >= x:
                a = x
            else:
                b = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
        xm = 0.5 * (a + b)
        tol1 = _SQRT_EPS * abs(x) + xatol / 3.0
        tol2 = 2.0 * tol1
        if n >= max_evaluations:
            break
    return x, fx


def _sign_or_one(a: float) -> float:
    """The sign of ``a`` (+1 or -1), +1 for zero (scipy's ``sign(a) + (a == 0)``)."""
    return -1.0 if a < 0 else 1.0
