"""Checks of a log's contents, after a reader built it: what is fatal and what only warns.

Fatal (``InputError``, one line naming the file): a timebase that runs backwards, no gyroscope
readings at all, times in another unit than seconds (ms, ticks: :func:`check_clock` against the
IMU's 104 Hz). Everything else degrades with a warning that says what the estimator will do:

* non-finite or out-of-range readings, ToF status codes the config does not accept: those
  readings are rejected by the filter, each recorded with its reason;
* a missing ToF sensor: the filter runs on the others;
* repeated timestamps, time gaps: readings are applied at their times; the covariance grows
  over a gap;
* ground truth missing or without one valid row: no accuracy figures (and ``--init gt`` fails).
"""

from __future__ import annotations

from dataclasses import dataclass

from collections.abc import Mapping

import numpy as np

from .errors import InputError
from .log import TOF_STREAMS, SensorLog

#: A reading whose magnitude exceeds these is physically impossible for this kind of sensor.
MAX_ABS = {"gyro": 40.0, "accel": 160.0, "lp_accel": 160.0, "mag": 0.01}
MAX_TOF_RANGE_M = 10.0
#: An interval between rows longer than this multiple of the median interval is a gap worth a warning.
GAP_FACTOR = 20.0


#: The board's IMU output data rate (LSM6DS: 104 Hz; every real log's Sensor_Time steps by 1/104 s).
IMU_RATE_HZ = 104.0
#: A clock whose fitted rate is within this factor of the expected one is taken to be in seconds.
RATE_TOLERANCE = 2.0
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
    for name, sec in candidates.items():
        # In unit `name` a reading every 1/expected s is expected / sec ... per unit: fitted * sec ~ expected.
        if np.isfinite(fitted) and 1 / RATE_TOLERANCE < fitted / sec / expected_rate_hz < RATE_TOLERANCE:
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


def check_log(log: SensorLog, valid_status: tuple[int, ...] | Mapping[str, tuple[int, ...]] | None = (0,)) -> list[str]:
    """Warnings about ``log`` (empty when clean); raises :class:`InputError` for fatal problems.

    ``valid_status`` is the range-status codes the filter accepts: one tuple for every ToF
    stream, a mapping per stream (:meth:`arenaloc.config.TofConfig.status_codes`; a stream not
    in it is not checked), or None for no status check (calibration judges the codes itself).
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
    # The shipped robot's three, unless the log names its own rangefinders.
    expected = TOF_STREAMS if set(log.rangefinders) <= set(TOF_STREAMS) else log.rangefinders
    for name in expected:
        if log.stream(name) is None or log.streams[name].n_readings == 0:
            warnings.append(f"no {name} readings: the filter runs without that sensor")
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
                warnings.append(f"{int(odd.sum())} {name} reading(s) with range status {codes} (rejected)")
    gt = log.ground_truth
    if gt is not None and not np.any(gt.valid_position() & gt.valid_quaternion()):
        warnings.append("ground truth has no valid row: no accuracy figures")
    elif gt is not None:
        first = int(np.argmax(gt.valid_position() & gt.valid_quaternion()))
        start = gt.start_row()
        if start != first:
            warnings.append(f"ground-truth row {first} ({gt.position_m[first, 0]:.3g}, {gt.position_m[first, 1]:.3g}) m "
                            f"disagrees with the rows after it (a motion-capture glitch?): --init gt starts at row {start}")
    return warnings
