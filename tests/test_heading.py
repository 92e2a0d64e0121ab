"""Heading without ground truth: the blind start's heading posterior, the frame-aligned yaw figures.

The start search's heading uncertainty is checked against the Cramer-Rao bound where the ranges
see the heading to first order, against the 1/cos geometry where they do not, and against its
own errors on simulated runs; the real logs' blind runs against the issue's bars (frame-aligned
yaw RMSE, deviation from the run's own offset, position RMSE no worse than before).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from arenaloc.arena import Arena
from arenaloc.config import default_config
from arenaloc.estimator import init
from arenaloc.estimator.batch import best_start, localize, start_covariance
from arenaloc.estimator.common import initial_covariance
from arenaloc.estimator.state import FRAME_YAW, YAW
from arenaloc.evaluation.metrics import (
    accuracy,
    aligned_yaw_error_deg,
    frame_offset_rad,
    yaw_deviation_episodes,
    yaw_error_deg,
    yaw_glitch_rows,
    yaw_jumps,
    yaw_nees_in_start_frame,
    yaw_time_offset_s,
)
from arenaloc.log import GroundTruth

from .conftest import TASK_LOGS, needs_data, slow_except

SENSORS = [0, 1, 2]


def _exact_ranges(config, walls, x, y, yaw):
    """The three ToF ranges the model predicts at a pose (residuals against zero ranges, negated)."""
    return -init.range_residuals(config, walls, SENSORS, np.zeros(3), x, y, yaw)


def _cramer_rao_yaw_std(config, walls, pose, std_m):
    """Linearised heading standard deviation of a 3-range, 3-unknown fit (numerical Jacobian)."""
    J = np.empty((3, 3))
    for k in range(3):
        step = np.zeros(3)
        step[k] = 1e-6
        J[:, k] = (_exact_ranges(config, walls, *(np.array(pose) + step))
                   - _exact_ranges(config, walls, *(np.array(pose) - step))) / 2e-6
    W = np.diag(1.0 / std_m**2)
    return math.sqrt(np.linalg.inv(J.T @ W @ J)[2, 2])


def test_an_oblique_start_gets_the_cramer_rao_heading_std():
    """Beams meeting the walls at 20 degrees see the heading to first order: where the posterior is
    narrow enough for the ranges to be linear in the heading over it (a few mm), its std is the
    linearised (Fisher) one, and its mean the true heading. (Over a degree the profile is skewed:
    with 3 mm per range it is 27% wider than the linearised std.)"""
    config = default_config()
    walls = Arena.from_config(config.arena).walls
    pose = (0.05, -0.85, math.radians(-70.0))
    std_m = np.full(3, 0.001)
    post = init.heading_posterior(config, walls, SENSORS, _exact_ranges(config, walls, *pose), std_m,
                                  (pose[0] + 0.01, pose[1] - 0.01, pose[2] + math.radians(1.0)), math.radians(5.0))
    bound = _cramer_rao_yaw_std(config, walls, pose, std_m)
    assert 0.1 < math.degrees(bound) < 0.5  # the case is oblique, not degenerate
    assert post.std_rad == pytest.approx(bound, rel=0.1)
    assert abs(post.yaw_rad - pose[2]) < 0.1 * bound
    assert math.hypot(post.x_m - pose[0], post.y_m - pose[1]) < 1e-3


def test_a_square_start_is_bounded_by_the_one_over_cos_geometry():
    """Beams square to the walls: the first derivative vanishes (Cramer-Rao says nothing), yet the
    ranges bound the heading to about sqrt(2 sigma / width); the posterior says so, centred on the
    square heading, and a heading mirrored about it fits equally and is covered."""
    config = default_config()
    walls = Arena.from_config(config.arena).walls
    pose = (0.02, -0.9, -math.pi / 2)
    sigma = 0.01 / math.sqrt(10)
    post = init.heading_posterior(config, walls, SENSORS, _exact_ranges(config, walls, *pose), np.full(3, sigma),
                                  pose, math.radians(5.0))
    width_m = config.arena.x_max_m - config.arena.x_min_m
    scale = math.sqrt(2 * sigma / width_m)
    assert 0.5 * scale < post.std_rad < 2.0 * scale, (math.degrees(post.std_rad), math.degrees(scale))
    assert abs(post.yaw_rad - pose[2]) < math.radians(0.1)
    # A true heading 1.5 deg off square, searched from the square one: the mean stays between the
    # mirror images and the std covers the true one.
    tilted = (pose[0], pose[1], pose[2] + math.radians(1.5))
    post = init.heading_posterior(config, walls, SENSORS, _exact_ranges(config, walls, *tilted), np.full(3, sigma),
                                  pose, math.radians(5.0))
    assert abs(post.yaw_rad - tilted[2]) < 1.5 * post.std_rad


def test_a_blind_start_defines_its_frame_and_moves_its_uncertainty_to_the_frame_offset():
    config = default_config()
    P = init.blind_start_covariance(config, math.radians(2.0))
    assert P[FRAME_YAW, FRAME_YAW] == pytest.approx(math.radians(2.0) ** 2)
    assert P[YAW, YAW] == pytest.approx(init.START_FRAME_YAW_STD_RAD**2)
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_a_reinitialisation_knows_its_heading_as_a_start_does():
    """A re-found pose gets the start's heading posterior from the ranges it was found from (one
    latest reading per sensor: std noise_m each; n averaged still readings: noise_m / sqrt(n)),
    not the fixed init.blind_yaw_std_deg; the covariance puts that std on the sensors' heading
    yaw + frame_yaw and keeps the frame offset's own variance."""
    config = default_config()
    walls = Arena.from_config(config.arena).walls
    pose = (0.3, -0.4, math.radians(25.0))
    ranges = _exact_ranges(config, walls, *pose)
    one = init.ranges_heading(config, walls, SENSORS, ranges, pose)
    noise = np.array([s.noise_m for s in config.tof.sensors])
    direct = init.heading_posterior(config, walls, SENSORS, ranges, noise, pose, math.radians(config.init.blind_yaw_std_deg))
    assert one == direct
    bound = _cramer_rao_yaw_std(config, walls, pose, noise)
    assert one.std_rad == pytest.approx(bound, rel=0.3)
    assert one.std_rad < 0.2 * math.radians(config.init.blind_yaw_std_deg)
    many = init.ranges_heading(config, walls, SENSORS, ranges, pose, np.full(3, 16))
    assert many.std_rad == pytest.approx(one.std_rad / 4, rel=0.15)

    frame_var = math.radians(0.5) ** 2
    P = init.reinitialised_covariance(config, one, frame_var)
    sensors_heading = np.zeros(P.shape[0])
    sensors_heading[[YAW, FRAME_YAW]] = 1.0
    assert sensors_heading @ P @ sensors_heading == pytest.approx(one.std_rad**2)
    assert P[FRAME_YAW, FRAME_YAW] == pytest.approx(frame_var)
    assert np.all(np.linalg.eigvalsh(P) > 0)
    blind = initial_covariance(config, blind=True)
    others = [k for k in range(P.shape[0]) if k not in (YAW, FRAME_YAW)]
    assert np.array_equal(P[np.ix_(others, others)], blind[np.ix_(others, others)])


