"""The batch runner: a whole log through the streaming Estimator, estimates on the log's timebase."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from ..arena import Arena
from ..compiling import compiled_clock
from ..config import EstimatorConfig, require_config
from ..log import SensorLog, Stream
from . import kernels
from .common import filter_times, initial_covariance, wrap_angle
from .filter import Estimator
from .globalloc import (CLEAR_RATIO, GLOBAL_SCORE_S, PRESCORE_S, SAME_POSITION_M, GlobalStart, Hypothesis,
                        choose, start_hypotheses)
from .start import Start, StartKind, as_start

if TYPE_CHECKING:
    from .health import DivergenceEpisode, Relocalization
    from .reference import ReferenceEstimator
from .state import ACCEL, FRAME_YAW, GYRO, HEALTH, MAG, N_STATES, TOF, YAW

#: Order of kinds at equal timestamps (the coursework's: gyro, magnetometer, accelerometer, ToF).
KIND_ORDER = {GYRO: 0, MAG: 1, ACCEL: 2, TOF: 3}


@dataclass(frozen=True)
class Events:
    """All readings of a log as one time-ordered event list.

    Attributes
    ----------
    t_s : ndarray (M,)
        Reading times.
    kind : ndarray of int (M,)
        ``GYRO``, ``ACCEL``, ``MAG`` or ``TOF``.
    sensor : ndarray of int (M,)
        Index of the ToF sensor in ``config.tof.sensors`` (0 for other kinds).
    values : ndarray (M, 4)
        The reading's columns (3 for IMU streams; range, ambient, signal, status for ToF).
    """

    t_s: np.ndarray
    kind: np.ndarray
    sensor: np.ndarray
    values: np.ndarray

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


def events_from_log(log: SensorLog, config: EstimatorConfig, rows_t: np.ndarray | None = None) -> Events:
    """Collect the reading events of every stream the estimator uses, in time order.

    Every reading keeps its time (a late gyro is modelled in its update, see
    :func:`arenaloc.estimator.rules.late_rate_yaw_gain`). A disabled magnetometer or ToF contributes no events: the filter would only record each of
    its readings as ``disabled`` (the accelerometer's always count: they drive the stillness
    detector even when its updates are off). ``rows_t``, when given, is the filter time of every
    row (``log.physical_time(log.t_s)`` with a sample clock), so that it is not looked up twice.
    """
    row_clock = None
    if config.timing.use_sample_clock:
        row_clock = log.physical_time(log.t_s) if rows_t is None else rows_t
    streams = [(log.stream(name), kind, sensor) for name, kind, sensor in _filter_stream_specs(config)]
    streams = sorted((s for s in streams if s[0] is not None), key=lambda s: order_key(s[1], s[2]))
    if streams and all(_on_rows(log, s[0]) for s in streams):
        # Every stream on the log's own timebase (every Simulink log's): one pass along the rows.
        ok, *events = kernels.events_on_rows(log.t_s if row_clock is None else np.asarray(row_clock, dtype=float),
                                             *stream_table([s[0] for s in streams]),
                                             np.array([s[1] for s in streams], dtype=np.int64),
                                             np.array([s[2] for s in streams], dtype=np.int64))
        if ok:
            return Events(*events)
    parts: list[tuple[np.ndarray, int, int, np.ndarray]] = []
    for stream, kind, sensor in streams:
        t, v = stream.readings()
        parts.append((_reading_clock(log, stream, t, row_clock), kind, sensor, v))
    # Parts in their order at equal times (sorted above): a stable sort on time alone then orders
    # ties as order_key does, and merges the already sorted streams in a fraction of a two-key lexsort.
    t = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0)
    values = np.empty((t.size, 4))
    row = 0
    for p in parts:
        block = values[row:row + p[0].size]
        block[:, : p[3].shape[1]] = p[3]
        block[:, p[3].shape[1]:] = np.nan
        row += p[0].size
    order = np.argsort(t, kind="stable")
    part_end = np.cumsum([p[0].size for p in parts], dtype=np.int64)
    return Events(*kernels.gather_events(order, t, values, part_end, np.array([p[1] for p in parts], dtype=np.int64),
                                         np.array([p[2] for p in parts], dtype=np.int64)))


def stream_table(streams: list[Stream]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Streams on one timebase as the table :func:`kernels.events_on_rows` takes: their reading
    masks (P, N), their values side by side (N, columns) and where each stream's columns start
    (P + 1)."""
    widths = [s.values.shape[1] for s in streams]
    return (np.stack([s.is_reading for s in streams]),
            np.ascontiguousarray(np.hstack([s.values for s in streams]), dtype=np.float64),
            np.cumsum([0] + widths, dtype=np.int64))


def _filter_stream_specs(config: EstimatorConfig) -> list[tuple[str, int, int]]:
    """``(stream name, kind, sensor index)`` of every stream the filter reads with ``config``: the gyro,
    the accelerometer, the magnetometer when enabled and the configured ToF sensors when enabled."""
    specs = [("gyro", GYRO, 0), ("accel", ACCEL, 0)] + ([("mag", MAG, 0)] if config.mag.enabled else [])
    return specs + [(spec.stream, TOF, index) for index, spec in enumerate(config.tof.sensors if config.tof.enabled
                                                                               else ())]


