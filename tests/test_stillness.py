"""Stillness under motor vibration (issue 16): the rule, the simulated vibrating stop, the real stops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arenaloc.config import default_config
from arenaloc.estimator.batch import best_start, localize, run_estimator
from arenaloc.estimator.kernels import min_beam_spread
from arenaloc.estimator.rules import (
    BEAM_COUNT,
    BEAM_FIELDS,
    BEAM_T_MOVED,
    BEAM_T_SEEN,
    is_still_vibrating,
    track_beam_steadiness,
)
from arenaloc.estimator.state import STILL
from arenaloc.evaluation.stops import stop_holds, true_stops
from arenaloc.simulation import simulate, trajectory
from arenaloc.simulation.scenarios import VIBRATING_STOP_ACCEL_MPS2, VIBRATING_STOP_GYRO_RADPS

from .conftest import TASK_LOGS, needs_data
from .oracles import reference_run
from .test_estimator import streamed_states

CONFIG = default_config()
QUIET_ONLY = CONFIG.model_copy(update={"stillness": CONFIG.stillness.model_copy(update={"vibration_enabled": False})})
SPREAD = min_beam_spread(CONFIG.stillness.vibration_min_beam_angle_deg)
NOISE_M = 0.01


def _beams(*directions):
    """Steadiness records of beams that have read steady since t = 0 and were last seen at t = 1 s."""
    beams = np.zeros((len(directions), BEAM_FIELDS))
    for k, (gx, gy) in enumerate(directions):
        for i, t in enumerate(np.arange(0.0, 1.01, 0.1)):
            track_beam_steadiness(beams[k], t, 1.0 + 0.002 * (-1) ** i, NOISE_M, 3.5, gx, gy, -math.inf)
    return beams


def _still(beams, vx=0.0, vy=0.0, t_imu_motion=0.0):
    return bool(is_still_vibrating(1.0, 0.5, 1.0, t_imu_motion, beams, vx, vy, 1.0, 0.0, 1.0, 2.5e-5, 13.8, SPREAD, 0.1))


# ------------------------------------------------------------------------------------ the rule


def test_a_steady_range_stays_steady_and_a_step_moves_it():
    beam = _beams((1.0, 0.0))[0]
    assert beam[BEAM_T_MOVED] == 0.0 and beam[BEAM_COUNT] == 11 and beam[BEAM_T_SEEN] == pytest.approx(1.0)
    track_beam_steadiness(beam, 1.1, 1.0 + 4.0 * NOISE_M, NOISE_M, 3.5, 1.0, 0.0, -math.inf)
    assert beam[BEAM_T_MOVED] == pytest.approx(1.1) and beam[BEAM_COUNT] == 1
    # Motion seen by the IMU since the beam last moved restarts it too.
    track_beam_steadiness(beam, 1.2, 1.04, NOISE_M, 3.5, 1.0, 0.0, 1.15)
    assert beam[BEAM_T_MOVED] == pytest.approx(1.2)


def test_beams_on_two_axes_steady_mean_still():
    assert _still(_beams((1.0, 0.0), (0.0, -1.0), (-1.0, 0.0)), vx=0.3, vy=0.3)


def test_the_imu_means_or_one_moving_beam_veto():
    beams = _beams((1.0, 0.0), (0.0, -1.0))
    assert not _still(beams, t_imu_motion=0.8)  # accelerating or turning within the window
    track_beam_steadiness(beams[1], 1.0, 1.05, NOISE_M, 3.5, 0.0, -1.0, -math.inf)
    assert not _still(beams)


def test_beams_on_one_axis_say_nothing_of_motion_along_it():
    """The seed filter's mistake: ranges on walls parallel to the motion stop changing."""
    x_walls = _beams((1.0, 0.0), (-1.0, 0.0))
    assert not _still(x_walls, vy=0.3)  # cruising along y: the filter knows it moves
    assert _still(x_walls, vy=0.05)  # a stop's leftover velocity error
    assert _still(x_walls, vx=0.3)  # along x the steady beams decide, whatever the filter's velocity
    assert not _still(_beams(), vy=0.0)  # no beam seen: no evidence at all
    # Two beams 30 degrees apart are not spread enough: the direction between them is unseen.
    close = _beams((1.0, 0.0), (math.cos(math.radians(30)), math.sin(math.radians(30))))
    assert not _still(close, vx=-0.15, vy=0.3)


# ------------------------------------------------------------------------------------ the simulator


@pytest.fixture(scope="module")
def vibrating_stops():
    return [simulate("vibrating_stop", seed=seed) for seed in range(6)]


def _the_stop(log):
    """The stop between the moves (the truth's, with the hold after ``settle_s``)."""
    return [s for s in true_stops(log.ground_truth) if 2.5 < s[0] and s[1] < log.t_s[-1] - 1.0]


