"""The streaming Estimator: one reading at a time, as a robot runs it live.

Every reading is an event at its own time: the filter predicts its state to that time, then
applies the reading as one or more scalar Kalman updates (gyro, accelerometer forward and left,
magnetometer heading, ToF range), each after validity checks and a chi-square innovation gate.
The covariance update uses the Joseph form and is re-symmetrised after every step, so ``P``
stays symmetric positive-definite. A stillness detector adds zero-velocity, zero-acceleration and
zero-yaw-rate pseudo-measurements while the robot stands still.

The maths runs in compiled kernels (:mod:`arenaloc.estimator.kernels`), the very functions the
batch runner loops over, so a robot running this class live and a batch run over the same log
give the same numbers. :class:`arenaloc.estimator.reference.ReferenceEstimator` is the same
filter written with dense matrices, for reading.

Example
-------
>>> from arenaloc.config import default_config
>>> from arenaloc.estimator.filter import Estimator
>>> est = Estimator(default_config(), t0_s=0.0, x0=(0.0, -0.9, -1.57))
>>> est.update_gyro(0.01, (0.0, 0.0, 0.0))
>>> x, P = est.state_at(0.02)
>>> est.last.kind_name, est.last.reason_name
('gyro', 'accepted')
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..arena import Arena
from ..config import EstimatorConfig
from . import health, kernels
from .common import Diagnostic, initial_state
from .state import ACCEL, GYRO, GYRO_BIAS, HEALTH, MAG, N_FILTER, REINITIALISED, TOF


@dataclass(frozen=True)
class EstimatorSnapshot:
    """A frozen copy of everything an :class:`Estimator` remembers between readings.

    Restoring it (:meth:`Estimator.restore`) puts the filter back exactly where it was, so that
    readings applied after a restore give bit-for-bit the numbers they gave the first time; this
    is what rewinding for a late reading (:mod:`arenaloc.estimator.history`) rests on.

    Attributes
    ----------
    x : ndarray (10,)
        State.
    P : ndarray (10, 10)
        Covariance.
    aux : ndarray
        The filter's other memory (time, biases, detectors' state; see :mod:`~arenaloc.estimator.kernels`).
    """

    x: np.ndarray
    P: np.ndarray
    aux: np.ndarray

    @property
    def t_s(self) -> float:
        """Time of the snapshot's state [s]."""
        return float(self.aux[kernels.A_T])


def _frozen_copy(a: np.ndarray) -> np.ndarray:
    out = a.copy()
    out.flags.writeable = False
    return out


