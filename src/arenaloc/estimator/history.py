"""Late and out-of-order readings: a short history of filter snapshots, rewound and replayed.

A live robot's readings do not always arrive in the order they were taken: a ToF sensor's
range comes tens of milliseconds after the IMU sample taken at the same instant, a network
reorders datagrams. An EKF applied in arrival order would fold a late range in at the wrong
time. robot_localization solves this with ``smooth_lagged_data`` and ``history_length``: keep
the filter's states and the readings of the last few seconds; when a reading older than the
filter's time arrives, go back to the state just before it, apply it, and apply again every
reading that followed.

:class:`LateTolerantEstimator` does that over any filter with ``snapshot()``/``restore()`` and
the public ``update_*`` methods (:class:`arenaloc.estimator.filter.Estimator`). Readings are
ordered as the batch runner orders them (time, then :data:`arenaloc.estimator.batch.KIND_ORDER`),
so after any arrival order in which no reading is later than ``history_s``, the filter holds
exactly the state a batch run over the time-sorted readings reaches: replaying from a snapshot
runs the same floating-point operations on the same numbers. A reading older than
``history_s`` before the newest one is rejected with :attr:`Arrival.TOO_LATE`, never applied.

Cost: one snapshot per reading (x, P and the filter memory, ~1 kB), and a rewind re-applies
every reading from the late one's time on: about ``rate_hz * lateness_s`` updates (what that
costs: ``arenaloc bench --live``).

:meth:`LateTolerantEstimator.state_after` reads the state at an earlier time out of the history
without touching the filter: the pose ``lag_s`` behind the newest reading, which late readings up
to ``lag_s`` have already corrected (``arenaloc live --lag``). :meth:`LateTolerantEstimator.snapshot`
and :meth:`~LateTolerantEstimator.restore` copy the filter and its history out and back (a bench
times one late reading many times from the same state).
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right
from collections.abc import Callable
from enum import Enum
from typing import NamedTuple

import numpy as np

from .batch import apply_reading, order_key
from ..checks import as_axes, as_number, as_sensor, as_time
from .common import Diagnostic
from .filter import Estimator, EstimatorSnapshot
from .state import ACCEL, GYRO, MAG, TOF


_AFTER_EVERY_KIND = 1 << 30  # an order key above every kind's (order_key is < 100)


class Arrival(Enum):
    """What :meth:`LateTolerantEstimator.add` did with a reading."""

    IN_ORDER = "in order"  #: not older than the readings applied so far: applied directly
    REWOUND = "rewound"  #: older: the filter went back to before it and re-applied what followed
    TOO_LATE = "too late"  #: older than ``history_s`` before the newest reading: rejected


class Reading(NamedTuple):
    """One sensor reading as the filter takes it (a row of :class:`arenaloc.estimator.batch.Events`).

    Immutable (a named tuple: built for every reading of a live stream, so it must be cheap).

    Attributes
    ----------
    t_s : float
        When it was taken, on the filter's clock [s].
    kind : int
        ``GYRO``, ``ACCEL``, ``MAG`` or ``TOF`` (:mod:`arenaloc.estimator.state`).
    sensor : int
        ToF sensor index in ``config.tof.sensors`` (0 for other kinds).
    values : tuple of 4 floats
        IMU axes x, y, z (and NaN); or ToF range [m], ambient, signal [kcps], status.
    """

    t_s: float
    kind: int
    sensor: int
    values: tuple[float, float, float, float]

    @property
    def key(self) -> tuple[float, int]:
        """Sort key: time, then the batch runner's order of kinds at equal times."""
        return (self.t_s, order_key(self.kind, self.sensor))


class Outcome(NamedTuple):
    """The result of adding one reading (immutable).

    Attributes
    ----------
    arrival : Arrival
        Applied in order, applied after a rewind, or rejected as too late.
    lateness_s : float
        How far the reading's time is behind the newest reading applied before it (0 when in order).
    replayed : int
        Readings re-applied with it (0 unless rewound): those after it, and those before it at its time.
    diagnostic : Diagnostic or None
        The filter's verdict on the reading itself (None when too late).
    """

    arrival: Arrival
    lateness_s: float
    replayed: int
    diagnostic: Diagnostic | None


