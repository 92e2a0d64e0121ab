"""Calibration: every reported figure against an independent computation in the test, a
synthetic robot with known parameters recovered, and the calibrated profile run through the
estimator on the real task logs."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from arenaloc.arena import Arena, ray_cast
from arenaloc.calibration import calibrate, detect_stationary, stationary_segments
from arenaloc.config import config_to_toml, default_config, load_config
from arenaloc.log import GroundTruth, SensorLog, Stream

from .conftest import DATA_DIR, TASK_LOGS, needs_data

BARS = {"task1": (0.020, 2.0), "task2": (0.035, 3.0)}


# ------------------------------------------------------------------------------ helpers
def gt_yaw(log: SensorLog) -> tuple[np.ndarray, np.ndarray]:
    """Physical time of valid rows and the unwrapped ground-truth yaw there (plain numpy)."""
    q = log.ground_truth.quaternion_wxyz
    ok = np.abs(np.linalg.norm(q, axis=1) - 1.0) < 0.05
    w, x, y, z = q[ok].T
    yaw = np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    return log.clock_s[ok], yaw


def gt_still_interval(log: SensorLog, margin_s: float = 0.5) -> tuple[float, float]:
    """Row-time interval from the start until the ground truth first moves 3 mm or 0.3 deg."""
    p = log.ground_truth.position_m[:, :2]
    ok = log.ground_truth.valid_position() & log.ground_truth.valid_quaternion()
    i0 = int(np.argmax(ok))
    tp, yaw = gt_yaw(log)
    yaw_rows = np.interp(log.clock_s, tp, yaw)
    moved = (np.linalg.norm(p - p[i0], axis=1) > 0.003) | (np.abs(yaw_rows - yaw_rows[i0]) > math.radians(0.3))
    moved[:i0] = False
    i1 = int(np.argmax(moved))
    return float(log.t_s[i0] + margin_s), float(log.t_s[i1] - margin_s)


def readings_in(log: SensorLog, stream: str, interval: tuple[float, float]):
    t, v = log.stream(stream).readings()
    m = (t >= interval[0]) & (t <= interval[1])
    return t[m], log.physical_time(t[m]), v[m]


@pytest.fixture(scope="module")
def calib_logs(real_logs):
    return [real_logs["calib1_rotate"], real_logs["calib2_straight"]]


@pytest.fixture(scope="module")
def cal_calib(calib_logs):
    """Calibration from the two calibration logs only."""
    return calibrate(calib_logs)


@pytest.fixture(scope="module")
def cal_all(real_logs):
    """Calibration from all seven real logs."""
    return calibrate(list(real_logs.values()))


# ------------------------------------------------------------------------------ stillness
def test_stillness_detector_on_synthetic_edges():
    rng = np.random.default_rng(3)
    t = np.arange(0, 40, 1 / 104)
    still = ((t >= 0) & (t < 10)) | ((t >= 20) & (t < 25)) | ((t >= 33) & (t < 40))
    gyro = rng.normal(0, 0.001, (t.size, 3)) + np.array([0.002, -0.01, 0.0])
    gyro[~still, 0] += 0.5 * np.sin(t[~still]) + 0.3
    accel = rng.normal(0, 0.01, (t.size, 3)) + np.array([9.81, 0.0, 0.3])
    accel[~still] += rng.normal(0, 0.4, ((~still).sum(), 3))
    # A steady spin with no vibration is not stillness either.
    gyro[(t >= 26) & (t < 32), 0] = 0.6
    accel[(t >= 26) & (t < 32)] = np.array([9.81, 0.0, 0.3]) + rng.normal(0, 0.01, (((t >= 26) & (t < 32)).sum(), 3))
    segs = stationary_segments(t, gyro, t, accel)
    assert len(segs) == 3
    for (lo, hi), (a, b) in zip(segs, [(0, 10), (20, 25), (33, 40)]):
        assert a <= lo <= a + 0.3 and b - 0.3 <= hi <= b, (lo, hi)


@needs_data
def test_stationary_segments_are_still_in_ground_truth(real_logs):
    for log in real_logs.values():
        segs = detect_stationary(log)
        assert segs, log.name
        p = log.ground_truth.position_m[:, :2]
        tp, yaw = gt_yaw(log)
        for lo, hi in segs:
            m = (log.t_s >= lo) & (log.t_s <= hi) & log.ground_truth.valid_position()
            # Ground truth has one-sample glitches of 2-4 cm: use the 99th percentile.
            move = np.percentile(np.linalg.norm(p[m] - np.median(p[m], axis=0), axis=1), 99)
            assert move < 0.005, (log.name, lo, hi, move)
            y = np.interp(log.physical_time(log.t_s[m]), tp, yaw)
            assert np.ptp(y) < math.radians(1.0), (log.name, lo, hi)
    # The minute calib2_straight stands still is found, nearly whole.
    lo, hi = gt_still_interval(real_logs["calib2_straight"])
    best = max(detect_stationary(real_logs["calib2_straight"]), key=lambda s: s[1] - s[0])
    assert best[0] <= lo and best[1] >= hi - 1.0, (best, (lo, hi))


# ------------------------------------------------------------------------------ gyroscope
@needs_data
def test_gyro_axis_sign_bias_noise_against_plain_numpy(cal_calib, calib_logs):
    rot, still = calib_logs
    g = cal_calib.gyro
    # Axis: the column best correlated with the finite-difference ground-truth yaw rate.
    tp, yaw = gt_yaw(rot)
    rate = np.gradient(yaw, tp)
    t, v = rot.stream("gyro").readings()
    r = np.interp(rot.physical_time(t), tp, rate)
    kernel = np.ones(21) / 21
    corr = [np.corrcoef(np.convolve(v[:, k], kernel, "same"), np.convolve(r, kernel, "same"))[0, 1] for k in range(3)]
    k = int(np.argmax(np.abs(corr)))
    assert (g.axis.axis, g.axis.sign) == (k, int(np.sign(corr[k]))) == (0, 1)
    # Bias and noise: plain mean and std over the interval the ground truth shows as still.
    interval = gt_still_interval(still)
    _, _, gv = readings_in(still, "gyro", interval)
    assert g.bias.value == pytest.approx(gv[:, 0].mean(), abs=max(4 * g.bias.std, 3e-5))
    assert g.bias.value == pytest.approx(0.001858, abs=3e-5)
    assert g.bias.std < 5e-5 and g.bias.source == "calib2_straight"
    assert g.noise.value == pytest.approx(gv[:, 0].std(), rel=0.05)
    assert g.noise.value == pytest.approx(0.00108, rel=0.05)


@needs_data
def test_gyro_scale_is_total_yaw_over_integrated_gyro_on_physical_time(cal_calib, calib_logs):
    rot, still = calib_logs
    bias = readings_in(still, "gyro", gt_still_interval(still))[2][:, 0].mean()
    t, v = rot.stream("gyro").readings()
    tp = rot.physical_time(t)
    tgt, yaw = gt_yaw(rot)
    dyaw = np.interp(tp[-1], tgt, yaw) - np.interp(tp[0], tgt, yaw)
    integral_phys = np.sum((v[:-1, 0] - bias) * np.diff(tp))
    integral_rows = np.sum((v[:-1, 0] - bias) * np.diff(t))
    s = cal_calib.gyro.scale
    assert s.value == pytest.approx(dyaw / integral_phys, abs=1e-3)
    assert s.value == pytest.approx(1.0121, abs=2e-3)
    assert 0 < s.std < 0.005 and s.source == "calib1_rotate"
    # Row time would have given a visibly different (wrong) scale.
    assert abs(dyaw / integral_rows - s.value) > 0.005
    # The profile's convention: rate = scale * column - bias_radps.
    cfg = cal_calib.gyro.config_values()
    assert cfg["bias_radps"] == pytest.approx(s.value * cal_calib.gyro.bias.value)


@needs_data
def test_allan_deviation_against_non_overlapping_cluster_means(cal_calib, calib_logs):
    still = calib_logs[1]
    _, tp, v = readings_in(still, "gyro", cal_calib.still_record[1])
    x = v[:, 0]

    def adev_nonoverlap(tau):
        k = np.floor((tp - tp[0]) / tau).astype(int)
        full = np.bincount(k) > 0.9 * tau / np.median(np.diff(tp))
        means = (np.bincount(k, weights=x) / np.maximum(np.bincount(k), 1))[full]
        return math.sqrt(0.5 * np.mean(np.diff(means) ** 2))

    a = cal_calib.gyro.allan
    assert a.at(1.0) == pytest.approx(adev_nonoverlap(1.0), rel=0.2)
    # White noise: sigma(tau) = N / sqrt(tau), and N = std / sqrt(rate) for white readings.
    assert a.arw.value == pytest.approx(adev_nonoverlap(1.0), rel=0.2)
    assert a.arw.value == pytest.approx(x.std() * math.sqrt(np.median(np.diff(tp))), rel=0.25)
    floor = min(adev_nonoverlap(tau) for tau in (4.0, 8.0, 16.0))
    assert a.bias_instability.value == pytest.approx(floor / 0.664, rel=0.6)
    assert a.bias_instability.value < a.at(1.0)


# ------------------------------------------------------------------------------ accelerometer
@needs_data
def test_accel_axes_biases_noise_against_plain_numpy(cal_calib, calib_logs):
    still = calib_logs[1]
    a = cal_calib.accel
    interval = gt_still_interval(still)
    _, _, av = readings_in(still, "accel", interval)
    mean = av.mean(axis=0)
    k = int(np.argmax(np.abs(mean)))
    assert (a.gravity_axis.axis, a.gravity_axis.sign) == (k, 1) == (0, 1)
    assert a.gravity_axis.score == pytest.approx(abs(mean[k]), abs=0.01)
    assert a.gravity.value == pytest.approx(10.0, abs=0.05)
    # Forward: correlation with the ground-truth forward acceleration while driving (moving average).
    gt = still.ground_truth
    tp = still.clock_s
    c, s = np.cos(gt.yaw_rad()), np.sin(gt.yaw_rad())
    kernel = np.ones(41) / 41
    vx = np.gradient(np.convolve(gt.position_m[:, 0], kernel, "same"), tp)
    vy = np.gradient(np.convolve(gt.position_m[:, 1], kernel, "same"), tp)
    af = np.convolve(np.gradient(vx, tp) * c + np.gradient(vy, tp) * s, kernel, "same")
    t, v = still.stream("accel").readings()
    drive = (t > interval[1] + 1.0) & (t < still.t_s[-1] - 1.0)
    afr = np.interp(still.physical_time(t[drive]), tp, af)
    corr = [np.corrcoef(np.convolve(v[drive, j], np.ones(21) / 21, "same"), afr)[0, 1] for j in (1, 2)]
    j = (1, 2)[int(np.argmax(np.abs(corr)))]
    assert (a.forward.axis, a.forward.sign) == (j, int(np.sign(corr[j - 1]))) == (2, -1)
    # Left completes a right-handed frame with up and forward.
    e = np.eye(3)
    left = np.cross(e[0], -e[2])
    assert (a.left.axis, a.left.sign) == (int(np.argmax(np.abs(left))), int(np.sign(left.max() + left.min()))) == (1, 1)
    # Rest biases and noise: plain means and stds over the ground-truth still interval.
    assert a.bias_forward.value == pytest.approx(-mean[2], abs=2e-3)
    assert a.bias_left.value == pytest.approx(mean[1], abs=2e-3)
    assert a.bias_forward.value == pytest.approx(0.3925, abs=0.006)
    assert a.bias_left.value == pytest.approx(0.0273, abs=0.002)
    assert a.noise_forward.value == pytest.approx(av[:, 2].std(), rel=0.05)
    assert a.noise_left.value == pytest.approx(av[:, 1].std(), rel=0.05)
    assert all(e.std > 0 for e in (a.bias_forward, a.bias_left, a.noise_forward, a.noise_left))


# ------------------------------------------------------------------------------ magnetometer
@needs_data
def test_magnetometer_fit_and_verdict_against_plain_numpy(cal_calib, calib_logs):
    rot = calib_logs[0]
    m = cal_calib.mag
    assert (m.x_axis, m.y_axis) == (1, 2)
    t, v = rot.stream("mag").readings()
    v = v[np.any(v != 0, axis=1)]
    tt = t[np.any(rot.stream("mag").readings()[1] != 0, axis=1)]
    x, y = v[:, 1] * 1e6, v[:, 2] * 1e6
    # Independent conic fit (a x^2 + b xy + c y^2 + d x + e y = 1, plain lstsq): same centre.
    A = np.column_stack([x * x, x * y, y * y, x, y])
    a_, b_, c_, d_, e_ = np.linalg.lstsq(A, np.ones_like(x), rcond=None)[0]
    centre = np.linalg.solve([[2 * a_, b_], [b_, 2 * c_]], [-d_, -e_])
    assert m.hard_iron_T[0].value * 1e6 == pytest.approx(centre[0], abs=0.5)
    assert m.hard_iron_T[1].value * 1e6 == pytest.approx(centre[1], abs=0.5)
    # The correction makes a circle, and the heading error is what the test computes from it.
    W = np.array(m.soft_iron).reshape(2, 2)
    q = (v[:, 1:3] - [m.hard_iron_T[0].value, m.hard_iron_T[1].value]) @ W.T
    assert np.std(np.linalg.norm(q, axis=1)) / m.radius_T < 0.05
    h = np.arctan2(q[:, 1], q[:, 0])
    tp, yaw = gt_yaw(rot)
    err = np.angle(np.exp(1j * (h - np.interp(rot.physical_time(tt), tp, yaw))))
    err = np.angle(np.exp(1j * (err - np.angle(np.mean(np.exp(1j * err))))))
    assert m.heading_std.value == pytest.approx(np.degrees(err.std()), abs=0.5)
    assert 10.0 < m.heading_std.value < 30.0
    assert not m.usable and "not usable" in m.verdict
    assert cal_calib.to_config().mag.enabled is False


# ------------------------------------------------------------------------------ ToF geometry
def _residuals_with_arena_ray_cast(cal, log, n=300):
    """Residuals of ``n`` readings per sensor with the fitted geometry, via arenaloc.arena.ray_cast."""
    t = cal.tof
    x0, x1, y0, y1 = (w.value for w in t.walls_m)
    walls = Arena.rectangle(x0, x1, y0, y1).walls
    off = t.offset_rad(log.name)
    gt = log.ground_truth
    ok_gt = gt.valid_position() & gt.valid_quaternion()
    yaw = gt.yaw_rad()
    out = []
    for i, name in enumerate(t.streams):
        s = log.stream(name)
        rows = np.flatnonzero(s.is_reading & ok_gt)
        rows = rows[np.linspace(0, rows.size - 1, min(n, rows.size)).astype(int)]
        for r in rows:
            psi = yaw[r] + off
            lx, ly = t.lever_x_m[i].value, t.lever_y_m[i].value
            px = gt.position_m[r, 0] + math.cos(psi) * lx - math.sin(psi) * ly
            py = gt.position_m[r, 1] + math.sin(psi) * lx + math.cos(psi) * ly
            hit = ray_cast(walls, px, py, psi + math.radians(t.angles_deg[i].value))
            out.append(s.values[r, 0] - hit.range_m)
    return np.array(out)


@needs_data
def test_tof_fit_on_calibration_logs(cal_calib, calib_logs):
    t = cal_calib.tof
    assert t.angles_deg[0].value == 90.0 and t.angles_deg[0].std == 0.0
    for e, nominal in zip(t.angles_deg, (90.0, 180.0, -90.0)):
        assert abs(e.value - nominal) <= 10.0
    for e in t.lever_x_m + t.lever_y_m:
        assert abs(e.value) <= 0.15
    for e in t.walls_m:
        assert abs(abs(e.value) - 1.2) <= 0.1
    after = {s.log: s for s in t.after}
    for log in calib_logs:
        r = _residuals_with_arena_ray_cast(cal_calib, log)
        assert np.median(np.abs(r)) == pytest.approx(after[log.name].median_abs_m, abs=0.0015)
        assert after[log.name].median_abs_m <= 0.010
    for e in t.noise_m:
        assert 0.005 < e.value < 0.015 and e.std > 0
    assert t.outlier_rate_all < 0.02


@needs_data
def test_tof_residuals_fall_on_every_task_log(cal_all):
    t = cal_all.tof
    before = {s.log: s.median_abs_m for s in t.before}
    after = {s.log: s.median_abs_m for s in t.after}
    for name in TASK_LOGS:
        assert 0.015 <= before[name] <= 0.035, (name, before[name])
        assert after[name] <= 0.010, (name, after[name])
    # Geometry close to nominal once the per-log offsets are fitted: levers of millimetres.
    assert all(abs(e.value) < 0.01 for e in t.lever_x_m + t.lever_y_m)
    assert all(abs(abs(e.value) - 1.2) < 0.005 for e in t.walls_m)
    offsets = {e.source: e.value for e in t.offsets_deg}
    for name in ("task2_1", "task2_2", "task2_3"):
        assert -4.0 < offsets[name] < 8.0 and offsets[name] != 0.0
    loo = t.loo
    assert loo["n_fits"] == 7
    assert max(h["median_abs_m"] for h in loo["held_out"]) <= 0.010
    assert max(v for k, v in loo["spread_max_minus_min"].items() if k.startswith("lever")) < 0.02


@needs_data
def test_rates_and_tof_lag(cal_calib, calib_logs):
    rates = {(r.log, r.stream): r for r in cal_calib.rates}
    for log in calib_logs:
        t, _ = log.stream("gyro").readings()
        tp = log.physical_time(t)
        r = rates[(log.name, "gyro")]
        assert r.rate_hz_physical == pytest.approx((t.size - 1) / (tp[-1] - tp[0]), rel=1e-9)
        assert r.rate_hz_row_clock == pytest.approx((t.size - 1) / (t[-1] - t[0]), rel=1e-9)
        assert 100 < r.rate_hz_physical < 104 < r.rate_hz_row_clock + 0.5
        assert 9.5 < rates[(log.name, "tof1")].rate_hz_physical < 10.05  # distances: 10 Hz on the row clock
    lag = cal_calib.lag.best
    assert abs(lag.value) < 0.010 and math.isfinite(lag.std)


# ------------------------------------------------------------------------------ synthetic robot
TRUE = dict(gyro_axis=2, gyro_sign=-1, gyro_scale=1.02, gyro_bias=0.003, gyro_noise=0.0015,
            up_axis=1, up_sign=-1, fwd_axis=0, fwd_sign=1, left_axis=2, left_sign=1,
            bias_f=0.25, bias_l=-0.12, accel_noise=0.01,
            angles=(90.0, 178.5, -91.2), levers=((0.03, 0.02), (-0.04, 0.0), (0.01, -0.03)),
            walls=(-1.21, 1.19, -1.195, 1.205), offsets=(3.0, -2.0), tof_noise=0.01,
            hard=(20e-6, -35e-6), soft=((1.2, 0.1), (0.1, 0.85)))


def _synthetic_log(name: str, kind: str, offset_deg: float, seed: int) -> SensorLog:
    """A 200 Hz Simulink-like log whose row clock runs 2 % slow against physical time."""
    rng = np.random.default_rng(seed)
    T = TRUE
    t_s = np.arange(0.0, 50.0, 0.005)
    clock = t_s * 1.02
    still_until = 15.0

    def pose(tp):
        u = np.clip(tp - still_until, 0.0, None)
        ramp = np.minimum(u / 2.0, 1.0)
        if kind == "rotate":
            x = 0.35 * np.sin(0.25 * u) * ramp
            y = 0.3 * np.sin(0.17 * u) * ramp
            yaw = 0.3 + 0.9 * (u - 2.0 * (1 - np.exp(-u / 2.0))) * 1.0
        else:
            x = 0.7 * np.sin(0.6 * u) * ramp
            y = -0.4 + 0.3 * np.sin(0.35 * u) * ramp
            yaw = 1.2 + 0.6 * np.sin(0.3 * u) * ramp
        return x, y, yaw

    x, y, psi = pose(clock)  # psi: the sensors' heading in the arena frame
    dt = np.gradient(clock)
    rate = np.gradient(psi) / dt
    vx, vy = np.gradient(x) / dt, np.gradient(y) / dt
    ax, ay = np.gradient(vx) / dt, np.gradient(vy) / dt
    af = np.cos(psi) * ax + np.sin(psi) * ay
    al = -np.sin(psi) * ax + np.cos(psi) * ay
    n = t_s.size
    imu_rows = np.r_[True, np.diff(np.floor(clock * 104.0)) > 0]
    gyro = rng.normal(0, T["gyro_noise"], (n, 3))
    gyro[:, T["gyro_axis"]] += T["gyro_sign"] * (rate / T["gyro_scale"] + T["gyro_bias"])
    accel = rng.normal(0, T["accel_noise"], (n, 3))
    accel[:, T["up_axis"]] += T["up_sign"] * 9.81
    accel[:, T["fwd_axis"]] += T["fwd_sign"] * (af + T["bias_f"])
    accel[:, T["left_axis"]] += T["left_sign"] * (al + T["bias_l"])
    mag = np.zeros((n, 3))
    field = 20e-6 * np.column_stack([np.cos(-psi + 0.7), np.sin(-psi + 0.7)])
    mag[:, 1:3] = field @ np.array(T["soft"]).T + np.array(T["hard"]) + rng.normal(0, 0.2e-6, (n, 2))
    mag[:, 0] = 40e-6
    mag_rows = np.r_[True, np.diff(np.floor(clock * 50.0)) > 0]

    def hold(values, rows):
        idx = np.maximum.accumulate(np.where(rows, np.arange(n), 0))
        return values[idx]

    walls = Arena.rectangle(*T["walls"]).walls
    streams = {"gyro": Stream("gyro", t_s, hold(gyro, imu_rows), imu_rows),
               "accel": Stream("accel", t_s, hold(accel, imu_rows), imu_rows),
               "mag": Stream("mag", t_s, hold(mag, mag_rows), mag_rows)}
    for i, sname in enumerate(("tof1", "tof2", "tof3")):
        rows = np.r_[True, np.diff(np.floor(clock * 13.5 + i / 3.0)) > 0]
        vals = np.zeros((n, 4))
        lx, ly = T["levers"][i]
        for r in np.flatnonzero(rows):
            c, s = math.cos(psi[r]), math.sin(psi[r])
            hit = ray_cast(walls, x[r] + c * lx - s * ly, y[r] + s * lx + c * ly,
                           psi[r] + math.radians(T["angles"][i]))
            vals[r] = (hit.range_m + rng.normal(0, T["tof_noise"]), 60.0, 1200.0, 0.0)
        outliers = np.flatnonzero(rows)[rng.random(rows.sum()) < 0.01]
        vals[outliers, 0] += rng.uniform(0.2, 1.0, outliers.size)  # beams through wall holes
        streams[sname] = Stream(sname, t_s, hold(vals, rows), rows)
    yaw_gt = psi - math.radians(offset_deg)  # the motion-capture frame is rotated against the sensors
    q = np.column_stack([np.cos(yaw_gt / 2), np.zeros(n), np.zeros(n), np.sin(yaw_gt / 2)])
    gt = GroundTruth(t_s, np.column_stack([x, y, np.zeros(n)]), q)
    return SensorLog(name, t_s, streams, gt, clock_s=clock)


def test_synthetic_robot_is_recovered():
    T = TRUE
    logs = [_synthetic_log("syn_rotate", "rotate", T["offsets"][0], 1),
            _synthetic_log("syn_drive", "drive", T["offsets"][1], 2)]
    cal = calibrate(logs)
    g, a, t, m = cal.gyro, cal.accel, cal.tof, cal.mag
    assert cal.roles["rotation"] == ["syn_rotate"]
    assert (g.axis.axis, g.axis.sign) == (T["gyro_axis"], T["gyro_sign"])
    assert g.bias.value == pytest.approx(T["gyro_bias"], abs=max(4 * g.bias.std, 5e-5))
    assert g.noise.value == pytest.approx(T["gyro_noise"], rel=0.05)
    assert g.scale.value == pytest.approx(T["gyro_scale"], abs=2e-3)  # row time would give 1.04
    assert (a.gravity_axis.axis, a.gravity_axis.sign) == (T["up_axis"], T["up_sign"])
    assert (a.forward.axis, a.forward.sign) == (T["fwd_axis"], T["fwd_sign"])
    assert (a.left.axis, a.left.sign) == (T["left_axis"], T["left_sign"])
    assert a.bias_forward.value == pytest.approx(T["bias_f"], abs=2e-3)
    assert a.bias_left.value == pytest.approx(T["bias_l"], abs=2e-3)
    assert a.noise_forward.value == pytest.approx(T["accel_noise"], rel=0.1)
    for i in range(3):
        assert t.angles_deg[i].value == pytest.approx(T["angles"][i], abs=0.2)
        assert t.lever_x_m[i].value == pytest.approx(T["levers"][i][0], abs=0.005)
        assert t.lever_y_m[i].value == pytest.approx(T["levers"][i][1], abs=0.005)
        assert t.noise_m[i].value == pytest.approx(T["tof_noise"], rel=0.15)
    for e, w in zip(t.walls_m, T["walls"]):
        assert e.value == pytest.approx(w, abs=0.003)
    for e, o in zip(t.offsets_deg, T["offsets"]):
        assert e.value == pytest.approx(o, abs=0.3)
    assert 0.005 < t.outlier_rate_all < 0.02
    assert t.signal_threshold_kcps is None
    assert all(s.median_abs_m < 0.009 for s in t.after)
    assert abs(cal.lag.best.value) < 0.005
    # A clean magnetometer passes the verdict, and the profile turns it on.
    assert m.usable and m.heading_std.value < 3.0
    cfg = cal.to_config()
    assert cfg.mag.enabled and cfg.gyro.axis == T["gyro_axis"] and cfg.accel.forward_axis == T["fwd_axis"]
    # The profile maps the arena by the rangefinder fit's outline: the same walls, as corners.
    xs, ys = [v[0] for v in cfg.arena.outline], [v[1] for v in cfg.arena.outline]
    for got, want in zip((min(xs), max(xs), min(ys), max(ys)), T["walls"]):
        assert got == pytest.approx(want, abs=0.003)


@needs_data
def test_what_the_logs_cannot_tell_is_left_to_the_base_profile(calib_logs, real_logs):
    import dataclasses

    base = default_config()
    # Without ground truth: the yaw axis is the column that turns most; no scale, no ToF, no mag.
    blind = [dataclasses.replace(log, ground_truth=None) for log in calib_logs]
    cal = calibrate(blind)
    assert cal.gyro.axis.axis == 0 and "no ground truth" in cal.gyro.axis.method
    assert cal.tof is None and cal.mag is None
    cfg = cal.to_config(base)
    assert cfg.gyro.scale == base.gyro.scale and cfg.tof == base.tof and cfg.arena == base.arena
    assert cfg.gyro.bias_radps == pytest.approx(base.gyro.scale * cal.gyro.bias.value)
    # One straight drive cannot fix the lever arms: the fit says so and the profile keeps the base's.
    cal = calibrate([real_logs["task1_1"]])
    assert not cal.tof.well_conditioned and "ill-conditioned" in cal.tof.conditioning
    assert not cal.ranges_applied and all("one axis only" in why for why in cal.ranges.undetermined)
    assert cal.gyro.scale.n == 0
    cfg = cal.to_config(base)
    assert [(s.angle_deg, s.lever_x_m, s.lever_y_m, s.latency_s) for s in cfg.tof.sensors] == \
        [(s.angle_deg, s.lever_x_m, s.lever_y_m, s.latency_s) for s in base.tof.sensors]
    assert cfg.arena == base.arena and cfg.gyro.axis == base.gyro.axis and cfg.gyro.scale == base.gyro.scale


# ------------------------------------------------------------------------------ profile
@needs_data
def test_profile_round_trips_keeps_filter_settings_and_meets_the_bars(cal_all, real_logs, tmp_path):
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation.metrics import accuracy

    base = default_config()
    cfg = cal_all.to_config(base)
    path = tmp_path / "calibrated.toml"
    path.write_text(config_to_toml(cfg))
    loaded = load_config(path)
    assert loaded == cfg
    for key in ("gating", "stillness", "init", "timing"):
        assert getattr(loaded, key) == getattr(base, key), key
    # Of the process model only the speed while turning and its correlation time are the robot's,
    # measured on the circuits.
    turning = cal_all.turning
    assert turning is not None and "task2_1" in turning.speed.source and "calib1_rotate" not in turning.speed.source
    assert loaded.process == base.process.model_copy(update={"turning_speed_std_mps": turning.speed.value,
                                                             "turning_speed_tau_s": turning.tau.value})
    # The accelerometer's noise is its noise while driving, vibration far above its noise at rest.
    driving = cal_all.accel.noise_driving
    assert loaded.accel.noise_mps2 == pytest.approx(driving.value)
    assert driving.value > 5 * max(cal_all.accel.noise_forward.value, cal_all.accel.noise_left.value)
    assert driving.std < 0.1 * driving.value and driving.n > 1000
    assert loaded.tof.max_yaw_rate_radps == base.tof.max_yaw_rate_radps
    assert loaded.gyro.scale == pytest.approx(cal_all.gyro.scale.value)
    # In a rectangular arena the rangefinder fit's geometry is the profile's.
    assert loaded.tof.sensors[1].angle_deg == pytest.approx(cal_all.ranges.sensors[1].angle_deg.value)
    assert loaded.mag.enabled is False
    for name in TASK_LOGS:
        log = real_logs[name]
        acc = accuracy(localize(log, loaded, "gt").X, log.ground_truth)
        pos_bar, yaw_bar = BARS[name[:5]]
        assert acc.position_rmse_m <= pos_bar, (name, acc)
        assert acc.yaw_rmse_deg <= yaw_bar, (name, acc)


@needs_data
def test_summary_is_json_with_uncertainty_and_source(cal_calib):
    import json

    s = json.loads(json.dumps(cal_calib.summary(), allow_nan=False))
    for figure in (s["gyro"]["bias_radps"], s["gyro"]["scale"], s["accel"]["bias_forward_mps2"],
                   s["mag"]["heading_std_deg"], s["tof"]["walls_m"]["x_max"], s["timing"]["tof_lag"]["best_s"]):
        assert {"value", "std", "n", "source"} <= figure.keys() and figure["source"]
    assert s["still_record"]["log"] == "calib2_straight"
    assert s["tof"]["signal_threshold_verdict"] == "none needed"


@needs_data
def test_report_writes_plots_and_self_contained_html(cal_calib, calib_logs, tmp_path):
    from arenaloc.calibration.report import write_report

    index = write_report(cal_calib, calib_logs, tmp_path)
    for name in ("allan", "stillness", "mag", "tof", "lag"):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
    text = index.read_text()
    assert text.count("data:image/png;base64,") == 5 and "Leave one log out" in text


def test_calibration_core_does_not_import_matplotlib():
    code = "import sys, arenaloc.calibration; assert 'matplotlib' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


@needs_data
@pytest.mark.slow  # calibrates six real logs (about a minute)
def test_measured_ranges_calibrated_on_six_logs_localize_the_seventh():
    """Issue 26's bring-up, held out: calibrate on the measured logs but task1_1, run task1_1 with
    that profile. The rangefinder fit goes in the profile (every sensor saw both axes) and the
    straight run is within the issue's 35 mm RMSE and 0.15 m max (the shipped profile: 0.27 m)."""
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation.metrics import accuracy
    from arenaloc.io import load_log

    measured = DATA_DIR / "measured"
    if not measured.is_dir():
        pytest.skip(f"measured logs not found at {measured}")
    logs = {p.stem: load_log(p) for p in sorted(measured.glob("*.mat"))}
    cal = calibrate([log for name, log in logs.items() if name != "task1_1"])
    assert cal.ranges_applied and cal.ranges.undetermined == ()
    cfg = cal.to_config(default_config())
    assert all(s.status for s in cfg.tof.sensors)  # each sensor's own codes, from the fit
    # The board is turned against the rangefinders' frame (which holds tof1 at 90 degrees): the
    # driving logs agree on it within a couple of degrees, and the profile carries it.
    assert cal.accel.mount_yaw is not None and cal.accel.mount_yaw.std < 2.0
    assert cfg.accel.mount_yaw_deg == cal.accel.mount_yaw.value
    acc = accuracy(localize(logs["task1_1"], cfg, "gt").X, logs["task1_1"].ground_truth)
    assert acc.position_rmse_m <= 0.035 and acc.max_position_error_m <= 0.15, acc