def filter_streams(config: EstimatorConfig) -> frozenset[str]:
    """The streams :func:`events_from_log` reads with ``config`` (a log's other streams, a disabled
    magnetometer's among them, are nothing to the filter and need not be kept)."""
    return frozenset(name for name, _, _ in _filter_stream_specs(config))


def _on_rows(log: SensorLog, stream) -> bool:  # noqa: ANN001
    """Whether ``stream`` is on the log's own timebase (its rows are the log's rows)."""
    return stream.t_s is log.t_s or (stream.t_s.shape == log.t_s.shape and np.array_equal(stream.t_s, log.t_s))


def _reading_clock(log: SensorLog, stream, t_s: np.ndarray, row_clock: np.ndarray | None) -> np.ndarray:  # noqa: ANN001
    """The filter times of a stream's readings at row times ``t_s``: ``t_s`` itself without a sample
    clock (``row_clock`` None), else their :meth:`SensorLog.physical_time`. A stream on the log's own
    timebase (every Simulink log's) takes them from ``row_clock``, the rows' physical times: the
    per-element map would otherwise be a large part of building the event list."""
    if row_clock is None:
        return t_s
    if _on_rows(log, stream):
        return row_clock.compress(stream.is_reading)
    return log.physical_time(t_s)


def apply_event(est: Estimator | ReferenceEstimator, events: Events, j: int) -> None:
    """Hand event ``j`` to a streaming estimator through its public ``update_*`` methods."""
    apply_reading(est, int(events.kind[j]), int(events.sensor[j]), float(events.t_s[j]), events.values[j])


def apply_reading(est: Estimator | ReferenceEstimator, kind: int, sensor: int, t_s: float, values) -> None:  # noqa: ANN001
    """Hand one reading (an :class:`Events` row: ``values`` has 4 columns) to ``est``'s ``update_*`` method."""
    # Python scalars: comparing a NumPy integer with an IntEnum member is slow, and a list of
    # floats unpacks more cheaply than an array row.
    kind = int(kind)
    v = values.tolist() if isinstance(values, np.ndarray) else values
    if kind == GYRO:
        est.update_gyro(t_s, v[:3])
    elif kind == ACCEL:
        est.update_accel(t_s, v[:3])
    elif kind == MAG:
        est.update_mag(t_s, v[:3])
    else:
        est.update_tof(t_s, sensor, v[0], v[2], v[3])


def order_key(kind: int, sensor: int) -> int:
    """Rank of a reading among readings at the same time (see :data:`KIND_ORDER`), as :func:`events_from_log` sorts."""
    return KIND_ORDER[kind] * 8 + sensor


@dataclass(frozen=True)
class Estimate:
    """Result of a batch run.

    Attributes
    ----------
    log : str
        Name of the log.
    t_s : ndarray (N,)
        The log's timebase.
    X : ndarray (N, 8)
        State estimate at each row time (after every reading up to that time).
    P : ndarray (N, 8, 8), (N, 8) or None
        Its covariance: full, the diagonal only, or none (see ``covariance`` of
        :func:`run_estimator`).
    diagnostics : dict of ndarray
        One entry per reading: ``t_s``, ``kind``, ``sensor``, ``z``, ``h``, ``S``, ``reason``;
        empty (no keys) for a smoothed estimate that keeps none (see
        :func:`arenaloc.estimator.smoother.smooth`'s ``keep_diagnostics``).
    runtime_s : float
        Wall time of the filter loop, numba's compiles in it left out (a first run's: announced
        apart, :func:`arenaloc.compiling.compiled_clock`); of a smoothed estimate: see
        :func:`~arenaloc.estimator.smoother.smooth`.
    x0 : ndarray (3,) or (8,)
        Initial pose ``(x, y, yaw)`` or state.
    frame_yaw_offset_rad : float
        Final estimate of the yaw of the sensors' frame relative to the estimate's frame (see
        :func:`localize`).
    frame_yaw_rad : ndarray (N,)
        That offset's estimate at each row.
    clock_s : ndarray (N,)
        The filter time of each row (physical time when the log has a sample clock); the
        diagnostics' ``t_s`` are on this clock.
    init : str
        How the start pose was found (``gt``, ``blind`` or ``pose``).
    relocalizations : tuple of Relocalization
        Every relocalization the diverging filter attempted (see
        :func:`arenaloc.estimator.health.relocalize`), none on a healthy run.
    tof_names : tuple of str
        The name of each ToF sensor index in ``diagnostics["sensor"]`` (the config's
        ``tof.sensors`` streams); empty when unknown (then ``tof1``, ``tof2``, ...).
    """

    log: str
    t_s: np.ndarray
    X: np.ndarray
    P: np.ndarray | None
    diagnostics: dict[str, np.ndarray]
    runtime_s: float
    x0: np.ndarray
    frame_yaw_offset_rad: float = 0.0
    frame_yaw_rad: np.ndarray | None = None
    init: str = "pose"
    clock_s: np.ndarray | None = None
    relocalizations: tuple[Relocalization, ...] = ()
    tof_names: tuple[str, ...] = ()

    def divergence_episodes(self) -> list[DivergenceEpisode]:
        """The run's divergence episodes on the log's row time (see :mod:`arenaloc.estimator.health`)."""
        from .health import divergence_episodes

        self._need_diagnostics("divergence episodes")
        return divergence_episodes(self.diagnostics, self.row_time(self.diagnostics["t_s"]), float(self.t_s[-1]))

    @property
    def covariance_repairs(self) -> int:
        """How many times the filter repaired its covariance (see :func:`arenaloc.estimator.health.covariance_repairs`)."""
        from .health import covariance_repairs

        self._need_diagnostics("covariance repairs")
        return covariance_repairs(self.diagnostics)

    def _need_diagnostics(self, what: str) -> None:
        if not self.diagnostics:
            raise ValueError(f"{self.log}: this estimate keeps no diagnostics to count {what} in (a smoothed "
                             "estimate's are its forward filter's: see the filter's estimate)")

    def row_time(self, t_filter_s: np.ndarray) -> np.ndarray:
        """Map filter-clock times (e.g. diagnostics' ``t_s``) to the log's row time."""
        if self.clock_s is None:
            return np.asarray(t_filter_s, dtype=float)
        return np.interp(t_filter_s, self.clock_s, self.t_s)