def _truth(yaw_deg, dt_s=0.005):
    n = len(yaw_deg)
    half = np.radians(np.asarray(yaw_deg, dtype=float)) / 2
    quat = np.column_stack([np.cos(half), np.zeros(n), np.zeros(n), np.sin(half)])
    return GroundTruth(np.arange(n) * dt_s, np.zeros((n, 3)), quat)


def _turns_deg(t_s):
    """A circuit's heading: still, a turn at 100 deg/s switched on and off abruptly, a turn whose
    rate ramps at 4000 deg/s^2 and back, a reversal (bump): none of it is a glitch."""
    rate = np.where((t_s > 1.0) & (t_s < 1.9), 100.0, 0.0)
    rate += np.clip(4000.0 * np.minimum(t_s - 2.5, 3.5 - t_s), 0.0, 110.0) * ((t_s > 2.5) & (t_s < 3.5))
    rate += np.where((t_s > 4.0) & (t_s < 4.02), 100.0, 0.0) - np.where((t_s >= 4.02) & (t_s < 4.04), 100.0, 0.0)
    return np.concatenate([[0.0], np.cumsum(rate[:-1] * 0.005)])


def test_yaw_glitches_are_spikes_the_body_rate_does_not_explain():
    """Synthetic glitches (a 2 deg jump relaxing back over 30 ms, a lone 0.8 deg spike) on a
    heading with abrupt rate switches, fast ramps and a bump are found, and nothing else is."""
    t = np.arange(1200) * 0.005
    clean = _turns_deg(t)
    assert yaw_jumps(_truth(clean)).size == 0
    glitched = clean.copy()
    glitched[300:306] += 2.0 * np.array([1.0, 0.85, 0.7, 0.55, 0.4, 0.25])  # inside the 100 deg/s turn
    glitched[700] += 0.8
    jumps = yaw_jumps(_truth(glitched))
    assert set(jumps.tolist()) >= {300, 700} and np.all((np.abs(jumps - 300) <= 6) | (np.abs(jumps - 700) <= 1))
    mask = yaw_glitch_rows(_truth(glitched))
    assert mask[290:311].all() and mask[690:711].all() and mask.sum() < 60
    # The estimate follows the body, so the raw deviation counts the glitch and the clean one does not.
    X = np.zeros((t.size, 8))
    X[:, YAW] = np.radians(clean + 5.0)
    a = accuracy(X, _truth(glitched))
    assert a.yaw_aligned_max_deviation_deg > 1.9
    assert a.yaw_aligned_max_deviation_clean_deg < 0.05 and a.yaw_glitch_rows == mask.sum()