@pytest.mark.parametrize("mount_deg", [0.0, 12.0, -25.0])
def test_board_mounting_yaw_is_recovered_from_simulated_drives(mount_deg):
    """A board turned against the rangefinders' frame reads part of each forward acceleration on
    its left axis: the Procrustes fit against ground truth, in that frame, gives its yaw back."""
    from arenaloc.calibration.accel import mount_yaw
    from arenaloc.calibration.common import AxisEstimate
    from arenaloc.simulation import simulate

    gt_offset_deg = -8.0  # the motion-capture body's heading against the robot's
    logs = [simulate(s, seed=k, imu_mount_yaw_deg=mount_deg, gt_yaw_offset_deg=gt_offset_deg)
            for k, s in enumerate(("circuit", "straight"))]
    forward = AxisEstimate(2, -1, 1.0, (), 1, "", "")  # the simulator's board columns
    left = AxisEstimate(1, 1, 1.0, (), 1, "", "")
    got = mount_yaw(logs, forward, left, lambda name: -math.radians(gt_offset_deg))
    assert got is not None and got.n == 2
    assert got.value == pytest.approx(mount_deg, abs=1.5)
    # Without the heading offset the fit is off by it: the frame matters.
    wrong = mount_yaw(logs, forward, left, lambda name: 0.0)
    assert wrong.value == pytest.approx(mount_deg - gt_offset_deg, abs=1.5)