def test_the_vibrating_stop_vibrates_above_the_quiet_thresholds(vibrating_stops):
    log = vibrating_stops[0]
    (t0, t1), = _the_stop(log)
    ta, accel = log.streams["accel"].readings()
    tg, gyro = log.streams["gyro"].readings()
    a = accel[(ta > t0 + 0.5) & (ta < t1), 1:]
    g = gyro[(tg > t0 + 0.5) & (tg < t1), 0]
    assert np.all(np.abs(a.std(axis=0) - VIBRATING_STOP_ACCEL_MPS2) < 0.1), a.std(axis=0)
    assert abs(g.std() - VIBRATING_STOP_GYRO_RADPS) < 0.01, g.std()
    st = CONFIG.stillness
    assert np.max(np.abs(g - np.median(g))) > st.max_gyro_radps
    assert np.max(np.abs(a - np.median(a, axis=0))) > st.max_accel_mps2
    # The true robot does stand there.
    truth = trajectory("vibrating_stop", seed=0).at(np.linspace(t0 + 0.1, t1 - 0.1, 50))
    assert np.max(truth.speed_mps) < 0.005


def test_a_vibrating_stop_holds_its_position_within_a_centimetre(vibrating_stops):
    """Issue 16's bar: the quiet-IMU test misses the stop and the estimate drifts; the vibration
    test holds it within 1 cm (how far the estimate moves once the stop has lasted 1 s)."""
    today, now = [], []
    for log in vibrating_stops:
        for config, out in ((QUIET_ONLY, today), (CONFIG, now)):
            est = localize(log, config, "gt", covariance="none")
            (hold,) = [h for h in stop_holds(log.t_s, est.X, log.ground_truth) if (h.t_start_s, h.t_end_s)
                       in _the_stop(log)]
            out.append(hold.drift_m)
    assert max(now) <= 0.01, now
    assert sum(d > 0.01 for d in today) >= len(today) - 1, today  # it did drift before


def test_compiled_reference_and_streaming_agree_on_a_vibrating_stop(vibrating_stops):
    """The new rule runs the same in the compiled filter, the reference and the streaming API."""
    log = vibrating_stops[1]
    start = best_start(log, CONFIG, "gt")
    pose, offset = start.pose, start.frame_yaw_offset_rad
    fast = run_estimator(log, CONFIG, np.array(pose), frame_yaw_offset_rad=offset)
    slow = reference_run(log, CONFIG, np.array(pose), frame_yaw_offset_rad=offset)
    assert np.sum(fast.diagnostics["kind"] == STILL) > np.sum(
        run_estimator(log, QUIET_ONLY, np.array(pose), frame_yaw_offset_rad=offset,
                      covariance="none").diagnostics["kind"] == STILL) + 100
    np.testing.assert_allclose(fast.X, slow.X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.P, slow.P, rtol=1e-9, atol=1e-12)
    for key in ("kind", "sensor", "reason"):
        np.testing.assert_array_equal(fast.diagnostics[key], slow.diagnostics[key])

    X = streamed_states(log, CONFIG, pose, offset)
    np.testing.assert_allclose(X, fast.X, rtol=0, atol=1e-12)


# ------------------------------------------------------------------------------------ the real logs


def _ground_speed(log) -> np.ndarray:
    """Ground-truth speed at each row over 0.2 s [m/s] (NaN at the ends)."""
    t, xy, k = log.t_s, log.ground_truth.position_m[:, :2], 20
    speed = np.full(t.size, np.nan)
    speed[k:-k] = np.hypot(*(xy[2 * k:] - xy[:-2 * k]).T) / (t[2 * k:] - t[:-2 * k])
    return speed


@needs_data
def test_the_vibration_test_says_still_on_real_stops_and_not_in_motion(real_logs):
    """On the task logs the vibration test adds zero-velocity updates at a stop the quiet test
    misses (task2_1, 40.2-41.1 s: 39 of them), and none while the robot drives: outside the
    truth's stops only as the robot starts off, within a quarter of a second."""
    caught = []
    for name in TASK_LOGS:
        log = real_logs[name]
        rows = {}
        for label, config in (("quiet", QUIET_ONLY), ("both", CONFIG)):
            est = localize(log, config, "gt", covariance="none")
            d = est.diagnostics
            rows[label] = est.row_time(d["t_s"][d["kind"] == STILL])
        extra = np.setdiff1d(np.round(rows["both"], 6), np.round(rows["quiet"], 6))
        speed = _ground_speed(log)[np.clip(np.searchsorted(log.t_s, extra), 0, log.n_samples - 1)]
        assert np.all(np.nan_to_num(speed) < 0.1), (name, np.nanmax(speed))  # never while driving
        stops = true_stops(log.ground_truth, min_duration_s=0.3, max_speed_mps=0.01)
        in_stop = np.zeros(extra.size, bool)
        for t0, t1 in stops:
            inside = (extra >= t0) & (extra <= t1)
            in_stop |= inside
            if inside.sum() >= 20 and not np.any((rows["quiet"] >= t0) & (rows["quiet"] <= t1)):
                caught.append((name, t0, t1))
        ends = np.array([t1 for _, t1 in stops])
        late_s = [float(np.min(np.abs(t - ends))) for t in extra[~in_stop]]
        assert all(late <= 0.25 for late in late_s), (name, late_s)
    assert caught, "the vibration test caught no real stop the quiet test misses"
