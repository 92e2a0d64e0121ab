"""Checks of a log's contents, after a reader built it: what is fatal and what only warns.

Fatal (``InputError``, one line naming the file): a timebase that runs backwards, no gyroscope
readings at all, times in another unit than seconds (ms, ticks: :func:`check_clock` against the
IMU's 104 Hz). Everything else degrades with a warning that says what the estimator will do:

* non-finite or out-of-range readings, ToF status codes the config does not accept: those
  readings are rejected by the filter, each recorded with its reason;
* a missing ToF sensor, or one whose range is the same on every row (0 m while its ambient and
  signal change: it reports no range at all): the filter runs on the others;
* a gyro, accelerometer or ToF stream silent for much longer than its own rate explains (over
  :data:`STREAM_GAP_MIN_S` and :data:`GAP_FACTOR` median intervals; :func:`stream_silence`):
  stopped mid-log, paused or holding one value; the estimate there rests on the other sensors;
* repeated timestamps, time gaps: readings are applied at their times; the covariance grows
  over a gap;
* ground truth missing or without one valid row: no accuracy figures (and ``--init gt`` fails).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .errors import InputError
from .log import TOF_STREAMS, SensorLog, Stream, reading_mask

if TYPE_CHECKING:
    from .arena import Arena
    from .config import ArenaConfig

#: A reading whose magnitude exceeds these is physically impossible for this kind of sensor.
MAX_ABS = {"gyro": 40.0, "accel": 160.0, "lp_accel": 160.0, "mag": 0.01}
MAX_TOF_RANGE_M = 10.0
#: An interval between rows longer than this multiple of the median interval is a gap worth a warning.
GAP_FACTOR = 20.0
#: A sensor stream silent for longer than this, and than GAP_FACTOR of its own median interval,
#: has stopped or paused [s]: the real logs' longest is 0.97 s (a measured ToF at 4 Hz), and a
#: ToF held from mid-log on (no reading for 7 s) gave 0.0975 m RMSE silently against 0.0081 m.
STREAM_GAP_MIN_S = 2.0
#: The streams whose silence the estimate feels (the magnetometer is off by default).
GAP_CHECKED_STREAMS: tuple[str, ...] = ("gyro", "accel")


#: The board's IMU output data rate (LSM6DS: 104 Hz; every real log's Sensor_Time steps by 1/104 s).
IMU_RATE_HZ = 104.0
#: A clock whose fitted rate is within this factor of the expected one is taken to be in seconds.
RATE_TOLERANCE = 2.0
#: With a reference clock (the logger's rows at the same readings) the two run at one rate, give
#: or take the rows' few per cent of lost packets: a clock twice as fast or slow is no second
#: (Sensor_Time at twice the rate gave 1.49 m RMSE silently within RATE_TOLERANCE).
REFERENCE_RATE_TOLERANCE = 1.25
#: Units a time column or counter may be in by mistake, as seconds per unit (ticks: one per reading).
CLOCK_UNITS: dict[str, float] = {"ms": 1e-3, "us": 1e-6, "ns": 1e-9, "min": 60.0}


@dataclass(frozen=True)
class ClockCheck:
    """What :func:`check_clock` found about a time column or sample counter.

    Attributes
    ----------
    unit : str or None
        The fitted unit: ``"s"``, ``"ms"``, ``"us"``, ``"ns"``, ``"min"``, ``"ticks of 1/104 s"``;
        None when no unit fits (the clock contradicts the expected rate by a factor no unit explains).
    scale_to_s : float
        Multiply the clock by this to get seconds (1.0 for seconds; NaN when ``unit`` is None).
    fitted_rate_hz : float
        Readings per unit of the clock, as found (104 for an IMU in seconds, 0.104 in ms).
    jump_rows : tuple of int
        Indices ``k`` where the clock, in seconds, jumps ahead from ``t[k-1]`` to ``t[k]``
        by more than ``max_jump_s`` beyond the reference (or beyond ``max_jump_s`` itself
        without a reference): a counter reset or corruption, not time that passed.
    message : str or None
        One warning line (naming ``source``, the fitted unit and the jumps), None when plausible.
    """

    unit: str | None
    scale_to_s: float
    fitted_rate_hz: float
    jump_rows: tuple[int, ...]
    message: str | None

    @property
    def usable(self) -> bool:
        """True when the clock, scaled by ``scale_to_s``, can be trusted: a unit fits and no jump."""
        return self.unit is not None and not self.jump_rows


def check_clock(t: np.ndarray, expected_rate_hz: float, source: str, reference_s: np.ndarray | None = None,
                max_jump_s: float = 1.0) -> ClockCheck:
    """Check a clock against the rate its readings should come at; fit its unit; find its jumps.

    ``t`` holds the clock at successive readings of one sensor (a board's sample counter at each
    new packet, a CSV log's time column at one stream's readings), ``expected_rate_hz`` that
    sensor's nominal rate (IMU 104 Hz, ToF 10 Hz, logger rows 200 Hz). The clock's rate is the
    median interval's reciprocal, robust to lost readings and to a few jumps; with
    ``reference_s`` (another clock at the same readings, e.g. the logger's row times) it is the
    ratio of the two clocks' median steps times ``expected_rate_hz``. A rate within a factor
    :data:`RATE_TOLERANCE` of the expected one is seconds; otherwise the unit whose scale
    brings it there (ms x1000, us, ns, min, or raw ticks: one per reading) is the fitted unit.
    Then, in seconds, a step that exceeds the reference's step (or, without one, zero) by more
    than ``max_jump_s`` is a jump. Never raises; the caller decides (rescale, fall back, fail).
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    finite = np.isfinite(t)
    dt = np.diff(t[finite])
    steps = dt[dt > 0]
    if steps.size < 3 or expected_rate_hz <= 0:
        return ClockCheck("s", 1.0, float("nan"), (), None)
    if reference_s is not None:
        ref = np.diff(np.asarray(reference_s, dtype=float).reshape(-1)[finite])
        ref_steps = ref[ref > 0]
        # The reference runs in seconds: the clock's units per second, times the expected rate's period.
        per_s = float(np.median(steps) / np.median(ref_steps)) if ref_steps.size else float("nan")
        fitted = expected_rate_hz / per_s if per_s > 0 else float("nan")
    else:
        ref = np.zeros_like(dt)
        fitted = float(1.0 / np.median(steps))
    candidates = {"s": 1.0, **CLOCK_UNITS, f"ticks of 1/{expected_rate_hz:g} s": 1.0 / expected_rate_hz}
    unit, scale = None, float("nan")
    tol = REFERENCE_RATE_TOLERANCE if reference_s is not None else RATE_TOLERANCE
    for name, sec in candidates.items():
        # In unit `name` a reading every 1/expected s is expected / sec ... per unit: fitted * sec ~ expected.
        if np.isfinite(fitted) and 1 / tol < fitted / sec / expected_rate_hz < tol:
            unit, scale = name, sec
            break
    problems = []
    if unit is None:
        problems.append(f"{source} advances at {fitted:.4g} readings per unit where {expected_rate_hz:g} Hz is "
                        "expected, which no unit (s, ms, us, ns, min, ticks) explains")
    elif unit != "s":
        problems.append(f"{source} is in {unit}, not seconds (its readings come {fitted:.4g} per unit; "
                        f"{expected_rate_hz:g} Hz expected)")
    jumps: tuple[int, ...] = ()
    if unit is not None:
        rows = np.flatnonzero(finite)
        excess = dt * scale - ref
        jumps = tuple(int(rows[k + 1]) for k in np.flatnonzero(excess > max_jump_s))
        if jumps:
            k = jumps[0]
            prev = rows[np.searchsorted(rows, k) - 1]
            problems.append(f"{source} jumps ahead {len(jumps)} time(s), the first by {(t[k] - t[prev]) * scale:.4g} s "
                            f"at reading {k}" + (" where the reference advances "
                                                 f"{ref[np.searchsorted(rows, k) - 1]:.3g} s" if reference_s is not None
                                                 else ""))
    return ClockCheck(unit, scale, fitted, jumps, "; ".join(problems) if problems else None)


#: The median accelerometer magnitude of a log whose accelerometer is in g (gravity alone is 1 g).
G_UNIT_NORM = (0.5, 2.0)
#: Ground truth this far beyond the arena's walls [m] is not of this arena (markers above the
#: robot's centre stay well within it).
GT_OUTSIDE_SLACK_M = 0.25


def counter_in_seconds(t_s: np.ndarray, counter: np.ndarray, source: str) -> tuple[np.ndarray | None, str | None]:
    """A board's sample counter or a log's physical clock column (``source``: ``Sensor_Time``,
    ``clock_s``) in seconds, checked against the IMU's 104 Hz and the row times ``t_s``.

    A counter in ms or raw ticks is rescaled with a warning naming the fitted unit (it gave 78 m
    and 1.4 m RMSE silently); one that jumps ahead of the logger's rows (a +1e6 s step gave
    2,147 m), or whose rate no unit explains (twice the rows'), is refused: ``(None, warning)``,
    and the filter runs on the row clock. Returns ``(counter_s, warning or None)``.
    """
    counter = np.asarray(counter, dtype=float)
    finite = np.flatnonzero(np.isfinite(counter))
    if finite.size < 2:
        return counter, None
    moves = finite[np.concatenate([[True], counter[finite[1:]] != counter[finite[:-1]]])]
    check = check_clock(counter[moves], IMU_RATE_HZ, source, reference_s=np.asarray(t_s, dtype=float)[moves])
    if check.message is None:
        return counter, None
    if not check.usable:
        return None, f"{check.message}: unusable, running on the logger's row clock, which falls behind physical time"
    return counter * check.scale_to_s, f"{check.message}: scaled to seconds"


def stream_silence(stream: Stream, rows_t_s: np.ndarray) -> str | None:
    """One warning line when ``stream`` goes silent for much longer than its own rate explains, else None.

    Silence is time without a *new* reading (:func:`arenaloc.log.reading_mask` on the stream's
    readings: a board resending its last packet, or a logger holding a stopped sensor's last
    value, is no reading) longer than :data:`STREAM_GAP_MIN_S` and :data:`GAP_FACTOR` times the
    stream's median interval, between the log's first row, the readings and its last row
    (``rows_t_s``: the log's timebase). Time the log itself has no rows for (a logging pause,
    warned as a time gap) does not count. The line names the stream and the longest silence,
    ``"tof2: no reading from 6.9 s to the end (14.3 s): ..."``, and says whether the sensor's rows
    went on with one held value (applied as read) or stopped (the estimate rests on the others).
    """
    t_read, v = stream.readings()
    t = t_read[reading_mask(stream.name, v)]
    rows = np.asarray(rows_t_s, dtype=float)
    if t.size == 0 or rows.size < 2:
        return None
    steps = np.diff(t)
    limit = max(STREAM_GAP_MIN_S, GAP_FACTOR * float(np.median(steps))) if steps.size else STREAM_GAP_MIN_S
    edges = np.concatenate([[rows[0]], t, [rows[-1]]])  # before the first and after the last reading count
    # Minus the log's own pauses (rows further apart than GAP_FACTOR median row intervals) inside each silence.
    dt = np.diff(rows)
    paused = np.where(dt > GAP_FACTOR * np.median(dt), dt, 0.0)
    before = np.concatenate([[0.0], np.cumsum(paused)])  # pause time up to each row
    at = np.interp(edges, rows, before)
    gaps = np.diff(edges) - np.diff(at)
    long = np.flatnonzero(gaps > limit)
    if long.size == 0:
        return None
    k = int(long[np.argmax(gaps[long])])
    a, b = edges[k], edges[k + 1]
    frm = f"the start ({a:.1f} s)" if k == 0 else f"{a:.1f} s"
    to = f"the end ({b:.1f} s)" if k + 1 == edges.size - 1 else f"{b:.1f} s"
    more = f" ({long.size - 1} more silence(s) over {limit:.3g} s)" if long.size > 1 else ""
    held = bool(np.any((t_read > a) & (t_read < b)))
    what = ("one value held on every row: stopped or stuck? it is applied as read" if held
            else "stopped or unplugged? the estimate there rests on the other sensors")
    return f"{stream.name}: no reading from {frm} to {to}{more}: {what}"


def check_log(log: SensorLog, valid_status: tuple[int, ...] | Mapping[str, tuple[int, ...]] | None = (0,),
              arena: Arena | ArenaConfig | None = None) -> list[str]:
    """Warnings about ``log`` (empty when clean); raises :class:`InputError` for fatal problems.

    ``valid_status`` is the range-status codes the filter accepts: one tuple for every ToF
    stream, a mapping per stream (:meth:`arenaloc.config.TofConfig.status_codes`; a stream not
    in it is not checked), or None for no status check (calibration judges the codes itself).
    With ``arena`` (built, or its config), ground truth far outside its walls (another unit or frame) is one of them.
    """
    where = log.source if log.source is not None else log.name
    warnings: list[str] = []
    t = log.t_s
    if t.size == 0:
        raise InputError(where, "the log has no rows")
    if not np.all(np.isfinite(t)):
        raise InputError(where, f"the timebase has {int(np.sum(~np.isfinite(t)))} non-finite times")
    dt = np.diff(t)
    if np.any(dt < 0):
        row = int(np.argmax(dt < 0)) + 1
        raise InputError(where, f"time runs backwards at row {row} ({t[row - 1]:.6g} s -> {t[row]:.6g} s)")
    if np.any(dt == 0):
        warnings.append(f"{int(np.sum(dt == 0))} repeated timestamps; readings there are applied at the same time")
    if dt.size and np.median(dt) > 0:
        big = dt > GAP_FACTOR * np.median(dt)
        if big.any():
            k = int(np.argmax(dt))
            warnings.append(f"{int(big.sum())} time gap(s), the longest {dt[k]:.3g} s at {t[k]:.6g} s; "
                            "the covariance grows across them")
    for key in ("timebase", "clock", "ground_truth", "bag"):
        if key in log.meta:
            warnings.append(log.meta[key])
    gyro = log.stream("gyro")
    if gyro is None or gyro.n_readings == 0:
        raise InputError(where, "no gyroscope readings: the filter cannot run")
    # A time column in ms gave 45 m RMSE silently. Only a unit that fits is fatal: an IMU at
    # another rate (50 Hz, 400 Hz) fits none and is left alone.
    clock = check_clock(gyro.readings()[0], IMU_RATE_HZ, "the log's time")
    if clock.unit not in ("s", None):
        raise InputError(where, f"{clock.message}: give times in seconds")
    accel = log.stream("accel")
    if accel is None or accel.n_readings == 0:
        warnings.append("no accelerometer readings: the filter runs on the gyro and rangefinders alone")
    else:
        # Gravity alone is 9.81 m/s^2 on a level board, whatever the axes: an accelerometer in g
        # reads about 1 (1.3 m RMSE silently, as its accelerations were 9.8 times too small).
        a = accel.readings()[1]
        norm = np.linalg.norm(a[np.all(np.isfinite(a), axis=1)], axis=1)
        g = float(np.median(norm)) if norm.size else float("nan")
        if G_UNIT_NORM[0] <= g <= G_UNIT_NORM[1]:
            raise InputError(where, f"the accelerometer reads {g:.3f} at the median where gravity alone is 9.81 m/s^2: "
                                    "it is in g, not m/s^2; map it with input.streams.accel.unit = \"g\"")
    # The shipped robot's three, unless the log names its own rangefinders.
    expected = TOF_STREAMS if set(log.rangefinders) <= set(TOF_STREAMS) else log.rangefinders
    quiet = set()  # streams already warned as absent or stuck: their silence is no news
    for name in expected:
        if log.stream(name) is None or log.streams[name].n_readings == 0:
            warnings.append(f"no {name} readings: the filter runs without that sensor")
            quiet.add(name)
            continue
        # Every row, not only the readings: a MAT log's readings are where the range changes, so
        # a range that never changes is one reading however many rows hold it.
        v = log.streams[name].values
        rows = v[np.all(np.isfinite(v[:, :1]), axis=1)]
        if rows.shape[0] > 1 and np.all(rows[:, 0] == rows[0, 0]):
            quiet.add(name)
            alive = bool(np.any(rows[:, 1:3] != rows[0, 1:3]))
            if rows[0, 0] == 0 and alive:
                # A range column of zeros while ambient and signal change gave 0.0129 m RMSE silently.
                warnings.append(f"{name} reads 0 m in all of its {rows.shape[0]} rows while its ambient and signal "
                                "columns change: the sensor reports no range at all (its readings are rejected by "
                                "range limits; the filter runs without that sensor)")
            else:
                warnings.append(f"{name} reads {rows[0, 0]:g} m in all of its {rows.shape[0]} rows: unplugged or "
                                "stuck? (the filter gates what does not fit the walls)")
    for name in (*GAP_CHECKED_STREAMS, *expected):
        stream = log.stream(name)
        if stream is not None and name not in quiet:
            silence = stream_silence(stream, t)
            if silence is not None:
                warnings.append(silence)
    for name, stream in log.streams.items():
        _, v = stream.readings()
        if name in log.rangefinders:
            # What the filter needs finite: range and status; ambient is unused and an absent
            # signal column reads as inf (passes every threshold).
            bad = ~np.all(np.isfinite(v[:, [0, 3]]), axis=1) | np.isnan(v[:, 2])
        else:
            bad = ~np.all(np.isfinite(v), axis=1)
        if bad.any():
            warnings.append(f"{int(bad.sum())} non-finite {name} reading(s) (rejected)")
        finite = v[~bad]
        if name in MAX_ABS and finite.size and np.any(np.abs(finite) > MAX_ABS[name]):
            warnings.append(f"{int(np.sum(np.any(np.abs(finite) > MAX_ABS[name], axis=1)))} {name} reading(s) "
                            f"beyond +-{MAX_ABS[name]:g} (physically impossible; rejected or outliers)")
        if name in log.rangefinders and finite.size:
            out = (finite[:, 0] < 0) | (finite[:, 0] > MAX_TOF_RANGE_M)
            if out.any():
                warnings.append(f"{int(out.sum())} {name} range(s) outside 0-{MAX_TOF_RANGE_M:g} m (rejected)")
            status = finite[:, 3]
            codes_ok = valid_status.get(name) if isinstance(valid_status, Mapping) else valid_status
            odd = ~np.isin(status, codes_ok) if codes_ok is not None else np.zeros(status.size, bool)
            if odd.any():
                codes = ", ".join(f"{c:g}" for c in np.unique(status[odd])[:5])  # 2.5 is not status 2
                warnings.append(f"{int(odd.sum())} {name} reading(s) with range status {codes} (rejected): "
                                "tof.valid_status lists the codes kept, `arenaloc calibrate` decides them per code")
    gt = log.ground_truth
    if gt is not None and not np.any(gt.valid_position() & gt.valid_quaternion()):
        warnings.append("ground truth has no valid row: no accuracy figures")
    elif gt is not None:
        first = int(np.argmax(gt.valid_position() & gt.valid_quaternion()))
        start = gt.start_row()
        if start != first:
            warnings.append(f"ground-truth row {first} ({gt.position_m[first, 0]:.3g}, {gt.position_m[first, 1]:.3g}) m "
                            f"disagrees with the rows after it (a motion-capture glitch?): --init gt starts at row {start}")
        if arena is not None:
            from .arena import Arena

            x0, x1, y0, y1 = (arena if isinstance(arena, Arena) else Arena.from_config(arena)).bounds
            xy = gt.position_m[gt.valid_position(), :2]
            s = GT_OUTSIDE_SLACK_M
            out = (xy[:, 0] < x0 - s) | (xy[:, 0] > x1 + s) | (xy[:, 1] < y0 - s) | (xy[:, 1] > y1 + s)
            if out.mean() > 0.5:
                far = xy[np.argmax(np.abs(xy).max(axis=1))]
                warnings.append(f"{100 * out.mean():.0f}% of the ground-truth rows lie outside the arena (x {x0:.2f} to "
                                f"{x1:.2f} m, y {y0:.2f} to {y1:.2f} m; farthest ({far[0]:.4g}, {far[1]:.4g}) m): "
                                "another unit (millimetres?) or frame, so the accuracy figures are not this run's")
    return warnings
