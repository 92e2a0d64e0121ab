"""The log model: named sensor streams on a common timebase, plus optional ground truth.

A :class:`SensorLog` is what every reader produces and what the estimator, calibration and
evaluation consume. It is immutable: arrays are made read-only when the log is built.

Logs recorded by Simulink are resampled to one 200 Hz timebase with zero-order hold, so most
rows of a stream repeat the previous reading. Each :class:`Stream` therefore carries a boolean
``is_reading`` mask that marks the rows holding a *new* reading; the estimator applies only
those rows, each exactly once, at its own time.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .checks import as_numeric_array

#: Columns of a rangefinder stream, whatever its name (``tof1``, ``front_left`` ...).
TOF_COLUMNS: tuple[str, ...] = ("range_m", "ambient_kcps", "signal_kcps", "status")

#: Canonical stream names and their column labels. Any other stream with the four
#: :data:`TOF_COLUMNS` is a rangefinder (see :func:`is_rangefinder`).
STREAM_COLUMNS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {
        "accel": ("x_mps2", "y_mps2", "z_mps2"),
        "gyro": ("x_radps", "y_radps", "z_radps"),
        "mag": ("x_T", "y_T", "z_T"),
        "lp_accel": ("x_mps2", "y_mps2", "z_mps2"),
        "temp": ("temp_degC",),
        "tof1": TOF_COLUMNS,
        "tof2": TOF_COLUMNS,
        "tof3": TOF_COLUMNS,
    }
)

#: Names of the shipped robot's three Time-of-Flight streams, in sensor order (other robots name
#: theirs in ``config.tof.sensors``).
TOF_STREAMS: tuple[str, ...] = ("tof1", "tof2", "tof3")


def is_rangefinder(name: str, n_columns: int) -> bool:
    """Whether a stream called ``name`` with ``n_columns`` columns holds rangefinder readings."""
    known = STREAM_COLUMNS.get(name)
    return known == TOF_COLUMNS or (known is None and n_columns == len(TOF_COLUMNS))

#: Columns whose change marks a new reading, where not all of them do. The VL53L1X logs update
#: ambient and signal strength on their own (every ~0.25 s) between distance readings (10 Hz,
#: every 20th row): counting those rows as readings applied the same stale range again.
READING_COLUMNS: Mapping[str, tuple[int, ...]] = MappingProxyType({name: (0,) for name in TOF_STREAMS})

#: A ground-truth start row further than this from the rows after it is a glitch, not the start [m].
START_AGREEMENT_M = 0.1

#: A ground-truth quaternion whose norm is further than this from 1 is treated as invalid.
QUATERNION_NORM_TOLERANCE = 0.05


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def change_mask(values: np.ndarray) -> np.ndarray:
    """Rows that differ from the previous row in any column (the first row always counts).

    This turns a zero-order-hold resampled stream back into reading events. A reading that
    repeats the previous one exactly is indistinguishable from a hold and is dropped, which is
    harmless for a filter (it carries no new information beyond its count).

    NaN rows compare unequal to everything, so a run of NaN rows counts as readings; the
    estimator rejects non-finite values itself.
    """
    values = np.asarray(values)
    if values.ndim == 1:
        values = values[:, None]
    mask = np.ones(values.shape[0], dtype=bool)
    if values.shape[0] > 1:
        same = values[1:] == values[:-1]
        mask[1:] = ~np.all(same, axis=1)
    return mask


def reading_mask(name: str, values: np.ndarray) -> np.ndarray:
    """New readings of stream ``name`` in zero-order-hold rows (see :data:`READING_COLUMNS`)."""
    values = np.asarray(values)
    cols = READING_COLUMNS.get(name)
    if cols is None and values.ndim == 2 and is_rangefinder(name, values.shape[1]):
        cols = (0,)
    if cols is not None and values.ndim == 2 and values.shape[1] > max(cols):
        values = values[:, list(cols)]
    return change_mask(values)


@dataclass(frozen=True)
class Stream:
    """One sensor stream on the log's timebase.

    Attributes
    ----------
    name : str
        Canonical name (``accel``, ``gyro``, ``mag``, ``tof1`` ...).
    t_s : ndarray, shape (N,)
        Row times in seconds.
    values : ndarray, shape (N, k)
        One row per time; columns as in :data:`STREAM_COLUMNS`.
    is_reading : ndarray of bool, shape (N,)
        True where the row is a new reading, False where it repeats the previous one
        (zero-order hold). For streams that were never resampled every row is a reading.
    """

    name: str
    t_s: np.ndarray
    values: np.ndarray
    is_reading: np.ndarray

    def __post_init__(self) -> None:
        t = as_numeric_array(self.t_s, f"stream {self.name!r}: t_s").reshape(-1)
        v = as_numeric_array(self.values, f"stream {self.name!r}: values")
        if v.ndim == 1:
            v = v[:, None]
        m = np.asarray(self.is_reading, dtype=bool).reshape(-1)
        if not (t.shape[0] == v.shape[0] == m.shape[0]):
            raise ValueError(
                f"stream {self.name!r}: {t.shape[0]} times, {v.shape[0]} value rows and "
                f"{m.shape[0]} reading flags differ in length"
            )
        # A 1-column tof1 failed in the filter (IndexError), a gyro of none ran silently, 3-D values passed.
        known = STREAM_COLUMNS.get(self.name)
        if v.ndim != 2 or (known is not None and v.shape[1] != len(known)) or v.shape[1] == 0:
            expected = f"{len(known)} ({', '.join(known)})" if known is not None else "at least one"
            raise ValueError(f"stream {self.name!r}: values must be (N, columns) with {expected} columns, "
                             f"got shape {np.shape(self.values)}")
        if not np.all(np.isfinite(t)):
            raise ValueError(f"stream {self.name!r}: {int(np.sum(~np.isfinite(t)))} non-finite time(s); "
                             "times must be finite [s]")
        object.__setattr__(self, "t_s", _frozen(t))
        object.__setattr__(self, "values", _frozen(v))
        object.__setattr__(self, "is_reading", _frozen(m))

    @property
    def columns(self) -> tuple[str, ...]:
        """Column labels (generic ``c0, c1, ...`` for unknown streams)."""
        known = STREAM_COLUMNS.get(self.name)
        if known is not None and len(known) == self.values.shape[1]:
            return known
        if is_rangefinder(self.name, self.values.shape[1]):
            return TOF_COLUMNS
        return tuple(f"c{i}" for i in range(self.values.shape[1]))

    @property
    def n_readings(self) -> int:
        """Number of true readings (rows flagged in ``is_reading``)."""
        return int(self.is_reading.sum())

    def readings(self) -> tuple[np.ndarray, np.ndarray]:
        """Times and values of the true readings only."""
        # compress, not a boolean index: it copies the (N, k) values without building an index array.
        return self.t_s.compress(self.is_reading), self.values.compress(self.is_reading, axis=0)

    @classmethod
    def from_hold(cls, name: str, t_s: np.ndarray, values: np.ndarray) -> Stream:
        """Build a stream from zero-order-hold rows, finding readings by change detection."""
        return cls(name, t_s, values, reading_mask(name, values))


@dataclass(frozen=True)
class GroundTruth:
    """Motion-capture ground truth.

    Attributes
    ----------
    t_s : ndarray, shape (N,)
        Times in seconds.
    position_m : ndarray, shape (N, 3)
        World position X, Y, Z in metres (NaN where unknown).
    quaternion_wxyz : ndarray, shape (N, 4)
        Orientation as a W, X, Y, Z quaternion (rows may be invalid: all zeros or far from
        unit norm; see :meth:`valid_quaternion`).
    """

    t_s: np.ndarray
    position_m: np.ndarray
    quaternion_wxyz: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, dtype=float).reshape(-1)
        p = np.asarray(self.position_m, dtype=float)
        q = np.asarray(self.quaternion_wxyz, dtype=float)
        if p.shape != (t.shape[0], 3) or q.shape != (t.shape[0], 4):
            raise ValueError(
                f"ground truth: expected position (N, 3) and quaternion (N, 4) for N={t.shape[0]},"
                f" got {p.shape} and {q.shape}"
            )
        object.__setattr__(self, "t_s", _frozen(t))
        object.__setattr__(self, "position_m", _frozen(p))
        object.__setattr__(self, "quaternion_wxyz", _frozen(q))

    def _derived(self, name: str, compute: Callable[[], np.ndarray]) -> np.ndarray:
        """``compute()``, read-only, computed once per ground truth: the evaluation asks for the yaw a
        dozen times, each a pass over the whole log, and the arrays it derives from never change."""
        cached = self.__dict__.get(name)
        if cached is None:
            cached = _frozen(compute())
            object.__setattr__(self, name, cached)
        return cached

    def valid_quaternion(self) -> np.ndarray:
        """Rows whose quaternion is finite and within tolerance of unit norm (read-only)."""
        def compute() -> np.ndarray:
            norm = np.linalg.norm(self.quaternion_wxyz, axis=1)
            with np.errstate(invalid="ignore"):
                return np.isfinite(norm) & (np.abs(norm - 1.0) < QUATERNION_NORM_TOLERANCE)

        return self._derived("_valid_quaternion", compute)

    def valid_position(self) -> np.ndarray:
        """Rows whose x and y position is finite."""
        return np.all(np.isfinite(self.position_m[:, :2]), axis=1)

    def start_row(self, window: int = 5, max_distance_m: float = START_AGREEMENT_M) -> int | None:
        """The first valid row (position and quaternion) that agrees with the valid rows after it.

        A row agrees when its x, y position is within ``max_distance_m`` of the median of the
        next ``window`` valid rows: a motion-capture glitch on the first row (a marker seen
        metres away, outside the arena) is not a start pose. The robot cannot move 10 cm in the
        few mocap samples that spans. None when no row is valid; the last valid rows, with
        nothing after them to disagree, count as agreeing.
        """
        rows = np.flatnonzero(self.valid_position() & self.valid_quaternion())
        if rows.size == 0:
            return None
        xy = self.position_m[rows, :2]
        for k in range(rows.size):
            after = xy[k + 1:k + 1 + window]
            if after.shape[0] == 0 or np.hypot(*(xy[k] - np.median(after, axis=0))) <= max_distance_m:
                return int(rows[k])
        return int(rows[-1])

    def yaw_rad(self) -> np.ndarray:
        """Yaw (rotation about world Z) from the quaternion; NaN where the quaternion is invalid (read-only)."""
        def compute() -> np.ndarray:
            q = self.quaternion_wxyz
            w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
            yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
            return np.where(self.valid_quaternion(), yaw, np.nan)

        return self._derived("_yaw_rad", compute)


@dataclass(frozen=True)
class SensorLog:
    """A recorded (or simulated) run: sensor streams plus optional ground truth.

    Attributes
    ----------
    name : str
        Short name, usually the file stem (``task2_1``).
    t_s : ndarray, shape (N,)
        The output timebase (for Simulink logs the common 200 Hz grid). Estimates are
        reported on it.
    streams : Mapping[str, Stream]
        Sensor streams by canonical name.
    ground_truth : GroundTruth or None
        Motion-capture truth on the same timebase, when the log has it.
    source : Path or None
        File the log was read from.
    clock_s : ndarray (N,) or None
        Physical time of each row, from the sensor board's sample counter, when the log has one
        (``Sensor_Time``). The logger's row clock ``t_s`` advances by one sample period per
        packet *received*, so it falls behind when packets are lost (2-4 % in the real logs);
        integrating the gyro over ``t_s`` then loses rotation. Starts at ``t_s[0]``.
    meta : Mapping[str, str]
        Free-form facts about the log (format, ...).
    """

    name: str
    t_s: np.ndarray
    streams: Mapping[str, Stream]
    ground_truth: GroundTruth | None = None
    source: Path | None = None
    meta: Mapping[str, str] = field(default_factory=dict)
    clock_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = as_numeric_array(self.t_s, "t_s").reshape(-1)
        if not np.all(np.isfinite(t)):  # localized silently, a NaN row time and all
            raise ValueError(f"t_s: {int(np.sum(~np.isfinite(t)))} non-finite time(s); times must be finite [s]")
        object.__setattr__(self, "t_s", _frozen(t))
        for key, stream in dict(self.streams).items():
            if not isinstance(stream, Stream):
                raise TypeError(f"streams[{key!r}] must be a Stream, got {type(stream).__name__}")
        if self.clock_s is not None:
            clock = np.asarray(self.clock_s, dtype=float).reshape(-1)
            if clock.shape != self.t_s.shape:
                raise ValueError(f"clock_s has {clock.size} rows, the timebase {self.t_s.size}")
            if np.any(np.diff(clock) < 0) or not np.all(np.isfinite(clock)):
                raise ValueError("clock_s must be finite and non-decreasing")
            object.__setattr__(self, "clock_s", _frozen(clock))
        object.__setattr__(self, "streams", MappingProxyType(dict(self.streams)))
        object.__setattr__(self, "meta", MappingProxyType(dict(self.meta)))

    def __reduce__(self) -> tuple:
        """Pickled with plain dicts, which a read-only mapping cannot be: a log crosses a process
        pool (``run --jobs N --report``) and comes back frozen as it went."""
        return (type(self), (self.name, self.t_s, dict(self.streams), self.ground_truth, self.source,
                             dict(self.meta), self.clock_s))

    @property
    def n_samples(self) -> int:
        """Rows of the output timebase."""
        return int(self.t_s.shape[0])

    @property
    def duration_s(self) -> float:
        """Time from first to last row, seconds."""
        return float(self.t_s[-1] - self.t_s[0]) if self.t_s.size > 1 else 0.0

    def physical_time(self, t_s: np.ndarray) -> np.ndarray:
        """Map row times to physical time (identity when the log has no sample counter)."""
        if self.clock_s is None:
            return np.asarray(t_s, dtype=float)
        return np.interp(t_s, self.t_s, self.clock_s)

    @property
    def rangefinders(self) -> tuple[str, ...]:
        """Names of the rangefinder streams (:func:`is_rangefinder`), in the log's order."""
        return tuple(n for n, s in self.streams.items() if is_rangefinder(n, s.values.shape[1]))

    def stream(self, name: str) -> Stream | None:
        """The stream called ``name``, or None if the log lacks it."""
        return self.streams.get(name)
