"""Accuracy and consistency of an estimate against ground truth. No plotting imports here.

Position RMSE is over every row with finite ground-truth position (as the course graded it);
yaw RMSE over rows whose ground-truth quaternion is valid, errors wrapped to (-180, 180] degrees.
Every figure says how many rows it used and how many it excluded, and why.

Consistency: NEES of the (x, y, yaw) estimate against ground truth, ``e^T P^-1 e`` with the
filter's own 3x3 covariance, whose mean is 3 and which stays below the chi-square 95% bound
(7.81) 95% of the time for a consistent filter; and NIS of each sensor's accepted updates,
``innovation^2 / S``, mean 1, 95% bound 3.84.
"""

from __future__ import annotations
import math

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from ..angles import wrap_deg, wrap_rad
from ..estimator.state import HEALTH, KIND_NAMES, REASON_NAMES, TOF, X, Y, YAW
from ..inspection import position_jumps
from ..log import GroundTruth

#: Rows (or row pairs) a long computation takes at a time, so that its temporaries stay a few MB.
_BLOCK_ROWS = 65536

#: Chi-square 95% bounds for 1 and 3 degrees of freedom.
CHI2_95_1DOF = 3.841458820694124
CHI2_95_3DOF = 7.814727903251178
#: Ground-truth yaw rate above which a row belongs to a turn [rad/s].
TURN_RATE_RADPS = 0.2
#: Ground-truth speed below which a row (not in a turn) counts as standing still [m/s].
STILL_SPEED_MPS = 0.02


@dataclass(frozen=True)
class Accuracy:
    """Headline accuracy figures of one run."""

    position_rmse_m: float
    yaw_rmse_deg: float
    max_position_error_m: float
    final_position_error_m: float
    position_samples: int
    yaw_samples: int
    excluded_position_rows: int
    excluded_yaw_rows: int
    yaw_frame_offset_deg: float = float("nan")
    yaw_aligned_rmse_deg: float = float("nan")
    yaw_aligned_max_deviation_deg: float = float("nan")
    rpe_yaw_rmse_deg: float = float("nan")
    yaw_std_after_start_deg: float = float("nan")
    yaw_nees_mean: float = float("nan")
    yaw_glitch_rows: int = 0
    yaw_aligned_max_deviation_clean_deg: float = float("nan")
    yaw_time_offset_s: float = float("nan")
    yaw_aligned_max_deviation_timed_deg: float = float("nan")
    yaw_aligned_max_deviation_clean_at_s: float = float("nan")

    def to_dict(self) -> dict:
        """Plain dict."""
        return asdict(self)


#: Rows this long after the first valid ground-truth row are "after the start" [s].
AFTER_START_S = 1.0


def position_error_m(X_est: np.ndarray, truth: GroundTruth) -> np.ndarray:
    """Euclidean x-y error per row (NaN where ground truth is not finite)."""
    d = X_est[:, [X, Y]] - truth.position_m[:, :2]
    return np.hypot(d[:, 0], d[:, 1])


def yaw_error_deg(X_est: np.ndarray, truth: GroundTruth) -> np.ndarray:
    """Wrapped yaw error per row in degrees (NaN where the quaternion is invalid)."""
    return wrap_deg(np.degrees(X_est[:, YAW] - truth.yaw_rad()))