def _quiet_drives(mount_deg: float, gt_offset_deg: float, noise_mps2: float) -> list[SensorLog]:
    """A circuit and a straight run whose accelerometer has white noise only (no vibration, lever
    arm or quantisation): the noise while driving is ``noise_mps2``, whatever the board's yaw."""
    from arenaloc.simulation import simulate

    return [simulate(s, seed=k, imu_mount_yaw_deg=mount_deg, gt_yaw_offset_deg=gt_offset_deg, accel_noise_mps2=noise_mps2,
                     accel_vibration_mps2=0.0, imu_lever_m=(0.0, 0.0), accel_lsb_mps2=0.0)
            for k, s in enumerate(("circuit", "straight"))]


def _simulator_axes():
    from arenaloc.calibration.common import AxisEstimate

    return AxisEstimate(2, -1, 1.0, (), 1, "", ""), AxisEstimate(1, 1, 1.0, (), 1, "", "")


def test_noise_while_driving_is_that_of_an_aligned_board_when_the_board_is_turned():
    """The noise while driving is the readings' spread about the ground truth's acceleration turned
    as the filter turns it (each log's heading offset, then the fitted mounting yaw): a board
    turned 12 degrees gives the noise of an aligned one, the simulator's. Measured in the ground
    truth's heading frame with no rotation, the 20 degrees between that frame and the board read
    a third of the driving acceleration as noise."""
    from arenaloc.calibration.accel import calibrate_accel, driving_noise

    noise, gt_offset_deg = 0.1, -8.0
    forward, left = _simulator_axes()
    aligned, turned = _quiet_drives(0.0, gt_offset_deg, noise), _quiet_drives(12.0, gt_offset_deg, noise)
    # In the ground truth's own frame the fitted rotation takes the heading offset and the yaw together.
    a, t = driving_noise(aligned, forward, left), driving_noise(turned, forward, left)
    assert t.value == pytest.approx(a.value, rel=0.02)
    assert t.value == pytest.approx(noise, rel=0.05) and a.value == pytest.approx(noise, rel=0.05)
    # calibrate_accel with each log's heading offset: the mounting yaw first, then the noise about it.
    frame = lambda name: -math.radians(gt_offset_deg)  # noqa: E731
    cal = {m: calibrate_accel(logs[1], (0.2, 1.5), logs, frame_offset_rad=frame)
           for m, logs in ((0.0, aligned), (12.0, turned))}
    assert cal[0.0].mount_yaw.value == pytest.approx(0.0, abs=1.0)
    assert cal[12.0].mount_yaw.value == pytest.approx(12.0, abs=1.0)
    assert cal[12.0].noise_driving.value == pytest.approx(cal[0.0].noise_driving.value, rel=0.02)
    assert cal[12.0].noise_driving.value == pytest.approx(noise, rel=0.05)
    assert cal[12.0].config_values()["noise_mps2"] == cal[12.0].noise_driving.value
    # Without the rotation the misalignment counts as noise, so the comparison above can fail.
    assert driving_noise(turned, forward, left, mount_yaw_deg=0.0).value > 1.15 * noise