def test_the_time_offset_recovers_a_late_estimate():
    """An estimate 8 ms late through the turns: the raw deviation is 0.8 deg at 100 deg/s, the
    timed one removes it and reports the shift."""
    t = np.arange(1200) * 0.005
    X = np.zeros((t.size, 8))
    X[:, YAW] = np.radians(np.interp(t - 0.008, t, _turns_deg(t)) + 3.0)
    a = accuracy(X, _truth(_turns_deg(t)))
    assert a.yaw_aligned_max_deviation_deg > 0.7
    assert abs(a.yaw_time_offset_s + 0.008) <= 0.0005
    assert a.yaw_aligned_max_deviation_timed_deg < 0.05
    shift, _ = yaw_time_offset_s(X, _truth(np.full(t.size, np.nan)))
    assert math.isnan(shift)


def test_deviation_episodes_say_where_the_error_is_over_the_limit():
    """Stretches over the limit after the start, apart by more than the gap, each with its signed
    peak; rows in the first second and excluded rows do not count; none when the bar is met."""
    t = np.arange(0, 10, 0.005)
    a = np.zeros(t.size)
    a[t < 0.5] = 3.0  # the start: not counted
    a[(t >= 2.0) & (t < 2.2)] = -1.5
    a[(t >= 2.25) & (t < 2.3)] = -1.2  # 50 ms later: the same stretch
    a[np.argmin(np.abs(t - 2.1))] = -1.8
    a[(t >= 6.0) & (t < 6.1)] = 1.3
    glitch = (t >= 8.0) & (t < 8.05)
    a[glitch] = 5.0
    eps = yaw_deviation_episodes(a, t, 1.0, exclude=glitch)
    assert [(round(e.start_s, 3), round(e.end_s, 3), round(e.peak_s, 3), e.peak_deg) for e in eps] == [
        (2.0, 2.295, 2.1, -1.8), (6.0, 6.095, 6.0, 1.3)]
    assert yaw_deviation_episodes(a, t, 2.0, exclude=glitch) == []
    assert len(yaw_deviation_episodes(a, t, 2.0)) == 1  # the glitch, when not excluded


