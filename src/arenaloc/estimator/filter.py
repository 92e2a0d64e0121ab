"""The streaming Estimator: one reading at a time, as a robot runs it live.

Every reading is an event at its own time: the filter predicts its state to that time, then
applies the reading as one or more scalar Kalman updates (gyro, accelerometer forward and left,
magnetometer heading, ToF range), each after validity checks and a chi-square innovation gate.
The covariance update uses the Joseph form and is re-symmetrised after every step, so ``P``
stays symmetric positive-definite. A stillness detector adds zero-velocity, zero-acceleration and
zero-yaw-rate pseudo-measurements while the robot stands still.

The maths runs in compiled kernels (:mod:`arenaloc.estimator.kernels`), the very functions the
batch runner loops over, so a robot running this class live and a batch run over the same log
give the same numbers. :meth:`Estimator.snapshot` and :meth:`Estimator.restore` copy the whole
filter memory out and back, so that a reading that arrives late can be applied by rewinding and
re-applying the readings after it. :class:`arenaloc.estimator.reference.ReferenceEstimator` is the same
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

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..arena import Arena
from ..checks import as_axes, as_number, as_sensor, as_time
from ..config import EstimatorConfig, require_config
from . import health, kernels
from .common import Diagnostic, initial_state, repair_covariance
from .state import ACCEL, COVARIANCE_REPAIRED, GYRO, HEALTH, MAG, REINITIALISED, RELOCALIZATION_AMBIGUOUS, TOF, X, Y

# The kinds as plain ints for the kernel call: numba types an IntEnum member by a slow path
# (tens of microseconds per call) and would compile a second specialisation for it.
_GYRO, _ACCEL, _MAG, _TOF = int(GYRO), int(ACCEL), int(MAG), int(TOF)


@dataclass(frozen=True)
class EstimatorSnapshot:
    """A frozen copy of an :class:`Estimator`'s whole memory (see :meth:`Estimator.snapshot`).

    Attributes
    ----------
    memory : ndarray
        The kernels' filter-memory record (:func:`arenaloc.estimator.kernels.memory_dtype`), read-only.
    diagnostics : ndarray (k, 7)
        The diagnostic rows of the last call, read-only (what :attr:`Estimator.last` and
        :attr:`Estimator.health_events` report).
    relocalizations : tuple of Relocalization
        :attr:`Estimator.relocalizations` when the snapshot was taken: a rewind past a search
        forgets it, so replaying the readings that asked for it lists it once, not twice.
    """

    memory: np.ndarray
    diagnostics: np.ndarray
    relocalizations: tuple[health.Relocalization, ...] = ()

    @property
    def t_s(self) -> float:
        """Time of the snapshot's state [s]."""
        return float(self.memory["t_s"][0])

    @property
    def x(self) -> np.ndarray:
        """The state (10,) at :attr:`t_s` (read-only)."""
        return self.memory["x"][0]

    @property
    def P(self) -> np.ndarray:
        """Its covariance (10, 10) (read-only)."""
        return self.memory["P"][0]


def _compiled_step(state: np.ndarray, model: np.ndarray, diag: np.ndarray):  # noqa: ANN202 - a compiled function
    """:func:`arenaloc.estimator.kernels.step` compiled for these record types, called without the
    dispatcher: typing two record arrays on every call costs about 1 us, a third of a reading."""
    args = (state, model, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, diag, 0)
    step = kernels.step
    signature = tuple(step.typeof_pyval(a) for a in args)
    if signature not in step.overloads:
        step.compile(signature)
    return step.overloads[signature].entry_point


