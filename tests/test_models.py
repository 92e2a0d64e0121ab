"""Models: ray casting against hand-computed geometry, Jacobians against finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from arenaloc.arena import Arena, ray_cast
from arenaloc.estimator import models
from arenaloc.estimator.state import FRAME_YAW, GYRO_BIAS, N_FILTER, YAW, YAW_RATE

SQUARE = Arena.rectangle(-1.2, 1.2, -1.2, 1.2).walls


def test_ray_cast_hand_computed():
    hit = ray_cast(SQUARE, 0.2, -0.5, 0.0)  # east: wall x = 1.2
    assert hit.range_m == pytest.approx(1.0)
    assert hit.cos_incidence == pytest.approx(1.0)
    hit = ray_cast(SQUARE, 0.0, 0.0, math.radians(45))  # into the corner
    assert hit.range_m == pytest.approx(1.2 * math.sqrt(2))
    hit = ray_cast(SQUARE, 0.0, 0.0, math.radians(30))  # x wall at 30 degrees
    assert hit.range_m == pytest.approx(1.2 / math.cos(math.radians(30)))
    assert hit.cos_incidence == pytest.approx(math.cos(math.radians(30)))


def test_ray_cast_through_a_hole_sees_the_wall_behind():
    # East wall with a hole between y = -0.1 and 0.1, and a far wall at x = 3.
    walls = np.array([[1.2, -1.2, 1.2, -0.1], [1.2, 0.1, 1.2, 1.2], [3.0, -2.0, 3.0, 2.0]])
    assert ray_cast(walls, 0.0, 0.0, 0.0).range_m == pytest.approx(3.0)
    assert ray_cast(walls, 0.0, 0.5, 0.0).range_m == pytest.approx(1.2)
    assert ray_cast(walls, 0.0, 0.0, math.pi).wall == -1


def _circle(n: int, radius_m: float = 1.2) -> np.ndarray:
    a = 2 * np.pi * np.arange(n) / n
    return np.column_stack([radius_m * np.cos(a), radius_m * np.sin(a)])


@pytest.mark.parametrize("walls", [
    SQUARE,
    Arena.polygon(_circle(1000)).walls,  # the most vertices an outline may have
    Arena.polygon(np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float),
                  (np.array([[0.2, 0.2], [0.5, 0.2], [0.5, 0.5], [0.2, 0.5]]),),
                  np.array([[1.5, 0.1, 1.5, 0.9]])).walls,  # an L, an obstacle, a free segment
], ids=["square", "circle-1000", "L-obstacle-segment"])
def test_the_boxed_range_is_the_ray_cast_bit_for_bit(walls):
    """nearest_wall_range skips the walls of boxes a ray misses: the same range as testing every wall,
    exactly, for rays from anywhere (outside too), along the axes, and from the walls' own ends."""
    walls = np.ascontiguousarray(walls, dtype=float)
    boxes, size = models.wall_boxes(walls)
    rng = np.random.default_rng(0)
    n = 3000
    lo, hi = walls.reshape(-1, 2).min(axis=0) - 0.5, walls.reshape(-1, 2).max(axis=0) + 0.5
    p = rng.uniform(lo, hi, (n, 2))
    theta = rng.uniform(-np.pi, np.pi, n)
    theta[:500] = rng.choice([0.0, np.pi / 2, np.pi, -np.pi / 2], 500)
    p[500:1000] = walls[rng.integers(0, len(walls), 500), :2]
    for (px, py), th in zip(p, theta):
        expected = models.ray_cast_walls(walls, px, py, th)[0]
        assert models.nearest_wall_range(walls, boxes, size, px, py, th) == expected or (
            math.isinf(expected) and math.isinf(models.nearest_wall_range(walls, boxes, size, px, py, th)))


