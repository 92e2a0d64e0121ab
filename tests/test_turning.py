"""The turning-speed prior (``process.turning_speed_std_mps``): its discretisation, what it does
to the filter, and its calibration from the ground truth."""

import math

import numpy as np
import pytest

from arenaloc.calibration.turning import MIN_TURNING_S, turning_prior
from arenaloc.config import default_config
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.rules import turning_speed_variance
from arenaloc.estimator.state import VX, VY

CONFIG = default_config()


def test_the_prior_is_worth_the_same_per_second_at_any_imu_rate_and_yields_to_a_driving_robot():
    """Readings dt apart each carry 2 std^2 tau / dt: their information over one correlation time
    adds up to one measurement of variance 2 std^2 (the process's spectral density at zero over
    tau), whatever the rate; off below the turning rate, with no spread, or with no time since the
    last reading. Where the filter's velocity is far from zero (a robot driving through a turn),
    the one-tau measurement is Huber-weighted: its innovation counts k sigma, no more."""
    std, tau, var_v, k = 0.2, 1.5, 0.01, 1.5

    def variance(dt, rate=1.0, v=0.0):
        return turning_speed_variance(std, tau, dt, rate, 0.3, v, var_v, k)

    for rate_hz in (50.0, 104.0, 800.0):
        dt = 1.0 / rate_hz
        information = sum(1.0 / variance(dt) for _ in range(int(round(tau * rate_hz))))
        assert information == pytest.approx(1.0 / (2.0 * std**2), rel=1e-9)
    assert math.isinf(variance(0.01, rate=0.29))
    assert not math.isinf(variance(0.01, rate=-0.31))
    assert math.isinf(turning_speed_variance(0.0, tau, 0.01, 1.0, 0.3, 0.0, var_v, k))
    assert math.isinf(variance(0.0))
    assert variance(0.01, v=0.1) == variance(0.01)  # within k sigma of zero: the prior as it is
    v, dt = 0.6, 0.01
    r_tau = variance(dt, v=v) * dt / tau
    assert v * v / (var_v + r_tau) == pytest.approx(k * k, rel=1e-9)


#: A process model whose velocity does not decay on its own (as the measured robot's profiles have
#: it), started unsure of the velocity (as after a stop the rangefinders saw poorly).
UNDAMPED = CONFIG.model_copy(update={"process": CONFIG.process.model_copy(update={"velocity_damping_tau_s": 100.0}),
                                     "init": CONFIG.init.model_copy(update={"velocity_std_mps": 0.2})})


def _with_prior(std_mps: float, tau_s: float = 1.5):
    return UNDAMPED.model_copy(update={"process": UNDAMPED.process.model_copy(
        update={"turning_speed_std_mps": std_mps, "turning_speed_tau_s": tau_s})})


def _turn(config, rate_radps: float, seconds: float = 3.0, hz: float = 100.0) -> Estimator:
    """A robot turning on the spot at ``rate_radps``, IMU only (no ToF reading), that the filter
    starts with a velocity error of (0.1, 0.05) m/s."""
    est = Estimator(config, 0.0, (0.0, 0.1, 0.0, 0.0, 0.05, 0.0, 0.0, 0.0))
    g, a = config.gyro, config.accel
    for k in range(1, int(seconds * hz) + 1):
        t = k / hz
        gyro = [0.0, 0.0, 0.0]
        gyro[g.axis] = g.sign * (rate_radps / g.scale + g.bias_radps)
        est.update_gyro(t, gyro)
        accel = [9.81, 0.0, 0.0]
        accel[a.forward_axis] = a.forward_sign * a.bias_forward_mps2
        accel[a.left_axis] = a.left_sign * a.bias_left_mps2
        est.update_accel(t, accel)
    return est


def test_while_turning_the_prior_takes_out_a_velocity_error_and_not_below_the_rate():
    """Three seconds of turning at 1 rad/s on the spot, no rangefinder: without the prior the
    filter keeps the velocity it started with (nothing observes it); with it, the velocity
    decays towards zero and its variance shrinks. At 0.2 rad/s (below turning_min_rate_radps) the
    prior does nothing: bit for bit the filter without it."""
    on, off = _turn(_with_prior(0.15), 1.0), _turn(UNDAMPED, 1.0)
    assert math.hypot(off.x[VX], off.x[VY]) > 0.08
    assert math.hypot(on.x[VX], on.x[VY]) < 0.04
    for i in (VX, VY):
        assert on.P[i, i] < off.P[i, i]
    slow_on, slow_off = _turn(_with_prior(0.15), 0.2), _turn(UNDAMPED, 0.2)
    np.testing.assert_array_equal(slow_on.x, slow_off.x)
    np.testing.assert_array_equal(slow_on.P, slow_off.P)


def test_the_spread_is_the_rms_speed_of_the_simulated_turns():
    """Simulated ground truth gives back the RMS speed of the trajectory itself over its rows
    turning faster than the threshold (within the 2 Hz low-pass's smoothing): a random drive that
    turns as it goes, and a circuit whose turns are on the spot (nearly zero); a straight run
    turns for less than MIN_TURNING_S and gives no figure."""
    from arenaloc.simulation import simulate, trajectory

    rate = CONFIG.process.turning_min_rate_radps
    for scenario in ("random", "circuit"):
        truth = trajectory(scenario, seed=0)
        turning = np.abs(truth.yaw_rate) > rate
        assert turning.sum() * np.median(np.diff(truth.t_s)) > MIN_TURNING_S
        expected = math.sqrt(float(np.mean(truth.vx[turning] ** 2 + truth.vy[turning] ** 2)))
        got = turning_prior([simulate(scenario, seed=0)], rate)
        assert got is not None and got.speed.unit == "m/s" and got.speed.source and got.speed.std >= 0
        assert got.speed.value == pytest.approx(expected, rel=0.2, abs=0.01), scenario
        assert 0.0 < got.tau.value <= 3.0 and got.tau.unit == "s"
    assert expected < 0.01 < turning_prior([simulate("random", seed=0)], rate).speed.value  # the circuit turns on the spot
    assert turning_prior([simulate("straight", seed=0)], rate) is None