def test_ground_truth_dropouts_move_neither_the_mounting_yaw_nor_the_noise():
    """Readings where the ground truth has no valid row (``Truth.valid_at``), or near such a
    stretch (its 2 Hz acceleration there is built from the interpolation across it), are left out
    of the mounting yaw and the noise while driving alike: motion-capture dropouts of 0.5 s
    while driving change neither."""
    import dataclasses

    from arenaloc.calibration.accel import driving_noise, mount_yaw

    gt_offset_deg = -8.0
    forward, left = _simulator_axes()
    frame = lambda name: -math.radians(gt_offset_deg)  # noqa: E731
    logs = _quiet_drives(12.0, gt_offset_deg, 0.1)
    dropouts = {logs[0].name: (8.0, 15.0, 22.0, 30.0), logs[1].name: (5.0, 9.0)}  # physical time [s]
    duration = 0.5

    def glitched(log: SensorLog) -> SensorLog:
        gt = log.ground_truth
        pos, q = gt.position_m.copy(), gt.quaternion_wxyz.copy()
        for t0 in dropouts[log.name]:
            rows = (log.clock_s >= t0) & (log.clock_s < t0 + duration)
            pos[rows], q[rows] = np.nan, 0.0  # the marker lost: no position, an all-zero quaternion
        return dataclasses.replace(log, ground_truth=GroundTruth(gt.t_s, pos, q))

    bad = [glitched(log) for log in logs]
    for b in bad:  # about 100 invalid rows (200 Hz) per dropout
        invalid = ~(b.ground_truth.valid_position() & b.ground_truth.valid_quaternion())
        assert invalid.sum() >= 95 * len(dropouts[b.name])
    clean_yaw, bad_yaw = mount_yaw(logs, forward, left, frame), mount_yaw(bad, forward, left, frame)
    assert bad_yaw.value == pytest.approx(clean_yaw.value, abs=0.15)
    assert bad_yaw.value == pytest.approx(12.0, abs=1.0)
    clean_noise, bad_noise = driving_noise(logs, forward, left), driving_noise(bad, forward, left)
    assert bad_noise.value == pytest.approx(clean_noise.value, rel=0.01)
    # Both take the same samples, and none of them in a dropout or within the margin of one.
    from arenaloc.calibration.accel import TRUTH_GAP_MARGIN_S, driving_samples

    for smp in driving_samples(bad, forward, left, frame):
        for t0 in dropouts[smp.log_name]:
            near = (smp.t_phys > t0 - TRUTH_GAP_MARGIN_S + 0.05) & (smp.t_phys < t0 + duration + TRUTH_GAP_MARGIN_S - 0.05)
            assert not near.any(), (smp.log_name, t0)