@pytest.mark.parametrize("walls", [
    SQUARE,
    Arena.polygon(np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float),
                  (np.array([[0.2, 0.2], [0.5, 0.2], [0.5, 0.5], [0.2, 0.5]]),),
                  np.array([[1.5, 0.1, 1.5, 0.9]])).walls,
    np.array([[1.2, -1.2, 1.2, -0.1], [1.2, 0.1, 1.2, 1.2], [3.0, -2.0, 3.0, 2.0]]),  # a hole, a wall behind
    np.zeros((0, 4)),
], ids=["square", "L-obstacle-segment", "hole", "no-walls"])
def test_the_arenas_ray_casts_are_the_filters_ray_cast_bit_for_bit(walls):
    """arena.ray_casts (the simulator's, the calibration's, the live view's) is the filter's
    ray_cast_walls on every ray, exactly, and names the first wall at the range found."""
    from arenaloc.arena import ray_casts

    rng = np.random.default_rng(1)
    n = 2000
    lo, hi = (walls.reshape(-1, 2).min(axis=0) - 0.5, walls.reshape(-1, 2).max(axis=0) + 0.5) if len(walls) else (-1, 1)
    p = rng.uniform(lo, hi, (n, 2))
    theta = rng.uniform(-np.pi, np.pi, n)
    theta[:300] = rng.choice([0.0, np.pi / 2, np.pi, -np.pi / 2], 300)
    if len(walls):
        p[300:600] = walls[rng.integers(0, len(walls), 300), :2]  # from the walls' own ends
    theta[-1] = np.nan
    hits = ray_casts(walls, p[:, 0], p[:, 1], theta)
    assert hits.wall.dtype.kind == "i" and hits.d_range_d_xy.shape == (n, 2)
    w = np.ascontiguousarray(walls, dtype=float)
    for i in range(n):
        r, dx, dy, dth, cos_inc = models.ray_cast_walls(w, p[i, 0], p[i, 1], theta[i])
        got = (hits.range_m[i], *hits.d_range_d_xy[i], hits.d_range_d_theta[i], hits.cos_incidence[i])
        # As bits: array_equal holds -0 equal to +0 and would not see a sign copied wrong.
        assert np.array_equal(np.array(got).view(np.int64), np.array((r, dx, dy, dth, cos_inc)).view(np.int64))
        if math.isinf(r):
            assert hits.wall[i] == -1
        else:
            u = (math.cos(theta[i]), math.sin(theta[i]))
            k = int(hits.wall[i])
            assert models.wall_hit(w, k, p[i, 0], p[i, 1], *u) == r
            assert all(models.wall_hit(w, j, p[i, 0], p[i, 1], *u) > r for j in range(k))


def _numeric_jacobian(f, x, eps=1e-6):
    cols = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = eps
        cols.append((np.asarray(f(x + dx)) - np.asarray(f(x - dx))) / (2 * eps))
    return np.stack(cols, axis=-1)


states = st.tuples(
    st.floats(-0.9, 0.9), st.floats(-0.8, 0.8), st.floats(-2, 2),
    st.floats(-0.9, 0.9), st.floats(-0.8, 0.8), st.floats(-2, 2),
    st.floats(-math.pi, math.pi), st.floats(-2, 2), st.floats(-0.2, 0.2), st.floats(-0.05, 0.05),
).map(lambda v: np.array(v))


@settings(max_examples=200, deadline=None)
@given(x=states, angle=st.sampled_from([math.pi / 2, math.pi, -math.pi / 2, 0.3]),
       lever=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)), latency=st.floats(0, 0.05))
def test_tof_jacobian_matches_finite_differences(x, angle, lever, latency):
    h, H, cos_inc = models.tof_model(x, SQUARE, angle, lever[0], lever[1], latency)
    assert math.isfinite(h) and h > 0

    def f(s):
        return models.tof_model(s, SQUARE, angle, lever[0], lever[1], latency)[0]

    num = _numeric_jacobian(f, x)
    if cos_inc > 0.05 and np.all(np.isfinite(num)) and np.abs(num).max() < 1e3:
        # Skip rays that graze a corner, where the range jumps from one wall to the next.
        corner = abs(f(x + 1e-4 * np.sign(H + 1e-12)) - h) > 0.1
        if not corner:
            np.testing.assert_allclose(H, num, rtol=1e-4, atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(x=states, lever=st.tuples(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2)))
def test_accel_jacobian_matches_finite_differences(x, lever):
    _, H = models.accel_model(x, *lever)
    num = _numeric_jacobian(lambda s: models.accel_model(s, *lever)[0], x)
    np.testing.assert_allclose(H, num, rtol=1e-5, atol=1e-7)


