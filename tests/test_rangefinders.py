"""Rangefinders as they really read: the simulator rehearses measured sensors, calibration
recovers what it was given, and the filter's model of a wall one sensor sees displaced."""

from __future__ import annotations

import math

import numpy as np
import pytest

from arenaloc.arena import Arena, ray_cast, sensor_walls
from arenaloc.calibration.rangefinders import OUTLINE_SIDE, WALLS, calibrate_rangefinders
from arenaloc.config import EstimatorConfig, default_config
from arenaloc.simulation import MEASURED_RANGEFINDERS, simulate
from arenaloc.validation import check_log
from arenaloc.estimator.state import TOF

STREAMS = ("tof1", "tof2", "tof3")
NOMINAL_DEG = (90.0, 180.0, -90.0)


@pytest.fixture(scope="module")
def rehearsal():
    """Two circuits and a straight run of measured-like rangefinders, and their calibration."""
    # Besides the measured-like codes, 2% of readings are garbage with a status 7 of their own.
    opts = {**MEASURED_RANGEFINDERS, "tof_invalid_fraction": 0.02, "tof_invalid_status": (7,)}
    logs = [simulate("circuit", seed=s, **opts) for s in (1, 2)]
    logs.append(simulate("straight", seed=3, **opts))
    return logs, calibrate_rangefinders(logs, STREAMS, NOMINAL_DEG)


@pytest.mark.slow  # the rehearsal calibrates three simulated logs (30-100 s)
def test_simulator_rehearses_measured_sensors(rehearsal):
    logs, _ = rehearsal
    tof = logs[0].stream("tof2")
    t, v = tof.readings()
    gaps = np.diff(t)
    assert 0.2 < np.median(gaps) < 0.3 and gaps.std() > 0.02  # about 4 Hz, irregular
    ranges = v[v[:, 0] > 0, 0]
    assert np.allclose(ranges * 1000, np.round(ranges * 1000))  # whole millimetres
    assert set(np.unique(v[:, 3]).astype(int)) == {0, 2, 4, 7}  # the three codes, and the garbage's


@pytest.mark.slow  # the rehearsal calibrates three simulated logs (30-100 s)
def test_calibration_recovers_the_arena_and_latency(rehearsal):
    _, cal = rehearsal
    assert cal.latency_s.value == pytest.approx(MEASURED_RANGEFINDERS["tof_latency_s"], abs=0.051)
    assert cal.arena_rotation_deg.value == pytest.approx(-3.9, abs=0.3)
    assert cal.arena_centre_m[0].value == pytest.approx(0.01, abs=0.02)
    assert cal.arena_centre_m[1].value == pytest.approx(-0.077, abs=0.02)
    # The walls' distance and a common range offset trade against each other (moving every wall
    # out by d and reading every range d longer fit alike): what the ranges fix is a wall's
    # distance as each sensor reads it (checked below), and the square's shape.
    hx, hy = (h.value for h in cal.arena_half_size_m)
    assert hx - hy == pytest.approx(0.0, abs=0.01)


@pytest.mark.slow  # the rehearsal calibrates three simulated logs (30-100 s)
def test_calibration_recovers_each_sensors_response(rehearsal):
    _, cal = rehearsal
    for i, sensor in enumerate(cal.sensors):
        assert sensor.scale.value == pytest.approx(MEASURED_RANGEFINDERS["tof_scales"][i], abs=0.01)
        # A wall's distance as the sensor reads it, square on from the arena's centre: the bias, the
        # walls' distance and the lever along the beam trade against each other, this does not.
        half = np.mean([h.value for h in cal.arena_half_size_m])
        u = np.array([math.cos(math.radians(NOMINAL_DEG[i])), math.sin(math.radians(NOMINAL_DEG[i]))])
        along = sensor.lever_x_m.value * u[0] + sensor.lever_y_m.value * u[1]
        given = MEASURED_RANGEFINDERS["tof_scales"][i] * 1.18 + MEASURED_RANGEFINDERS["tof_biases_m"][i]
        assert sensor.scale.value * (half - along) + sensor.bias_m.value == pytest.approx(given, abs=0.01)
        assert sensor.angle_deg.value == pytest.approx(NOMINAL_DEG[i], abs=1.5)