def test_noise_while_driving_keeps_the_logs_without_a_heading_offset():
    """A log with ground truth that the rangefinder fit gives no heading offset (no ToF, say)
    still counts towards the noise while driving, turned from the ground truth's heading frame by
    the rotation fitted to it: with no offset for any log the noise is still measured (the
    profile does not silently keep the base's), and is that of an aligned board."""
    from arenaloc.calibration.accel import calibrate_accel

    noise, gt_offset_deg = 0.1, -8.0
    logs = _quiet_drives(12.0, gt_offset_deg, noise)
    offset = -math.radians(gt_offset_deg)
    every = calibrate_accel(logs[1], (0.2, 1.5), logs, frame_offset_rad=lambda name: offset)
    none = calibrate_accel(logs[1], (0.2, 1.5), logs, frame_offset_rad=lambda name: None)
    # One log in the fit: no mounting yaw from it alone; the profile's (here the true 12 deg) is used.
    one = calibrate_accel(logs[1], (0.2, 1.5), logs, mount_yaw_deg=12.0,
                          frame_offset_rad=lambda name: offset if name == logs[0].name else None)
    assert every.mount_yaw is not None and none.mount_yaw is None and one.mount_yaw is None
    for cal in (none, one):
        got = cal.noise_driving
        assert got is not None and got.n == every.noise_driving.n
        assert set(got.source.split("+")) == {log.name for log in logs}
        assert got.value == pytest.approx(noise, rel=0.05)
        assert cal.config_values()["noise_mps2"] == got.value
    assert "no heading offset" in none.noise_driving.method and logs[1].name in one.noise_driving.method
    assert "no heading offset" not in every.noise_driving.method