def test_accel_model_rotates_world_into_sensor_frame():
    x = np.zeros(N_FILTER)
    x[2], x[5] = 1.0, 0.0  # world acceleration along +x
    x[YAW] = math.pi / 2  # facing +y: the acceleration is to the robot's right
    h, _ = models.accel_model(x)
    np.testing.assert_allclose(h, [0.0, -1.0], atol=1e-12)
    x[FRAME_YAW] = -math.pi / 2  # sensors' frame turned back to face +x
    h, _ = models.accel_model(x)
    np.testing.assert_allclose(h, [1.0, 0.0], atol=1e-12)
    # a board mounted turned 30 degrees left of the sensors' forward sees the same +x
    # acceleration 30 degrees to its right
    h, _ = models.accel_model(x, mount_yaw_rad=math.radians(30.0))
    np.testing.assert_allclose(h, [math.cos(math.radians(30.0)), -math.sin(math.radians(30.0))], atol=1e-12)


def test_accel_centripetal_term_is_read_on_the_board_axes():
    """The lever is in the robot's frame: turning at 2 rad/s, a board 0.1 m ahead of the centre
    feels -0.4 m/s^2 along the robot's x; mounted turned 90 degrees, that is +0.4 on its left axis."""
    x = np.zeros(N_FILTER)
    x[YAW_RATE] = 2.0
    h, _ = models.accel_model(x, 0.1, 0.0)
    np.testing.assert_allclose(h, [-0.4, 0.0], atol=1e-12)
    h, _ = models.accel_model(x, 0.1, 0.0, mount_yaw_rad=math.pi / 2)
    np.testing.assert_allclose(h, [0.0, 0.4], atol=1e-12)


def test_process_model_constant_acceleration_and_noise_psd():
    F, Q = models.process_model(0.1, 1e9, 1e9, 2.0, 0.5, 0.0)
    x = np.zeros(N_FILTER)
    x[0], x[1], x[2] = 1.0, 0.5, 2.0
    x[6], x[7] = 0.1, 1.0
    y = F @ x
    assert y[0] == pytest.approx(1.0 + 0.05 + 0.5 * 2.0 * 0.01)
    assert y[1] == pytest.approx(0.5 + 0.2, rel=1e-6)
    assert y[6] == pytest.approx(0.2)
    # White-jerk noise: the acceleration's variance grows by q dt, the position's by q dt^5 / 20.
    assert Q[2, 2] == pytest.approx(0.2)
    assert Q[0, 0] == pytest.approx(2.0 * 1e-5 / 20)
    assert np.all(np.linalg.eigvalsh(Q) >= -1e-15)


def test_gyro_measures_rate_plus_bias_and_the_bias_is_a_random_walk():
    x = np.zeros(N_FILTER)
    x[YAW_RATE], x[GYRO_BIAS] = 0.3, 0.002
    h, H = models.gyro_model(x)
    assert h == pytest.approx(0.302)
    np.testing.assert_allclose(H, _numeric_jacobian(lambda s: models.gyro_model(s)[0], x), atol=1e-9)
    F, Q = models.process_model(0.5, 1e9, 1e9, 2.0, 0.5, 0.0, gyro_bias_psd=1e-6)
    assert F[GYRO_BIAS, GYRO_BIAS] == 1.0 and np.count_nonzero(F[GYRO_BIAS]) == 1  # constant between readings
    assert Q[GYRO_BIAS, GYRO_BIAS] == pytest.approx(0.5e-6)


def test_process_noise_is_the_integral_of_white_jerk_and_angular_acceleration():
    """Q written out (Bar-Shalom, Li & Kirubarajan 2001, sec. 6.2.3, the continuous Wiener-process
    acceleration model): per world axis q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]
    plus the position PSD times dt; the heading q_psi [[dt^3/3, dt^2/2], [dt^2/2, dt]]; the frame
    yaw and the gyro bias their PSD times dt; nothing between the blocks."""
    dt, q, q_yaw, q_pos, q_frame, q_bias = 0.13, 3.0, 0.7, 2e-4, 5e-6, 7e-7
    _, Q = models.process_model(dt, 100.0, 0.5, q, q_yaw, q_pos, q_frame, q_bias)
    axis = q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6], [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                         [dt**3 / 6, dt**2 / 2, dt]])
    axis[0, 0] += q_pos * dt
    want = np.zeros((N_FILTER, N_FILTER))
    want[0:3, 0:3] = want[3:6, 3:6] = axis
    want[6:8, 6:8] = q_yaw * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    want[FRAME_YAW, FRAME_YAW], want[GYRO_BIAS, GYRO_BIAS] = q_frame * dt, q_bias * dt
    np.testing.assert_allclose(Q, want, rtol=1e-12, atol=1e-18)