def test_frame_offset_is_the_circular_mean():
    e = np.radians([179.0, -179.0, 178.0, -178.0, np.nan])
    assert abs(math.remainder(frame_offset_rad(e) - math.pi, 2 * math.pi)) < 1e-12
    assert math.isnan(frame_offset_rad(np.array([np.nan])))


def test_aligned_yaw_figures_remove_a_constant_offset_only():
    """An estimate 7 deg off the truth's frame, plus a 1-deg bump 3 s in: the aligned error is the
    bump about its mean, the offset 7 deg; the max deviation counts from 1 s after the start."""
    t = np.arange(2000) * 0.005
    true_yaw = 170.0 + 20.0 * np.sin(t)  # crosses +-180
    bump = np.where((t > 3.0) & (t < 3.5), 1.0, 0.0)
    truth = _truth(true_yaw)
    X = np.zeros((t.size, 8))
    X[:, YAW] = np.radians(true_yaw + 7.0 + bump)
    aligned, offset = aligned_yaw_error_deg(X, truth)
    assert offset == pytest.approx(7.0 + bump.mean(), abs=1e-3)
    np.testing.assert_allclose(aligned, bump - bump.mean(), atol=1e-3)
    P = np.zeros((t.size, 8))
    P[:, YAW] = np.radians(0.5) ** 2
    a = accuracy(X, truth, P)
    assert a.yaw_aligned_rmse_deg == pytest.approx(np.sqrt(np.mean((bump - bump.mean()) ** 2)), abs=1e-3)
    assert a.yaw_aligned_max_deviation_deg == pytest.approx(1.0 - bump.mean(), abs=1e-3)
    assert 3.0 < a.yaw_aligned_max_deviation_clean_at_s < 3.5  # where: inside the bump
    assert a.yaw_std_after_start_deg == pytest.approx(0.5)
    # In the start's frame the offset is the first second's, 7 deg: the NEES is the bump's alone.
    n = yaw_nees_in_start_frame(X, P, truth)
    np.testing.assert_allclose(n, (bump / 0.5) ** 2, atol=1e-6)
    assert a.yaw_nees_mean == pytest.approx(np.mean((bump / 0.5) ** 2), abs=1e-6)
    assert math.isnan(accuracy(X, truth).yaw_nees_mean)  # without P, no NEES


@pytest.mark.slow
def test_blind_start_heading_std_is_consistent_on_the_simulator():
    """Blind starts on simulated circuits (the truth is the sensors' heading): the start heading's
    errors against the std it reports are chi-square, and the run's yaw in the start frame is
    consistent. Six seeds here; benchmarks/blind_heading.py runs 50."""
    from arenaloc.evaluation.montecarlo import blind_heading
    from arenaloc.simulation import matched_config

    b = blind_heading(matched_config(), range(6))
    lower, upper = b.start_nees_band
    assert lower < b.start_nees < upper, (b.start_error_deg, b.start_std_deg)
    assert np.all(np.abs(b.start_error_deg) < 3 * b.start_std_deg)
    assert 0.3 < float(np.mean(b.yaw_nees)) < 3.0, b.yaw_nees
    assert np.all(b.aligned_yaw_rmse_deg < 0.3), b.aligned_yaw_rmse_deg


#: Position RMSE of ``--init blind`` before this start search (main at dde9a49), the bar's reference [m].
BLIND_POSITION_RMSE_BEFORE_M = {"task1_1": 0.008157, "task1_2": 0.007585, "task2_1": 0.008952,
                                "task2_2": 0.008762, "task2_3": 0.009856}