@pytest.mark.slow  # the rehearsal calibrates three simulated logs (30-100 s)
def test_calibration_judges_each_status_code_by_its_residuals(rehearsal):
    _, cal = rehearsal
    for i, sensor in enumerate(cal.sensors):
        given = {code: noise for code, _, noise in MEASURED_RANGEFINDERS["tof_status_mix"][i]}
        for code in sensor.codes:
            if code.code == 7:  # garbage: refused
                assert not code.used and code.noise_m.value > 0.25, code
            elif code.n < 20:  # too rare to judge: kept, weighted as the sensor's noisiest code
                assert code.used and code.noise_m.value >= max(c.noise_m.value for c in sensor.codes
                                                               if c.used and c.n >= 20)
            else:
                # The code's spread square on is its own noise (plus a little incidence), not another
                # code's. A rare code has ~40 readings correlated 0.7 (an effective ~15), so its robust
                # spread is known to ~20% at one sigma: within a factor 0.6-1.6 (over 2 sigma).
                assert code.used and given[code.code] * 0.6 < code.noise_m.value < given[code.code] * 1.6 + 0.004, \
                    (sensor.stream, code)
    # tof3's status-2 ranges are its best: kept, and weighted as such.
    tof3 = {c.code: c for c in cal.sensors[2].codes}
    assert tof3[2].used and tof3[2].noise_m.value < tof3[4].noise_m.value


@pytest.mark.slow  # the rehearsal calibrates three simulated logs (30-100 s)
def test_calibration_finds_the_wall_one_sensor_sees_displaced(rehearsal):
    _, cal = rehearsal
    (wall, offset), = MEASURED_RANGEFINDERS["tof_wall_bias_m"][1]  # tof2 reads wall 1 (-x) short
    found = {WALLS[w]: e for w, e in enumerate(cal.sensors[1].wall_offsets_m) if e is not None}
    assert list(found) == ["-x"] and WALLS.index("-x") == wall
    assert found["-x"].value == pytest.approx(-offset, abs=0.02)
    assert not any(e is not None for s in (cal.sensors[0], cal.sensors[2]) for e in s.wall_offsets_m)
    assert any("tof2 reads the -x wall" in line and "short" in line for line in cal.lines())
    # The profile names it as a side of the fitted outline.
    tof2 = cal.config_updates()["tof"]["sensors"][1]
    assert tof2["wall_offsets"] == [{"wall": OUTLINE_SIDE[wall], "offset_m": pytest.approx(found["-x"].value)}]


@pytest.mark.slow  # the rehearsal calibrates three simulated logs (30-100 s)
def test_calibrated_profile_validates_and_rehearses(rehearsal):
    _, cal = rehearsal
    up = cal.config_updates()
    data = default_config().model_dump()
    data["tof"]["sensors"] = up["tof"]["sensors"]
    data["arena"] = {**data["arena"], **up["arena"]}
    cfg = EstimatorConfig.model_validate(data)
    assert [s.stream for s in cfg.tof.sensors] == list(STREAMS)
    assert all(cfg.tof.limits(s).valid_status for s in cfg.tof.sensors)


@pytest.mark.slow  # the rehearsal calibrates three simulated logs (30-100 s)
def test_a_fit_is_determined_only_where_each_sensor_saw_both_axes(rehearsal):
    """Circuits show every sensor walls of both axes: the fit goes in the profile. One straight
    drive shows each sensor one axis only: the fit says which and why, and stays out of it."""
    logs, cal = rehearsal
    assert cal.determined and cal.undetermined == ()
    alone = calibrate_rangefinders([logs[2]], STREAMS, NOMINAL_DEG)
    assert not alone.determined
    assert len(alone.undetermined) == len(STREAMS) and all("one axis only" in w for w in alone.undetermined)


def test_sensor_walls_moves_one_wall_for_one_sensor():
    cfg = default_config()
    data = cfg.model_dump()
    data["tof"]["sensors"][1]["wall_offsets"] = [{"wall": 2, "offset_m": 0.28}]  # tof2 sees north 0.28 m closer
    cfg = EstimatorConfig.model_validate(data)
    walls = Arena.from_config(cfg.arena).walls
    seen = sensor_walls(walls, cfg.arena, cfg.tof.sensors)
    assert seen.shape == (3,) + walls.shape
    assert np.array_equal(seen[0], walls) and np.array_equal(seen[2], walls)
    north = ray_cast(walls, 0.0, 0.0, math.pi / 2).range_m
    assert ray_cast(seen[1], 0.0, 0.0, math.pi / 2).range_m == pytest.approx(north - 0.28)
    # At 30 degrees of incidence the beam is 0.28 / cos 30 shorter.
    slant = math.radians(60.0)
    assert (ray_cast(walls, 0.0, 0.0, slant).range_m - ray_cast(seen[1], 0.0, 0.0, slant).range_m
            == pytest.approx(0.28 / math.cos(math.radians(30.0))))


