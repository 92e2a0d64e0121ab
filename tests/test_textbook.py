"""The textbook primitives (dense predict, Joseph update) against their own derivation and FilterPy,
and the compiled filter's structured primitives against them, on random but valid states.

Covariances are compared on their own scale: entry ``(i, j)`` to ``TOL * sqrt(P_ii P_jj)`` of the
covariance the step starts from or ends at (whichever is larger), that is a correlation coefficient
to ``TOL``. Judged entry by entry against its own magnitude, a cross-covariance that cancels to
nearly zero would fail on rounding of the large terms that cancel. ``TOL`` is 1e-12: the dense
and the structured forms add the same products in a different order (and the dense one adds exact
zeros), which costs a few units of rounding (1e-16) times the condition of the step, far below it.
Every comparison also shows it would fail: the same textbook step with a deliberately wrong
``R`` (doubled; a very accurate reading's ``R`` moves the covariance by little more than itself),
or a ``Q`` or ``dt`` changed by a millionth, lies beyond ``TOL``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arenaloc.arena import Arena
from arenaloc.config import default_config
from arenaloc.estimator import kernels, models, textbook
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.state import FRAME_YAW, N_FILTER, X, Y, YAW_RATE

CONFIG = default_config()
PROCESS = CONFIG.process
WALLS = np.ascontiguousarray(Arena.from_config(CONFIG.arena).walls, dtype=float)
TOL = 1e-12
#: Typical standard deviations of the states (x, vx, ax, y, vy, ay, yaw, yaw rate, frame yaw, gyro bias).
SIGMAS = np.array([0.05, 0.1, 0.5, 0.05, 0.1, 0.5, 0.05, 0.2, 0.02, 0.005])


def random_covariance(rng: np.random.Generator, frame_fixed: bool = False) -> np.ndarray:
    """A covariance with the states' typical spreads and random, strong correlations; with
    ``frame_fixed`` the frame yaw offset held fixed (its row and column zero), as the filter allows."""
    A = rng.normal(size=(N_FILTER, N_FILTER + 2))
    C = A @ A.T
    d = np.sqrt(np.diag(C))
    s = SIGMAS * rng.uniform(0.3, 3.0, N_FILTER)
    P = (C / np.outer(d, d)) * np.outer(s, s)
    P = 0.5 * (P + P.T)
    if frame_fixed:
        P[FRAME_YAW, :] = P[:, FRAME_YAW] = 0.0
    return P


def random_state(rng: np.random.Generator, still: bool = False) -> np.ndarray:
    """A state well inside the arena, moving slowly enough to stay inside over half a second (or
    not moving, ``still``, for long gaps), so that keeping it inside the arena never acts."""
    x = rng.uniform(-1.0, 1.0, N_FILTER) * np.array([0.5, 0.3, 0.5, 0.5, 0.3, 0.5, math.pi, 1.5, 0.1, 0.02])
    if still:
        x[[1, 2, 4, 5]] = 0.0
    return x


def scale_of(*covariances: np.ndarray) -> np.ndarray:
    """``sqrt(P_ii P_jj)`` of the largest of the covariances' diagonals."""
    d = np.sqrt(np.max([np.abs(np.diag(P)) for P in covariances], axis=0))
    return np.outer(d, d) + 1e-300


def excess(A: np.ndarray, B: np.ndarray, scale: np.ndarray) -> float:
    """The largest difference of ``A`` and ``B`` on ``scale``."""
    return float(np.max(np.abs(A - B) / scale))