class HistorySnapshot(NamedTuple):
    """A :class:`LateTolerantEstimator`'s whole memory at one moment (see :meth:`LateTolerantEstimator.snapshot`).

    Immutable: its readings and filter snapshots are immutable, and it holds them in tuples.

    Attributes
    ----------
    estimator : EstimatorSnapshot
        The filter's state (:meth:`arenaloc.estimator.filter.Estimator.snapshot`).
    readings : tuple of Reading
        The kept readings, in filter order.
    before : tuple of EstimatorSnapshot
        The filter's state just before each of them was applied.
    newest_s : float
        :attr:`LateTolerantEstimator.newest_s` then.
    since_forget : int
        Readings added in order since old ones were last forgotten (they are every 64).
    """

    estimator: EstimatorSnapshot
    readings: tuple[Reading, ...]
    before: tuple[EstimatorSnapshot, ...]
    newest_s: float
    since_forget: int


class LateTolerantEstimator:
    """An :class:`~arenaloc.estimator.filter.Estimator` that accepts readings up to ``history_s`` late.

    Parameters
    ----------
    estimator : Estimator
        The filter, at its start state; this object drives it from now on.
    history_s : float
        How late a reading may be, relative to the newest reading applied, and still be
        applied at its own time [s]; 0 accepts only readings in order.

    Example
    -------
    >>> from arenaloc.config import default_config
    >>> est = LateTolerantEstimator(Estimator(default_config(), 0.0, (0.0, -0.9, -1.57)), history_s=0.5)
    >>> est.add(Reading(0.02, GYRO, 0, (0.0, 0.0, 0.0, np.nan))).arrival.value
    'in order'
    >>> est.add(Reading(0.01, GYRO, 0, (0.0, 0.0, 0.0, np.nan))).arrival.value
    'rewound'
    """

    def __init__(self, estimator: Estimator, history_s: float) -> None:
        if not history_s >= 0:
            raise ValueError(f"history_s must be >= 0, got {history_s}")
        self.estimator = estimator
        self.history_s = float(history_s)
        # Kept readings in filter order, and the snapshot taken just before each was applied.
        self._keys: list[tuple[float, int]] = []
        self._readings: list[Reading] = []
        self._before: list[EstimatorSnapshot] = []
        self._newest_s = -np.inf
        self._since_forget = 0

    @property
    def newest_s(self) -> float:
        """Time of the newest reading applied [s] (-inf before the first)."""
        return self._newest_s

    def __len__(self) -> int:
        """Readings held in the history."""
        return len(self._readings)

    def snapshot(self) -> HistorySnapshot:
        """The filter's state and the whole history behind it, frozen: :meth:`restore` puts both
        back, so that the same readings added again give the same numbers and outcomes."""
        return HistorySnapshot(self.estimator.snapshot(), tuple(self._readings), tuple(self._before),
                               self._newest_s, self._since_forget)

    def restore(self, snapshot: HistorySnapshot) -> None:
        """Return the filter and its history to a :meth:`snapshot` of this object."""
        self.estimator.restore(snapshot.estimator)
        self._readings = list(snapshot.readings)
        self._keys = [r.key for r in self._readings]  # the readings' own sort keys, as _append keeps them
        self._before = list(snapshot.before)
        self._newest_s, self._since_forget = snapshot.newest_s, snapshot.since_forget

    def add(self, reading: Reading, replaying: Callable[[Reading], None] | None = None) -> Outcome:
        """Apply ``reading`` at its own time, rewinding if it is older than readings already applied.

        On a rewind the filter goes back to before the first kept reading at or after the late
        reading's time (not just before the late one: so that every reading at those times is
        applied again) and re-applies them in filter order; ``replaying(r)``, when given, is
        called after each of them, the filter then holding the state just after ``r``. That is
        how a caller rewrites the trajectory it recorded from ``reading.t_s`` on.
        """
        lateness = max(0.0, self._newest_s - reading.t_s)
        if reading.t_s < self._newest_s - self.history_s:
            return Outcome(Arrival.TOO_LATE, lateness, 0, None)
        key = reading.key
        pos = bisect_right(self._keys, key)
        if pos == len(self._keys):
            self._append(reading, key)
            self._since_forget += 1
            if self._since_forget >= 64:
                self._forget_old()
            return Outcome(Arrival.IN_ORDER, 0.0, 0, self.estimator.last)
        est = self.estimator
        first = bisect_left(self._keys, (reading.t_s, -1))  # every kind's order key is >= 0
        est.restore(self._before[first])
        redo = self._readings[first:pos] + [reading] + self._readings[pos:]
        del self._keys[first:], self._readings[first:], self._before[first:]
        own = None
        for r in redo:
            self._append(r, r.key)
            if r is reading:
                own = est.last
            if replaying is not None:
                replaying(r)
        return Outcome(Arrival.REWOUND, lateness, len(redo) - 1, own)

    def state_after(self, t_s: float) -> tuple[float, EstimatorSnapshot] | None:
        """The time of the last kept reading at or before ``t_s``, and the filter's state just
        after it (after every reading at that time); None if no kept reading is that old.

        With ``t_s = newest_s - lag_s`` this is the pose that readings up to ``lag_s`` late have
        already corrected: robot_localization's smoothing of lagged data, at the price of ``lag_s``
        of delay. Kept readings reach back ``history_s`` (at least), so ``lag_s <= history_s``.
        """
        i = bisect_right(self._keys, (t_s, _AFTER_EVERY_KIND))
        if i == 0:
            return None
        snap = self._before[i] if i < len(self._before) else self.estimator.snapshot()
        return self._keys[i - 1][0], snap

    def update_gyro(self, t_s: float, rate_radps) -> Outcome:  # noqa: ANN001 - sequence of 3
        """:meth:`Estimator.update_gyro`, tolerating lateness."""
        return self.add(Reading(as_time(t_s), GYRO, 0, _axes(rate_radps, "rate_radps")))

    def update_accel(self, t_s: float, accel_mps2) -> Outcome:  # noqa: ANN001 - sequence of 3
        """:meth:`Estimator.update_accel`, tolerating lateness."""
        return self.add(Reading(as_time(t_s), ACCEL, 0, _axes(accel_mps2, "accel_mps2")))

    def update_mag(self, t_s: float, field_T) -> Outcome:  # noqa: ANN001 - sequence of 3
        """:meth:`Estimator.update_mag`, tolerating lateness."""
        return self.add(Reading(as_time(t_s), MAG, 0, _axes(field_T, "field_T")))

    def update_tof(self, t_s: float, sensor: int, range_m: float, signal_kcps: float = np.inf,
                   status: float = 0.0) -> Outcome:
        """:meth:`Estimator.update_tof`, tolerating lateness."""
        sensor = as_sensor(sensor, len(self.estimator.config.tof.sensors))  # refused before a rewind replays it
        return self.add(Reading(as_time(t_s), TOF, sensor,
                                (as_number(range_m, "range_m"), np.nan, as_number(signal_kcps, "signal_kcps"),
                                 as_number(status, "status"))))

    def _append(self, reading: Reading, key: tuple[float, int]) -> None:
        est = self.estimator
        before = est.snapshot()
        apply_reading(est, reading.kind, reading.sensor, reading.t_s, reading.values)
        # Kept only once applied: a reading the filter refused (an unknown sensor) left a snapshot
        # with no reading, and every later rewind restored the state one reading too early.
        self._before.append(before)
        self._keys.append(key)
        self._readings.append(reading)
        self._newest_s = max(self._newest_s, reading.t_s)

    def _forget_old(self) -> None:
        """Drop readings no accepted reading can come before (all older than ``newest - history_s``)."""
        self._since_forget = 0
        horizon = self._newest_s - self.history_s
        # Any reading still accepted is at or after the horizon, so it sorts after every reading
        # older than the horizon: those are never replayed. Checked every 64 readings, not at each.
        n = bisect_right(self._keys, (horizon, -1))
        if n > 0:
            del self._keys[:n], self._readings[:n], self._before[:n]


def _axes(values, what: str) -> tuple[float, float, float, float]:  # noqa: ANN001 - sequence of 3
    """A three-axis reading (then NaN), refused as :meth:`Estimator.update_gyro` refuses it."""
    return (*as_axes(values, what), np.nan)
