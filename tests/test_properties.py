"""Property-based tests of the filter core: arbitrary readings never break it."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from arenaloc.config import default_config
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.state import ACCEL, GYRO, MAG, TOF

CONFIG = default_config()
wild = st.one_of(st.floats(-1e3, 1e3), st.just(math.nan), st.just(math.inf), st.just(-math.inf), st.floats(-1, 1))
events = st.lists(
    st.tuples(
        st.sampled_from([GYRO, ACCEL, MAG, TOF]),
        st.integers(0, 2),
        st.one_of(st.floats(0.0, 0.2), st.floats(-0.05, 0.0), st.floats(1.0, 120.0)),  # time step, late, gaps
        st.tuples(wild, wild, wild, wild),
    ),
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


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=events)
def test_arbitrary_readings_never_produce_nan_or_a_broken_covariance(seq):
    _feed(Estimator(CONFIG, 0.0, (0.0, -0.9, -1.5)), seq)


@settings(max_examples=60, deadline=None)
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