def test_wall_offset_beyond_the_arena_is_a_config_error():
    data = default_config().model_dump()
    data["tof"]["sensors"][0]["wall_offsets"] = [{"wall": 4, "offset_m": 0.1}]
    with pytest.raises(ValueError, match="names wall 4, but the arena has 4 walls"):
        EstimatorConfig.model_validate(data)


@pytest.mark.slow  # the rehearsal calibrates three simulated logs (30-100 s)
def test_status_check_follows_each_sensors_codes(rehearsal):
    logs, _ = rehearsal
    assert any("range status" in w for w in check_log(logs[0], (0,)))
    per_sensor = {s: (0, 2, 4, 7) for s in STREAMS}
    assert not any("range status" in w for w in check_log(logs[0], per_sensor))
    assert not any("range status" in w for w in check_log(logs[0], None))


def test_unconstrained_direction_is_found_and_reported():
    """Two beams, left and right: the ranges never measure the robot's forward direction. The
    run is one long stretch with its direction along the heading of the straight drive; with all
    three beams, a circuit has no long stretch."""
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation.observability import unconstrained_stretches

    data = default_config().model_dump()
    data["tof"]["sensors"] = [s for s in data["tof"]["sensors"] if abs(abs(s["angle_deg"]) - 90) < 5]
    cfg = EstimatorConfig.model_validate(data)
    log = simulate("straight", seed=4, tof_angles_deg=tuple(s.angle_deg for s in cfg.tof.sensors),
                   tof_levers_m=tuple((s.lever_x_m, s.lever_y_m) for s in cfg.tof.sensors),
                   tof_names=tuple(s.stream for s in cfg.tof.sensors))
    est = localize(log, cfg, "gt")
    stretches = unconstrained_stretches(est, cfg, log.ground_truth)
    longest = max(stretches, key=lambda u: u.end_s - u.start_s)
    assert longest.end_s - longest.start_s > 0.8 * (log.t_s[-1] - log.t_s[0])
    heading_deg = math.degrees(float(np.median(est.X[:, 6]))) % 180.0  # the robot drives where its beams do not look
    gap = abs(longest.direction_deg - heading_deg) % 180.0
    assert min(gap, 180.0 - gap) < 10.0
    assert longest.ranges_std_m > 1.0 and math.isfinite(longest.max_error_m)

    full = simulate("circuit", seed=4)
    est = localize(full, default_config(), "gt")
    assert all(u.end_s - u.start_s < 5.0 for u in unconstrained_stretches(est, default_config(), full.ground_truth))



@pytest.mark.slow  # calibrates three simulated logs (30-100 s)
def test_calibration_measures_how_much_the_latency_differs_between_runs():
    """Three runs whose readings are 0.1, 0.15 and 0.25 s late: each log's own latency, and their
    RMS about the profile's one latency, which goes in the profile as latency_std_s."""
    late_s = (0.10, 0.15, 0.25)
    logs = [simulate("circuit", seed=s, **{**MEASURED_RANGEFINDERS, "tof_latency_s": lat})
            for s, lat in zip((1, 2, 3), late_s)]
    cal = calibrate_rangefinders(logs, STREAMS, NOMINAL_DEG)
    assert np.allclose(cal.log_latencies_s, late_s, atol=0.03), cal.log_latencies_s
    rms_about_profile = float(np.sqrt(np.mean((np.array(late_s) - cal.latency_s.value) ** 2)))
    assert cal.latency_spread_s.value == pytest.approx(rms_about_profile, abs=0.02)
    assert all(s["latency_std_s"] == cal.latency_spread_s.value for s in cal.config_updates()["tof"]["sensors"])
    assert any("differs between the logs by" in line for line in cal.lines())


@pytest.mark.slow  # the rehearsal calibrates three simulated logs (30-100 s)
def test_one_latency_for_every_run_shows_no_spread(rehearsal):
    _, cal = rehearsal
    assert cal.latency_spread_s.value < 0.02


def _moving_at(config: EstimatorConfig, vx_mps: float):
    """An Estimator at the arena's centre heading +x at ``vx_mps``, after one reading of tof2 (backwards, -x wall)."""
    from arenaloc.estimator.filter import Estimator
    from arenaloc.estimator.state import VX

    est = Estimator(config, 0.0, (0.0, 0.0, 0.0))
    x = np.array(est.x)
    x[VX] = vx_mps
    est.x = x
    est.update_tof(0.0, 1, 1.2)
    return est.last


