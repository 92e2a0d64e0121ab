"""The simulator: determinism, timing and rates, conventions, CSV round trip, and the filter on it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arenaloc.config import default_config
from arenaloc.errors import ArenalocError
from arenaloc.estimator.batch import localize
from arenaloc.evaluation.metrics import accuracy
from arenaloc.io.csv import read_csv_log, write_csv_log
from arenaloc.log import STREAM_COLUMNS, TOF_STREAMS
from arenaloc.simulation import EXAMPLE_HOLES, SCENARIOS, Limits, SensorModel, simulate, trajectory
from arenaloc.simulation.sensors import arena_walls

STREAMS = ("accel", "gyro", "mag", *TOF_STREAMS)


@pytest.fixture(scope="module")
def circuit():
    return simulate("circuit", seed=0)


@pytest.fixture(scope="module")
def circuit_estimate(circuit):
    return localize(circuit, default_config(), "gt")


def _same_log(a, b) -> bool:
    if a.name != b.name or not np.array_equal(a.t_s, b.t_s) or not np.array_equal(a.clock_s, b.clock_s):
        return False
    if set(a.streams) != set(b.streams):
        return False
    for name in a.streams:
        if not (np.array_equal(a.streams[name].values, b.streams[name].values)
                and np.array_equal(a.streams[name].is_reading, b.streams[name].is_reading)):
            return False
    ga, gb = a.ground_truth, b.ground_truth
    return np.array_equal(ga.position_m, gb.position_m) and np.array_equal(ga.quaternion_wxyz, gb.quaternion_wxyz)


# ------------------------------------------------------------------------------------ the API


def test_same_seed_same_log_and_different_seed_different_log():
    a = simulate("straight", seed=3)
    assert _same_log(a, simulate("straight", seed=3))
    b = simulate("straight", seed=4)
    assert not _same_log(a, b)
    assert not np.array_equal(a.ground_truth.position_m[: b.n_samples], b.ground_truth.position_m[: a.n_samples])


def test_log_layout(circuit):
    assert circuit.name == "sim_circuit_s0"
    assert dict(circuit.meta) == {"format": "simulated", "scenario": "circuit", "seed": "0"}
    assert set(circuit.streams) == set(STREAMS)
    for name in STREAMS:
        stream = circuit.streams[name]
        assert stream.columns == STREAM_COLUMNS[name]
        assert np.array_equal(stream.t_s, circuit.t_s)
        assert stream.is_reading[0] and np.all(np.isfinite(stream.values))
        # Zero-order hold: a row that is not a reading repeats the row before.
        held = ~stream.is_reading
        held[0] = False
        assert np.array_equal(stream.values[held], stream.values[np.flatnonzero(held) - 1])
    np.testing.assert_allclose(np.diff(circuit.t_s), 0.005, atol=1e-12)
    gt = circuit.ground_truth
    assert gt.valid_quaternion().all() and gt.valid_position().all()
    np.testing.assert_allclose(gt.position_m[:, 2], 0.24)
    for name in TOF_STREAMS:
        _, v = circuit.streams[name].readings()
        assert np.all(v[:, 3] == 0)
        assert 20 <= v[:, 1].min() and v[:, 1].max() <= 190  # ambient ~50-150 kcps
        assert 100 <= np.median(v[:, 2]) <= 10000 and np.all(v[:, 2] > 0)  # signal


def test_unknown_scenario_and_options_are_one_line_errors():
    with pytest.raises(ArenalocError) as err:
        simulate("loop")
    msg = str(err.value)
    assert "\n" not in msg and "'loop'" in msg
    assert all(name in msg for name in ("circuit", "straight", "spin", "random", "still", "tour", "vibrating_stop"))
    assert set(SCENARIOS) == {"circuit", "straight", "spin", "random", "still", "tour", "vibrating_stop"}
    with pytest.raises(ArenalocError, match="unknown option"):
        simulate("still", wobble=1)
    with pytest.raises(ArenalocError, match="imu_packet_loss"):
        simulate("still", imu_packet_loss=0.9)
    with pytest.raises(ArenalocError, match="too short"):
        simulate("circuit", duration_s=15.0)
    with pytest.raises(ArenalocError, match="seed"):
        simulate("still", seed=-1)


def test_duration_and_trajectory_options():
    log = simulate("circuit", seed=1, duration_s=60.0)
    assert log.clock_s[-1] == pytest.approx(60.0, abs=0.02)
    assert simulate("still", duration_s=5.0).clock_s[-1] == pytest.approx(5.0, abs=0.02)
    two = simulate("straight", laps=2)
    one = simulate("straight")
    assert two.duration_s > one.duration_s + 8.0  # a second out-and-back (the stills at the ends stay)


@pytest.mark.parametrize("name", sorted(SCENARIOS))
def test_trajectories_are_smooth_limited_and_start_and_end_still(name):
    limits = Limits()
    traj = SCENARIOS[name].trajectory(np.random.default_rng(7), None)
    assert traj.violations(limits) == []
    dt = np.diff(traj.t_s)
    np.testing.assert_allclose(dt, 0.005, atol=1e-9)
    # No jumps: velocities change by at most the acceleration limit times the step.
    assert np.max(np.abs(np.diff(traj.vx))) <= limits.accel_mps2 * 0.005 * 1.01
    assert np.max(np.abs(np.diff(traj.yaw_rate))) <= limits.yaw_accel_radps2 * 0.005 * 1.01
    # Derivatives are consistent with the pose.
    np.testing.assert_allclose(np.gradient(traj.x, traj.t_s)[1:-1], traj.vx[1:-1], atol=2e-3)
    np.testing.assert_allclose(np.gradient(traj.yaw, traj.t_s)[1:-1], traj.yaw_rate[1:-1], atol=2e-3)
    still = (traj.speed_mps < 1e-9) & (np.abs(traj.yaw_rate) < 1e-9)
    n = int(1.5 / 0.005)
    assert still[:n].all() and still[-n:].all()
    if name != "spin":
        assert math.hypot(traj.x[0], traj.y[0] + 0.95) < 0.05
        assert abs(math.remainder(traj.yaw[0] + math.pi / 2, 2 * math.pi)) < math.radians(5)


# ------------------------------------------------------------------------------------ timing


def test_true_rates_and_sample_clock(circuit):
    duration = circuit.duration_s
    clock = circuit.clock_s
    assert np.all(np.diff(clock) >= 0) and clock[0] == circuit.t_s[0]
    for name in ("accel", "gyro"):
        assert 100 <= circuit.streams[name].n_readings / duration <= 104.5
    assert np.array_equal(circuit.streams["accel"].is_reading, circuit.streams["gyro"].is_reading)
    assert 45 <= circuit.streams["mag"].n_readings / duration <= 55
    for name in TOF_STREAMS:
        rows = np.flatnonzero(circuit.streams[name].is_reading)
        assert np.all(np.diff(rows) == 20)
        assert circuit.streams[name].n_readings / duration == pytest.approx(10.0, abs=0.1)
    # IMU packets: one board tick apart, or 2-3 when packets were lost (~2.5 %).
    ticks = np.round(np.diff(clock[circuit.streams["gyro"].is_reading]) * 104).astype(int)
    assert set(np.unique(ticks)) <= {1, 2, 3, 4}
    lost = np.sum(ticks - 1) / np.sum(ticks)
    assert 0.01 <= lost <= 0.04
    # The row clock advances per packet received, so physical time runs ahead by the loss.
    ahead = (clock[-1] - circuit.t_s[-1]) / circuit.t_s[-1]
    assert ahead == pytest.approx(lost / (1 - lost), rel=0.05)
    # Between packets the clock follows row time and never reaches the next packet's time.
    packet_rows = np.flatnonzero(circuit.streams["gyro"].is_reading)
    assert np.all(clock[packet_rows[1:] - 1] < clock[packet_rows[1:]])


def test_row_clock_can_be_physical_time():
    log = simulate("still", duration_s=10.0, row_clock_follows_packets=False)
    assert np.max(np.abs(log.clock_s - log.t_s)) <= 0.005 + 1e-9
    assert 100 <= log.streams["gyro"].n_readings / log.duration_s <= 103


# ------------------------------------------------------------------------------------ sensor conventions


def test_sensor_conventions_match_the_profile():
    cfg = default_config()
    log = simulate("spin", seed=2)
    t, gyro = log.streams["gyro"].readings()
    traj = trajectory("spin", seed=2).at(log.physical_time(t))
    rate = cfg.gyro.sign * cfg.gyro.scale * gyro[:, cfg.gyro.axis] - cfg.gyro.bias_radps
    assert np.sqrt(np.mean((rate - traj.yaw_rate) ** 2)) < 0.003
    still = np.abs(traj.yaw_rate) < 1e-9
    assert abs(np.mean(rate[still])) < 3e-4
    _, acc = log.streams["accel"].readings()
    a = cfg.accel
    assert np.mean(acc[still, 0]) == pytest.approx(10.002, abs=0.01)
    assert np.mean(a.forward_sign * acc[still, a.forward_axis]) == pytest.approx(a.bias_forward_mps2, abs=0.005)
    assert np.mean(a.left_sign * acc[still, a.left_axis]) == pytest.approx(a.bias_left_mps2, abs=0.005)


def test_accelerometer_sees_forward_acceleration_with_the_profile_axes():
    cfg = default_config().accel
    log = simulate("straight", seed=0, accel_vibration_mps2=0.0, accel_vibration_vertical_mps2=0.0,
                   imu_lever_m=(0.0, 0.0))
    t, acc = log.streams["accel"].readings()
    traj = trajectory("straight", seed=0).at(log.physical_time(t))
    fwd, left = traj.body_accel()
    meas_fwd = cfg.forward_sign * acc[:, cfg.forward_axis] - cfg.bias_forward_mps2
    meas_left = cfg.left_sign * acc[:, cfg.left_axis] - cfg.bias_left_mps2
    assert np.sqrt(np.mean((meas_fwd - fwd) ** 2)) < 0.02
    assert np.sqrt(np.mean((meas_left - left) ** 2)) < 0.02
    assert np.std(fwd) > 0.1  # the check has something to see


def test_magnetometer_heading_turns_against_the_robot():
    model = SensorModel(mag_noise_T=0.0, mag_lsb_T=0.0)
    log = simulate("spin", seed=1, model=model)
    t, mag = log.streams["mag"].readings()
    yaw = log.ground_truth.yaw_rad()[np.searchsorted(log.t_s, t)]
    v = np.linalg.solve(np.reshape(model.mag_soft_iron, (2, 2)), (mag[:, 1:] - model.mag_hard_iron_T).T).T
    heading = np.arctan2(v[:, 1], v[:, 0])
    err = np.angle(np.exp(1j * (heading - (model.mag_field_direction_rad - yaw))))
    assert np.max(np.abs(err)) < 1e-6
    np.testing.assert_allclose(np.hypot(*v.T), model.mag_field_T, rtol=1e-9)


def test_tof_ranges_are_ray_casts_from_the_truth():
    log = simulate("random", seed=5, tof_noise_m=0.0)
    from arenaloc.arena import ray_cast

    walls = arena_walls(SensorModel())
    gt = log.ground_truth
    yaw = gt.yaw_rad()
    for name, angle in zip(TOF_STREAMS, (90.0, 180.0, -90.0)):
        rows = np.flatnonzero(log.streams[name].is_reading)[::7]
        for i in rows:
            hit = ray_cast(walls, gt.position_m[i, 0], gt.position_m[i, 1], yaw[i] + math.radians(angle))
            assert log.streams[name].values[i, 0] == pytest.approx(hit.range_m, abs=1e-9)


def test_ground_truth_glitches_and_frame_offset():
    clean = simulate("circuit", seed=2)
    log = simulate("circuit", seed=2, gt_glitches=True, gt_yaw_offset_deg=4.0)
    gt = log.ground_truth
    assert int((~gt.valid_quaternion()).sum()) == 3
    assert np.all(gt.quaternion_wxyz[~gt.valid_quaternion()] == 0)
    ok = gt.valid_quaternion()
    d = np.degrees(np.angle(np.exp(1j * (gt.yaw_rad()[ok] - clean.ground_truth.yaw_rad()[ok]))))
    np.testing.assert_allclose(d, 4.0, atol=1e-9)
    # Position freezes: runs of rows held at the row before, then a 2-4 cm jump back to the truth.
    off = np.hypot(*(gt.position_m[:, :2] - clean.ground_truth.position_m[:, :2]).T)
    frozen = off > 0
    starts = np.flatnonzero(frozen[1:] & ~frozen[:-1]) + 1
    ends = np.flatnonzero(frozen[:-1] & ~frozen[1:]) + 1
    assert len(starts) == len(ends) == 3
    for a, b in zip(starts, ends):
        assert 3 <= b - a <= 12
        assert np.all(gt.position_m[a:b] == gt.position_m[a - 1])
        assert 0.015 <= np.hypot(*(gt.position_m[b, :2] - gt.position_m[b - 1, :2])) <= 0.045


def test_wall_holes_let_beams_see_the_outer_wall():
    walls = arena_walls(SensorModel(wall_holes=EXAMPLE_HOLES))
    assert walls.shape[0] == 4 + len(EXAMPLE_HOLES) + 4  # each hole splits one side in two; outer square
    plain = simulate("circuit", seed=0)
    holed = simulate("circuit", seed=0, wall_holes=EXAMPLE_HOLES)
    far = 0
    for name in TOF_STREAMS:
        m = plain.streams[name].is_reading
        far += int(np.sum(holed.streams[name].values[m, 0] - plain.streams[name].values[m, 0] > 0.5))
    assert far >= 20


def test_tof_range_limits_and_invalid_readings():
    log = simulate("circuit", seed=0, tof_max_range_m=1.5, tof_min_range_m=0.3, tof_invalid_fraction=0.1,
                   tof_invalid_status=(4, 7))
    plain = simulate("circuit", seed=0, tof_noise_m=0.0)
    for name in TOF_STREAMS:
        _, v = log.streams[name].readings()
        _, truth = plain.streams[name].readings()
        outside = (truth[:, 0] > 1.5 + 0.05) | (truth[:, 0] < 0.3 - 0.05)
        assert np.all(v[outside, 3] != 0)
        assert np.all((v[:, 0] >= 0.3) & (v[:, 0] <= 1.5))
        assert set(np.unique(v[:, 3])) <= {0.0, 2.0, 4.0, 7.0}
        assert 0.03 <= np.mean(np.isin(v[:, 3], (4, 7))) <= 0.2


# ------------------------------------------------------------------------------------ I/O


def test_csv_round_trip_keeps_readings_clock_and_truth(tmp_path, circuit):
    path = write_csv_log(circuit, tmp_path / "sim.csv")
    back = read_csv_log(path)
    np.testing.assert_array_equal(back.t_s, circuit.t_s)
    np.testing.assert_array_equal(back.clock_s, circuit.clock_s)
    assert set(back.streams) == set(circuit.streams)
    for name, stream in circuit.streams.items():
        t0, v0 = stream.readings()
        t1, v1 = back.streams[name].readings()
        np.testing.assert_array_equal(t1, t0)
        np.testing.assert_array_equal(v1, v0)
    np.testing.assert_array_equal(back.ground_truth.position_m, circuit.ground_truth.position_m)
    np.testing.assert_array_equal(back.ground_truth.quaternion_wxyz, circuit.ground_truth.quaternion_wxyz)


# ------------------------------------------------------------------------------------ the filter on simulated runs


def test_filter_on_a_simulated_circuit(circuit, circuit_estimate):
    acc = accuracy(circuit_estimate.X, circuit.ground_truth)
    assert acc.position_rmse_m <= 0.02, acc
    assert acc.yaw_rmse_deg <= 1.0, acc


def test_filter_with_wall_holes():
    log = simulate("circuit", seed=0, wall_holes=EXAMPLE_HOLES)
    acc = accuracy(localize(log, default_config(), "gt").X, log.ground_truth)
    assert acc.position_rmse_m <= 0.03, acc
    assert acc.yaw_rmse_deg <= 1.0, acc


def test_filter_on_a_stationary_robot_stays_within_a_centimetre():
    log = simulate("still", seed=0, duration_s=20.0)
    est = localize(log, default_config(), "gt")
    gt = log.ground_truth
    err = np.hypot(est.X[:, 0] - gt.position_m[:, 0], est.X[:, 3] - gt.position_m[:, 1])
    settled = log.t_s >= 1.0  # the first ToF readings pull a 2 cm prior by their own 1 cm noise
    assert np.max(err[settled]) <= 0.01, np.max(err[settled])
    yaw_err = np.degrees(np.angle(np.exp(1j * (est.X[:, 6] - gt.yaw_rad()))))
    assert np.max(np.abs(yaw_err)) <= 0.2


#: Monte Carlo runs of the circuit in CI (``benchmarks/monte_carlo.py`` runs more).
MC_RUNS = 50


def _monte_carlo(config, runs: int = MC_RUNS) -> tuple[np.ndarray, np.ndarray]:
    """Mean (x, y, yaw) NEES and position RMSE of each of ``runs`` seeds of the circuit."""
    from arenaloc.evaluation.montecarlo import monte_carlo

    mc = monte_carlo(config, range(runs))
    return mc.nees, mc.position_rmse_m


@pytest.mark.slow
def test_monte_carlo_matched_filter_is_consistent_and_accurate():
    """50 seeds of the circuit, filter matched to the simulator: NEES inside the two-sided 95% band.

    The mean of 50 runs' mean NEES of 3 states lies in ``chi2(150)`` quantiles / 50 = [2.36, 3.72]
    for a consistent filter (treating each run's mean as one 3-dof draw). Measured: 2.87
    (position 1.97 of 2, yaw 0.89 of 1), position RMSE 7.91 mm mean, 10.8 mm worst.
    """
    from scipy.stats import chi2

    from arenaloc.simulation import matched_config

    nees_means, rmse = _monte_carlo(matched_config())
    lower, upper = chi2.ppf([0.025, 0.975], 3 * MC_RUNS) / MC_RUNS
    assert lower < np.mean(nees_means) < upper, (lower, np.mean(nees_means), upper)
    assert np.mean(rmse) < 0.010 and np.max(rmse) < 0.015, (np.mean(rmse), np.max(rmse))


@pytest.mark.slow
def test_monte_carlo_real_profile_is_accurate_and_never_overconfident():
    """The same 50 circuits with the shipped profile: accuracy, and NEES below the band's top.

    The profile is tuned on the real logs and is conservative on the simulator (NEES 1.83,
    mostly because it claims 0.23 deg of yaw uncertainty where the simulated yaw error is
    0.05 deg): only the upper side of the band is asserted (see README, "The simulator").
    """
    from scipy.stats import chi2

    nees_means, rmse = _monte_carlo(default_config())
    upper = chi2.ppf(0.975, 3 * MC_RUNS) / MC_RUNS
    assert np.mean(nees_means) < upper, np.mean(nees_means)
    assert np.mean(rmse) < 0.012 and np.max(rmse) < 0.02, (np.mean(rmse), np.max(rmse))


def _final_gyro_bias(log, config) -> float:
    """The streaming Estimator's gyro bias after every reading of ``log``."""
    from arenaloc.estimator.batch import apply_event, best_start, events_from_log
    from arenaloc.estimator.common import initial_covariance
    from arenaloc.estimator.filter import Estimator

    start = best_start(log, config, "gt")
    est = Estimator(config, float(log.physical_time(log.t_s[:1])[0]), start.pose, initial_covariance(config),
                    start.frame_yaw_offset_rad)
    events = events_from_log(log, config)
    for j in range(len(events)):
        apply_event(est, events, j)
    return est.gyro_bias_radps


def test_filter_recovers_a_different_gyro_bias():
    """A gyro bias 0.01 rad/s off the config's: the bias state learns it, the run stays accurate.

    The matched config says the model's bias; told it is uncertain by 0.01 rad/s
    (``init.gyro_bias_std_radps``), the filter learns the log's bias during the circuit's first
    2 s at rest. Compared with the same filter on the unbiased log, position RMSE is no worse and
    yaw RMSE at most 1.5 deg worse (yaw lost before the bias converges goes into the frame-offset
    state, not back into the start frame's yaw); told the bias is exact, position RMSE is several
    centimetres without relocalization (which then has to rescue the run: it searches).
    """
    from arenaloc.simulation import matched_config

    model = SensorModel()
    true_bias = model.gyro_bias_radps[0] + 0.01
    biased = simulate("circuit", seed=0, gyro_bias_radps=(true_bias, *model.gyro_bias_radps[1:]))
    unbiased = simulate("circuit", seed=0)
    nominal = matched_config(model)  # says the model's bias, not the log's, and that it is exact
    unsure = nominal.model_copy(update={"init": nominal.init.model_copy(update={"gyro_bias_std_radps": 0.01})})

    reference = accuracy(localize(unbiased, unsure, "gt").X, unbiased.ground_truth)
    recovered = accuracy(localize(biased, unsure, "gt").X, biased.ground_truth)
    no_rescue = nominal.model_copy(update={"health": nominal.health.model_copy(update={"relocalize": False})})
    ignored = accuracy(localize(biased, no_rescue, "gt").X, biased.ground_truth)
    assert localize(biased, nominal, "gt").relocalizations, "a filter this far off should search"
    assert recovered.position_rmse_m <= reference.position_rmse_m + 0.002 and recovered.position_rmse_m <= 0.015
    assert recovered.yaw_rmse_deg <= reference.yaw_rmse_deg + 1.5, (recovered, reference)
    assert ignored.position_rmse_m > 0.05, ignored
    assert abs(_final_gyro_bias(biased, unsure) - true_bias) < 1e-3


def test_filter_recovers_a_different_accelerometer_tilt():
    """Rest biases unlike the profile's (the board tilted otherwise): re-estimated while still."""
    log = simulate("circuit", seed=4, accel_bias_forward_mps2=0.55, accel_bias_left_mps2=-0.12)
    from arenaloc.estimator.batch import best_start, events_from_log
    from arenaloc.estimator.batch import apply_event
    from arenaloc.estimator.common import initial_covariance
    from arenaloc.estimator.filter import Estimator

    config = default_config()
    a = accuracy(localize(log, config, "gt").X, log.ground_truth)
    assert a.position_rmse_m <= 0.02 and a.yaw_rmse_deg <= 1.0
    start = best_start(log, config, "gt")
    est = Estimator(config, float(log.physical_time(log.t_s[:1])[0]), start.pose, initial_covariance(config),
                    start.frame_yaw_offset_rad)
    events = events_from_log(log, config)
    for j in range(len(events)):
        apply_event(est, events, j)
    np.testing.assert_allclose(est.accel_bias_mps2, [0.55, -0.12], atol=0.03)


@pytest.mark.parametrize("offset_deg", [-7.0, 12.0, 95.0])
def test_filter_recovers_a_motion_capture_frame_offset(offset_deg):
    """Ground truth whose heading differs from the sensors' by a constant (as in every real log)."""
    log = simulate("circuit", seed=5, gt_yaw_offset_deg=offset_deg)
    est = localize(log, default_config(), "gt")
    a = accuracy(est.X, log.ground_truth)
    assert a.position_rmse_m <= 0.02 and a.yaw_rmse_deg <= 1.0
    # The estimate's frame is the truth's; the sensors' frame is offset by minus the truth's offset.
    assert abs(math.remainder(math.degrees(est.frame_yaw_offset_rad) + offset_deg, 360.0)) < 1.0


def test_long_circuit_drives_more_laps_at_the_real_pace():
    """A circuit much longer than one lap repeats the lap (each turning once around) instead of
    stretching one lap: its turns keep the real runs' rates, which the stillness detector and
    gyro tell from standing still."""
    from arenaloc.simulation.scenarios import trajectory
    from arenaloc.simulation.trajectories import CIRCUIT_LAP_S

    one = trajectory("circuit", seed=0)
    three = trajectory("circuit", seed=0, duration_s=3 * CIRCUIT_LAP_S)
    for traj, laps in ((one, 1), (three, 3)):
        assert traj.yaw[-1] - traj.yaw[0] == pytest.approx(laps * 2 * math.pi, abs=0.01)
    # A single lap stretched to 3x its length would turn 3x slower.
    assert np.max(np.abs(three.yaw_rate)) > 0.5 * np.max(np.abs(one.yaw_rate))
    assert three.duration_s == pytest.approx(3 * CIRCUIT_LAP_S, abs=0.01)
    with pytest.raises(ArenalocError, match="laps"):
        trajectory("circuit", seed=0, laps=0)