def frame_offset_rad(yaw_error_rad: np.ndarray) -> float:
    """The best constant offset between an estimate's and the truth's heading frames [rad].

    The circular mean ``atan2(mean sin e, mean cos e)`` of the yaw errors ``e`` (non-finite ones
    skipped): the rotation evo's SE(2)/SO(2) alignment finds for the heading alone. NaN when no
    error is finite.
    """
    e = np.asarray(yaw_error_rad, dtype=float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return float("nan")
    return float(np.arctan2(np.mean(np.sin(e)), np.mean(np.cos(e))))


def aligned_yaw_error_deg(X_est: np.ndarray, truth: GroundTruth) -> tuple[np.ndarray, float]:
    """Yaw error per row after removing the best constant frame offset, and that offset [deg].

    A motion-capture rigid body's heading differs from the robot's sensor frame by a constant
    that changes between sessions and that no sensor sees; a blind start's frame differs from
    the arena's by its start heading's error. The fair measure of how well the filter tracks the
    heading is the error about that constant (:func:`frame_offset_rad`), wrapped to (-180, 180].
    """
    e = wrap_rad(X_est[:, YAW] - truth.yaw_rad())
    offset = frame_offset_rad(e)
    return np.degrees(wrap_rad(e - offset)), float(np.degrees(offset))


def start_frame_offset_rad(X_est: np.ndarray, truth: GroundTruth, start_s: float = AFTER_START_S) -> float:
    """The offset between the estimate's heading frame and the truth's: the circular mean of the
    yaw error over the first ``start_s`` seconds of valid ground truth [rad] (0 without any).

    No sensor sees it: about zero for a start from ground truth; for a blind or global start,
    whose frame its start heading defines, that heading's error.
    """
    e = wrap_rad(X_est[:, YAW] - truth.yaw_rad())
    ok = np.isfinite(e)
    if not ok.any():
        return 0.0
    t = np.asarray(truth.t_s, dtype=float)
    offset = frame_offset_rad(np.where(t <= t[np.argmax(ok)] + start_s, e, np.nan))
    return offset if math.isfinite(offset) else 0.0


def yaw_nees_in_start_frame(X_est: np.ndarray, P_est: np.ndarray, truth: GroundTruth,
                            start_s: float = AFTER_START_S) -> np.ndarray:
    """Yaw NEES per row in the start's frame: ``(e - e_0)^2 / P_yaw`` (NaN where truth is invalid).

    ``e`` is the wrapped yaw error and ``e_0`` its circular mean over the first ``start_s``
    seconds of valid ground truth: the offset between the estimate's frame and the truth's,
    which no sensor sees (about zero for a start from ground truth; the start heading's error for
    a blind start, whose frame its start heading defines); a mean, not the first row alone, so
    that one noisy motion-capture row does not set it. ``P_est`` is (N, 8, 8) or its diagonal
    (N, 8). Mean 1 for a consistent filter.
    """
    e = wrap_rad(X_est[:, YAW] - truth.yaw_rad())
    out = np.full(e.shape, np.nan)
    ok = np.isfinite(e)
    if not ok.any():
        return out
    var = P_est[:, YAW, YAW] if P_est.ndim == 3 else P_est[:, YAW]
    d = wrap_rad(e - start_frame_offset_rad(X_est, truth, start_s))
    with np.errstate(divide="ignore", invalid="ignore"):
        out[ok] = d[ok] ** 2 / var[ok]
    return out


#: A ground-truth yaw step this far from the median step around it is a motion-capture glitch [deg].
YAW_JUMP_DEG = 0.5
#: Steps (centred) over which the median yaw step, the body's rate, is taken: 5 steps, so only
#: excursions of at most 2 samples (10 ms) are spikes; a real bump lasts longer (the gyro, at
#: ~104 Hz, sees rate changes of up to 115 deg/s between readings on task2_2).
YAW_JUMP_WINDOW_ROWS = 5


def yaw_jumps(truth: GroundTruth, jump_deg: float = YAW_JUMP_DEG,
              window_rows: int = YAW_JUMP_WINDOW_ROWS) -> np.ndarray:
    """Row indices where the ground-truth yaw jumps: a one-sample step that the body's rate does not explain.

    The body's rate over a sample is taken as the median of the unwrapped yaw steps over
    ``window_rows`` rows centred on it. A median follows any monotone change of the steps (a rate
    ramping up, or switching abruptly, moves it exactly), so a step departs from it only where
    the steps are not monotone over ``window_rows`` steps: a spike of at most two samples. A
    spike of ``jump_deg`` in one 5 ms sample is a rate change of 100 deg/s and back within
    10 ms, which the wheeled body does not do and the gyro does not see (on the shared circuits
    the gyro's step over those samples agrees with the median, e.g. task2_2 at 15.2 s: the truth
    steps 2.1 deg, the gyro 0.48 deg); the motion capture's heading, which jitters and sometimes
    jumps then relaxes back over tens of ms, does. Rows whose quaternion is
    invalid are skipped (the steps are taken across them).
    """
    from scipy.ndimage import median_filter

    yaw = truth.yaw_rad()
    idx = np.flatnonzero(np.isfinite(yaw))
    if idx.size < 3:
        return np.zeros(0, dtype=int)
    step = np.diff(np.degrees(np.unwrap(yaw[idx])))
    rate = median_filter(step, size=min(window_rows, step.size), mode="nearest")
    return idx[1:][np.abs(step - rate) > jump_deg]


def yaw_glitch_rows(truth: GroundTruth, settle_rows: int = 10) -> np.ndarray:
    """Rows around ground-truth yaw glitches (:func:`yaw_jumps`), the yaw counterpart of :func:`glitch_rows`.

    The motion capture's heading jumps, then relaxes back over the next rows (or had lagged
    before the jump and catches up): the rows within ``settle_rows`` of each jump, on either
    side, are flagged, since the truth is wrong there, not the estimate.
    """
    mask = np.zeros(truth.t_s.size, dtype=bool)
    for j in yaw_jumps(truth):
        mask[max(0, j - settle_rows): j + settle_rows + 1] = True
    return mask


#: Time shifts of the ground truth searched for the timed deviation figure [s].
YAW_TIME_SHIFTS_S = np.arange(-0.050, 0.0501, 0.001)

#: Above this many rows, :func:`yaw_time_offset_s` ranks the shifts on every k-th row first (this
#: many rows) and scores only the best one and its neighbours on all rows (every real log is
#: shorter, at most 15k rows, and is searched exhaustively).
YAW_TIME_SCORE_ROWS = 50_000


def yaw_time_offset_s(X_est: np.ndarray, truth: GroundTruth, exclude: np.ndarray | None = None,
                      shifts_s: np.ndarray = YAW_TIME_SHIFTS_S,
                      score_rows: int | None = YAW_TIME_SCORE_ROWS) -> tuple[float, np.ndarray]:
    """The constant time shift of the ground truth's yaw that best fits the estimate, and the
    frame-aligned error with it applied [deg].

    The truth's unwrapped yaw is read ``shift`` later (linear interpolation over valid rows;
    ``shift < 0``: the estimate at ``t`` matches the truth at ``t + shift``, i.e. the estimate,
    or the IMU it integrates, is late by ``-shift``, or the motion capture's clock is early) and
    the shift minimising the frame-aligned RMSE over rows not in ``exclude`` is kept. In a
    turn at 105 deg/s a 10 ms shift is 1 deg. No sensor tells which clock is wrong, so the
    figure is reported beside, not instead of, the untimed one. NaN and NaNs without truth.

    A log of more than ``score_rows`` scored rows (``None``: no limit) is searched coarse to
    fine: every shift is ranked on every k-th row (``score_rows`` of them), then from the best
    one the search steps along ``shifts_s`` on all rows while the RMSE falls. The RMSE is a
    smooth function of the shift (the truth is interpolated linearly), so this finds the
    exhaustive search's shift (on a 1 h log in 6 full scorings instead of 101); the figures of
    the shift found are computed as the exhaustive search computes them, to the bit.
    """
    yaw = truth.yaw_rad()
    ok = np.isfinite(yaw)
    n = X_est.shape[0]
    if ok.sum() < 2:
        return float("nan"), np.full(n, np.nan)
    t = np.asarray(truth.t_s, dtype=float)
    t_ok, unwrapped = t[ok], np.unwrap(yaw[ok])
    # Only the scored rows are computed on: the same values in the same order as the whole
    # column with the others set to NaN (the mean and RMS skip those), so the same sums.
    rows = np.flatnonzero(ok if exclude is None else ok & ~exclude)
    t_rows = t[rows]
    yaw_est = np.asarray(X_est[rows, YAW], dtype=float)

    def aligned_error_deg(shift: float, tq: np.ndarray = t_rows, ye: np.ndarray = yaw_est) -> np.ndarray:
        e = wrap_rad(ye - np.interp(tq + shift, t_ok, unwrapped))
        return np.degrees(wrap_rad(e - frame_offset_rad(e)))

    shifts = [float(s) for s in shifts_s]
    # The error of the best shift scored so far on all rows (as _first_minimum ranks them), kept for
    # the output instead of computed again.
    kept: dict = {"i": None, "rms": np.inf, "error": None}

    def score(i: int) -> float:
        e = aligned_error_deg(shifts[i])
        rms = _rms(e)
        if rms < kept["rms"] or (rms == kept["rms"] and kept["i"] is not None and i < kept["i"]):
            kept.update(i=i, rms=rms, error=e)
        return rms

    scored: dict[int, float] = {}
    if score_rows is None or rows.size <= score_rows:
        for i in range(len(shifts)):
            scored[i] = score(i)
    else:
        every = np.arange(0, rows.size, -(-rows.size // score_rows))
        t_rows_every, yaw_est_every = t_rows[every], yaw_est[every]
        start = _first_minimum({i: _rms(aligned_error_deg(s, t_rows_every, yaw_est_every)) for i, s in enumerate(shifts)})
        start = 0 if start is None else start
        scored[start] = score(start)
        for step in (-1, 1):  # downhill on all rows, each way
            i = start
            while 0 <= i + step < len(shifts):
                scored[i + step] = score(i + step)
                if not scored[i + step] < scored[i]:
                    break
                i += step
    best = _first_minimum(scored)
    if best is None:
        return float("nan"), np.full(n, np.nan)
    out = np.full(n, np.nan)
    out[rows] = kept["error"] if kept["i"] == best else aligned_error_deg(shifts[best])
    return shifts[best], out


def _first_minimum(scores: dict[int, float]) -> int | None:
    """The lowest key of the smallest finite score (None if none is finite): what a scan in key
    order keeping only a strictly better score picks."""
    best, best_score = None, np.inf
    for i in sorted(scores):
        if scores[i] < best_score:
            best, best_score = i, scores[i]
    return best


@dataclass(frozen=True)
class DeviationEpisode:
    """A stretch of rows whose frame-aligned yaw error exceeds a limit (see :func:`yaw_deviation_episodes`).

    Attributes
    ----------
    start_s, end_s : float
        Row times of its first and last row over the limit.
    peak_s, peak_deg : float
        Row time and value (signed) of its largest error.
    """

    start_s: float
    end_s: float
    peak_s: float
    peak_deg: float


def yaw_deviation_episodes(aligned_deg: np.ndarray, t_s: np.ndarray, limit_deg: float = 1.0,
                           exclude: np.ndarray | None = None, start_s: float = AFTER_START_S,
                           gap_s: float = 0.1) -> list[DeviationEpisode]:
    """Where the frame-aligned yaw error (:func:`aligned_yaw_error_deg`) is over ``limit_deg``.

    Rows from ``start_s`` after the first finite one on and not in ``exclude`` (e.g.
    :func:`yaw_glitch_rows`) count; rows over the limit less than ``gap_s`` apart form one episode.
    The bar "within 1 degree of the run's own offset at every moment after the first second" is
    met exactly when this is empty; each episode's time says where to look.
    """
    a = np.asarray(aligned_deg, dtype=float)
    t = np.asarray(t_s, dtype=float)
    ok = np.isfinite(a)
    if not ok.any():
        return []
    keep = ok & (t >= t[np.argmax(ok)] + start_s)
    if exclude is not None:
        keep &= ~exclude
    idx = np.flatnonzero(keep & (np.abs(np.where(ok, a, 0.0)) > limit_deg))
    if idx.size == 0:
        return []
    out = []
    for run in np.split(idx, np.flatnonzero(np.diff(t[idx]) > gap_s) + 1):
        k = run[np.argmax(np.abs(a[run]))]
        out.append(DeviationEpisode(float(t[run[0]]), float(t[run[-1]]), float(t[k]), float(a[k])))
    return out


def _rms(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def accuracy(X_est: np.ndarray, truth: GroundTruth, P_est: np.ndarray | None = None) -> Accuracy:
    """Position and yaw RMSE, max and final position error; the frame-aligned yaw figures.

    ``yaw_aligned_rmse_deg`` is the RMSE of :func:`aligned_yaw_error_deg` (offset
    ``yaw_frame_offset_deg``), ``yaw_aligned_max_deviation_deg`` its largest magnitude from
    :data:`AFTER_START_S` after the first valid truth row on, ``rpe_yaw_rmse_deg`` the 1-s
    relative pose error's rotation part (:func:`rpe_se2`). With the estimate's covariance
    ``P_est`` ((N, 8, 8) or its diagonal (N, 8)): ``yaw_std_after_start_deg``, the yaw standard
    deviation at the first row :data:`AFTER_START_S` after the start, and ``yaw_nees_mean``, the
    mean of :func:`yaw_nees_in_start_frame`; NaN without it.

    The deviation bar counts the motion capture's heading glitches against the filter; beside
    the raw figure, ``yaw_aligned_max_deviation_clean_deg`` leaves out the
    ``yaw_glitch_rows`` rows of :func:`yaw_glitch_rows` (defined from the truth alone: a yaw
    step its own neighbours' rate does not explain), and
    ``yaw_aligned_max_deviation_timed_deg`` also reads the truth ``yaw_time_offset_s`` later
    (:func:`yaw_time_offset_s`, the constant time shift that fits best over the clean rows).
    ``yaw_aligned_max_deviation_clean_at_s`` is the row time of the clean figure's maximum (where
    to look; :func:`yaw_deviation_episodes` lists every stretch over a limit).
    """
    return _accuracy(X_est, truth, P_est, rpe_se2(X_est, truth, np.asarray(truth.t_s, dtype=float))[1])


def _accuracy(X_est: np.ndarray, truth: GroundTruth, P_est: np.ndarray | None, rpe_yaw: float) -> Accuracy:
    """:func:`accuracy` with its ``rpe_yaw_rmse_deg`` given (:func:`evaluate` has it from its own RPE)."""
    pe = position_error_m(X_est, truth)
    ye = yaw_error_deg(X_est, truth)
    pok = np.isfinite(pe)
    yok = np.isfinite(ye)
    pe_ok = pe[pok]
    aligned, offset = aligned_yaw_error_deg(X_est, truth)
    t = np.asarray(truth.t_s, dtype=float)
    after = yok & (t >= t[np.argmax(yok)] + AFTER_START_S) if yok.any() else yok
    ygl = yaw_glitch_rows(truth)
    shift_s, timed = yaw_time_offset_s(X_est, truth, exclude=ygl)
    yaw_std = nees_yaw = float("nan")
    if P_est is not None and after.any():
        var = P_est[:, YAW, YAW] if P_est.ndim == 3 else P_est[:, YAW]
        yaw_std = float(np.degrees(np.sqrt(var[np.argmax(after)])))
        n = yaw_nees_in_start_frame(X_est, P_est, truth)
        nees_yaw = float(np.mean(n[np.isfinite(n)])) if np.isfinite(n).any() else float("nan")
    return Accuracy(
        position_rmse_m=_rms(pe),
        yaw_rmse_deg=_rms(ye),
        max_position_error_m=float(pe_ok.max()) if pe_ok.size else float("nan"),
        final_position_error_m=float(pe_ok[-1]) if pe_ok.size else float("nan"),
        position_samples=int(pok.sum()),
        yaw_samples=int(yok.sum()),
        excluded_position_rows=int((~pok).sum()),
        excluded_yaw_rows=int((~yok).sum()),
        yaw_frame_offset_deg=offset,
        yaw_aligned_rmse_deg=_rms(aligned),
        yaw_aligned_max_deviation_deg=float(np.max(np.abs(aligned[after]))) if after.any() else float("nan"),
        rpe_yaw_rmse_deg=rpe_yaw,
        yaw_std_after_start_deg=yaw_std,
        yaw_nees_mean=nees_yaw,
        yaw_glitch_rows=int(ygl.sum()),
        yaw_aligned_max_deviation_clean_deg=_max_abs(aligned[after & ~ygl]),
        yaw_time_offset_s=shift_s,
        yaw_aligned_max_deviation_timed_deg=_max_abs(timed[after & ~ygl]),
        yaw_aligned_max_deviation_clean_at_s=_time_of_max_abs(aligned, after & ~ygl, t),
    )


def _time_of_max_abs(a: np.ndarray, rows: np.ndarray, t_s: np.ndarray) -> float:
    """Time of the largest finite ``|a|`` among ``rows`` (NaN if none)."""
    keep = rows & np.isfinite(a)
    if not keep.any():
        return float("nan")
    idx = np.flatnonzero(keep)
    return float(t_s[idx[np.argmax(np.abs(a[idx]))]])


def _max_abs(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.max(np.abs(a))) if a.size else float("nan")


def path_length_m(X_est: np.ndarray) -> float:
    """Length [m] of the polyline through an estimate's positions (``X_est`` N x 8, states as
    :mod:`arenaloc.estimator.state` orders them) or through positions N x 2 / N x 3 (x, y first,
    as ground truth's ``position_m``). Rows with a non-finite position are skipped, the path joined
    across them.

    The filter's path steps at every ToF update, so its length overstates the distance driven; the
    smoothed path's comes close to the truth's (see :mod:`arenaloc.estimator.smoother`).
    """
    a = np.asarray(X_est, dtype=float)
    xy = a[:, [X, Y]] if a.shape[1] > 3 else a[:, :2]
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T))) if xy.shape[0] > 1 else 0.0


@dataclass(frozen=True)
class SmoothedFigures:
    """A smoothed estimate's figures beside the filter's (``run --smooth``); :meth:`to_dict` is
    ``"smoothed"`` in ``run --json``.

    Attributes
    ----------
    runtime_s : float
        Wall time of the smoother (forward recording and backward pass), numba's compiles left
        out (:func:`arenaloc.compiling.compiled_clock`).
    path_length_m : float
        Length of the smoothed path (:func:`path_length_m`).
    accuracy : Accuracy or None
        Against ground truth, as the filter's; None without ground truth.
    nees_mean : float
        Mean NEES of (x, y, yaw) with the smoothed covariance (NaN without ground truth or full P).
    """

    runtime_s: float
    path_length_m: float
    accuracy: Accuracy | None = None
    nees_mean: float = float("nan")

    @classmethod
    def of(cls, X_est: np.ndarray, P_est: np.ndarray | None, runtime_s: float,
           truth: GroundTruth | None) -> SmoothedFigures:
        """The figures of a smoothed estimate (accuracy and NEES only where there is ground truth)."""
        if truth is None:
            return cls(runtime_s, path_length_m(X_est))
        n = nees(X_est, P_est, truth)
        return cls(runtime_s, path_length_m(X_est), accuracy(X_est, truth, P_est),
                   float(np.mean(n[np.isfinite(n)])) if np.isfinite(n).any() else float("nan"))

    def to_dict(self) -> dict:
        """``position_rmse_m``, ``yaw_rmse_deg``, ``max_position_error_m``, ``final_position_error_m`` (with
        ground truth), ``path_length_m``, ``runtime_s``."""
        out: dict = {}
        if self.accuracy is not None:
            a = self.accuracy
            out.update(position_rmse_m=a.position_rmse_m, yaw_rmse_deg=a.yaw_rmse_deg,
                       max_position_error_m=a.max_position_error_m, final_position_error_m=a.final_position_error_m)
        out.update(path_length_m=self.path_length_m, runtime_s=self.runtime_s)
        return out


def glitch_rows(truth: GroundTruth, settle_rows: int = 10) -> np.ndarray:
    """Rows around ground-truth position glitches (a jump of several cm in one sample).

    The motion-capture position sometimes lags, then jumps; the rows from ``settle_rows`` before
    each jump up to it are flagged, since the truth is wrong there, not the estimate.
    """
    mask = np.zeros(truth.t_s.size, dtype=bool)
    for j in position_jumps(truth.position_m):
        mask[max(0, j - settle_rows): j] = True
    return mask


def segment_labels(truth: GroundTruth, t_s: np.ndarray, smooth_rows: int = 21) -> np.ndarray:
    """Per row: 0 still, 1 straight, 2 turn (from ground-truth speed and yaw rate); -1 unknown."""
    from scipy.ndimage import uniform_filter1d

    ok = truth.valid_position() & truth.valid_quaternion()
    labels = np.full(t_s.size, -1)
    if ok.sum() < smooth_rows:
        return labels
    # Rows at a time already seen (a log with repeated timestamps) add nothing to a derivative
    # but a division by zero: leave them unlabelled.
    ok[1:] &= np.diff(t_s) > 0
    idx = np.flatnonzero(ok)
    if idx.size < smooth_rows:
        return labels
    tt = t_s[idx]
    pos = uniform_filter1d(truth.position_m[idx, :2], smooth_rows, axis=0)
    # Each axis's derivative alone (np.gradient's formula per element, as along axis 0 of both):
    # a 1 h log's whole-length temporaries are what this costs.
    speed = np.hypot(np.gradient(pos[:, 0], tt), np.gradient(pos[:, 1], tt))
    del pos
    rate = np.abs(np.gradient(uniform_filter1d(np.unwrap(truth.yaw_rad()[idx]), smooth_rows), tt))
    labels[idx] = np.where(rate > TURN_RATE_RADPS, 2, np.where(speed < STILL_SPEED_MPS, 0, 1))
    return labels


def rigid_fit(X_est: np.ndarray, truth: GroundTruth) -> tuple[float, float, float]:
    """The rotation (and shift) of the plane that best maps the true positions onto the estimated
    ones, least squares (Kabsch): its angle [deg], the position RMSE left after it [m], and the
    true path's RMS distance from its centroid [m] (a path much smaller than that says nothing
    about a turn); NaN with fewer than 3 rows of both."""
    d = np.column_stack([X_est[:, X], X_est[:, Y], truth.position_m[:, 0], truth.position_m[:, 1]])
    d = d[np.all(np.isfinite(d), axis=1)]
    if d.shape[0] < 3:
        return float("nan"), float("nan"), float("nan")
    est, tru = d[:, :2] - d[:, :2].mean(axis=0), d[:, 2:] - d[:, 2:].mean(axis=0)
    h = tru.T @ est
    angle = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = math.cos(angle), math.sin(angle)
    turned = tru @ np.array([[c, s], [-s, c]])
    return (math.degrees(angle), float(np.sqrt(np.mean(np.sum((est - turned) ** 2, axis=1)))),
            float(np.sqrt(np.mean(np.sum(tru ** 2, axis=1)))))


def nees(X_est: np.ndarray, P_est: np.ndarray, truth: GroundTruth, yaw_offset_rad: float = 0.0) -> np.ndarray:
    """NEES of (x, y, yaw) per row (NaN where ground truth is invalid or P is not full), the yaw
    error taken about ``yaw_offset_rad`` (:func:`start_frame_offset_rad`: what the covariance
    leaves out by design)."""
    out = np.full(X_est.shape[0], np.nan)
    if P_est is None or P_est.ndim != 3:
        return out
    e = np.column_stack([X_est[:, X] - truth.position_m[:, 0], X_est[:, Y] - truth.position_m[:, 1],
                         wrap_rad(X_est[:, YAW] - truth.yaw_rad() - yaw_offset_rad)])
    ok = np.all(np.isfinite(e), axis=1)
    # x, y and yaw are every third state: their 3 x 3 block is a strided view, gathered by one
    # index on the rows (an index per element is far slower on a long log).
    xy_yaw = slice(X, YAW + 1, Y - X)
    for i in range(0, X_est.shape[0], _BLOCK_ROWS):  # a 1 h log's 3 x 3 blocks and solve's copies stay a few MB
        rows = np.flatnonzero(ok[i:i + _BLOCK_ROWS]) + i
        ei = e[rows]
        out[rows] = np.einsum("ni,ni->n", ei, np.linalg.solve(P_est[rows, xy_yaw, xy_yaw], ei[:, :, None])[:, :, 0])
    return out


def rpe_se2(X_est: np.ndarray, truth: GroundTruth, t_s: np.ndarray, delta_s: float = 1.0) -> tuple[float, float, int]:
    """Relative pose error over ``delta_s`` in SE(2): translation RMSE [m], rotation RMSE [deg], pairs.

    For each pair of rows (i, j) ``delta_s`` apart, the estimated and true relative motions
    ``T_i^-1 T_j`` are compared: ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` (evo's definition, in 2D).
    """
    yaw_t = truth.yaw_rad()
    ok = truth.valid_position() & np.isfinite(yaw_t)
    j = np.searchsorted(t_s, t_s + delta_s)
    valid = (j < t_s.size)
    i = np.flatnonzero(valid)
    j = j[valid]
    keep = ok[i] & ok[j]
    i, j = i[keep], j[keep]
    if i.size == 0:
        return float("nan"), float("nan"), 0

    def rel(x, y, yaw, i, j):
        dx, dy = x[j] - x[i], y[j] - y[i]
        c, s = np.cos(yaw[i]), np.sin(yaw[i])
        return c * dx + s * dy, -s * dx + c * dy, yaw[j] - yaw[i]

    # Each pair's squared errors, formed a block of pairs at a time (a long log's dozen whole-length
    # temporaries would otherwise be held at once), then averaged over all pairs at once: the same sums.
    translation2, rotation2 = np.empty(i.size), np.empty(i.size)
    for a in range(0, i.size, _BLOCK_ROWS):
        ib, jb = i[a:a + _BLOCK_ROWS], j[a:a + _BLOCK_ROWS]
        ex, ey, eyaw = rel(X_est[:, X], X_est[:, Y], X_est[:, YAW], ib, jb)
        gx, gy, gyaw = rel(truth.position_m[:, 0], truth.position_m[:, 1], yaw_t, ib, jb)
        # E = G^-1 P for the relative motions G (truth) and P (estimate).
        c, s = np.cos(gyaw), np.sin(gyaw)
        tx = c * (ex - gx) + s * (ey - gy)
        ty = -s * (ex - gx) + c * (ey - gy)
        translation2[a:a + ib.size] = tx**2 + ty**2
        rotation2[a:a + ib.size] = np.degrees(wrap_rad(eyaw - gyaw)) ** 2
    return float(np.sqrt(np.mean(translation2))), float(np.sqrt(np.mean(rotation2))), int(i.size)


@dataclass(frozen=True)
class SensorStats:
    """Acceptance of one sensor's readings and consistency of its accepted innovations.

    ``sensor`` is its name (a rangefinder's configured stream name), ``kind`` the kind of sensor
    (``tof``, ``gyro``, ``accel``, ...)."""

    sensor: str
    readings: int
    accepted: int
    rejected: dict[str, int]
    nis_mean: float
    nis_within_95: float
    kind: str = ""


@dataclass(frozen=True)
class Evaluation:
    """Everything the report shows about one run."""

    accuracy: Accuracy
    position_error_mean_m: list[float]
    position_error_std_m: list[float]
    yaw_error_mean_deg: float
    yaw_error_std_deg: float
    glitch_rows: int
    position_rmse_without_glitches_m: float
    ape_translation_rmse_m: float
    ape_rotation_rmse_deg: float
    rpe_translation_rmse_m: float
    rpe_rotation_rmse_deg: float
    rpe_delta_s: float
    rpe_pairs: int
    segment_rmse_m: dict[str, float]
    segment_rows: dict[str, int]
    nees_mean: float
    nees_within_95: float
    nees_rows: int
    sensors: list[SensorStats] = field(default_factory=list)
    #: The NEES mean with the yaw error about the start frame (:func:`start_frame_offset_rad`):
    #: what the consistency flag judges (a blind start's heading error is outside its covariance).
    nees_start_frame_mean: float = float("nan")
    #: That start frame's offset [deg].
    start_frame_offset_deg: float = float("nan")
    #: The rigid motion of the plane that best maps the true path onto the estimate
    #: (:func:`rigid_fit`): its turn [deg], and the position RMSE left after it [m]. A path that is
    #: ground truth turned by 90 or 180 deg is an image under the arena's symmetry.
    rigid_turn_deg: float = float("nan")
    rigid_residual_m: float = float("nan")
    #: The true path's RMS distance from its centroid [m] (a turn of a path in place shows nothing).
    rigid_path_radius_m: float = float("nan")

    def to_dict(self) -> dict:
        """Plain JSON-ready dict."""
        return asdict(self)


def sensor_name(kind: int, sensor: int, tof_names: Sequence[str] = ()) -> str:
    """A ToF sensor's name (``tof_names[sensor]``, or ``tof1``.. when not given), the kind name
    otherwise (``accel`` for both axes)."""
    if kind != TOF:
        return KIND_NAMES[kind]
    return tof_names[sensor] if 0 <= sensor < len(tof_names) else f"tof{sensor + 1}"


def sensor_stats(diagnostics: dict[str, np.ndarray], tof_names: Sequence[str] = ()) -> list[SensorStats]:
    """Per-sensor counts by reason and NIS of the accepted updates (ToF sensors named by
    ``tof_names``, see :func:`sensor_name`)."""
    keep = diagnostics["kind"] != HEALTH  # health events are not readings (see divergence_episodes)
    if not keep.all():  # copied only when there are some: a long log's diagnostics are large
        diagnostics = {k: v[keep] for k, v in diagnostics.items()}
    kind, sensor, reason = diagnostics["kind"], diagnostics["sensor"], diagnostics["reason"]
    # Name each distinct (kind, sensor) once, not each of a 1 h log's million readings: one key
    # per pair, its few values found by counting (not by sorting a million keys).
    key = np.where(kind == TOF, sensor, 0).astype(np.int64)
    key += kind.astype(np.int64) * (int(key.max(initial=0)) + 1)
    keys = np.flatnonzero(np.bincount(key)) if key.size and key.min() >= 0 else np.unique(key)
    first = np.array([np.argmax(key == k) for k in keys], dtype=np.int64)
    pair_names = [sensor_name(int(kind[i]), int(sensor[i]), tof_names) for i in first]
    kind_of = {name: KIND_NAMES[int(kind[i])] for name, i in zip(pair_names, first)}
    by_name: dict[str, list[int]] = {}
    for j in np.argsort(first, kind="stable"):  # in order of each name's first reading
        by_name.setdefault(pair_names[j], []).append(int(j))
    out = []
    for name, group in by_name.items():
        m = np.isin(key, keys[group])
        acc = m & (reason == 0)
        z, h, S = diagnostics["z"][acc], diagnostics["h"][acc], diagnostics["S"][acc]
        ok = np.isfinite(S) & (S > 0) & np.isfinite(h)
        nis = (z[ok] - h[ok]) ** 2 / S[ok]
        counts = np.bincount(reason[m], minlength=len(REASON_NAMES))
        rejected = {REASON_NAMES[r]: int(counts[r]) for r in np.flatnonzero(counts) if r != 0}
        out.append(SensorStats(name, int(m.sum()), int(acc.sum()), rejected,
                               float(nis.mean()) if nis.size else float("nan"),
                               float(np.mean(nis <= CHI2_95_1DOF)) if nis.size else float("nan"),
                               kind_of[name]))
    return out


def evaluate(X_est: np.ndarray, P_est: np.ndarray | None, truth: GroundTruth, t_s: np.ndarray,
             diagnostics: dict[str, np.ndarray] | None = None, rpe_delta_s: float = 1.0,
             tof_names: Sequence[str] = ()) -> Evaluation:
    """All metrics of one run against ground truth (ToF sensors named by ``tof_names``)."""
    rpe_t, rpe_r, pairs = rpe_se2(X_est, truth, t_s, rpe_delta_s)
    # accuracy's 1 s RPE is this one when the rows are the truth's (as every reader makes them):
    # not computed twice (it is one of the dearer metrics on a long log).
    same_rpe = rpe_delta_s == 1.0 and (t_s is truth.t_s or np.array_equal(t_s, truth.t_s))
    acc = _accuracy(X_est, truth, P_est, rpe_r if same_rpe else rpe_se2(X_est, truth, np.asarray(truth.t_s, dtype=float))[1])
    labels = segment_labels(truth, t_s)  # first: its temporaries are the largest
    d = X_est[:, [X, Y]] - truth.position_m[:, :2]
    ye = yaw_error_deg(X_est, truth)
    pe = position_error_m(X_est, truth)
    glitch = glitch_rows(truth)
    names = {0: "still", 1: "straight", 2: "turn"}
    n = nees(X_est, P_est, truth)
    nok = np.isfinite(n)
    frame = start_frame_offset_rad(X_est, truth)
    n_frame = nees(X_est, P_est, truth, frame) if frame != 0.0 else n
    fok = np.isfinite(n_frame)
    turn_deg, turn_residual_m, path_radius_m = rigid_fit(X_est, truth)
    finite = np.all(np.isfinite(d), axis=1)
    return Evaluation(
        accuracy=acc,
        position_error_mean_m=[float(v) for v in d[finite].mean(axis=0)] if finite.any() else [np.nan, np.nan],
        position_error_std_m=[float(v) for v in d[finite].std(axis=0)] if finite.any() else [np.nan, np.nan],
        yaw_error_mean_deg=float(np.nanmean(ye)) if np.isfinite(ye).any() else float("nan"),
        yaw_error_std_deg=float(np.nanstd(ye)) if np.isfinite(ye).any() else float("nan"),
        glitch_rows=int(glitch.sum()),
        position_rmse_without_glitches_m=_rms(np.where(glitch, np.nan, pe)),
        ape_translation_rmse_m=acc.position_rmse_m,
        ape_rotation_rmse_deg=acc.yaw_rmse_deg,
        rpe_translation_rmse_m=rpe_t,
        rpe_rotation_rmse_deg=rpe_r,
        rpe_delta_s=rpe_delta_s,
        rpe_pairs=pairs,
        segment_rmse_m={names[k]: _rms(pe[labels == k]) for k in names},
        segment_rows={names[k]: int(np.sum(labels == k)) for k in names},
        nees_mean=float(n[nok].mean()) if nok.any() else float("nan"),
        nees_within_95=float(np.mean(n[nok] <= CHI2_95_3DOF)) if nok.any() else float("nan"),
        nees_rows=int(nok.sum()),
        sensors=sensor_stats(diagnostics, tof_names) if diagnostics is not None else [],
        nees_start_frame_mean=float(n_frame[fok].mean()) if fok.any() else float("nan"),
        start_frame_offset_deg=math.degrees(frame),
        rigid_turn_deg=turn_deg,
        rigid_residual_m=turn_residual_m,
        rigid_path_radius_m=path_radius_m,
    )
