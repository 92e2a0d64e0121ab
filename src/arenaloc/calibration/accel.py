"""Accelerometer: gravity axis, body forward and left axes and signs, rest biases and noise.

The board reads specific force: standing still, the axis pointing up reads +g. Forward and left
come from driving, by correlating the two horizontal columns with the ground-truth acceleration
rotated into the body frame (both low-passed at 2 Hz, on physical time). The sign of the left
axis is also implied by a right-handed board frame (left = up x forward); when the driving has
too little sideways acceleration to tell, that rule decides.

The mounting yaw and the noise while driving are measured from the same samples
(:func:`driving_samples`): per log, the forward and left readings while driving (ground-truth
speed above :data:`DRIVING_SPEED_MPS`), beside the ground truth's body acceleration at their
times (low-passed at 2 Hz), turned into the rangefinders' frame by the log's fitted heading
offset (left in the ground truth's heading frame for a log the rangefinder fit gives none),
each log's mean removed (the bias). Only readings where the ground truth is valid
count, and clear of its gaps by :data:`TRUTH_GAP_MARGIN_S`: across a gap the truth is
interpolated, and the 2 Hz acceleration near one is built from that interpolation.

The board's mounting yaw is the heading of its forward axis in the rangefinders' frame (the
frame their angles are in, which holds one sensor at its nominal angle, so it need not be the
board's): the rotation that best maps that acceleration onto the readings, a two-dimensional
Procrustes fit ``atan2`` of the summed cross and dot products (Umeyama 1991, IEEE TPAMI 13(4)),
with the readings low-passed at 2 Hz as well: the vibration above it, uncorrelated with the
acceleration, would only scatter the sums. A board turned against that frame reads part of every
forward acceleration on its left axis; a filter that assumes it aligned drifts in velocity at
every start and stop.

Biases are in the config's convention: ``bias_forward = mean(forward_sign * column[forward_axis])``
over a stationary segment (it holds the tilt's share of gravity as well as the sensor offset).

The noise the filter needs is the reading's spread about the acceleration its state can follow,
while driving: motor and wheel vibration, far above the sensor's noise at rest. It is the RMS of
each reading minus the ground-truth body acceleration at the reading's time (low-passed at 2 Hz,
the bandwidth of the filter's acceleration state, whose correlation time is
``process.accel_damping_tau_s``) turned onto the board's axes as the filter's model turns it
(each log's heading offset, then the mounting yaw the profile carries: the fitted one, else the
base profile's), over the samples of every log with ground truth. A log without a heading
offset is turned by the rotation fitted to it alone (its offset and the mounting yaw together:
nothing else tells them apart for it). Measured without that rotation, a board turned 12
degrees would add about a fifth of the driving acceleration to the noise (``2 sin(6 deg)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from collections.abc import Callable, Iterator

from ..angles import wrap_rad
from ..log import SensorLog
from .common import (AxisEstimate, Estimate, GRID_DT_S, Truth, block_standard_error, in_segment, join_sources,
                     lowpass, motion, truth)

#: Ground-truth speed above which a row counts as driving, for the noise while driving [m/s].
DRIVING_SPEED_MPS = 0.05
#: Fewest driving readings for a noise while driving.
MIN_DRIVING_READINGS = 500
#: Readings this close to a stretch the ground truth has no valid row in (beyond
#: :meth:`~arenaloc.calibration.common.Truth.valid_at`'s tolerance) are not compared with it [s]:
#: its 2 Hz acceleration is built from the interpolation across the gap there (a 1 s gap while
#: driving: 0.4-0.8 m/s^2 off at its edges, below 0.02 m/s^2 from 0.5 s on).
TRUTH_GAP_MARGIN_S = 0.5

#: Below this correlation the driving data does not tell the left axis's sign.
MIN_LEFT_CORRELATION = 0.5
#: Logs whose ground-truth body acceleration varies less than this [m/s^2] are not driving.
MIN_ACCEL_STD_MPS2 = 0.05


@dataclass(frozen=True, eq=False)
class AccelCalibration:
    """Everything calibrated about the accelerometer."""

    gravity_axis: AxisEstimate
    gravity: Estimate
    forward: AxisEstimate
    left: AxisEstimate
    bias_forward: Estimate
    bias_left: Estimate
    noise_forward: Estimate
    noise_left: Estimate
    handedness_consistent: bool
    bias_repeatability: tuple[Estimate, ...] = ()
    #: The noise of one reading while driving (see the module docstring), or None without driving
    #: logs with ground truth (then the profile keeps the base's ``noise_mps2``).
    noise_driving: Estimate | None = None
    #: The board's mounting yaw in the rangefinders' frame [deg] (:func:`mount_yaw`), or None when
    #: the logs do not give it (then the profile keeps the base's ``mount_yaw_deg``).
    mount_yaw: Estimate | None = None

    def config_values(self) -> dict:
        """The ``[accel]`` keys calibration sets: axes, signs, rest biases, ``noise_mps2`` when
        the noise while driving was measured and ``mount_yaw_deg`` when the mounting yaw was."""
        out: dict = {}
        if self.noise_driving is not None:
            out["noise_mps2"] = float(self.noise_driving.value)
        if self.mount_yaw is not None:
            out["mount_yaw_deg"] = float(self.mount_yaw.value)
        if self.forward.n > 0:
            out.update(forward_axis=int(self.forward.axis), forward_sign=int(self.forward.sign),
                       left_axis=int(self.left.axis), left_sign=int(self.left.sign))
        out.update(bias_forward_mps2=float(self.bias_forward.value), bias_left_mps2=float(self.bias_left.value))
        return out

    def to_dict(self) -> dict:
        """JSON-ready dict."""
        return {"gravity_axis": self.gravity_axis.to_dict(), "gravity_mps2": self.gravity.to_dict(),
                "forward": self.forward.to_dict(), "left": self.left.to_dict(),
                "bias_forward_mps2": self.bias_forward.to_dict(), "bias_left_mps2": self.bias_left.to_dict(),
                "noise_forward_mps2": self.noise_forward.to_dict(), "noise_left_mps2": self.noise_left.to_dict(),
                "noise_driving_mps2": None if self.noise_driving is None else self.noise_driving.to_dict(),
                "mount_yaw_deg": None if self.mount_yaw is None else self.mount_yaw.to_dict(),
                "handedness_consistent": self.handedness_consistent,
                "bias_repeatability": [e.to_dict() for e in self.bias_repeatability]}


def _readings(log: SensorLog) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = log.stream("accel")
    t, v = a.readings()
    return t, log.physical_time(t), v


def gravity_axis(log: SensorLog, segment: tuple[float, float]) -> tuple[AxisEstimate, Estimate]:
    """The column with the largest mean magnitude while still, its sign, and |g| as read."""
    t, tp, v = _readings(log)
    m = in_segment(t, segment) & np.all(np.isfinite(v), axis=1)
    mean = v[m].mean(axis=0)
    k = int(np.argmax(np.abs(mean)))
    sign = 1 if mean[k] > 0 else -1
    g = np.linalg.norm(v[m], axis=1)
    ax = AxisEstimate(k, sign, float(abs(mean[k])), tuple(float(x) for x in mean), int(m.sum()), log.name,
                      "largest mean magnitude while still (reads +g on the up axis)")
    return ax, Estimate(float(np.mean(g)), block_standard_error(g, tp[m]), int(m.sum()), log.name, segment, "m/s^2",
                        "mean norm of the specific force while still")


def body_correlations(log: SensorLog, columns: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, int] | None:
    """Mean-removed, low-passed accelerometer columns and ground-truth body acceleration on a grid.

    Returns ``(columns stacked (M, k), [a_fwd, a_left] (M, 2), n readings)`` trimmed by 1 s at
    each end, or None without ground truth or driving.
    """
    tr = truth(log)
    if tr is None or log.stream("accel") is None:
        return None
    mo = motion(tr)
    _, tp, v = _readings(log)
    ok = tr.valid_at(tp) & np.all(np.isfinite(v), axis=1)
    if ok.sum() < 100:
        return None
    edge = int(1.0 / GRID_DT_S)
    if mo.t.size <= 2 * edge + 10:
        return None
    cols = np.column_stack([np.interp(mo.t, tp[ok], v[ok, k]) for k in columns])
    cols = lowpass(cols, GRID_DT_S, 2.0)[edge:-edge]
    ref = np.column_stack([mo.a_fwd, mo.a_left])[edge:-edge]
    if np.std(np.hypot(ref[:, 0], ref[:, 1])) < MIN_ACCEL_STD_MPS2:
        return None
    return cols - cols.mean(axis=0), ref - ref.mean(axis=0), int(ok.sum())


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sum(a * b) / math.sqrt(np.sum(a * a) * np.sum(b * b)))


def horizontal_axes(logs: list[SensorLog], up: AxisEstimate,
                    fallback: tuple[int, int, int, int] | None = None) -> tuple[AxisEstimate, AxisEstimate, bool]:
    """Forward and left axes and signs from driving against ground truth.

    Pooled over every driving log with ground truth. ``fallback`` = ``(forward_axis,
    forward_sign, left_axis, left_sign)`` is returned (marked as such) when no log qualifies.
    """
    horiz = tuple(k for k in range(3) if k != up.axis)
    cols, refs, names, n = [], [], [], 0
    for log in logs:
        r = body_correlations(log, horiz)
        if r is None:
            continue
        cols.append(r[0])
        refs.append(r[1])
        names.append(log.name)
        n += r[2]
    if not cols:
        if fallback is None:
            raise ValueError("no driving log with ground truth to find the forward axis from")
        fa, fs, la, ls = fallback
        return (AxisEstimate(fa, fs, math.nan, (), 0, "", "not calibrated (no driving log with ground truth)"),
                AxisEstimate(la, ls, math.nan, (), 0, "", "not calibrated (no driving log with ground truth)"), True)
    C, R = np.vstack(cols), np.vstack(refs)
    cf = [_corr(C[:, i], R[:, 0]) for i in range(2)]
    cl = [_corr(C[:, i], R[:, 1]) for i in range(2)]
    i = 0 if abs(cf[0]) >= abs(cf[1]) else 1
    j = 1 - i
    f_axis, l_axis = horiz[i], horiz[j]
    f_sign = 1 if cf[i] > 0 else -1
    # Right-handed board: left = up x forward.
    e = np.eye(3)
    left_vec = np.cross(up.sign * e[up.axis], f_sign * e[f_axis])
    rh_sign = int(np.sign(left_vec[l_axis]))
    corr_sign = 1 if cl[j] > 0 else -1
    if abs(cl[j]) >= MIN_LEFT_CORRELATION:
        l_sign, l_method = corr_sign, "correlation with ground-truth left acceleration"
    else:
        l_sign, l_method = rh_sign, "right-handed frame (left = up x forward); correlation too weak"
    src = join_sources(names)
    full = lambda c: tuple(float(c[horiz.index(k)]) if k in horiz else math.nan for k in range(3))  # noqa: E731
    fwd = AxisEstimate(f_axis, f_sign, float(abs(cf[i])), full(cf), n, src,
                       "correlation with ground-truth forward acceleration")
    left = AxisEstimate(l_axis, l_sign, float(abs(cl[j])), full(cl), n, src, l_method)
    return fwd, left, rh_sign == l_sign


def rest_bias_noise(log: SensorLog, segment: tuple[float, float], axis: int, sign: int) -> tuple[Estimate, Estimate]:
    """Mean and std of ``sign * column[axis]`` over a stationary segment."""
    t, tp, v = _readings(log)
    m = in_segment(t, segment) & np.isfinite(v[:, axis])
    x = sign * v[m, axis]
    n = int(x.size)
    sd = float(np.std(x, ddof=1))
    return (Estimate(float(np.mean(x)), block_standard_error(x, tp[m]), n, log.name, segment, "m/s^2",
                     "mean over stationary segment (1 s block standard error)"),
            Estimate(sd, sd / math.sqrt(2.0 * (n - 1)), n, log.name, segment, "m/s^2",
                     "std of readings over stationary segment"))


def repeatability(records: list[tuple[SensorLog, tuple[float, float]]], axis: int, sign: int,
                  name: str) -> Estimate | None:
    """Scatter of the rest bias of ``sign * column[axis]`` over many stationary segments.

    Each segment's mean is one sample; the spread (std, weighted by duration) is how far the
    bias moves between rest positions (floor tilt) and power-ups.
    """
    means, w, names = [], [], []
    for log, seg in records:
        t, _, v = _readings(log)
        m = in_segment(t, seg) & np.isfinite(v[:, axis])
        if m.sum() < 20:
            continue
        means.append(float(np.mean(sign * v[m, axis])))
        w.append(seg[1] - seg[0])
        names.append(log.name)
    if len(means) < 2:
        return None
    means, w = np.array(means), np.array(w)
    mu = float(np.average(means, weights=w))
    sd = float(math.sqrt(np.average((means - mu) ** 2, weights=w) * len(means) / (len(means) - 1)))
    return Estimate(mu, sd, len(means), join_sources(names), None, "m/s^2",
                    f"{name}: duration-weighted mean and std over {len(means)} stationary segments")


@dataclass(frozen=True, eq=False)
class DrivingSamples:
    """One log's accelerometer readings while driving, beside the ground truth's acceleration at
    their times (:func:`driving_samples`).

    Attributes
    ----------
    log_name : str
        The log they come from.
    t_phys : ndarray (n,)
        Physical times of the readings [s].
    readings : ndarray (n, 2)
        ``forward.sign * column[forward.axis]`` and ``left.sign * column[left.axis]``, as read,
        the log's mean removed [m/s^2].
    readings_2hz : ndarray (n, 2)
        The same readings low-passed at 2 Hz (on the ground truth's grid, over every finite
        reading, then taken at these times), the log's mean removed [m/s^2].
    truth : ndarray (n, 2)
        The ground truth's acceleration at those times, low-passed at 2 Hz, forward and left in
        the frame the heading offset names (the ground truth's heading turned by it), the log's
        mean removed [m/s^2].
    in_frame : bool
        Whether ``truth`` is in the sensors' frame; False for a log without a heading offset
        (then it is in the ground truth's own heading frame, and the rotation from there onto
        the board is only known as fitted to the log: :func:`_own_rotation_rad`).
    """

    log_name: str
    t_phys: np.ndarray
    readings: np.ndarray
    readings_2hz: np.ndarray
    truth: np.ndarray
    in_frame: bool = True


def _turned(xy: np.ndarray, angle_rad: float) -> np.ndarray:
    """Forward and left components (n, 2) of planar vectors in a frame turned by ``angle_rad``
    against the one they are given in: ``R(-angle) xy``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.column_stack([c * xy[:, 0] + s * xy[:, 1], -s * xy[:, 0] + c * xy[:, 1]])


def _clear_of_gaps(tr: Truth, grid: np.ndarray, t_phys: np.ndarray) -> np.ndarray:
    """Times near a valid ground-truth row (:meth:`~arenaloc.calibration.common.Truth.valid_at`)
    and at least :data:`TRUTH_GAP_MARGIN_S` from every ``grid`` time that is not."""
    gap = (~tr.valid_at(grid)).astype(float)
    if gap.any():
        width = int(round(TRUTH_GAP_MARGIN_S / GRID_DT_S))
        gap = np.convolve(gap, np.ones(2 * width + 1), "same")
    return tr.valid_at(t_phys) & (np.interp(t_phys, grid, gap) == 0.0)


def driving_samples(logs: list[SensorLog], forward: AxisEstimate, left: AxisEstimate,
                    frame_offset_rad: Callable[[str], float | None] | None = None) -> Iterator[DrivingSamples]:
    """Per log, the readings the mounting yaw and the noise while driving are measured from
    (module docstring): the forward and left readings and the ground truth's body acceleration
    at their times (2 Hz), turned into the sensors' frame by the log's heading offset
    ``frame_offset_rad(name)`` (the sensors' frame against the ground truth's heading; None: the
    ground truth's own heading frame), at readings near a valid ground-truth row
    (:meth:`~arenaloc.calibration.common.Truth.valid_at`: across a glitch the truth is only
    interpolated) and :data:`TRUTH_GAP_MARGIN_S` clear of any stretch without one (where the
    2 Hz acceleration is still built from that interpolation), while the ground truth moves
    faster than :data:`DRIVING_SPEED_MPS`, each log's mean removed (the bias, and the tilt's
    share of gravity).

    A log whose offset is None (outside the rangefinder fit, e.g. without ToF readings) comes in
    the ground truth's own heading frame, marked ``in_frame=False``. Logs without ground truth or
    accelerometer, or with fewer than two such readings, are skipped.
    """
    for log in logs:
        tr = truth(log)
        offset = 0.0 if frame_offset_rad is None else frame_offset_rad(log.name)
        if tr is None or log.stream("accel") is None:
            continue
        mo = motion(tr)
        _, tp, v = _readings(log)
        finite = np.all(np.isfinite(v), axis=1)
        ok = finite & _clear_of_gaps(tr, mo.t, tp) & (tp >= mo.t[0]) & (tp <= mo.t[-1])
        ok &= np.interp(tp, mo.t, mo.speed) > DRIVING_SPEED_MPS
        if ok.sum() < 2:
            continue
        read = np.column_stack([axis.sign * v[:, axis.axis] for axis in (forward, left)])
        smooth = lowpass(np.column_stack([np.interp(mo.t, tp[finite], x[finite]) for x in read.T]), GRID_DT_S, 2.0)
        tp, read = tp[ok], read[ok]
        smooth = np.column_stack([np.interp(tp, mo.t, x) for x in smooth.T])
        ref = _turned(np.column_stack([np.interp(tp, mo.t, mo.a_fwd), np.interp(tp, mo.t, mo.a_left)]),
                      0.0 if offset is None else offset)
        yield DrivingSamples(log.name, tp, read - read.mean(axis=0), smooth - smooth.mean(axis=0),
                             ref - ref.mean(axis=0), offset is not None)


def _procrustes(samples: DrivingSamples) -> tuple[float, float]:
    """Summed dot and cross products of the ground truth's acceleration and the low-passed
    readings: the rotation taking one onto the other is ``-atan2(cross, dot)``."""
    a, m = samples.truth, samples.readings_2hz
    return (float(np.sum(a[:, 0] * m[:, 0] + a[:, 1] * m[:, 1])),
            float(np.sum(a[:, 0] * m[:, 1] - a[:, 1] * m[:, 0])))


def _own_rotation_rad(samples: DrivingSamples) -> float:
    """The Procrustes rotation of one log's ground-truth acceleration onto its readings."""
    dot, cross = _procrustes(samples)
    return -math.atan2(cross, dot)


def _drives(samples: DrivingSamples) -> bool:
    """Enough driving, with an acceleration that varies, to tell a rotation from one log."""
    return (samples.t_phys.size >= MIN_DRIVING_READINGS
            and math.hypot(*np.std(samples.truth, axis=0)) >= MIN_ACCEL_STD_MPS2)


def _mount_yaw(samples: list[DrivingSamples]) -> Estimate | None:
    """:func:`mount_yaw` of samples already taken in the rangefinders' frame."""
    dot = cross = 0.0
    angles, names = [], []
    for smp in samples:
        if not (smp.in_frame and _drives(smp)):
            continue
        d, x = _procrustes(smp)
        dot, cross = dot + d, cross + x
        angles.append(-math.atan2(x, d))
        names.append(smp.log_name)
    if len(angles) < 2:
        return None
    value = -math.atan2(cross, dot)
    spread = wrap_rad(np.array(angles) - value)
    return Estimate(math.degrees(value), math.degrees(float(np.std(spread, ddof=1)) / math.sqrt(len(angles))),
                    len(angles), join_sources(names), None, "deg",
                    "rotation of the ground-truth acceleration (in the rangefinders' frame) onto the readings, "
                    "2 Hz, driving (Procrustes)")


def _pooled_rotation_rad(samples: list[DrivingSamples]) -> float:
    """The pooled Procrustes rotation over the logs in the sensors' frame that drive (0 when none
    does)."""
    sums = [_procrustes(smp) for smp in samples if smp.in_frame and _drives(smp)]
    if not sums:
        return 0.0
    return -math.atan2(sum(x for _, x in sums), sum(d for d, _ in sums))


def _driving_noise(samples: list[DrivingSamples], mount_yaw_rad: float) -> Estimate | None:
    """:func:`driving_noise` of samples, the ground truth turned onto the board by ``mount_yaw_rad``
    (samples in the sensors' frame) or by the rotation fitted to the log (samples without a
    heading offset)."""
    turns = [mount_yaw_rad if smp.in_frame else _own_rotation_rad(smp) for smp in samples]
    r = np.concatenate([(smp.readings - _turned(smp.truth, turn)).T.ravel() for smp, turn in zip(samples, turns)]
                       if samples else [np.zeros(0)])
    if r.size < 2 * MIN_DRIVING_READINGS:
        return None
    rms = float(np.sqrt(np.mean(r**2)))
    # The spread of an RMS from n readings that vibration correlates over about GRID_DT_S x 20.
    own = [smp.log_name for smp in samples if not smp.in_frame]
    return Estimate(rms, rms / math.sqrt(2.0 * max(r.size / 20, 1)), int(r.size),
                    join_sources([smp.log_name for smp in samples]), None, "m/s^2",
                    "RMS of forward and left readings minus the ground-truth body acceleration (2 Hz) turned "
                    "onto the board's axes, driving"
                    + (f"; {', '.join(own)}: no heading offset, turned by the rotation fitted to the log" if own else ""))


def mount_yaw(logs: list[SensorLog], forward: AxisEstimate, left: AxisEstimate,
              frame_offset_rad: Callable[[str], float | None]) -> Estimate | None:
    """The board's mounting yaw in the rangefinders' frame [deg] (module docstring), pooled over
    the :func:`driving_samples` of the logs whose heading offset ``frame_offset_rad(name)`` (the
    sensors' frame against the ground truth's heading) is known; its uncertainty is the spread
    of the per-log angles over the square root of their number. None without two such logs that
    drive (at least :data:`MIN_DRIVING_READINGS` readings, ground-truth body acceleration varying
    more than :data:`MIN_ACCEL_STD_MPS2`)."""
    return _mount_yaw(list(driving_samples(logs, forward, left, frame_offset_rad)))


def driving_noise(logs: list[SensorLog], forward: AxisEstimate, left: AxisEstimate,
                  frame_offset_rad: Callable[[str], float | None] | None = None,
                  mount_yaw_deg: float | None = None) -> Estimate | None:
    """RMS of the forward and left readings about the ground-truth body acceleration while driving
    (module docstring), pooled over the :func:`driving_samples` of ``logs``; None with fewer
    than :data:`MIN_DRIVING_READINGS` readings.

    The ground truth's acceleration is turned into the sensors' frame by each log's heading
    offset ``frame_offset_rad(name)`` (``frame_offset_rad`` None: the ground truth's own heading
    frame stands for it), then onto the board's axes by ``mount_yaw_deg`` (None: the rotation
    fitted to the same samples, as :func:`mount_yaw` fits it), so that a board turned against
    that frame does not read its misalignment as noise: the filter's model turns the
    acceleration by the same angles. A log whose offset is None is turned from the ground
    truth's heading frame by the rotation fitted to it alone (its offset and the mounting yaw
    together, which nothing else separates).
    """
    samples = list(driving_samples(logs, forward, left, frame_offset_rad))
    rotation = _pooled_rotation_rad(samples) if mount_yaw_deg is None else math.radians(mount_yaw_deg)
    return _driving_noise(samples, rotation)


def calibrate_accel(still_log: SensorLog, still_segment: tuple[float, float], driving_logs: list[SensorLog],
                    fallback: tuple[int, int, int, int] | None = None,
                    all_still: list[tuple[SensorLog, tuple[float, float]]] = (),
                    frame_offset_rad: Callable[[str], float | None] | None = None,
                    mount_yaw_deg: float = 0.0) -> AccelCalibration:
    """Run every accelerometer step.

    ``all_still`` (every stationary segment of every log) gives the bias repeatability.
    ``frame_offset_rad(name)`` is each log's heading offset (the rangefinders' frame against the
    ground truth's heading; ``frame_offset_rad`` None when no rangefinder fit gives any). With
    offsets the mounting yaw is fitted (:func:`mount_yaw`) over the logs that have one. The
    noise while driving is measured about the rotation the profile will carry: a log with an
    offset is turned by it and then by the fitted mounting yaw, or by ``mount_yaw_deg`` (the
    base profile's, which the profile keeps) when none is fitted; a log without an offset
    (every log, without a rangefinder fit) by the rotation fitted to that log alone, since its
    offset is not known (the filter's frame-yaw state takes it up).
    """
    up, g = gravity_axis(still_log, still_segment)
    fwd, left, consistent = horizontal_axes(driving_logs, up, fallback)
    bf, nf = rest_bias_noise(still_log, still_segment, fwd.axis, fwd.sign)
    bl, nl = rest_bias_noise(still_log, still_segment, left.axis, left.sign)
    rep = tuple(r for r in (repeatability(list(all_still), fwd.axis, fwd.sign, "forward"),
                            repeatability(list(all_still), left.axis, left.sign, "left")) if r is not None)
    # The axes first, then the mount from the driving samples, then the noise about the
    # acceleration turned by it.
    samples = list(driving_samples(driving_logs, fwd, left, frame_offset_rad or (lambda name: None)))
    mount = _mount_yaw(samples) if fwd.n > 0 else None
    rotation = math.radians(mount.value if mount is not None else mount_yaw_deg)
    return AccelCalibration(up, g, fwd, left, bf, bl, nf, nl, consistent, rep, _driving_noise(samples, rotation), mount)
