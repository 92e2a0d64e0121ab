"""Pieces shared by the compiled filter and the reference filter."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..checks import as_number, as_numeric_array
from ..config import EstimatorConfig
from ..log import SensorLog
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


def filter_times(log: SensorLog, config: EstimatorConfig, t_s: np.ndarray | None = None) -> np.ndarray:
    """The filter's clock at ``log`` times ``t_s`` (the log's rows when None): their
    :meth:`~arenaloc.log.SensorLog.physical_time` when ``config.timing.use_sample_clock``, else ``t_s``
    itself. The one place this rule is written."""
    t_s = log.t_s if t_s is None else t_s
    return log.physical_time(t_s) if config.timing.use_sample_clock else t_s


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
    x0 = as_numeric_array(x0, "x0")
    if x0.shape == (3,):
        x[X], x[Y], x[YAW] = x0
    elif x0.shape in ((N_STATES,), (N_FILTER,)):
        x[: x0.size] = x0
    else:
        raise ValueError(f"x0 must have 3 (x, y, yaw), {N_STATES} or {N_FILTER} values, got {x0.shape}")
    x[FRAME_YAW] = as_number(frame_yaw_offset_rad, "frame_yaw_offset_rad")
    if not np.all(np.isfinite(x)):
        raise ValueError("initial state is not finite")
    P = initial_covariance(cfg) if P0 is None else as_numeric_array(P0, "P0")
    if P.shape != (N_FILTER, N_FILTER):
        raise ValueError(f"P0 must be {N_FILTER}x{N_FILTER}, got {P.shape}")
    if P0 is not None and np.all(np.isfinite(P)):
        # A covariance is symmetric and positive semi-definite: a negative variance was run as if
        # it were a confidence (no error, a filter that rejects what it should accept).
        if not np.allclose(P, P.T, rtol=1e-9, atol=1e-12):
            raise ValueError("P0 must be symmetric")
        lowest = float(np.linalg.eigvalsh(P).min())
        if lowest < -1e-12 * max(1.0, float(np.abs(P).max())):
            raise ValueError(f"P0 must be positive semi-definite (its smallest eigenvalue is {lowest:.3g})")
    return x, P


#: Variance given to a diagonal entry that was not finite when the covariance is repaired.
REPAIR_VARIANCE = 1e6
#: A repaired covariance's eigenvalues are at least this fraction of its largest one (not zero,
#: so that it is not left singular).
REPAIR_EIGEN_FLOOR = 1e-12


def repair_covariance(P: np.ndarray) -> tuple[np.ndarray, float]:
    """A covariance near ``P``, and ``P``'s smallest eigenvalue (NaN if some entry was not finite).

    Non-finite entries are replaced (off-diagonal by 0, diagonal by :data:`REPAIR_VARIANCE`), the
    matrix symmetrised and its eigenvalues raised to at least :data:`REPAIR_EIGEN_FLOOR` of the
    largest (``np.linalg.eigh``). Rows that were exactly zero (a state held fixed, such as a known
    frame offset) are kept exactly zero. The one repair of both filters: the compiled one asks for
    it (``repair_requested``) and its caller runs it here, as a re-initialisation is served.
    """
    bad = ~np.isfinite(P)
    finite = not bad.any()
    P = np.where(bad, 0.0, P)
    P[np.diag_indices_from(P)] = np.where(np.diag(bad), REPAIR_VARIANCE, np.diag(P))
    fixed = np.all(P == 0.0, axis=0) & np.all(P == 0.0, axis=1)
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    out = (V * np.maximum(w, REPAIR_EIGEN_FLOOR * max(w[-1], 0.0))) @ V.T
    out[fixed, :] = 0.0
    out[:, fixed] = 0.0
    return 0.5 * (out + out.T), (float(w[0]) if finite else math.nan)