@needs_data
@pytest.mark.parametrize("name", slow_except(TASK_LOGS, "task1_1"))
def test_blind_heading_on_the_real_logs(real_logs, name):
    """The issue's bars: frame-aligned yaw RMSE <= 0.3 deg on straight-line logs and <= 0.6 deg on
    circuits, within 1 deg of the run's own offset after the first second on the straight-line
    logs, and position RMSE no worse than before by more than 0.2 mm."""
    log = real_logs[name]
    est = localize(log, default_config(), "blind")
    a = accuracy(est.X, log.ground_truth, est.P)
    straight = name.startswith("task1")
    assert a.yaw_aligned_rmse_deg <= (0.3 if straight else 0.6), a
    if straight:
        assert a.yaw_aligned_max_deviation_deg <= 1.0, a
    assert a.position_rmse_m <= BLIND_POSITION_RMSE_BEFORE_M[name] + 0.0002, a
    # The run starts with its scoring run's heading uncertainty, tighter than the start window's alone.
    start = best_start(log, default_config(), "blind")
    P0 = start_covariance(log, default_config(), est.x0, blind=True)
    assert np.allclose(est.x0, start.pose)
    window_std_deg = math.degrees(math.sqrt(P0[FRAME_YAW, FRAME_YAW]))
    assert 0.05 < math.degrees(start.heading_std_rad) < window_std_deg < 5.0


def test_the_report_shows_the_heading_figures():
    from arenaloc.evaluation.report import heading_table

    t = np.arange(400) * 0.005
    truth = _truth(10.0 * t)
    X = np.zeros((t.size, 8))
    X[:, YAW] = np.radians(10.0 * t + 3.0)
    html = heading_table(accuracy(X, truth))
    assert "3.00" in html and "RPE yaw" in html and html.count("<tr>") == 7


def test_a_streamed_blind_run_starts_as_the_batch_one():
    """``stream_estimates`` (``run --stream``) takes the same blind start covariance as ``run_estimator``."""
    from arenaloc.estimator.batch import run_estimator, stream_estimates
    from arenaloc.simulation import simulate

    log = simulate("circuit", seed=1)
    config = default_config()
    start = best_start(log, config, "blind")
    assert start.blind and start.heading_std_rad is not None
    whole = run_estimator(log, config, **start.run_kwargs(), covariance="diag")
    chunks = list(stream_estimates(log, config, **start.run_kwargs(), covariance="diag", chunk_rows=3000))
    np.testing.assert_allclose(np.concatenate([c[1] for c in chunks]), whole.X, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.concatenate([c[2] for c in chunks]), whole.P, rtol=0, atol=1e-15)


def _lagged_gyro_log(lag_s, dt_s=0.005, rows=4000):
    """A heading with turns of changing rate, its truth at 200 Hz, and a gyro at 104 Hz whose
    reading ``k`` is the rate at ``k / 104 - lag_s`` and appears on the first row at or after ``k / 104``."""
    from arenaloc.log import SensorLog, Stream

    t = np.arange(rows) * dt_s

    def rate(tt):
        return 1.5 * np.sin(2 * np.pi * 0.4 * tt) * np.sin(2 * np.pi * 0.07 * tt)

    fine = np.arange(0.0, t[-1], 1e-4)
    yaw = np.interp(t, fine, np.cumsum(rate(fine)) * 1e-4)
    half = yaw / 2
    truth = GroundTruth(t, np.zeros((rows, 3)), np.column_stack([np.cos(half), 0 * t, 0 * t, np.sin(half)]))
    tk = np.arange(0.0, t[-1], 1 / 104)
    at = np.ceil(tk / dt_s - 1e-9).astype(int)
    tk, at = tk[at < rows], at[at < rows]
    values = np.zeros((rows, 3))
    values[at, 0] = rate(tk - lag_s)
    is_reading = np.zeros(rows, dtype=bool)
    is_reading[at] = True
    held = np.maximum.accumulate(np.where(is_reading, np.arange(rows), 0))
    return SensorLog("lagged", t, {"gyro": Stream("gyro", t, values[held], is_reading)}, truth)