def transition(dt: float, frame_fixed: bool, jerk_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``F`` and ``Q`` of the default process model over ``dt`` (:func:`models.process_model`)."""
    p = PROCESS
    return models.process_model(dt, p.velocity_damping_tau_s, p.accel_damping_tau_s, p.jerk_psd_m2ps5 * jerk_scale,
                                p.yaw_accel_psd_rad2ps3, p.position_psd_m2ps,
                                0.0 if frame_fixed else p.frame_yaw_psd_rad2ps, p.gyro_bias_psd_rad2ps3)


# ---------------------------------------------------------------------------- the textbook itself
@settings(max_examples=100)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 4))
def test_the_textbook_update_is_filterpys_and_the_optimal_gain_short_forms(seed, m):
    """The Joseph update equals FilterPy's ``KalmanFilter`` (an independent implementation of the same
    textbook), and with the optimal gain the short forms ``(I - K H) P`` and ``P - K S K^T``."""
    filterpy = pytest.importorskip("filterpy.kalman")
    rng = np.random.default_rng(seed)
    P, x = random_covariance(rng), rng.normal(size=N_FILTER)
    H = rng.normal(size=(m, N_FILTER))
    B = rng.normal(size=(m, m))
    R = (B @ B.T + 0.01 * np.eye(m)) * float(np.trace(H @ P @ H.T)) / m  # on the scale of H P H^T
    z, h = rng.normal(size=m), rng.normal(size=m)
    x1, P1 = textbook.joseph_update(x, P, H, R, z, h)

    kf = filterpy.KalmanFilter(dim_x=N_FILTER, dim_z=m)
    kf.x, kf.P, kf.H, kf.R = x[:, None] - 0.0, P.copy(), H, R
    kf.update((z - h + H @ x)[:, None])  # FilterPy predicts H x: give it the same innovation
    scale = scale_of(P)
    assert excess(P1, kf.P, scale) <= TOL
    np.testing.assert_allclose(x1, kf.x[:, 0], rtol=0, atol=TOL * (1.0 + np.abs(x).max()))

    S = textbook.innovation_variance(P, H, R)
    K = textbook.kalman_gain(P, H, S)
    assert excess(P1, (np.eye(N_FILTER) - K @ H) @ P, scale) <= 1e-10
    assert excess(P1, P - K @ S @ K.T, scale) <= 1e-10
    np.testing.assert_allclose(K @ S, P @ H.T, rtol=0, atol=1e-12)
    # Not a comparison of near-equal inputs: the update moves the covariance well beyond TOL.
    assert excess(P1, P, scale) > 1e-3


@settings(max_examples=100)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(2, 4))
def test_scalar_updates_in_turn_are_the_vector_update_with_independent_noise(seed, m):
    """With a diagonal ``R`` (independent noises) and a fixed ``H``, ``m`` scalar updates in turn
    equal one update with the m-vector (sequential processing, Simon 2006, §6.1): the scalar form
    every update of the filter takes is the textbook's vector form."""
    rng = np.random.default_rng(seed)
    P, x = random_covariance(rng), rng.normal(size=N_FILTER)
    H, r, z = rng.normal(size=(m, N_FILTER)), rng.uniform(0.1, 2.0, m), rng.normal(size=m)
    x_vec, P_vec = textbook.joseph_update(x, P, H, np.diag(r), z, H @ x)
    x_seq, P_seq = x, P
    for i in range(m):
        x_seq, P_seq = textbook.joseph_update(x_seq, P_seq, H[i], r[i], z[i], H[i] @ x_seq)
    assert excess(P_seq, P_vec, scale_of(P)) <= 1e-10
    np.testing.assert_allclose(x_seq, x_vec, rtol=0, atol=1e-10 * (1.0 + np.abs(x).max()))


def test_the_textbook_predict_is_filterpys():
    filterpy = pytest.importorskip("filterpy.kalman")
    rng = np.random.default_rng(7)
    x, P = random_state(rng), random_covariance(rng)
    F, Q = transition(0.05, frame_fixed=False)
    kf = filterpy.KalmanFilter(dim_x=N_FILTER, dim_z=1)
    kf.x, kf.P, kf.F, kf.Q = x[:, None], P.copy(), F, Q
    kf.predict()
    x1, P1 = textbook.predict(x, P, F, Q)
    assert excess(P1, kf.P, scale_of(P, P1)) <= TOL
    np.testing.assert_allclose(x1, kf.x[:, 0], rtol=TOL, atol=TOL)


# ------------------------------------------------------------- the compiled predict to the textbook
dts = st.one_of(st.floats(1e-4, 0.02), st.floats(0.02, 0.5))


