"""What is in a log: streams, their true rates, gaps, value ranges and ground-truth quality.

Pure computation on a :class:`~arenaloc.log.SensorLog`; the command line formats the result.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import asdict, dataclass

import numpy as np

from .log import SensorLog, Stream, change_mask

#: A ground-truth step longer than this in one 200 Hz sample (i.e. faster than 3 m/s) is a glitch.
GT_JUMP_M = 0.015
#: An interval between readings longer than this multiple of the median interval is a gap.
GAP_FACTOR = 3.0


@dataclass(frozen=True)
class StreamSummary:
    """Summary of one stream."""

    name: str
    rows: int
    readings: int
    rate_hz: float
    physical_rate_hz: float | None
    median_interval_s: float
    max_interval_s: float
    gaps: int
    nan_count: int
    minimum: list[float]
    maximum: list[float]
    columns: list[str]
    status_histogram: dict[str, int] | None = None
    any_change_rate_hz: float | None = None


@dataclass(frozen=True)
class TruthSummary:
    """Quality of the ground truth."""

    rows: int
    invalid_quaternion_rows: list[int]
    nonfinite_position_rows: int
    position_jump_rows: list[int]
    max_step_m: float


@dataclass(frozen=True)
class LogSummary:
    """Everything `arenaloc inspect` reports for one log."""

    log: str
    samples: int
    duration_s: float
    timebase_dt_s: float
    streams: list[StreamSummary]
    ground_truth: TruthSummary | None

    def to_dict(self) -> dict:
        """Plain JSON-ready dict."""
        return asdict(self)


def summarize_stream(stream: Stream, clock: SensorLog | None = None, *, rangefinder: bool = False) -> StreamSummary:
    """Rates and ranges of one stream, measured from its reading events.

    ``rate_hz`` is on the logger's row clock; with ``clock`` (the log, when it has a sample
    clock) ``physical_rate_hz`` is on the sensor board's, which counts the dropped packets. A
    ``rangefinder`` stream (a ToF sensor of the config, whatever its name) also gets its range
    status histogram and the rate of rows with any change.
    """
    t, v = stream.readings()
    physical = None
    if clock is not None and clock.clock_s is not None and t.size > 1:
        tp = clock.physical_time(t)
        physical = (t.size - 1) / float(tp[-1] - tp[0]) if tp[-1] > tp[0] else 0.0
    intervals = np.diff(t)
    if intervals.size:
        median = float(np.median(intervals))
        span = float(t[-1] - t[0])
        rate = (t.size - 1) / span if span > 0 else 0.0
        gaps = int(np.sum(intervals > GAP_FACTOR * median)) if median > 0 else 0
        max_int = float(intervals.max())
    else:
        median = max_int = rate = 0.0
        gaps = 0
    lo, hi = [], []
    for column in v.T:
        ok = column[np.isfinite(column)]
        lo.append(float(ok.min()) if ok.size else float("nan"))
        hi.append(float(ok.max()) if ok.size else float("nan"))
    status = None
    any_rate = None
    if rangefinder and stream.values.shape[1] >= 4:
        codes, counts = np.unique(v[:, 3][np.isfinite(v[:, 3])], return_counts=True)
        status = {str(int(c)): int(n) for c, n in zip(codes, counts)}
        # Rows where any column changed (ambient and signal update between distance readings).
        changed = stream.t_s[change_mask(stream.values) & np.any(stream.values != 0, axis=1)]
        span = float(changed[-1] - changed[0]) if changed.size > 1 else 0.0
        any_rate = (changed.size - 1) / span if span > 0 else None
    return StreamSummary(
        name=stream.name,
        rows=int(stream.values.shape[0]),
        readings=int(t.size),
        rate_hz=rate,
        physical_rate_hz=physical,
        median_interval_s=median,
        max_interval_s=max_int,
        gaps=gaps,
        nan_count=int(np.sum(~np.isfinite(stream.values))),
        minimum=lo,
        maximum=hi,
        columns=list(stream.columns),
        status_histogram=status,
        any_change_rate_hz=any_rate,
    )


def position_jumps(position_m: np.ndarray, jump_m: float = GT_JUMP_M) -> np.ndarray:
    """Row indices where the ground-truth position moves more than ``jump_m`` in one sample."""
    step = np.linalg.norm(np.diff(position_m[:, :2], axis=0), axis=1)
    with np.errstate(invalid="ignore"):
        return np.flatnonzero(step > jump_m) + 1


def summarize_log(log: SensorLog, tof_streams: Collection[str] = ()) -> LogSummary:
    """Summary of every stream and of the ground truth; ``tof_streams`` are the rangefinders' stream
    names (the config's ``tof.sensors``)."""
    dt = float(np.median(np.diff(log.t_s))) if log.n_samples > 1 else 0.0
    truth = None
    gt = log.ground_truth
    if gt is not None:
        finite = gt.valid_position()
        step = np.linalg.norm(np.diff(gt.position_m[:, :2], axis=0), axis=1)
        truth = TruthSummary(
            rows=int(gt.t_s.size),
            invalid_quaternion_rows=[int(i) for i in np.flatnonzero(~gt.valid_quaternion())],
            nonfinite_position_rows=int(np.sum(~finite)),
            position_jump_rows=[int(i) for i in position_jumps(gt.position_m)],
            max_step_m=float(np.nanmax(step)) if step.size and np.any(np.isfinite(step)) else 0.0,
        )
    return LogSummary(
        log=log.name,
        samples=log.n_samples,
        duration_s=log.duration_s,
        timebase_dt_s=dt,
        streams=[summarize_stream(s, log, rangefinder=s.name in tof_streams) for s in log.streams.values()],
        ground_truth=truth,
    )