@pytest.mark.parametrize("lag_s", [0.0, 0.008])
def test_the_gyro_lag_is_found_against_the_truth(lag_s):
    """The gyro's lag against the truth is its own latency plus the wait of a 104 Hz packet for the
    next 200 Hz row (0-4.8 ms, 2.4 ms on average), to a fraction of a millisecond."""
    from arenaloc.calibration.timing import gyro_lag

    gyro = default_config().gyro.model_copy(update={"scale": 1.0, "bias_radps": 0.0})
    lag = gyro_lag(_lagged_gyro_log(lag_s), gyro)
    assert abs(lag.value - (lag_s + 0.0024)) < 0.0005, lag
    assert lag.std < 0.0005


def _with_gyro_latency(config, latency_s):
    return config.model_copy(update={"gyro": config.gyro.model_copy(update={"latency_s": latency_s})})


def test_a_late_gyro_is_modelled_in_its_update_and_every_reading_keeps_its_time():
    """``gyro.latency_s = L``: a reading is the rate L before its time, so its update turns the
    heading L times its change of the rate further (rules.late_rate_yaw_gain); the readings keep
    their times (a live run, its recording and a batch run apply the same events). On a gyro late
    by L the heading then tracks the truth as an on-time gyro's does."""
    from arenaloc.estimator.batch import events_from_log, run_estimator
    from arenaloc.estimator.filter import Estimator
    from arenaloc.estimator.state import YAW_RATE
    from arenaloc.simulation import simulate

    config = default_config()
    late = _with_gyro_latency(config, 0.007)
    on_time, lagged = Estimator(config, 0.0, (0.0, -0.9, 0.0)), Estimator(late, 0.0, (0.0, -0.9, 0.0))
    for est in (on_time, lagged):
        est.update_gyro(0.01, (0.5, 0.0, 0.0))
    assert on_time.x[YAW_RATE] > 0.4 and lagged.x[YAW_RATE] == pytest.approx(on_time.x[YAW_RATE], abs=1e-15)
    assert lagged.x[YAW] - on_time.x[YAW] == pytest.approx(0.007 * on_time.x[YAW_RATE], rel=1e-12)

    log = simulate("circuit", seed=1)
    a, b = events_from_log(log, config), events_from_log(log, late)
    assert np.array_equal(a.t_s, b.t_s) and np.array_equal(a.kind, b.kind)

    # A gyro 8 ms late, on rows of a 200 Hz log (another 2.4 ms on average): heading error RMSE.
    lagged_log = _lagged_gyro_log(0.008)
    exact = config.model_copy(update={"gyro": config.gyro.model_copy(update={"scale": 1.0, "bias_radps": 0.0})})
    rmse = {}
    for latency_s in (0.0, 0.0104):
        est = run_estimator(lagged_log, _with_gyro_latency(exact, latency_s), np.zeros(3), covariance="none")
        rmse[latency_s] = float(np.sqrt(np.mean(np.radians(yaw_error_deg(est.X, lagged_log.ground_truth)) ** 2)))
    assert rmse[0.0104] < 0.05 * rmse[0.0], rmse  # measured: 0.010 deg against 0.46 deg

def test_a_blind_start_stays_where_it_was_when_its_run_says_nothing_usable():
    """A scoring run whose frame offset or its std is not a finite positive figure leaves the start
    unmoved, with the start window's heading uncertainty; a usable one moves the heading and gives
    its std."""
    from arenaloc.estimator.batch import ChosenStart, ScoredRun, refined_blind_start
    from arenaloc.simulation import simulate

    log = simulate("circuit", seed=1)
    config = default_config()
    pose = init.blind_candidates(log, config)[0]
    for run in (ScoredRun(0.1, math.nan, 0.01), ScoredRun(0.1, 0.01, math.nan), ScoredRun(0.1, 0.01, 0.0)):
        assert refined_blind_start(log, config, pose, run) == ChosenStart(pose, True, 0.0, None), run
    moved = refined_blind_start(log, config, pose, ScoredRun(0.1, 0.01, 0.002))
    assert moved.heading_std_rad == 0.002 and moved.blind
    assert moved.pose[2] == pytest.approx(pose[2] + 0.01, abs=1e-12)
    assert math.hypot(moved.pose[0] - pose[0], moved.pose[1] - pose[1]) < 0.03
