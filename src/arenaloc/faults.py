"""Sensor faults injected into a log, for robustness tests and `arenaloc bench --faults`.

Each fault is a pure function ``SensorLog -> SensorLog`` (a new log; the input is untouched),
deterministic for a given seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from .log import SensorLog, Stream

#: Length of the ToF blackout [s] and where it starts (fraction of the log).
BLACKOUT_S = 3.0
BLACKOUT_AT = 0.5


def _with_streams(log: SensorLog, streams: dict[str, Stream], suffix: str) -> SensorLog:
    merged = dict(log.streams)
    merged.update(streams)
    return replace(log, name=f"{log.name}+{suffix}", streams=merged)


def drop_tof(log: SensorLog, fraction: float = 0.5, seed: int = 0) -> SensorLog:
    """Drop ``fraction`` of every ToF sensor's readings at random."""
    rng = np.random.default_rng(seed)
    out = {}
    for name in log.rangefinders:
        s = log.stream(name)
        if s is not None:
            mask = s.is_reading & (rng.random(s.is_reading.size) >= fraction)
            out[name] = Stream(name, s.t_s, s.values, mask)
    return _with_streams(log, out, f"drop{int(fraction * 100)}")


def blackout_window(log: SensorLog) -> tuple[float, float]:
    """Row-time window ``(start, end)`` of the ToF blackout :func:`tof_blackout` makes."""
    start = float(log.t_s[0] + BLACKOUT_AT * log.duration_s)
    return start, start + BLACKOUT_S


def tof_blackout(log: SensorLog) -> SensorLog:
    """Every ToF sensor silent for :data:`BLACKOUT_S` seconds from the middle of the log."""
    start, end = blackout_window(log)
    out = {}
    for name in log.rangefinders:
        s = log.stream(name)
        if s is not None:
            out[name] = Stream(name, s.t_s, s.values, s.is_reading & ~((s.t_s >= start) & (s.t_s < end)))
    return _with_streams(log, out, "blackout3s")


def spurious_tof(log: SensorLog, fraction: float = 0.05, low_m: float = 0.05, high_m: float = 4.0,
                 seed: int = 1) -> SensorLog:
    """Replace ``fraction`` of ToF readings by ranges drawn uniformly in ``[low_m, high_m]``."""
    rng = np.random.default_rng(seed)
    out = {}
    for name in log.rangefinders:
        s = log.stream(name)
        if s is not None:
            v = s.values.copy()
            rows = np.flatnonzero(s.is_reading)
            hit = rows[rng.random(rows.size) < fraction]
            v[hit, 0] = rng.uniform(low_m, high_m, hit.size)
            # Zero-order hold: the rows after a replaced reading repeat it until the next one.
            for r in hit:
                nxt = rows[np.searchsorted(rows, r, side="right")] if r < rows[-1] else v.shape[0]
                v[r:nxt, 0] = v[r, 0]
            out[name] = Stream(name, s.t_s, v, s.is_reading)
    return _with_streams(log, out, "spurious5")


def gyro_bias_step(log: SensorLog, step_radps: float = 0.02, axis: int = 0) -> SensorLog:
    """Add ``step_radps`` to the gyro's yaw column from the middle of the log on."""
    s = log.streams["gyro"]
    v = s.values.copy()
    v[s.t_s >= log.t_s[0] + 0.5 * log.duration_s, axis] += step_radps
    return _with_streams(log, {"gyro": Stream("gyro", s.t_s, v, s.is_reading)}, "gyrostep")


def accel_spikes(log: SensorLog, fraction: float = 0.01, size_mps2: float = 30.0, seed: int = 2) -> SensorLog:
    """Add spikes of +-``size_mps2`` on all axes of ``fraction`` of the accelerometer readings."""
    rng = np.random.default_rng(seed)
    s = log.streams["accel"]
    v = s.values.copy()
    rows = np.flatnonzero(s.is_reading)
    hit = rows[rng.random(rows.size) < fraction]
    v[hit] += rng.choice([-1.0, 1.0], size=(hit.size, v.shape[1])) * size_mps2
    return _with_streams(log, {"accel": Stream("accel", s.t_s, v, s.is_reading)}, "accelspikes")


def timestamp_jitter(log: SensorLog, jitter_s: float = 0.002, seed: int = 3) -> SensorLog:
    """Shift every stream's row times by a uniform random offset in ``+-jitter_s``."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, s in log.streams.items():
        t = s.t_s + rng.uniform(-jitter_s, jitter_s, s.t_s.size)
        out[name] = Stream(name, np.maximum.accumulate(t), s.values, s.is_reading)
    return _with_streams(log, out, "jitter2ms")


#: The faults `bench --faults` injects, by name.
FAULTS: dict[str, Callable[[SensorLog], SensorLog]] = {
    "tof_drop_50pct": drop_tof,
    "tof_blackout_3s": tof_blackout,
    "tof_spurious_5pct": spurious_tof,
    "gyro_bias_step": gyro_bias_step,
    "accel_spikes": accel_spikes,
    "timestamp_jitter_2ms": timestamp_jitter,
}
