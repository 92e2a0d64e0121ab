"""Property-based tests of the filter core: arbitrary readings never break it."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from arenaloc.config import default_config
from arenaloc.estimator.batch import Events, _run_compiled
from arenaloc.estimator.common import initial_covariance
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.state import ACCEL, COVARIANCE_REPAIRED, GYRO, MAG, N_FILTER, N_STATES, TOF

CONFIG = default_config()
# The paths the default leaves off: magnetometer updates; and relocalization tried often.
ALL_ON = CONFIG.model_copy(update={
    "mag": CONFIG.mag.model_copy(update={"enabled": True}),
    "health": CONFIG.health.model_copy(update={"relocalize": True, "sustain_s": 0.05}),
})
configs = st.sampled_from([CONFIG, ALL_ON])
wild = st.one_of(st.floats(-1e3, 1e3), st.just(math.nan), st.just(math.inf), st.just(-math.inf), st.floats(-1, 1))
steps = st.one_of(st.floats(0.0, 0.2), st.floats(-0.05, 0.0), st.floats(1.0, 120.0),  # time step, late, gaps
                  st.floats(1e3, 1e300), st.just(1e62))  # and gaps that would overflow a dt^5 covariance term
events = st.lists(
    st.tuples(st.sampled_from([GYRO, ACCEL, MAG, TOF]), st.integers(0, 2), steps, st.tuples(wild, wild, wild, wild)),
    min_size=1, max_size=120,
)
# Batch runs take their readings from a log, so in time order and on a realistic clock.
ordered_events = st.lists(
    st.tuples(st.sampled_from([GYRO, ACCEL, MAG, TOF]), st.integers(0, 2),
              st.one_of(st.floats(0.0, 0.2), st.floats(1.0, 120.0)), st.tuples(wild, wild, wild, wild)),
    min_size=1, max_size=120,
)


def _feed(est: Estimator, seq) -> None:
    t = 0.0
    for kind, sensor, dt, v in seq:
        t += dt
        if kind == GYRO:
            est.update_gyro(t, v[:3])
        elif kind == ACCEL:
            est.update_accel(t, v[:3])
        elif kind == MAG:
            est.update_mag(t, v[:3])
        else:
            est.update_tof(t, sensor, v[0], v[2], v[3])
        assert np.all(np.isfinite(est.x)), (kind, v)
        assert np.all(np.isfinite(est.P))
        np.testing.assert_array_equal(est.P, est.P.T)
        assert np.linalg.eigvalsh(est.P).min() > -1e-12 * max(1.0, np.abs(est.P).max())
        assert est.last is not None and math.isfinite(est.last.t_s)
        # Sound without help: a repair would hide a broken covariance from the checks above.
        assert COVARIANCE_REPAIRED not in [e.reason for e in est.health_events], (kind, v)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=events, config=configs)
def test_arbitrary_readings_never_produce_nan_or_a_broken_covariance(seq, config):
    _feed(Estimator(config, 0.0, (0.0, -0.9, -1.5)), seq)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=ordered_events, config=configs)
def test_streaming_and_batch_agree(seq, config):
    """The same readings through the streaming Estimator and the compiled batch loop: same estimate."""
    x0 = np.array([0.0, -0.9, -1.5])
    stream = Estimator(config, 0.0, x0, initial_covariance(config))
    _feed(stream, seq)
    t = np.cumsum([dt for _, _, dt, _ in seq])
    kind = np.array([k for k, *_ in seq])
    sensor = np.where(kind == TOF, [s for _, s, _, _ in seq], 0)
    values = np.array([v for *_, v in seq], dtype=float)
    values[kind != TOF, 3] = np.nan  # IMU readings have three columns
    events = Events(t, kind, sensor, values)
    rows_t = np.array([0.0, t[-1]])  # the batch filter starts at its first row time
    X, P, _, _, _ = _run_compiled(events, rows_t, config, x0, initial_covariance(config), 0.0, "full")
    x_s, P_s = stream.state_at(t[-1])
    np.testing.assert_allclose(X[-1], x_s[:N_STATES], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(P[-1], P_s[:N_STATES, :N_STATES], rtol=1e-12, atol=1e-15)


@settings(max_examples=40, deadline=None)
@given(seq=events)
def test_two_estimators_fed_the_same_readings_agree_exactly(seq):
    a, b = Estimator(CONFIG, 0.0, (0.1, 0.2, 0.3)), Estimator(CONFIG, 0.0, (0.1, 0.2, 0.3))
    _feed(a, seq)
    _feed(b, seq)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)


@settings(max_examples=40, deadline=None)
@given(seq=events, t=st.floats(0.0, 500.0))
def test_state_at_does_not_change_the_filter(seq, t):
    est = Estimator(CONFIG, 0.0, (0.0, 0.0, 0.0))
    _feed(est, seq)
    x, P = est.x.copy(), est.P.copy()
    xq, Pq = est.state_at(t)
    np.testing.assert_array_equal(est.x, x)
    np.testing.assert_array_equal(est.P, P)
    assert np.all(np.isfinite(xq)) and np.all(np.isfinite(Pq))


def test_late_reading_does_not_make_a_turning_robot_still():
    est = Estimator(CONFIG, 0.0, (0.0, 0.0, 0.0))
    for k in range(1, 101):  # turning at 1 rad/s for a second
        est.update_gyro(k * 0.01, (1.0, 0.0, 0.0))
    est.update_gyro(0.5, (0.0, 0.0, 0.0))  # a late, quiet reading
    est.update_gyro(1.05, (1.0, 0.0, 0.0))
    assert est.last.kind_name == "gyro"  # no zero-velocity update followed
    est.update_tof(1.06, 0, float("nan"))
    assert est.last.reason_name == "non-finite"


@settings(max_examples=300, deadline=None)
@given(scale=st.floats(-6, 20), r_exp=st.floats(-12, 2), h=st.lists(st.floats(-1e3, 1e3), min_size=N_FILTER, max_size=N_FILTER))
def test_joseph_update_keeps_covariance_psd_at_extreme_conditioning(scale, r_exp, h):
    """A huge P against a tiny R is where P - u u^T / S cancels; the Joseph form must stay PSD."""
    from arenaloc.estimator import kernels

    rng = np.random.default_rng(abs(hash((scale, r_exp))) % 2**32)
    A = rng.normal(size=(N_FILTER, N_FILTER))
    P = A @ A.T * 10.0**scale + np.eye(N_FILTER) * 10.0 ** (scale - 3)
    H = np.array(h)
    if not np.any(H):
        return
    x = np.zeros(N_FILTER)
    u, gain, bh = np.zeros(N_FILTER), np.zeros(N_FILTER), np.zeros(N_FILTER)
    R = 10.0**r_exp
    P0 = P.copy()
    index = tuple(range(N_FILTER))  # a dense H through the sparse kernels
    hu = kernels.innovation_variance(P, index, tuple(H), u)
    kernels.joseph_update(x, P, u, gain, bh, index, tuple(H), hu, 0.1, R)
    assert np.all(np.isfinite(P))
    S = H @ P0 @ H + R
    # The updated variance of the measured quantity is R S0 / (S0 + ...) >= 0, and P stays PSD
    # up to rounding relative to its size.
    assert np.linalg.eigvalsh(P).min() >= -1e-9 * np.abs(P0).max()
    assert H @ P @ H >= -1e-9 * S


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), rho=st.floats(0.0, 1.0 - 1e-6), scale=st.floats(-8, 6))
def test_covariance_check_accepts_any_covariance_and_flags_a_broken_one(seed, rho, scale):
    """Any PSD matrix, however correlated (down to 1 - rho^2 = 2e-6) or scaled, passes; a correlation
    above 1, a negative variance or a NaN fails."""
    from arenaloc.estimator import kernels

    rng = np.random.default_rng(seed)
    A = rng.normal(size=(N_FILTER, N_FILTER))
    P = A @ A.T * 10.0**scale
    i, j = 6, 8  # yaw and frame_yaw: the pair the sum-only observation correlates most
    sd = np.sqrt(np.diag(P))
    C = P / np.outer(sd, sd)
    C[i, :] = C[:, i] = 0.0
    C[j, :] = C[:, j] = 0.0
    C[i, i] = C[j, j] = 1.0
    C[i, j] = C[j, i] = -rho
    P = C * np.outer(sd, sd)
    P = 0.5 * (P + P.T)
    assert kernels.covariance_is_sound(P)
    bad = P.copy()
    bad[i, j] = bad[j, i] = -1.001 * sd[i] * sd[j]
    assert not kernels.covariance_is_sound(bad)
    bad = P.copy()
    bad[3, 3] = -1e-9
    assert not kernels.covariance_is_sound(bad)
    bad = P.copy()
    bad[2, 5] = bad[5, 2] = np.nan
    assert not kernels.covariance_is_sound(bad)