@settings(max_examples=150)
@given(seed=st.integers(0, 2**32 - 1), dt=st.one_of(dts, st.floats(30.0, 1e4)), frame_fixed=st.booleans())
def test_the_compiled_predict_is_the_textbook_predict_with_the_models_f_and_q(seed, dt, frame_fixed):
    """``kernels.state_at`` and ``kernels.advance`` (``F P F^T`` as two passes of the model's step on the
    motion states, ``Q`` added entry by entry) equal ``F x``, ``F P F^T + Q`` with the dense ``F`` and
    ``Q`` of :func:`models.process_model`, over IMU-like steps and over gaps past the 60 s cap; a frame
    offset held fixed stays fixed."""
    rng = np.random.default_rng(seed)
    x, P = random_state(rng, still=dt > 1.0), random_covariance(rng, frame_fixed)
    est = Estimator(CONFIG, 0.0, x, P, frame_yaw_offset_rad=float(x[FRAME_YAW]))
    x_fast, P_fast = np.empty(N_FILTER), np.empty((N_FILTER, N_FILTER))
    kernels.state_at(est.memory, est.model, dt, x_fast, P_fast)
    F, Q = transition(dt, frame_fixed)
    x_slow, P_slow = textbook.predict(x, P, F, Q)

    scale = scale_of(P, P_slow)
    assert excess(P_fast, P_slow, scale) <= TOL
    np.testing.assert_allclose(x_fast, x_slow, rtol=0, atol=TOL * (1.0 + np.abs(x).max()))
    assert np.array_equal(P_fast, P_fast.T)
    if frame_fixed:
        assert P_fast[FRAME_YAW, FRAME_YAW] == 0.0
    kernels.advance(est.memory, est.model, dt)  # the in-place path: the same numbers
    assert np.array_equal(est.x, x_fast) and np.array_equal(est.P, P_fast)
    # The comparison resolves a wrong step: a millionth more of the jerk PSD or of the step's length
    # lies at least 100 tolerances out (at a 0.1 ms step, where the noise added is least, one random
    # covariance in a few hundred puts it between 680 and 1000 tolerances out).
    assert excess(P_fast, textbook.predict(x, P, *transition(dt, frame_fixed, 1 + 1e-6))[1], scale) > 1e2 * TOL
    if dt < models.MAX_PREDICT_S:
        assert excess(P_fast, textbook.predict(x, P, *transition(dt * (1 + 1e-6), frame_fixed))[1], scale) > 1e2 * TOL


# ------------------------------------------------------------- the compiled update to the textbook
def compiled_update(x: np.ndarray, P: np.ndarray, index: tuple[int, ...], values: tuple[float, ...],
                    innovation: float, R: float) -> tuple[np.ndarray, np.ndarray, float]:
    """``kernels.innovation_variance`` then ``kernels.joseph_update`` on copies: ``(x, P, H P H^T)``."""
    x, P = x.copy(), P.copy()
    u, gain, bh = np.zeros(N_FILTER), np.zeros(N_FILTER), np.zeros(N_FILTER)
    hu = kernels.innovation_variance(P, index, values, u)
    assert kernels.joseph_update(x, P, u, gain, bh, index, values, hu, innovation, R)
    return x, P, hu


def check_update(x: np.ndarray, P: np.ndarray, index: tuple[int, ...], values: tuple[float, ...],
                 H: np.ndarray, R: float, z: float, h: float) -> None:
    """The compiled update with the sparse ``H`` (``index``, ``values``) equals the textbook's with the
    dense ``H``, its innovation variance ``S``, and a wrong ``R`` would show."""
    np.testing.assert_array_equal(models.dense_row(index, values), H)  # the sparse and the dense H are one
    x_fast, P_fast, hu = compiled_update(x, P, index, values, z - h, R)
    x_slow, P_slow = textbook.joseph_update(x, P, H, R, z, h)
    S = textbook.innovation_variance(P, H, R)
    assert hu + R == pytest.approx(S, rel=TOL)
    scale = scale_of(P)
    assert excess(P_fast, P_slow, scale) <= TOL
    np.testing.assert_allclose(x_fast, x_slow, rtol=0, atol=TOL * (1.0 + np.abs(x).max()))
    assert np.array_equal(P_fast, P_fast.T)
    assert excess(P_fast, textbook.joseph_update(x, P, H, 2.0 * R, z, h)[1], scale) > 1e2 * TOL


@settings(max_examples=200)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, N_FILTER), r_exp=st.floats(-8, 1))
def test_the_compiled_update_is_the_textbook_joseph_update_for_any_sparse_h(seed, k, r_exp):
    """The structured update (index list, ``B H^T`` from ``B``'s touched columns, upper triangle)
    equals the textbook Joseph update with the dense ``H``, for any 1 to 10 states and any ``R``."""
    rng = np.random.default_rng(seed)
    P, x = random_covariance(rng), rng.normal(size=N_FILTER)
    index = tuple(int(i) for i in rng.choice(N_FILTER, size=k, replace=False))
    values = tuple(float(v) for v in rng.normal(size=k))
    R = 10.0**r_exp * float(np.diag(P)[list(index)].max())
    check_update(x, P, index, values, models.dense_row(index, values), R, float(rng.normal()), 0.0)


