"""Faults injected into a run, for robustness tests and `arenaloc bench --faults`.

Each sensor fault is a pure function ``SensorLog -> SensorLog`` (a new log; the input is
untouched), deterministic for a given seed (:data:`FAULTS`). One fault is of the filter's own
belief, not of a sensor: the kidnap (:func:`kidnapped_run`), which moves the filter's pose
mid-run as if the robot had been carried away unseen.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from .config import EstimatorConfig
from .log import SensorLog, Stream

if TYPE_CHECKING:
    from .estimator.health import Relocalization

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


#: The kidnap: when (fraction of the log), how far the filter's pose is moved [m], and turned [deg].
KIDNAP_AT = 0.5
KIDNAP_SHIFT_M = 0.5
KIDNAP_TURN_DEG = 60.0


def kidnap_state(x: np.ndarray, P: np.ndarray, centre_m: tuple[float, float], shift_m: float = KIDNAP_SHIFT_M,
                 turn_rad: float = math.radians(KIDNAP_TURN_DEG)) -> None:
    """Move a filter's belief (``x`` (10,), ``P`` (10, 10), in place) as if its robot had been carried away.

    The belief is turned by ``turn_rad`` about the robot's position, as a rigid body (heading,
    and the velocity and acceleration vectors with it, so the filter's motion in its own frame is
    unchanged, and their covariance), then moved ``shift_m`` towards the point ``centre_m`` (past
    it if nearer), which keeps it inside a convex arena.
    """
    from .estimator.state import AX, AY, N_FILTER, VX, VY, X, Y, YAW

    c, s = math.cos(turn_rad), math.sin(turn_rad)
    T = np.eye(N_FILTER)
    for a, b in ((X, Y), (VX, VY), (AX, AY)):
        T[np.ix_([a, b], [a, b])] = [[c, -s], [s, c]]
    pos = x[[X, Y]].copy()
    x[:] = T @ x
    to_centre = np.asarray(centre_m, dtype=float) - pos
    d = float(np.hypot(*to_centre))
    direction = to_centre / d if d > 1e-9 else np.array([1.0, 0.0])
    x[[X, Y]] = pos + shift_m * direction
    x[YAW] += turn_rad
    P[:, :] = T @ P @ T.T


@dataclass(frozen=True)
class KidnappedRun:
    """A run whose filter was kidnapped (:func:`kidnapped_run`).

    Attributes
    ----------
    X : ndarray (N, 8)
        The estimate at every row of the log.
    kidnap_s : float
        Row time of the kidnap.
    relocalizations : tuple of Relocalization
        What the filter's relocalizations found and did after it.
    diagnostics : dict of ndarray
        As :attr:`arenaloc.estimator.batch.Estimate.diagnostics`.
    """

    X: np.ndarray
    kidnap_s: float
    relocalizations: tuple[Relocalization, ...]
    diagnostics: dict[str, np.ndarray]


def kidnapped_run(log: SensorLog, config: EstimatorConfig, at: float = KIDNAP_AT, shift_m: float = KIDNAP_SHIFT_M,
                  turn_deg: float = KIDNAP_TURN_DEG, init: str = "gt") -> KidnappedRun:
    """Run the compiled filter over ``log`` (the start ``localize`` chooses for ``init``) and, at the
    first row ``at`` of the way through the log, kidnap it (:func:`kidnap_state`, towards the
    arena's centre)."""
    from .arena import Arena
    from .estimator import kernels
    from .estimator.batch import (best_start, diagnostics_buffer, diagnostics_dict, drive, events_from_log,
                                  output_buffers, wrap_yaw)
    from .estimator.common import filter_times
    from .estimator.filter import Estimator

    start = best_start(log, config, init)
    events = events_from_log(log, config)
    rows_t = filter_times(log, config)
    est = Estimator(config, float(rows_t[0]), np.array(start.pose), start.covariance(log, config),
                    frame_yaw_offset_rad=start.frame_yaw_offset_rad)
    x0, x1, y0, y1 = Arena.from_config(config.arena).bounds
    kidnap_row = int(np.searchsorted(log.t_s, log.t_s[0] + at * log.duration_s))
    X_parts, diag_parts, j = [], [], 0
    for i0, i1 in ((0, kidnap_row), (kidnap_row, rows_t.size)):
        if i0 == kidnap_row:
            kidnap_state(est.x, est.P, (0.5 * (x0 + x1), 0.5 * (y0 + y1)), shift_m, math.radians(turn_deg))
        j1 = int(np.searchsorted(events.t_s, rows_t[i1 - 1], side="right"))
        X, P, frame = output_buffers(i1 - i0, kernels.COVARIANCE_MODES["none"])
        count, diag = drive(est, events.t_s[j:j1], events.kind[j:j1], events.sensor[j:j1], events.values[j:j1],
                             rows_t[i0:i1], X, P, frame, diagnostics_buffer(events.kind[j:j1]),
                             kernels.COVARIANCE_MODES["none"])
        X_parts.append(X)
        diag_parts.append(diag[:count])
        j = j1
    X = np.concatenate(X_parts)
    wrap_yaw(X)
    return KidnappedRun(X, float(log.t_s[kidnap_row]), tuple(est.relocalizations),
                        diagnostics_dict(np.concatenate(diag_parts)))