def run_estimator(log: SensorLog, config: EstimatorConfig, x0: np.ndarray, blind: bool = False,
                  frame_yaw_offset_rad: float = 0.0, covariance: str = "full",
                  events: Events | None = None, *, arena: Arena | None = None,
                  heading_std_rad: float | None = None) -> Estimate:
    """Run the filter over every reading of ``log`` starting from state ``x0`` at the first row.

    Readings are applied in time order, each once; the estimate at each row of the log's
    timebase is the state predicted to that row's time after all readings up to it. Times are
    the board's sample clock when the log has one and ``config.timing`` asks for it.

    Parameters
    ----------
    covariance : {"full", "diag", "none"}
        What to keep of the 8x8 covariance per row: all of it (``P`` is N x 8 x 8), its diagonal
        (N x 8) or nothing (``P`` is None). A 1-hour log at 200 Hz needs 0.37 GB for ``full``.
    events : Events, optional
        The log's readings, ``events_from_log(log, config)``, when the caller has them: it may
        then pass the log without its streams (only its timebase, clock and name are read, and
        for a blind start its first ToF readings), so that a long log's streams are not
        held beside the estimate being filled (``arenaloc run``).
    arena : Arena, optional
        ``config.arena``'s walls when the caller has built them (a run builds them once).
    heading_std_rad : float, optional
        A blind start's heading uncertainty (:attr:`ChosenStart.heading_std_rad`; see :func:`start_covariance`).
    """
    check_covariance(covariance)
    rows_t = filter_times(log, config)
    if events is None:
        events = events_from_log(log, config, rows_t)
    P0 = start_covariance(log, config, x0, blind, arena=arena, heading_std_rad=heading_std_rad)
    start = compiled_clock()  # a first run's compile is left out: it is announced, not the filter's time
    X, P, frame, diag, est = _run_compiled(events, rows_t, config, x0, P0, frame_yaw_offset_rad, covariance, arena)
    runtime = compiled_clock() - start
    del events  # a long log's events are large: gone before the diagnostics are turned into columns
    return estimate_of(log, config, rows_t, X, P, frame, diagnostics_dict(diag, consume=True), runtime, x0,
                       frame_yaw_offset_rad, est.relocalizations)


def estimate_of(log: SensorLog, config: EstimatorConfig, rows_t: np.ndarray, X: np.ndarray, P: np.ndarray | None,
                frame: np.ndarray, diagnostics: dict[str, np.ndarray], runtime_s: float, x0: np.ndarray,
                frame_yaw_offset_rad: float, relocalizations: Sequence = ()) -> Estimate:
    """The :class:`Estimate` of a run's rows on ``rows_t`` (the filter's clock of the log's rows): yaw
    wrapped in place, the final frame offset the last row's (the start's on a log without rows)."""
    wrap_yaw(X)
    return Estimate(log.name, log.t_s.copy(), X, P, diagnostics, runtime_s, np.asarray(x0, dtype=float),
                    float(frame[-1]) if frame.size else float(frame_yaw_offset_rad), frame,
                    clock_s=np.array(rows_t, dtype=float), tof_names=tuple(s.stream for s in config.tof.sensors),
                    relocalizations=tuple(relocalizations))


def start_covariance(log: SensorLog, config: EstimatorConfig, x0: np.ndarray, blind: bool, *,
                     arena: Arena | None = None, heading_std_rad: float | None = None) -> np.ndarray:
    """The filter's start covariance: for a blind start :func:`arenaloc.estimator.init.blind_start_covariance`
    with ``heading_std_rad``, or when that is None the heading uncertainty of the log's start window at
    ``x0`` (in ``arena``, built from ``config`` if not given); the config's
    :func:`~arenaloc.estimator.common.initial_covariance` otherwise."""
    if not blind:
        return initial_covariance(config)
    from .init import blind_start_covariance, start_heading

    if heading_std_rad is None:
        x0 = np.asarray(x0, dtype=float)
        pose = (float(x0[0]), float(x0[1]), float(x0[2])) if x0.size == 3 else (float(x0[0]), float(x0[3]),
                                                                                   float(x0[YAW]))
        heading_std_rad = start_heading(log, config, pose, arena=arena).std_rad
    return blind_start_covariance(config, heading_std_rad)