def test_an_uncertain_latency_widens_a_reading_by_its_range_rate():
    """A reading whose range grows at 0.5 m/s, with the latency uncertain by 0.05 s: its
    innovation variance grows by (0.5 x 0.05)^2, and a still robot's by nothing."""
    base = default_config()
    sensors = tuple(s.model_copy(update={"latency_std_s": 0.05}) for s in base.tof.sensors)
    late = base.model_copy(update={"tof": base.tof.model_copy(update={"sensors": sensors})})
    moving, moving_late = _moving_at(base, 0.5), _moving_at(late, 0.5)
    assert moving.S > 0 and moving_late.S - moving.S == pytest.approx((0.5 * 0.05) ** 2, rel=1e-6)
    assert _moving_at(late, 0.0).S == _moving_at(base, 0.0).S


def test_both_filters_widen_readings_for_an_uncertain_latency_alike():
    """The compiled and the reference filter agree to 1e-9 with latency_std_s set, on a simulated run."""
    from arenaloc.estimator.batch import best_start, run_estimator

    from .oracles import reference_run

    log = simulate("random", seed=0, duration_s=12.0)
    base = default_config()
    sensors = tuple(s.model_copy(update={"latency_s": 0.05, "latency_std_s": 0.05}) for s in base.tof.sensors)
    cfg = base.model_copy(update={"tof": base.tof.model_copy(update={"sensors": sensors})})
    start = best_start(log, cfg, "gt")
    pose, offset = start.pose, start.frame_yaw_offset_rad
    fast = run_estimator(log, cfg, np.array(pose), frame_yaw_offset_rad=offset)
    slow = reference_run(log, cfg, np.array(pose), frame_yaw_offset_rad=offset)
    np.testing.assert_allclose(fast.X, slow.X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.diagnostics["S"], slow.diagnostics["S"], rtol=1e-9, equal_nan=True)
    sure = tuple(s.model_copy(update={"latency_std_s": 0.0}) for s in sensors)
    plain = run_estimator(log, cfg.model_copy(update={"tof": cfg.tof.model_copy(update={"sensors": sure})}),
                          np.array(pose), frame_yaw_offset_rad=offset)
    tof = fast.diagnostics["kind"] == TOF
    assert np.array_equal(tof, plain.diagnostics["kind"] == TOF)  # the same readings, wider by the latency's spread
    assert np.nanmedian(fast.diagnostics["S"][tof] / plain.diagnostics["S"][tof]) > 1.01


@pytest.mark.parametrize("seed", range(20))
def test_the_range_rate_is_how_fast_the_predicted_range_changes(seed):
    """``rules.tof_range_rate`` with ``models.tof_range``'s Jacobian is the range's derivative along
    the motion (velocity and yaw rate, a lever arm and a latency of the sensor's), by central differences."""
    from arenaloc.estimator import models, rules
    from arenaloc.estimator.state import FRAME_YAW, N_FILTER, VX, VY, X, Y, YAW, YAW_RATE

    rng = np.random.default_rng(seed)
    walls = Arena.rectangle(-1.2, 1.2, -1.2, 1.2).walls
    x = np.zeros(N_FILTER)
    x[[X, Y]] = rng.uniform(-0.8, 0.8, 2)
    x[[YAW, FRAME_YAW]] = rng.uniform(-np.pi, np.pi), rng.uniform(-0.1, 0.1)
    x[[VX, VY, YAW_RATE]] = rng.uniform(-0.6, 0.6, 2).tolist() + [rng.uniform(-2.0, 2.0)]
    angle, lever, latency = rng.uniform(-np.pi, np.pi), rng.uniform(-0.1, 0.1, 2), rng.uniform(0.0, 0.2)
    r, _, H = models.tof_range(x, walls, angle, lever[0], lever[1], latency)
    if not np.isfinite(r):
        pytest.skip("the beam meets no wall")
    rate = rules.tof_range_rate(H[0], H[1], H[2], x[VX], x[VY], x[YAW_RATE])

    def moved(dt):
        y = x.copy()
        y[X], y[Y], y[YAW] = x[X] + dt * x[VX], x[Y] + dt * x[VY], x[YAW] + dt * x[YAW_RATE]
        return models.tof_range(y, walls, angle, lever[0], lever[1], latency)[0]

    assert rate == pytest.approx((moved(1e-6) - moved(-1e-6)) / 2e-6, rel=1e-4, abs=1e-6)
