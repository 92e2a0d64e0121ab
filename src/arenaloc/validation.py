"""Checks of a log's contents, after a reader built it: what is fatal and what only warns.

Fatal (``InputError``, one line naming the file): a timebase that runs backwards, no gyroscope
readings at all. Everything else degrades with a warning that says what the estimator will do:

* non-finite or out-of-range readings, ToF status codes the config does not accept: those
  readings are rejected by the filter, each recorded with its reason;
* a missing ToF sensor: the filter runs on the others;
* repeated timestamps, time gaps: readings are applied at their times; the covariance grows
  over a gap;
* ground truth missing or without one valid row: no accuracy figures (and ``--init gt`` fails).
"""

from __future__ import annotations

import numpy as np

from .errors import InputError
from .log import TOF_STREAMS, SensorLog

#: A reading whose magnitude exceeds these is physically impossible for this kind of sensor.
MAX_ABS = {"gyro": 40.0, "accel": 160.0, "lp_accel": 160.0, "mag": 0.01}
MAX_TOF_RANGE_M = 10.0
#: An interval between rows longer than this multiple of the median interval is a gap worth a warning.
GAP_FACTOR = 20.0


def check_log(log: SensorLog, valid_status: tuple[int, ...] = (0,)) -> list[str]:
    """Warnings about ``log`` (empty when clean); raises :class:`InputError` for fatal problems."""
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
    for key in ("timebase", "clock", "bag"):
        if key in log.meta:
            warnings.append(log.meta[key])
    gyro = log.stream("gyro")
    if gyro is None or gyro.n_readings == 0:
        raise InputError(where, "no gyroscope readings: the filter cannot run")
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
            odd = ~np.isin(status, valid_status)
            if odd.any():
                codes = ", ".join(f"{c:g}" for c in np.unique(status[odd])[:5])  # 2.5 is not status 2
                warnings.append(f"{int(odd.sum())} {name} reading(s) with range status {codes} (rejected)")
    gt = log.ground_truth
    if gt is not None and not np.any(gt.valid_position() & gt.valid_quaternion()):
        warnings.append("ground truth has no valid row: no accuracy figures")
    return warnings