def diagnostics_dict(diag: np.ndarray, consume: bool = False) -> dict[str, np.ndarray]:
    """Diagnostic rows ``(t, kind, sensor, z, h, S, reason)`` (M, 7) as the named arrays of :attr:`Estimate.diagnostics`.

    With ``consume``, a C-contiguous float64 ``diag`` is rearranged into its columns in its own
    memory (:func:`arenaloc.estimator.kernels.diagnostic_columns_in_place`; the same arrays,
    views of it) and must not be used afterwards: a 1 h log's table is not held twice.
    """
    names = ("t_s", "kind", "sensor", "z", "h", "S", "reason")
    if consume and diag.dtype == np.float64 and diag.ndim == 2 and diag.shape[1] == 7 and diag.flags.c_contiguous:
        flat = diag.reshape(-1)
        kernels.diagnostic_columns_in_place(flat, flat.view(np.int64))
        columns = flat.reshape(7, -1)
        return {name: columns[k].view(np.int64) if name in ("kind", "sensor", "reason") else columns[k]
                for k, name in enumerate(names)}
    rows = np.asarray(diag, dtype=np.float64).reshape(-1, 7)
    with np.errstate(invalid="ignore"):  # a NaN code (never written by the filter) casts as int() did: silently
        return {name: rows[:, k].astype(np.int64) if name in ("kind", "sensor", "reason") else rows[:, k].copy()
                for k, name in enumerate(names)}


def wrap_yaw(X: np.ndarray) -> None:
    """Wrap the yaw column of estimate rows ``X`` (n, 8) to (-pi, pi] in place
    (:func:`arenaloc.estimator.kernels.wrap_column`)."""
    kernels.wrap_column(X, YAW)


def check_covariance(covariance: str) -> None:
    """Raise ``ValueError`` unless ``covariance`` is a mode :func:`run_estimator` keeps (full, diag or none)."""
    if covariance not in ("full", "diag", "none"):
        raise ValueError(f"covariance must be full, diag or none, got {covariance!r}")


def _run_compiled(events: Events, rows_t: np.ndarray, config: EstimatorConfig, x0: np.ndarray, P0: np.ndarray,
                  frame_yaw_offset_rad: float, covariance: str, arena: Arena | None = None):
    est = Estimator(config, float(rows_t[0]), x0, P0, frame_yaw_offset_rad=frame_yaw_offset_rad, arena=arena)
    mode = kernels.COVARIANCE_MODES[covariance]
    X, P, frame = output_buffers(rows_t.size, mode)
    count, diag = drive(est, events.t_s, events.kind, events.sensor, events.values, rows_t, X, P, frame,
                         diagnostics_buffer(events.kind), mode)
    return X, kept_covariance(P, mode), frame, diag[:count], est


def kept_covariance(P: np.ndarray, mode: int) -> np.ndarray | None:
    """What an :class:`Estimate` keeps of the :func:`output_buffers` covariance ``P`` for ``mode``."""
    return P if mode == 2 else (P[:, 0, :] if mode == 1 else None)