sensors = st.sampled_from(range(len(CONFIG.tof.sensors)))


@settings(max_examples=150)
@given(seed=st.integers(0, 2**32 - 1), sensor=sensors, lever=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)),
       latency=st.floats(0.005, 0.05))
def test_the_compiled_tof_update_is_the_textbook_update_with_the_models_h(seed, sensor, lever, latency):
    """A ToF range at a random state: the compiled update with :func:`models.tof_range`'s sparse
    Jacobian on :data:`models.TOF_H_INDEX` equals the textbook update with :func:`models.tof_model`'s
    dense one (the arena's walls, a sensor's angle, a lever arm and a latency: all but one of the
    seven entries are non-zero; in a box a beam meets a wall along an axis, which the other
    coordinate does not move)."""
    rng = np.random.default_rng(seed)
    x, P = random_state(rng), random_covariance(rng)
    angle = math.radians(CONFIG.tof.sensors[sensor].angle_deg)
    r, _, values = models.tof_range(x, WALLS, angle, lever[0], lever[1], latency)
    h, H, _ = models.tof_model(x, WALLS, angle, lever[0], lever[1], latency)
    assert math.isfinite(r) and r == h
    assert np.count_nonzero(values) >= 5
    R = CONFIG.tof.sensors[sensor].noise_m ** 2
    check_update(x, P, models.TOF_H_INDEX, values, H, R, h + rng.normal(0.0, 0.02), h)


@settings(max_examples=150)
@given(seed=st.integers(0, 2**32 - 1), axis=st.sampled_from([0, 1]),
       lever=st.tuples(st.floats(0.01, 0.1), st.floats(-0.1, -0.01)), mount=st.floats(-math.pi, math.pi))
def test_the_compiled_accel_update_is_the_textbook_update_with_the_models_h(seed, axis, lever, mount):
    """An accelerometer axis at a random state: :func:`models.accel_axis`'s sparse Jacobian on
    :data:`models.ACCEL_H_INDEX` through the compiled update equals :func:`models.accel_model`'s dense
    row through the textbook's."""
    rng = np.random.default_rng(seed)
    x, P = random_state(rng), random_covariance(rng)
    x[YAW_RATE] = rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 1.5)  # a yaw rate: the centripetal term's entry is non-zero
    h_axis, values = models.accel_axis(x, axis, lever[0], lever[1], mount)
    h, H = models.accel_model(x, lever[0], lever[1], mount)
    assert h_axis == h[axis]
    R = CONFIG.accel.noise_mps2 ** 2
    check_update(x, P, models.ACCEL_H_INDEX, values, H[axis], R, h[axis] + rng.normal(0.0, 0.5), h[axis])


@pytest.mark.parametrize("name", ["gyro", "mag"])
def test_the_compiled_gyro_and_mag_updates_are_the_textbook_update_with_the_models_h(name):
    rng = np.random.default_rng(11)
    for _ in range(20):
        x, P = random_state(rng), random_covariance(rng)
        if name == "gyro":
            h, H = models.gyro_model(x)
            index, R = models.GYRO_H_INDEX, CONFIG.gyro.noise_radps ** 2
        else:
            h, H = models.mag_model(x, 0.3)
            index, R = models.MAG_H_INDEX, CONFIG.mag.noise_rad ** 2
        check_update(x, P, index, (1.0, 1.0), H, R, h + rng.normal(0.0, 0.05), h)


def test_the_random_states_are_valid():
    """What the tests draw is a covariance (symmetric, positive definite, or semi-definite with the
    frame held) and a position inside the arena's bounds with the margin."""
    rng = np.random.default_rng(3)
    bounds = Arena.from_config(CONFIG.arena).bounds
    for frame_fixed in (False, True):
        P = random_covariance(rng, frame_fixed)
        assert np.array_equal(P, P.T) and np.linalg.eigvalsh(P).min() >= (-1e-15 if frame_fixed else 1e-8)
    x = random_state(rng)
    m = CONFIG.arena.margin_m
    assert bounds[0] + m < x[X] < bounds[1] - m and bounds[2] + m < x[Y] < bounds[3] - m