def test_noise_while_driving_is_measured_about_the_mounting_yaw_the_profile_keeps():
    """With heading offsets but no fitted mounting yaw (one driving log), the profile keeps the
    base's ``mount_yaw_deg``, so the noise is measured about that: a base that says the board is
    turned -12 degrees, on a board turned +12, counts the misalignment as noise, as the filter will."""
    from arenaloc.calibration.accel import calibrate_accel

    noise, gt_offset_deg = 0.1, -8.0
    logs = _quiet_drives(12.0, gt_offset_deg, noise)
    frame = lambda name: -math.radians(gt_offset_deg)  # noqa: E731
    cal = {m: calibrate_accel(logs[1], (0.2, 1.5), logs[:1], frame_offset_rad=frame, mount_yaw_deg=m)
           for m in (-12.0, 12.0)}
    for c in cal.values():
        assert c.mount_yaw is None and "mount_yaw_deg" not in c.config_values()
    assert cal[12.0].noise_driving.value == pytest.approx(noise, rel=0.05)
    assert cal[-12.0].noise_driving.value > 1.15 * noise


@needs_data
def test_a_figure_at_its_fits_bound_is_flagged_on_the_estimate():
    """One straight drive cannot place the beams: the geometry fit stops at a lever's and a wall's
    bound. The estimate carries that as a flag (in its JSON too, which `calibrate`'s text reads),
    and the conditioning verdict reads the same flag; the method text no longer has to say it."""
    from arenaloc.calibration.tof import TofFitSettings, calibrate_tof
    from arenaloc.io import load_log

    path = DATA_DIR / "measured" / "calib2_straight.mat"
    if not path.exists():
        pytest.skip(f"measured logs not found at {path.parent}")
    cfg = default_config()
    settings = TofFitSettings(nominal_angles_deg=tuple(s.angle_deg for s in cfg.tof.sensors),
                              streams=tuple(s.stream for s in cfg.tof.sensors), valid_status=(0, 2, 4))
    tof = calibrate_tof([load_log(path)], settings, leave_one_out=False)
    bound = [e for e in (*tof.lever_x_m, *tof.lever_y_m, *tof.walls_m) if e.at_bound]
    assert bound and all(e.to_dict()["at_bound"] is True for e in bound)
    assert "at its bound" in tof.conditioning and not any("bound" in e.method for e in bound)