def output_buffers(n: int, mode: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``X`` (n, 8), ``P`` for the covariance mode (n x 8 x 8, n x 1 x 8, or a dummy) and the frame offset (n,)."""
    P = np.empty((n, N_STATES, N_STATES)) if mode == 2 else (np.empty((n, 1, N_STATES)) if mode == 1
                                                             else np.empty((1, 1, 1)))
    return np.empty((n, N_STATES)), P, np.empty(n)


def diagnostics_buffer(kind: np.ndarray) -> np.ndarray:
    """Room for the diagnostic rows a run of these readings writes but for rare health events and
    repairs: one per reading, one more per accelerometer reading (two axes) and per gyro reading
    (a still row); :func:`drive` grows it when those need more. Rows never written cost no
    memory (the pages are not touched), where growing would copy the table."""
    return np.empty((int(kind.size + np.count_nonzero(kind == ACCEL) + np.count_nonzero(kind == GYRO))
                     + 4 * kernels.DIAG_HEADROOM, 7))


def drive(est: Estimator, t: np.ndarray, kind: np.ndarray, sensor: np.ndarray, values: np.ndarray,
          rows_t: np.ndarray, X: np.ndarray, P: np.ndarray, frame: np.ndarray,
          diag: np.ndarray, mode: int) -> tuple[int, np.ndarray]:
    """The compiled batch loop, stepping out to Python whenever the filter asks for a covariance
    repair or a re-initialisation or its diagnostics buffer runs low (grown by half then). Returns the rows written and the
    buffer holding them."""
    i = j = n = 0
    while True:
        n, i, j = est.run_batch(t, kind, sensor, values, rows_t, X, P, frame, diag, mode, i, j, n)
        if est.requests_pending:
            n = est.serve_requests(diag, n, float(t[j - 1]))
        if n > diag.shape[0] - kernels.DIAG_HEADROOM:
            grown = np.empty((diag.shape[0] + diag.shape[0] // 2 + kernels.DIAG_HEADROOM, 7))
            grown[:n] = diag[:n]
            diag = grown
        if i >= rows_t.size:
            return n, diag


def stream_estimates(log: SensorLog, config: EstimatorConfig, x0: np.ndarray, blind: bool = False,
                     frame_yaw_offset_rad: float = 0.0, covariance: str = "diag", chunk_rows: int = 50_000,
                     keep_diagnostics: list | None = None, keep_relocalizations: list | None = None, *,
                     arena: Arena | None = None, heading_std_rad: float | None = None):
    """Run the compiled filter over ``log`` in chunks of rows, yielding ``(t_s, X, P, frame_yaw_rad)`` per chunk.

    The same numbers as :func:`run_estimator` with the same start, in bounded memory: for a long
    log, write each chunk out and drop it. ``P`` is (n, 8, 8), (n, 8) or None per ``covariance``.
    With ``keep_diagnostics`` (a list), each chunk's ToF and health diagnostic rows (M, 7) are
    appended to it (what :func:`arenaloc.estimator.health.divergence_episodes` needs; 30 rows/s).
    With ``keep_relocalizations`` (a list), the filter's relocalizations are appended to it as they happen.
    ``arena``: ``config.arena``'s, when the caller has built it; ``heading_std_rad`` as :func:`run_estimator` takes it.
    """
    check_covariance(covariance)
    events = events_from_log(log, config)
    rows_t = filter_times(log, config)
    est = Estimator(config, float(rows_t[0]), x0,
                    start_covariance(log, config, x0, blind, arena=arena, heading_std_rad=heading_std_rad),
                    frame_yaw_offset_rad=frame_yaw_offset_rad, arena=arena)
    mode = kernels.COVARIANCE_MODES[covariance]
    j = 0
    for i0 in range(0, rows_t.size, chunk_rows):
        i1 = min(i0 + chunk_rows, rows_t.size)
        j1 = int(np.searchsorted(events.t_s, rows_t[i1 - 1], side="right"))
        X, P, frame = output_buffers(i1 - i0, mode)
        count, diag = drive(est, events.t_s[j:j1], events.kind[j:j1], events.sensor[j:j1], events.values[j:j1],
                             rows_t[i0:i1], X, P, frame, diagnostics_buffer(events.kind[j:j1]), mode)
        if keep_relocalizations is not None:
            keep_relocalizations.extend(est.relocalizations)
            est.relocalizations.clear()
        if keep_diagnostics is not None:
            rows = diag[:count]
            keep_diagnostics.append(rows[np.isin(rows[:, 1], (TOF, HEALTH))].copy())
        j = j1
        wrap_yaw(X)
        yield log.t_s[i0:i1], X, kept_covariance(P, mode), frame


def run_streaming(est: Estimator | ReferenceEstimator, events: Events, rows_t: np.ndarray,
                  covariance: bool = True) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """The batch loop written plainly over the streaming API: feed ``est`` every reading of ``events``
    in order, each once, and take its state at each row time of ``rows_t`` after the readings up to it.

    What :func:`run_estimator` computes in one compiled loop (:func:`~arenaloc.estimator.kernels.run`),
    as a caller of :class:`~arenaloc.estimator.filter.Estimator` (or of the reference filter) writes
    it. Returns the rows (N x 8), their covariances (N x 8 x 8; None without ``covariance``) and the
    frame yaw offset at each row.
    """
    n = rows_t.size
    X, frame = np.empty((n, N_STATES)), np.empty(n)
    P = np.empty((n, N_STATES, N_STATES)) if covariance else None
    j, m = 0, len(events)
    for i, t_row in enumerate(rows_t):
        while j < m and events.t_s[j] <= t_row:
            apply_event(est, events, j)
            j += 1
        x, cov = est.state_at(float(t_row))
        X[i], frame[i] = x[:N_STATES], x[FRAME_YAW]
        if P is not None:
            P[i] = cov[:N_STATES, :N_STATES]
    return X, P, frame


def tof_consistency(est: Estimate) -> float:
    """Mean normalised ToF innovation squared (each clipped at 25): low when the run fits its readings.

    Chooses between start poses that fit the first readings equally well: a wrong start shows
    once the robot moves, as innovations far outside their variance.
    """
    return tof_consistency_of(est.diagnostics)


def tof_consistency_of(d: dict[str, np.ndarray]) -> float:
    """:func:`tof_consistency` of a run's diagnostics (:attr:`Estimate.diagnostics`)."""
    m = (d["kind"] == TOF) & np.isfinite(d["S"]) & (d["S"] > 0)
    if not m.any():
        return float("inf")
    nis = (d["z"][m] - d["h"][m]) ** 2 / d["S"][m]
    return float(np.mean(np.minimum(nis, 25.0)))


def localize(log: SensorLog, config: EstimatorConfig, init: Start | str = "gt", covariance: str = "full") -> Estimate:
    """Estimate the trajectory of ``log``: choose the start, then :func:`run_estimator`.

    Parameters
    ----------
    init : Start or str
        Where to start (:class:`arenaloc.estimator.start.Start`): ``Start.from_truth()`` at the
        first valid ground-truth pose; ``Start.blind(region)`` finds the start pose from the first
        ToF readings within the region (default ``config.init.blind_region_m``; when several
        poses fit them, the first :data:`START_SCORE_S` seconds of the log are run from each and
        the one whose ToF innovations fit best is kept); ``Start.pose(x, y, yaw)`` an explicit
        pose (m, m, rad). The strings ``"gt"``, ``"blind"`` and ``"X,Y,YAW"`` (degrees) are still
        accepted.
    covariance : {"full", "diag", "none"}
        What to keep of the covariance per row (see :func:`run_estimator`).

    With a given start pose (ground truth or explicit), the yaw offset between that pose's frame and
    the sensors' frame starts from a search over the first ToF readings
    (:func:`arenaloc.estimator.init.frame_yaw_offset_candidates`; when its mirror image fits as
    well, both are run and the one whose ToF innovations fit best is kept) and is refined online;
    estimates are reported in the given frame. With a blind start the heading found from the
    first ToF readings defines the frame, as a motion-capture start does: the sensors' yaw
    relative to it starts at 0 with the start heading's uncertainty and is refined online
    (:func:`arenaloc.estimator.init.blind_start_covariance`, :func:`refined_blind_start`), so the
    reported heading is carried by the gyro and differs from the arena's by a constant, the start
    heading's error.
    """
    if not isinstance(log, SensorLog):
        raise TypeError(f"log must be a SensorLog (arenaloc.io.load_log), got {type(log).__name__}")
    arena = Arena.from_config(require_config(config).arena)
    start = as_start(init, config, arena=arena)
    chosen = _best_checked_start(log, config, start, START_SCORE_S, arena)
    est = run_estimator(log, config, **chosen.run_kwargs(), covariance=covariance, arena=arena)
    return replace(est, init=start.label)


def start_candidates(log: SensorLog, config: EstimatorConfig, init: Start | str, *,
                     arena: Arena | None = None) -> list[tuple[tuple[float, float, float], bool, float]]:
    """``(pose, blind, frame_yaw_offset_rad)`` of every start that fits the first readings (see :func:`localize`;
    ``arena``: ``config.arena``'s, when the caller has built it)."""
    arena = arena if arena is not None else Arena.from_config(config.arena)
    return _checked_start_candidates(log, config, as_start(init, config, arena=arena), arena)


def _checked_start_candidates(log: SensorLog, config: EstimatorConfig, start: Start,
                              arena: Arena) -> list[tuple[tuple[float, float, float], bool, float]]:
    """:func:`start_candidates` of a start already checked against ``config``."""
    from .init import blind_candidates, frame_yaw_offset_candidates, pose_from_truth

    if start.kind is StartKind.BLIND:
        return [(pose, True, 0.0) for pose in blind_candidates(log, start.config_for_search(config), arena=arena)]
    if start.kind is StartKind.GLOBAL:
        return [(h.pose, True, 0.0) for h in start_hypotheses(log, config, arena=arena)]
    pose = pose_from_truth(log, arena) if start.kind is StartKind.TRUTH else start.pose_m_rad
    return [(pose, False, offset) for offset in frame_yaw_offset_candidates(log, config, pose, arena=arena)]


#: Start candidates are scored on this much of the log [s] (see :func:`best_start`). Every real
#: log is shorter (at most 73 s), so their picks are the whole log's; 30 s already changed the
#: blind pick of both calibration logs, 20 s would change task2_1's too.
START_SCORE_S = 120.0


@dataclass(frozen=True)
class ChosenStart:
    """Where a run starts: what :func:`best_start` chose.

    Attributes
    ----------
    pose : tuple of float
        ``(x_m, y_m, yaw_rad)``; for a blind start the yaw is the sensors' heading.
    blind : bool
        Whether the start was found from the readings (its covariance is then
        :func:`arenaloc.estimator.init.blind_start_covariance`).
    frame_yaw_offset_rad : float
        The start's frame offset (``FRAME_YAW``).
    heading_std_rad : float or None
        A blind start's heading uncertainty, when its scoring run fixed it (:func:`refined_blind_start`);
        None: the start window's (:func:`arenaloc.estimator.init.start_heading`).
    """

    pose: tuple[float, float, float]
    blind: bool = False
    frame_yaw_offset_rad: float = 0.0
    heading_std_rad: float | None = None

    @classmethod
    def of_global(cls, found: GlobalStart) -> ChosenStart:
        """The start a global search chose (its first hypothesis)."""
        return cls(found.pose, True, 0.0, found.heading_std_rad)

    def run_kwargs(self) -> dict:
        """The start as :func:`run_estimator`, :func:`stream_estimates` and
        :func:`arenaloc.estimator.smoother.smooth` take it."""
        return {"x0": np.array(self.pose, dtype=float), "blind": self.blind,
                "frame_yaw_offset_rad": self.frame_yaw_offset_rad, "heading_std_rad": self.heading_std_rad}

    def covariance(self, log: SensorLog, config: EstimatorConfig, *, arena: Arena | None = None) -> np.ndarray:
        """The filter's start covariance from here (:func:`start_covariance`)."""
        return start_covariance(log, config, np.array(self.pose, dtype=float), self.blind, arena=arena,
                                heading_std_rad=self.heading_std_rad)


def best_start(log: SensorLog, config: EstimatorConfig, init: Start | str, score_s: float = START_SCORE_S, *,
               arena: Arena | None = None) -> ChosenStart:
    """The start :func:`localize` would choose, without keeping any estimate (for streaming runs).

    When several starts fit the first readings, each is run over the first ``score_s`` seconds
    of the log (all of it if shorter) and the one whose ToF innovations fit best
    (:func:`tof_consistency`) wins: a wrong start shows within the first turns, and a 1 h log
    is not run once per candidate. A blind start's heading is then moved by that run
    (:func:`refined_blind_start`). ``arena``: ``config.arena``'s, when the caller has built it.
    """
    arena = arena if arena is not None else Arena.from_config(config.arena)
    return _best_checked_start(log, config, as_start(init, config, arena=arena), score_s, arena)


def _best_checked_start(log: SensorLog, config: EstimatorConfig, start: Start, score_s: float,
                        arena: Arena) -> ChosenStart:
    """:func:`best_start` of a start already checked against ``config``."""
    if start.kind is StartKind.GLOBAL:
        return ChosenStart.of_global(global_start(log, config, arena=arena))
    starts = _checked_start_candidates(log, config, start, arena)
    if start.kind is StartKind.BLIND:
        return chosen_blind_start(log, config, starts, score_s, arena=arena)
    if len(starts) == 1:
        return ChosenStart(*starts[0])
    return ChosenStart(*starts[int(np.argmin(score_starts(log, config, starts, score_s, arena=arena)))])


def chosen_blind_start(log: SensorLog, config: EstimatorConfig,
                       starts: list[tuple[tuple[float, float, float], bool, float]], score_s: float = START_SCORE_S, *,
                       arena: Arena | None = None) -> ChosenStart:
    """The blind start of ``starts`` (:func:`start_candidates`) whose scoring run fits best, moved by that
    run (:func:`refined_blind_start`). ``arena``: ``config.arena``'s, when the caller has it."""
    runs = scored_runs(log, config, starts, score_s, arena=arena)
    k = int(np.argmin([run.score for run in runs]))
    return refined_blind_start(log, config, starts[k][0], runs[k], arena=arena)


def refined_blind_start(log: SensorLog, config: EstimatorConfig, pose: tuple[float, float, float], run: ScoredRun, *,
                        arena: Arena | None = None) -> ChosenStart:
    """A blind start ``pose`` with its heading moved by its own scoring ``run``'s frame offset.

    Three ranges fix three unknowns, and with beams near square to the walls the heading is the
    one they fix worst: on measured ranges, biased by a few centimetres, two fits 10-20 degrees
    apart can explain the start window equally well and the true heading lie between them. A
    blind run carries that error in its frame offset (``FRAME_YAW``, the sensors' heading relative
    to the start's), which the ToF beams and the accelerometer correct as the robot turns; its
    value at the end of the scoring window is what the whole window says of the start heading.
    The start takes it once, with the offset's standard deviation there as its heading's, its
    position refitted at the new heading from the start window
    (:func:`arenaloc.estimator.init.start_position`).

    The run from there reads the same readings again, as every start found from a log's own
    readings does (the blind search reads the first second's): this is a look-ahead start for a
    logged run, not a filter's prior, and the offset's standard deviation at the window's end is
    the random walk's tracking figure, not a smoothed one for the start. What keeps it is measured:
    on the simulator the refined heading's errors against it fall inside the 95% band of the
    chi-square, at its conservative edge (``benchmarks/blind_heading.py``).

    The start stays as ``pose`` (with the start window's heading uncertainty) when the run's offset
    or its standard deviation is not a finite positive figure, or when the refitted position leaves
    the arena's free space or moves further than the heading change can explain (the beams' longest
    reach times it, plus :data:`~arenaloc.estimator.globalloc.SAME_POSITION_M`): near an obstacle's
    edge a beam can pass to another wall, and the fit then finds another solution, not this one
    moved. ``arena``: ``config.arena``'s, when the caller has it.
    """
    from .init import start_position

    arena = arena if arena is not None else Arena.from_config(config.arena)
    unmoved = ChosenStart(pose, True, 0.0, None)
    if not (math.isfinite(run.frame_yaw_rad) and math.isfinite(run.frame_yaw_std_rad) and run.frame_yaw_std_rad > 0):
        return unmoved
    heading = wrap_angle(pose[2] + run.frame_yaw_rad)
    x, y, _ = start_position(log, config, (pose[0], pose[1], heading), arena=arena)
    reach_m = config.tof.max_range_m * abs(run.frame_yaw_rad) + SAME_POSITION_M
    if not (math.isfinite(x) and math.isfinite(y) and arena.contains(x, y, config.arena.margin_m)
            and math.hypot(x - pose[0], y - pose[1]) <= reach_m):
        return unmoved
    return ChosenStart((x, y, heading), True, 0.0, run.frame_yaw_std_rad)


@dataclass(frozen=True)
class ScoredRun:
    """What a start's scoring run (:func:`scored_runs`) found.

    Attributes
    ----------
    score : float
        :func:`tof_consistency` of the run (lower fits better).
    frame_yaw_rad, frame_yaw_std_rad : float
        The frame offset (``FRAME_YAW``) after its last reading, and its standard deviation.
    """

    score: float
    frame_yaw_rad: float
    frame_yaw_std_rad: float


def score_starts(log: SensorLog, config: EstimatorConfig, starts: list[tuple[tuple[float, float, float], bool, float]],
                 score_s: float = START_SCORE_S, *, arena: Arena | None = None) -> list[float]:
    """:func:`tof_consistency` of the filter run from each ``(pose, blind, frame_yaw_offset_rad)`` over the
    first ``score_s`` seconds of ``log`` (lower fits better; see :func:`best_start` and :func:`scored_runs`)."""
    return [run.score for run in scored_runs(log, config, starts, score_s, arena=arena)]


def scored_runs(log: SensorLog, config: EstimatorConfig, starts: list[tuple[tuple[float, float, float], bool, float]],
                score_s: float = START_SCORE_S, *, arena: Arena | None = None) -> list[ScoredRun]:
    """The filter run from each ``(pose, blind, frame_yaw_offset_rad)`` over the first ``score_s`` seconds
    of ``log``: its :func:`tof_consistency` and its final frame offset with its uncertainty.

    The runs do not relocalize: a score says how well that start explains the readings, and a
    wrong start rescued by a search would score the search instead (and pay for it: a wrong blind
    candidate may search many times in its window, each search far dearer than the run itself).
    ``arena``: ``config.arena``'s, when the caller has built it.
    """
    arena = arena if arena is not None else Arena.from_config(config.arena)
    config = config.model_copy(update={"health": config.health.model_copy(update={"relocalize": False})})
    events = events_from_log(log, config)
    rows_t = filter_times(log, config)
    rows_t = rows_t[rows_t <= rows_t[0] + score_s]
    events = _events_until(events, float(rows_t[-1]))
    runs = []
    for pose, blind, offset in starts:
        _, _, _, diag, est = _run_compiled(events, rows_t, config, np.array(pose),
                                           start_covariance(log, config, np.array(pose), blind, arena=arena), offset,
                                           "none", arena)
        frame_var = float(est.P[FRAME_YAW, FRAME_YAW])
        runs.append(ScoredRun(tof_consistency_of(diagnostics_dict(diag)), float(est.x[FRAME_YAW]),
                              math.sqrt(frame_var) if frame_var >= 0 else math.nan))
    return runs


def global_start(log: SensorLog, config: EstimatorConfig, score_s: float = GLOBAL_SCORE_S, *,
                 arena: Arena | None = None) -> GlobalStart:
    """Find the start pose of ``log`` anywhere in the arena (see :mod:`arenaloc.estimator.globalloc`).

    Every hypothesis is run over the first :data:`PRESCORE_S` seconds; those whose mean ToF NIS
    is then more than ``1 / CLEAR_RATIO`` times the best's cannot be the runner-up of a close call
    and are out. The rest (a ridge's neighbours, symmetry images) are moved to the mean of their
    heading posterior (:func:`arenaloc.estimator.init.start_heading`), as the blind start's
    candidates are, unless that moves the position by more than :data:`SAME_POSITION_M`, run
    over ``score_s`` and moved by that run as the blind start is (:func:`refined_blind_start`): the
    pose chosen is the blind start's, or an image of it, whenever the blind region holds the start.
    A lone hypothesis goes the same way. ``arena``: ``config.arena``'s, when the caller has built it.
    """
    from .init import start_heading

    arena = arena if arena is not None else Arena.from_config(config.arena)
    hypotheses = start_hypotheses(log, config, arena=arena)
    runs = scored_runs(log, config, [(h.pose, True, 0.0) for h in hypotheses], min(PRESCORE_S, score_s), arena=arena)
    if score_s <= PRESCORE_S:
        return _refined_choice(log, config, hypotheses, runs, arena)
    scores = [r.score for r in runs]
    best = min(scores)
    finalists = [i for i, c in enumerate(scores) if c <= best / CLEAR_RATIO]
    eliminated = [(hypotheses[i], scores[i]) for i in range(len(hypotheses)) if i not in set(finalists)]
    refined = []
    for i in finalists:
        h = hypotheses[i]
        heading = start_heading(log, config, h.pose, arena=arena)
        # Near a beam grazing an obstacle's edge the position fitted along the heading grid can
        # jump to another solution (the beam passing the edge); the fit then stays where it was.
        if math.hypot(heading.x_m - h.x_m, heading.y_m - h.y_m) <= SAME_POSITION_M:
            h = replace(h, x_m=heading.x_m, y_m=heading.y_m, yaw_rad=heading.yaw_rad)
        refined.append(h)
    final = scored_runs(log, config, [(h.pose, True, 0.0) for h in refined], score_s, arena=arena)
    return _refined_choice(log, config, refined, final, arena, eliminated)


def _refined_choice(log: SensorLog, config: EstimatorConfig, hypotheses: list[Hypothesis], runs: list[ScoredRun],
                    arena: Arena, eliminated: Sequence[tuple[Hypothesis, float]] = ()) -> GlobalStart:
    """:func:`~arenaloc.estimator.globalloc.choose` between ``hypotheses`` by their scoring ``runs``, each
    moved by its own run as a blind start is (:func:`refined_blind_start`) and carrying the heading
    uncertainty that gives it: a hypothesis that is the blind start stays the blind start."""
    starts = [refined_blind_start(log, config, h.pose, run, arena=arena) for h, run in zip(hypotheses, runs)]
    moved = [replace(h, x_m=s.pose[0], y_m=s.pose[1], yaw_rad=s.pose[2], heading_std_rad=s.heading_std_rad)
             for h, s in zip(hypotheses, starts)]
    return choose(moved, [r.score for r in runs], arena, eliminated)


def _events_until(events: Events, t_s: float) -> Events:
    """The events up to and including time ``t_s``."""
    j = int(np.searchsorted(events.t_s, t_s, side="right"))
    return Events(events.t_s[:j], events.kind[:j], events.sensor[:j], events.values[:j])