class Estimator:
    """Streaming EKF (8-state estimate, 10 filter states) over gyro, accelerometer, magnetometer and ToF readings.

    Parameters
    ----------
    config : EstimatorConfig
        Noise, geometry, gates (see :mod:`arenaloc.config`).
    t0_s : float
        Time of the initial state [s].
    x0 : sequence of 3, 8 or 10 floats
        Initial pose ``(x_m, y_m, yaw_rad)`` (velocities and accelerations zero), or a full state;
        its position must be inside the arena.
    P0 : ndarray (10, 10), optional
        Initial covariance; default from ``config.init``.
    frame_yaw_offset_rad : float
        Initial yaw of the sensors' frame relative to the frame the state is expressed in (see
        :mod:`arenaloc.estimator.state`); its variance in ``P0`` decides whether it is estimated.

    Raises
    ------
    TypeError
        A ``config`` that is no :class:`~arenaloc.config.EstimatorConfig`; a time, start or reading
        that is no number (a string, a bool), here or in ``update_*``, ``state_at``, ``predict``.
    ValueError
        A non-finite ``t0_s``, ``x0`` or ``P0``, one of the wrong size, or a start outside the arena;
        a non-finite time given to ``update_*``, ``state_at`` or ``predict`` (non-finite values of a
        reading are no error: they are recorded as a ``non-finite`` reading, as a log's are).

    Attributes
    ----------
    x : ndarray (10,)
        State at time :attr:`t_s`: ``[x, vx, ax, y, vy, ay, yaw, yaw_rate, frame_yaw, gyro_bias]``.
    P : ndarray (10, 10)
        Its covariance.
    last : Diagnostic or None
        What the last call did (the last of its updates when it made several).
    health_events : tuple of Diagnostic
        The health events (``diverging``, ``converged``, ``re-initialised``, ``relocalization
        ambiguous``) the last call caused, usually none; see also :attr:`diverging` and :attr:`mean_nis`.
    relocalizations : list of Relocalization
        Every relocalization a diverging filter ran, in order (:func:`arenaloc.estimator.health.relocalize`:
        what it found and did). A search takes 0.3-2 s of Python; the reading that asked is that late.

    Readings are applied in the order given; one whose time is before :attr:`t_s` is not applied
    and its diagnostic says ``out of order`` (apply it by :meth:`restore`-ing a snapshot taken
    before its time, then re-applying the readings after it).
    """

    def __init__(self, config: EstimatorConfig, t0_s: float, x0: Sequence[float],
                 P0: np.ndarray | None = None, frame_yaw_offset_rad: float = 0.0, *, arena: Arena | None = None) -> None:
        self.config = require_config(config)
        t0_s = as_time(t0_s, "t0_s")
        arena = arena if arena is not None else Arena.from_config(config.arena)
        walls = np.ascontiguousarray(arena.walls, dtype=float)
        self._walls = walls
        self._model = kernels.model_record(config, walls)
        x, P = initial_state(config, x0, P0, frame_yaw_offset_rad)
        if not np.all(np.isfinite(P)):
            raise ValueError("P0 is not finite")
        x_min, x_max, y_min, y_max = arena.bounds
        if not (x_min <= x[X] <= x_max and y_min <= x[Y] <= y_max):
            raise ValueError(f"x0 position ({x[X]:g}, {x[Y]:g}) m is outside the arena "
                             f"[{x_min:g}, {x_max:g}] x [{y_min:g}, {y_max:g}] m")
        self._state = kernels.initial_memory(config, t0_s, x, P)
        # Views, read after every reading: what the compiled filter asks of its caller.
        self._reinit_flag, self._repair_flag = self._state["reinit_requested"], self._state["repair_requested"]
        self._diag = np.zeros((8, 7))
        self._n = 0
        self._n_tof = len(config.tof.sensors)
        self._step = None  # the compiled step, looked up at the first reading (batch runs never need it)
        #: Every relocalization this filter ran, in order (:class:`arenaloc.estimator.health.Relocalization`).
        self.relocalizations: list[health.Relocalization] = []

    @property
    def x(self) -> np.ndarray:
        """State (10,) at :attr:`t_s` (a view of the filter memory: writes go to the filter)."""
        return self._state["x"][0]

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self._state["x"][0] = value

    @property
    def P(self) -> np.ndarray:
        """Covariance (10, 10) of :attr:`x` (a view of the filter memory)."""
        return self._state["P"][0]

    @P.setter
    def P(self, value: np.ndarray) -> None:
        self._state["P"][0] = value

    @property
    def t_s(self) -> float:
        """Time of the current state [s]."""
        return float(self._state["t_s"][0])

    @property
    def memory(self) -> np.ndarray:
        """The kernels' filter-memory record (:func:`arenaloc.estimator.kernels.memory_dtype`, shape (1,)),
        itself, not a copy: a compiled pass over many readings (the smoother's forward pass) runs the
        filter by handing it to the kernels with :attr:`model`, which write it in place as a reading
        here does. To keep or put back a state, use :meth:`snapshot` and :meth:`restore`."""
        return self._state

    @property
    def model(self) -> np.ndarray:
        """The kernels' model record of this filter's config and walls (:func:`arenaloc.estimator.kernels.model_record`),
        the other argument of every kernel that runs the filter (see :attr:`memory`); the kernels only read it."""
        return self._model

    @property
    def gyro_bias_radps(self) -> float:
        """Current estimate of the gyro bias [rad/s] (the ``gyro_bias`` state)."""
        return float(self._state["x"][0, kernels.GYRO_BIAS])

    @property
    def accel_bias_mps2(self) -> np.ndarray:
        """Current forward and left accelerometer bias [m/s^2] (re-estimated while still)."""
        m = self._state[0]
        return np.array([m["accel_bias_forward_mps2"], m["accel_bias_left_mps2"]])

    @property
    def diverging(self) -> bool:
        """Whether the divergence detector currently flags the filter (see :class:`~arenaloc.config.HealthConfig`)."""
        return bool(self._state["diverging"][0] > 0)

    @property
    def mean_nis(self) -> float:
        """The divergence detector's moving mean of ToF NIS (about 1 for a consistent filter)."""
        return float(self._state["mean_nis"][0])

    def _own_row(self) -> int:
        """Index of the last call's own diagnostic row (its health events come after it)."""
        d, k, health = self._diag, self._n - 1, float(HEALTH)  # a float against an IntEnum costs microseconds
        while k > 0 and d[k, 1] == health:
            k -= 1
        return k

    @property
    def last(self) -> Diagnostic | None:
        """What the last call did (the last of its updates when it made several); None before any."""
        if self._n == 0:
            return None
        t, kind, sensor, z, h, S, reason = self._diag[self._own_row()].tolist()
        return Diagnostic(t, int(kind), int(sensor), z, h, S, int(reason))

    @property
    def health_events(self) -> tuple[Diagnostic, ...]:
        """The health events (``diverging``, ``converged``, ``re-initialised``, ``relocalization
        ambiguous``, ``covariance repaired``) the last call caused, usually none."""
        d = self._diag
        return tuple(Diagnostic(float(d[i, 0]), HEALTH, 0, float(d[i, 3]), np.nan, np.nan, int(d[i, 6]))
                     for i in range(self._own_row() + 1, self._n))

    def __deepcopy__(self, memo: dict) -> Estimator:
        """An independent filter in the same state (the config and the model record are shared:
        neither changes)."""
        new = copy.copy(self)
        new._state = self._state.copy()
        new._reinit_flag, new._repair_flag = new._state["reinit_requested"], new._state["repair_requested"]
        new._diag = self._diag.copy()
        new.relocalizations = list(self.relocalizations)
        return new

    def snapshot(self) -> EstimatorSnapshot:
        """A frozen copy of the whole filter memory: state, covariance, clocks, biases, the
        stillness and divergence detectors, the latest ToF ranges, and the last call's diagnostics.

        :meth:`restore` puts it back; re-applying the same readings then reproduces the same
        numbers exactly.
        """
        # Copied as raw bytes: numpy copies a record with sub-array fields field by field, 5x slower.
        memory = self._state.view(np.uint8).copy().view(self._state.dtype)
        diagnostics = self._diag[: self._n].copy()
        memory.flags.writeable = False
        diagnostics.flags.writeable = False
        return EstimatorSnapshot(memory, diagnostics, tuple(self.relocalizations))

    def restore(self, snapshot: EstimatorSnapshot) -> None:
        """Return the filter to a :meth:`snapshot` (of this estimator or one with the same config)."""
        if snapshot.memory.dtype != self._state.dtype or snapshot.memory["n_tof"] != self._state["n_tof"]:
            raise ValueError("snapshot is of an estimator with another number of ToF sensors")
        np.copyto(self._state.view(np.uint8), snapshot.memory.view(np.uint8))
        n = snapshot.diagnostics.shape[0]
        self._diag[:n] = snapshot.diagnostics
        self._n = n
        self.relocalizations[:] = snapshot.relocalizations

    def _apply(self, kind: int, sensor: int, t_s: float, a: float, b: float, c: float, d: float) -> None:
        if self._step is None:
            self._step = _compiled_step(self._state, self._model, self._diag)
        n = self._step(self._state, self._model, kind, sensor, t_s, a, b, c, d, self._diag, 0)
        if self._reinit_flag[0] > 0 or self._repair_flag[0] > 0:
            n = self.serve_requests(self._diag, n, t_s)
        self._n = n

    def serve_requests(self, diag: np.ndarray, n: int, t_s: float) -> int:
        """Serve what the compiled filter asked of its caller after the reading at ``t_s``: first a
        covariance repair (:func:`~arenaloc.estimator.common.repair_covariance`, with a
        ``covariance repaired`` health row, ``z`` the smallest eigenvalue it had), then a
        re-initialisation (:meth:`reinitialise_now`). Rows go into ``diag`` from ``n``; returns the
        new row count. Every path that runs the compiled filter calls this when it stops for them.
        """
        m = self._state[0]
        if m["repair_requested"] > 0:
            m["repair_requested"] = 0.0
            m["P"], smallest = repair_covariance(np.array(m["P"]))
            diag[n] = (m["t_s"], HEALTH, 0, smallest, np.nan, np.nan, COVARIANCE_REPAIRED)
            n += 1
        if m["reinit_requested"] > 0:
            n = self.reinitialise_now(diag, n, t_s)
        return n

    def reinitialise_now(self, diag: np.ndarray, n: int, t_s: float) -> int:
        """Serve the filter's request, made by the reading at ``t_s``, to relocalize from its recent ToF readings.

        See :func:`arenaloc.estimator.health.relocalize`; the outcome is appended to
        :attr:`relocalizations`. Writes a ``re-initialised`` health row into ``diag`` at ``n`` when
        the state was reset, a ``relocalization ambiguous`` row (``z``: how many hypotheses) when
        several poses fit and none clearly; returns the new row count.
        """
        m = self._state[0]
        m["reinit_requested"] = 0.0
        found = health.relocalize(self.config, self._walls, self.x, self.P, m["recent_tof"], t_s,
                                  m["trusted"][kernels.TRUSTED_CONFIRMED])
        self.relocalizations.append(found)
        if found.ambiguous:
            diag[n] = (t_s, HEALTH, 0, len(found.hypotheses), np.nan, np.nan, RELOCALIZATION_AMBIGUOUS)
            return n + 1
        if not found.applied:
            return n
        diag[n] = (t_s, HEALTH, 0, m["mean_nis"], np.nan, np.nan, REINITIALISED)
        m["mean_nis"], m["t_nis_high_s"], m["diverging"] = 1.0, np.nan, 0.0
        m["tof_rejects"] = 0.0
        return n + 1

    def predict(self, t_s: float) -> None:
        """Move the state forward to ``t_s`` (no-op if ``t_s`` is not after the current time)."""
        kernels.advance(self._state, self._model, as_time(t_s))

    def state_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """State (10,) and covariance (10, 10) predicted to ``t_s`` without changing the filter."""
        x, P = np.empty(kernels.N_FILTER), np.empty((kernels.N_FILTER, kernels.N_FILTER))
        kernels.state_at(self._state, self._model, as_time(t_s), x, P)
        return x, P

    def update_gyro(self, t_s: float, rate_radps: Sequence[float]) -> None:
        """Apply one gyroscope reading (raw board axes x, y, z [rad/s])."""
        a, b, c = as_axes(rate_radps, "rate_radps")
        self._apply(_GYRO, 0, as_time(t_s), a, b, c, math.nan)

    def update_accel(self, t_s: float, accel_mps2: Sequence[float]) -> None:
        """Apply one accelerometer reading (raw board axes x, y, z [m/s^2])."""
        a, b, c = as_axes(accel_mps2, "accel_mps2")
        self._apply(_ACCEL, 0, as_time(t_s), a, b, c, math.nan)

    def update_mag(self, t_s: float, field_T: Sequence[float]) -> None:
        """Apply one magnetometer reading (raw board axes [T]) as a heading, if enabled."""
        a, b, c = as_axes(field_T, "field_T")
        self._apply(_MAG, 0, as_time(t_s), a, b, c, math.nan)

    def update_tof(self, t_s: float, sensor: int, range_m: float, signal_kcps: float = np.inf,
                   status: float = 0.0) -> None:
        """Apply one reading of ToF sensor ``sensor`` (index into ``config.tof.sensors``)."""
        sensor = as_sensor(sensor, self._n_tof)
        r, s, st = as_number(range_m, "range_m"), as_number(signal_kcps, "signal_kcps"), as_number(status, "status")
        self._apply(_TOF, sensor, as_time(t_s), r, math.nan, s, st)

    @property
    def requests_pending(self) -> bool:
        """Whether the compiled filter stopped to ask for a covariance repair or a re-initialisation
        (served by :meth:`serve_requests`)."""
        return bool(self._reinit_flag[0] > 0 or self._repair_flag[0] > 0)

    def run_batch(self, t_s: np.ndarray, kind: np.ndarray, sensor: np.ndarray, values: np.ndarray,
                  rows_t: np.ndarray, X: np.ndarray, P: np.ndarray, frame: np.ndarray, diag: np.ndarray,
                  mode: int, i: int, j: int, n: int) -> tuple[int, int, int]:
        """Apply events (``t_s``, ``kind``, ``sensor``, ``values`` (M, 4)) and write the estimate at
        every row time of ``rows_t`` into ``X``, ``P``, ``frame``: :func:`arenaloc.estimator.kernels.run`
        on this filter, resuming at row ``i``, event ``j`` with ``n`` diagnostic rows in ``diag``.

        Returns ``(n, i, j)`` where it stopped (see ``run``): the caller serves the filter's requests
        (:attr:`requests_pending`, :meth:`serve_requests`) or grows ``diag``, and calls again.
        """
        return kernels.run(t_s, kind, sensor, values, rows_t, self._state, self._model, X, P, frame, diag, mode,
                           i, j, n)