class Estimator:
    """Streaming EKF (8-state estimate, 10 filter states) over gyro, accelerometer, magnetometer and ToF readings.

    Parameters
    ----------
    config : EstimatorConfig
        Noise, geometry, gates (see :mod:`arenaloc.config`).
    t0_s : float
        Time of the initial state [s].
    x0 : sequence of 3, 8 or 10 floats
        Initial pose ``(x_m, y_m, yaw_rad)`` (velocities and accelerations zero), or a full state.
    P0 : ndarray (10, 10), optional
        Initial covariance; default from ``config.init``.
    frame_yaw_offset_rad : float
        Initial yaw of the sensors' frame relative to the frame the state is expressed in (see
        :mod:`arenaloc.estimator.state`); its variance in ``P0`` decides whether it is estimated.

    Attributes
    ----------
    x : ndarray (10,)
        State at time :attr:`t_s`: ``[x, vx, ax, y, vy, ay, yaw, yaw_rate, frame_yaw, gyro_bias]``.
    P : ndarray (10, 10)
        Its covariance.
    last : Diagnostic or None
        What the last call did (the last of its updates when it made several).
    health_events : tuple of Diagnostic
        The health events (``diverging``, ``converged``, ``re-initialised``) the last call
        caused, usually none; see also :attr:`diverging` and :attr:`mean_nis`.
    """

    def __init__(self, config: EstimatorConfig, t0_s: float, x0: Sequence[float],
                 P0: np.ndarray | None = None, frame_yaw_offset_rad: float = 0.0) -> None:
        self.config = config
        walls = Arena.from_config(config.arena).walls
        self._walls = np.ascontiguousarray(walls)
        self._params, self._tofs, self._status_ok = kernels.pack_config(config, walls)
        self.x, self.P = initial_state(config, x0, P0, frame_yaw_offset_rad)
        self._aux = kernels.initial_aux(config, float(t0_s))
        self._work = np.zeros((kernels.WORK_SIZE, N_FILTER))
        self._diag = np.zeros((8, 7))
        self.health_events: tuple[Diagnostic, ...] = ()
        self._v = np.zeros(4)
        self.last: Diagnostic | None = None

    @property
    def t_s(self) -> float:
        """Time of the current state [s]."""
        return float(self._aux[kernels.A_T])

    @property
    def gyro_bias_radps(self) -> float:
        """Current estimate of the gyro bias [rad/s] (the ``gyro_bias`` state)."""
        return float(self.x[GYRO_BIAS])

    @property
    def accel_bias_mps2(self) -> np.ndarray:
        """Current forward and left accelerometer bias [m/s^2] (re-estimated while still)."""
        return self._aux[[kernels.A_ACC_BIAS_F, kernels.A_ACC_BIAS_L]].copy()

    def _apply(self, kind: int, sensor: int, t_s: float, values: Sequence[float]) -> None:
        v = self._v
        v[:] = np.nan
        vals = np.asarray(values, dtype=float).reshape(-1)[:4]
        v[: vals.size] = vals
        n = kernels.step(kind, sensor, float(t_s), v, self.x, self.P, self._aux, self._work, self._params,
                         self._tofs, self._walls, self._status_ok, self._diag, 0)
        if self._aux[kernels.A_REINIT] > 0:
            n = self.reinitialise_now(self._diag, n, float(t_s))
        d = self._diag
        k = n - 1
        while k > 0 and d[k, 1] == HEALTH:  # the reading's own row comes before its health events
            k -= 1
        self.health_events = () if k == n - 1 else tuple(
            Diagnostic(float(d[i, 0]), HEALTH, 0, float(d[i, 3]), np.nan, np.nan, int(d[i, 6])) for i in range(k + 1, n))
        row = d[k]
        self.last = Diagnostic(float(row[0]), int(row[1]), int(row[2]), float(row[3]), float(row[4]),
                               float(row[5]), int(row[6]))

    def reinitialise_now(self, diag: np.ndarray, n: int, t_s: float) -> int:
        """Serve the filter's request, made by the reading at ``t_s``, to re-initialise from the ToF readings.

        See :func:`arenaloc.estimator.health.reinitialise`. Writes a ``re-initialised`` health row
        into ``diag`` at ``n`` when the pose was reset; returns the new row count.
        """
        aux = self._aux
        aux[kernels.A_REINIT] = 0.0
        last = aux[kernels.A_LAST_TOF:].reshape(-1, 2)
        if not health.reinitialise(self.config, self._walls, self.x, self.P, last, t_s, aux[kernels.A_T_MOTION]):
            return n
        diag[n] = (t_s, HEALTH, 0, aux[kernels.A_NIS_MEAN], np.nan, np.nan, REINITIALISED)
        aux[kernels.A_NIS_MEAN], aux[kernels.A_T_NIS_HIGH], aux[kernels.A_DIVERGING] = 1.0, np.nan, 0.0
        aux[kernels.A_TOF_REJECTS] = 0.0
        return n + 1

    def snapshot(self) -> EstimatorSnapshot:
        """A frozen copy of the state, covariance and all filter memory (see :meth:`restore`)."""
        return EstimatorSnapshot(_frozen_copy(self.x), _frozen_copy(self.P), _frozen_copy(self._aux))

    def restore(self, snapshot: EstimatorSnapshot) -> None:
        """Put the filter back to ``snapshot`` (taken from an Estimator with the same config).

        Copies into the existing arrays, so views of :attr:`x` and :attr:`P` held elsewhere
        stay valid.
        """
        self.x[:] = snapshot.x
        self.P[:] = snapshot.P
        self._aux[:] = snapshot.aux

    @property
    def diverging(self) -> bool:
        """Whether the divergence detector currently flags the filter (see :class:`~arenaloc.config.HealthConfig`)."""
        return bool(self._aux[kernels.A_DIVERGING] > 0)

    @property
    def mean_nis(self) -> float:
        """The divergence detector's moving mean of ToF NIS (about 1 for a consistent filter)."""
        return float(self._aux[kernels.A_NIS_MEAN])

    def predict(self, t_s: float) -> None:
        """Move the state forward to ``t_s`` (no-op if ``t_s`` is not after the current time)."""
        dt = float(t_s) - self.t_s
        if dt > 0:
            kernels.predict(self.x, self.P, self._work, dt, self._params)
            self._aux[kernels.A_T] = float(t_s)

    def state_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """State (10,) and covariance (10, 10) predicted to ``t_s`` without changing the filter."""
        x, P = np.empty(N_FILTER), np.empty((N_FILTER, N_FILTER))
        kernels.state_at(self.x, self.P, self._aux, self._work, float(t_s), self._params, x, P)
        return x, P

    def update_gyro(self, t_s: float, rate_radps: Sequence[float]) -> None:
        """Apply one gyroscope reading (raw board axes x, y, z [rad/s])."""
        self._apply(GYRO, 0, t_s, rate_radps)

    def update_accel(self, t_s: float, accel_mps2: Sequence[float]) -> None:
        """Apply one accelerometer reading (raw board axes x, y, z [m/s^2])."""
        self._apply(ACCEL, 0, t_s, accel_mps2)

    def update_mag(self, t_s: float, field_T: Sequence[float]) -> None:
        """Apply one magnetometer reading (raw board axes [T]) as a heading, if enabled."""
        self._apply(MAG, 0, t_s, field_T)

    def update_tof(self, t_s: float, sensor: int, range_m: float, signal_kcps: float = np.inf,
                   status: float = 0.0) -> None:
        """Apply one reading of ToF sensor ``sensor`` (index into ``config.tof.sensors``)."""
        if not 0 <= sensor < self._tofs.shape[0]:
            raise IndexError(f"ToF sensor {sensor} not in the config (it has {self._tofs.shape[0]})")
        self._apply(TOF, int(sensor), t_s, (range_m, np.nan, signal_kcps, status))
