"""The compiled filter core against the reference, its measurement functions against finite
differences, and the streaming API's snapshot, rewind and input checks (no real data needed,
except for the start-scoring test)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from arenaloc.arena import Arena
from arenaloc.config import default_config
from arenaloc.estimator import kernels, models
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.reference import ReferenceEstimator
from arenaloc.estimator.state import ACCEL, GYRO, MAG, N_FILTER, REJECT_LATE, TOF, Reason

from .conftest import DATA_DIR, needs_data, slow_except

CONFIG = default_config()
MAG_ON = CONFIG.model_copy(update={"mag": CONFIG.mag.model_copy(update={"enabled": True})})
LATE_GYRO = CONFIG.model_copy(update={"gyro": CONFIG.gyro.model_copy(update={"latency_s": 0.0072})})
TURNING = CONFIG.model_copy(update={"process": CONFIG.process.model_copy(update={"turning_speed_std_mps": 0.18})})
SQUARE = Arena.rectangle(-1.2, 1.2, -1.2, 1.2).walls

reading = st.one_of(st.floats(-3.0, 3.0), st.floats(-12.0, 12.0), st.just(math.nan), st.just(math.inf))
tof_range = st.one_of(st.floats(0.0, 3.0), st.just(math.nan))
# Mostly forward in time (IMU-like steps, a ToF-like gap, long gaps), sometimes equal or late.
steps = st.one_of(st.floats(0.0, 0.02), st.floats(0.02, 0.5), st.floats(1.0, 90.0), st.floats(-0.05, 0.0),
                  st.just(math.nan))
event_lists = st.lists(
    st.tuples(st.sampled_from([GYRO, ACCEL, MAG, TOF]), st.integers(0, 2), steps,
              st.tuples(reading, reading, reading), tof_range, st.sampled_from([0.0, 0.0, 2.0]),
              st.one_of(st.floats(0.0, 20.0), st.just(math.inf))),
    min_size=1, max_size=80,
)


def _apply(est, kind, sensor, t, v, rng, status, signal):  # noqa: ANN001 - either estimator
    if kind == GYRO:
        est.update_gyro(t, v)
    elif kind == ACCEL:
        est.update_accel(t, v)
    elif kind == MAG:
        est.update_mag(t, v)
    else:
        est.update_tof(t, sensor, rng, signal, status)


def _assert_close(fast: np.ndarray, slow: np.ndarray, scale: float = 1.0) -> None:
    """Equal to 1e-9 of the larger of the values' and ``scale``'s magnitude."""
    np.testing.assert_allclose(fast, slow, rtol=1e-9, atol=1e-9 * max(1.0, scale, float(np.abs(slow).max())))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=event_lists, config=st.sampled_from([CONFIG, MAG_ON, LATE_GYRO, TURNING]), start=st.sampled_from([(0.0, -0.9, -1.57),
                                                                                          (0.3, 0.2, 0.4)]))
def test_streaming_estimator_matches_the_reference_on_any_readings(seq, config, start):
    """Reading by reading, the compiled streaming filter and the dense reference agree to 1e-9:
    state, covariance and what each reading did (including late readings and non-finite values).
    A reading at a non-finite time is refused by the streaming API (a ValueError, the state kept)
    and not given to either."""
    fast = Estimator(config, 0.0, start)
    slow = ReferenceEstimator(config, 0.0, start)
    t = 0.0
    for kind, sensor, dt, v, rng, status, signal in seq:
        t_read = t + dt if math.isfinite(dt) else math.nan
        if math.isfinite(dt) and dt > 0:
            t = t_read
        if not math.isfinite(t_read):
            x_before = fast.x.copy()
            with pytest.raises(ValueError, match="must be finite"):
                _apply(fast, kind, sensor, t_read, v, rng, status, signal)
            np.testing.assert_array_equal(fast.x, x_before)
            continue
        _apply(fast, kind, sensor, t_read, v, rng, status, signal)
        _apply(slow, kind, sensor, t_read, v, rng, status, signal)
        assert (fast.last.kind, fast.last.sensor, fast.last.reason) == (slow.last.kind, slow.last.sensor,
                                                                       slow.last.reason), (kind, v, rng)
        # A state is compared on the scale of its uncertainty: after a long gap the covariance
        # reaches 1e7 and rounding in the gain moves the state by 1e-16 of that.
        _assert_close(fast.x, slow.x, math.sqrt(np.abs(np.diag(slow.P)).max()))
        _assert_close(fast.P, slow.P)
        assert fast.t_s == slow.t_s
        assert fast.diverging == slow.diverging
    x_fast, P_fast = fast.state_at(t + 0.013)
    x_slow, P_slow = slow.state_at(t + 0.013)
    _assert_close(x_fast, x_slow, math.sqrt(np.abs(np.diag(P_slow)).max()))
    _assert_close(P_fast, P_slow)


def _numeric_gradient(h, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    grad = np.empty(N_FILTER)
    for i in range(N_FILTER):
        dx = np.zeros(N_FILTER)
        dx[i] = eps
        grad[i] = (h(x + dx) - h(x - dx)) / (2 * eps)
    return grad


states = st.tuples(
    st.floats(-0.9, 0.9), st.floats(-0.8, 0.8), st.floats(-2, 2),
    st.floats(-0.9, 0.9), st.floats(-0.8, 0.8), st.floats(-2, 2),
    st.floats(-math.pi, math.pi), st.floats(-2, 2), st.floats(-0.2, 0.2), st.floats(-0.05, 0.05),
).map(np.array)


@settings(max_examples=200, deadline=None)
@given(x=states, angle=st.sampled_from([math.pi / 2, math.pi, -math.pi / 2, 0.3]),
       lever=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)), latency=st.floats(0, 0.05))
def test_compiled_tof_range_sparse_jacobian_matches_finite_differences(x, angle, lever, latency):
    """The compiled ray-cast model's non-zero Jacobian entries, at the states of its index list,
    are the derivatives; every other state has none."""
    r, _, values = models.tof_range(x, SQUARE, angle, lever[0], lever[1], latency)
    assert math.isfinite(r)
    numeric = _numeric_gradient(lambda s: models.tof_range(s, SQUARE, angle, lever[0], lever[1], latency)[0], x)
    if np.abs(numeric).max() > 1e3:  # the beam ends at a corner: the range is not differentiable there
        return
    analytic = np.zeros(N_FILTER)
    analytic[list(models.TOF_H_INDEX)] = values
    np.testing.assert_allclose(analytic, numeric, atol=2e-5 * max(1.0, np.abs(numeric).max()))


@settings(max_examples=200, deadline=None)
@given(x=states, axis=st.sampled_from([0, 1]), lever=st.floats(-0.1, 0.1), mount=st.floats(-math.pi, math.pi))
def test_compiled_accel_axis_sparse_jacobian_matches_finite_differences(x, axis, lever, mount):
    h, values = models.accel_axis(x, axis, lever, -lever / 2, mount)
    numeric = _numeric_gradient(lambda s: models.accel_axis(s, axis, lever, -lever / 2, mount)[0], x)
    analytic = np.zeros(N_FILTER)
    for index, value in zip(models.ACCEL_H_INDEX, values):
        analytic[index] += value
    np.testing.assert_allclose(analytic, numeric, atol=1e-6)
    assert h == pytest.approx(models.accel_model(x, lever, -lever / 2, mount)[0][axis])


def _drive(est: Estimator, t0: float, n: int, rng: np.random.Generator) -> None:
    for i in range(n):
        t = t0 + 0.01 * i
        est.update_gyro(t, (0.0, 0.0, rng.normal(0.3, 0.05)))
        est.update_accel(t, (rng.normal(0.2, 0.1), rng.normal(0, 0.1), 9.8))
        if i % 3 == 0:
            est.update_tof(t, i % 2, rng.uniform(0.2, 1.5), 10.0, 0.0)


def test_snapshot_and_restore_replay_exactly():
    """Restoring a snapshot and re-applying the same readings gives the very same numbers."""
    est = Estimator(CONFIG, 0.0, (0.0, -0.9, -1.57))
    _drive(est, 0.0, 50, np.random.default_rng(1))
    snap = est.snapshot()
    _drive(est, 0.5, 80, np.random.default_rng(2))
    x1, P1, t1, last1, nis1 = est.x.copy(), est.P.copy(), est.t_s, est.last, est.mean_nis
    est.restore(snap)
    assert est.t_s == snap.t_s and np.array_equal(est.x, snap.x)
    _drive(est, 0.5, 80, np.random.default_rng(2))
    assert np.array_equal(est.x, x1) and np.array_equal(est.P, P1)
    assert (est.t_s, est.last, est.mean_nis) == (t1, last1, nis1)
    with pytest.raises(ValueError):  # frozen: the snapshot cannot be changed behind the filter's back
        snap.x[0] = 1.0


def test_the_memory_and_model_a_compiled_pass_runs_are_the_filters_own():
    """Estimator.memory and .model are what the smoother hands the kernels: a kernel run on them is
    the filter's own step, not a copy's."""
    est, twin = (Estimator(CONFIG, 0.0, (0.0, -0.9, -1.57)) for _ in range(2))
    _drive(est, 0.0, 20, np.random.default_rng(3))
    _drive(twin, 0.0, 20, np.random.default_rng(3))
    assert est.memory is est.memory and est.model is est.model
    kernels.advance(est.memory, est.model, 0.7)
    twin.predict(0.7)
    assert est.t_s == twin.t_s == 0.7
    assert np.array_equal(est.x, twin.x) and np.array_equal(est.P, twin.P)


def test_a_late_reading_is_recorded_and_not_applied():
    est = Estimator(CONFIG, 0.0, (0.0, -0.9, -1.57))
    est.update_gyro(0.10, (0.0, 0.0, 0.1))
    x, P = est.x.copy(), est.P.copy()
    est.update_accel(0.05, (0.5, 0.0, 9.8))
    assert est.last.reason == REJECT_LATE and est.last.reason_name == "out of order"
    assert Reason(est.last.reason) is Reason.LATE
    assert np.array_equal(est.x, x) and np.array_equal(est.P, P) and est.t_s == 0.10


@pytest.mark.parametrize("call, error", [
    (lambda e: e.update_gyro(0.1, (0.0, 0.0)), ValueError),
    (lambda e: e.update_gyro(0.1, 0.5), TypeError),
    (lambda e: e.update_accel(0.1, (1.0, 2.0, 3.0, 4.0)), ValueError),
    (lambda e: e.update_mag(0.1, ("a", 0.0, 0.0)), TypeError),  # a string is no number
    (lambda e: e.update_tof(0.1, 3, 0.5), ValueError),
    (lambda e: e.update_tof(0.1, 1.0, 0.5), TypeError),
    (lambda e: e.update_tof(0.1, -1, 0.5), ValueError),
    (lambda e: e.update_tof(0.1, 0, "far"), TypeError),
    (lambda e: e.update_gyro("now", (0.0, 0.0, 0.0)), TypeError),
])
def test_malformed_readings_raise_a_clear_error(call, error):
    est = Estimator(CONFIG, 0.0, (0.0, -0.9, -1.57))
    with pytest.raises(error):
        call(est)
    assert est.last is None  # nothing was applied


@pytest.mark.parametrize("t0, x0, match", [
    (math.nan, (0.0, 0.0, 0.0), "t0_s"),
    (0.0, (0.0, math.inf, 0.0), "not finite"),
    (0.0, (0.0, 0.0), "x0"),
    (0.0, (5.0, 0.0, 0.0), "outside the arena"),
])
def test_malformed_starts_raise_a_clear_error(t0, x0, match):
    with pytest.raises(ValueError, match=match):
        Estimator(CONFIG, t0, x0)


def test_params_come_from_one_table():
    """Every line of the table is a field of Params, read from the config it names."""
    walls = Arena.from_config(CONFIG.arena).walls
    p = kernels.params_from_config(CONFIG, walls)
    assert p.accel_huber_k == CONFIG.gating.accel_huber_k
    assert p.mag_hard_iron_y_T == CONFIG.mag.hard_iron_T[1]
    assert p.tof_cos_max_incidence == pytest.approx(math.cos(math.radians(CONFIG.tof.max_incidence_deg)))
    assert [name for name, _ in kernels.PARAMETERS] == list(p._fields[: len(kernels.PARAMETERS)])
    rec = kernels.model_record(CONFIG, walls)
    assert all(rec[name][0] == value for name, value in zip(p._fields, p))


@needs_data
@pytest.mark.parametrize(("init", "name"), [("gt", n) for n in ("task2_1", "task2_2", "task2_3", "calib1_rotate")]
                         + slow_except([("blind", n) for n in ("task2_1", "task2_2", "task2_3", "calib1_rotate")],
                                       ("blind", "task2_1")))
def test_start_scored_on_a_prefix_picks_what_the_whole_log_picks(name, init):
    from arenaloc.estimator.batch import best_start
    from arenaloc.io import load_log

    log = load_log(DATA_DIR / f"{name}.mat")
    assert best_start(log, CONFIG, init) == best_start(log, CONFIG, init, score_s=math.inf)


def test_a_deep_copy_is_an_independent_filter():
    """The smoother checkpoints the filter by deepcopy: the copy must run on its own memory."""
    import copy

    est = Estimator(CONFIG, 0.0, (0.0, -0.9, -1.57))
    _drive(est, 0.0, 30, np.random.default_rng(3))
    twin = copy.deepcopy(est)
    _drive(est, 0.3, 30, np.random.default_rng(4))
    assert twin.t_s < est.t_s and not np.array_equal(twin.x, est.x)
    _drive(twin, 0.3, 30, np.random.default_rng(4))
    assert np.array_equal(twin.x, est.x) and np.array_equal(twin.P, est.P)


def test_a_sensor_with_its_own_limits_rejects_what_the_others_accept(tmp_path):
    """Per-sensor validity rules in ``[[tof.sensors]]``: a sensor with its own max range (and status
    codes) rejects a reading the sensors on the global ``[tof]`` limits accept, in the compiled
    filter and the reference alike."""
    from arenaloc.config import load_config

    path = tmp_path / "own_limits.toml"
    path.write_text('[tof]\nmax_range_m = 3.5\n'
                    '[[tof.sensors]]\nstream = "near"\nangle_deg = 90\nmax_range_m = 1.0\nvalid_status = [0, 7]\n'
                    '[[tof.sensors]]\nstream = "far"\nangle_deg = 180\n')
    config = load_config(path)
    assert config.tof.limits(config.tof.sensors[0]).max_range_m == 1.0
    assert config.tof.limits(config.tof.sensors[1]).max_range_m == 3.5
    for cls in (Estimator, ReferenceEstimator):
        est = cls(config, 0.0, (0.0, 0.0, 0.0))
        est.update_tof(0.01, 0, 1.2)  # beyond the near sensor's 1 m
        assert est.last.reason == Reason.RANGE, cls
        est.update_tof(0.02, 1, 1.2)  # the far sensor: the global 3.5 m
        assert est.last.reason != Reason.RANGE, cls
        est.update_tof(0.03, 0, 0.8, 10.0, 7.0)  # status 7 is valid for the near sensor only
        assert est.last.reason not in (Reason.RANGE, Reason.STATUS), cls
        est.update_tof(0.04, 1, 0.8, 10.0, 7.0)
        assert est.last.reason == Reason.STATUS, cls


def test_per_sensor_limits_must_be_consistent(tmp_path):
    from arenaloc.config import load_config
    from arenaloc.errors import InputError

    path = tmp_path / "bad.toml"
    path.write_text('[[tof.sensors]]\nstream = "near"\nangle_deg = 90\nmin_range_m = 4.0\n')
    with pytest.raises(InputError, match="sensor near: min_range_m must be below max_range_m"):
        load_config(path)


@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-10.0, 10.0),
                          st.sampled_from([math.pi, -math.pi, -0.0, 0.0, math.nextafter(math.pi, 0.0), math.nextafter(math.pi, 4.0),
                                           -math.pi - 1e-16, 3 * math.pi])), min_size=1, max_size=60))
def test_wrap_column_wraps_yaw_into_one_turn_and_leaves_the_rest(yaws):
    """The compiled yaw wrap is the package's one convention, :func:`arenaloc.angles.wrap_rad`, bit
    for bit: every finite yaw in (-pi, pi], a yaw in range untouched, the same angle to rounding;
    non-finite yaws stay non-finite; the other columns are untouched."""
    from arenaloc.angles import wrap_rad

    X = np.zeros((len(yaws), 8))
    X[:, 6] = yaws
    kernels.wrap_column(X, 6)
    got, was = X[:, 6], np.array(yaws, dtype=float)
    np.testing.assert_array_equal(got, wrap_rad(was))
    ok = np.isfinite(got)
    assert np.array_equal(ok, np.isfinite(was))
    assert np.all((got[ok] > -np.pi) & (got[ok] <= np.pi))
    inside = (was > -np.pi) & (was <= np.pi)
    np.testing.assert_array_equal(got[inside], was[inside])
    moderate = ok & (np.abs(was) < 1e3)  # beyond, 2 pi's rounding leaves no angle to compare
    turns = (got[moderate] - was[moderate]) / (2 * np.pi)  # the same angle: a whole number of turns apart
    assert np.all(np.abs(turns - np.round(turns)) < 1e-9)
    assert not X[:, :6].any() and not X[:, 7].any()


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 3000), st.integers(0, 2**31 - 1))
def test_diagnostic_columns_in_place_are_the_copied_columns_bit_for_bit(rows, seed):
    from arenaloc.estimator.batch import diagnostics_dict

    rng = np.random.default_rng(seed)
    table = rng.normal(size=(rows, 7)) * 10.0 ** rng.integers(-30, 30, size=(rows, 7))
    table[:, [1, 2, 6]] = rng.integers(-2, 9, size=(rows, 3)) + rng.uniform(0.0, 0.9, size=(rows, 3))
    table[rng.uniform(size=(rows, 7)) < 0.05] = np.nan
    buffer = np.full((rows + 17, 7), -1.0)  # as the batch run's: rows, then room never written
    buffer[:rows] = table
    copied = diagnostics_dict(table)
    in_place = diagnostics_dict(buffer[:rows], consume=True)
    assert list(in_place) == list(copied)
    for name, column in copied.items():
        assert in_place[name].dtype == column.dtype and in_place[name].shape == column.shape
        np.testing.assert_array_equal(in_place[name], column, err_msg=name)


def test_the_filter_from_events_without_the_streams_is_the_filter_from_the_log():
    from dataclasses import replace

    from arenaloc.estimator.batch import events_from_log, filter_streams, run_estimator
    from arenaloc.estimator.init import pose_from_truth
    from arenaloc.simulation import simulate

    config = default_config()
    log = simulate("circuit", seed=3)
    assert "mag" in log.streams and "mag" not in filter_streams(config)  # a stream the filter does not read
    x0 = np.array(pose_from_truth(log))
    whole = run_estimator(log, config, x0)
    kept = replace(log, streams={n: s for n, s in log.streams.items() if n in filter_streams(config)})
    events = events_from_log(log, config)
    for a, b in zip((events.t_s, events.kind, events.sensor, events.values),
                    (getattr(events_from_log(kept, config), f) for f in ("t_s", "kind", "sensor", "values"))):
        assert a.tobytes() == b.tobytes()
    bare = run_estimator(replace(log, streams={}), config, x0, events=events)
    for field in ("t_s", "clock_s"):
        np.testing.assert_array_equal(getattr(bare, field), getattr(whole, field), err_msg=field)
    for field in ("X", "P", "frame_yaw_rad"):
        np.testing.assert_allclose(getattr(bare, field), getattr(whole, field), rtol=1e-12, atol=1e-12, err_msg=field)
    assert bare.diagnostics.keys() == whole.diagnostics.keys()
    for k, v in whole.diagnostics.items():
        np.testing.assert_allclose(bare.diagnostics[k], v, rtol=1e-12, atol=1e-12, err_msg=k)


def _variant_configs() -> dict[str, object]:
    """Robots unlike the shipped one: other status codes, a fourth rangefinder, an L-shaped arena."""
    base = default_config()
    tof = base.tof
    fourth = tof.sensors[0].model_copy(update={"stream": "tof4", "angle_deg": 0.0})
    outline = ((-1.2, -1.2), (1.2, -1.2), (1.2, 0.2), (0.2, 0.2), (0.2, 1.2), (-1.2, 1.2))
    return {
        "codes": base.model_copy(update={"tof": tof.model_copy(update={"valid_status": (0, 2, 4, 7)})}),
        "four": base.model_copy(update={"tof": tof.model_copy(update={"sensors": tof.sensors + (fourth,)})}),
        "polygon": base.model_copy(update={"arena": base.arena.model_copy(update={"outline": outline})}),
    }


def test_one_compiled_filter_serves_every_robot_and_arena():
    """The records have one layout, so a robot with other status codes, another rangefinder or a
    polygon arena runs the filter and the smoother compiled for the shipped one: no numba compile
    (each used to recompile the filter, about a minute)."""
    from numba.core import event

    from arenaloc.estimator.batch import best_start, run_estimator
    from arenaloc.estimator.smoother import smooth
    from arenaloc.evaluation.metrics import accuracy
    from arenaloc.simulation import simulate_config

    def run(config, scenario):  # noqa: ANN001, ANN202
        log = simulate_config(config, scenario, seed=1, duration_s=45.0)
        start = best_start(log, config, "gt").run_kwargs()
        return log, run_estimator(log, config, **start), smooth(log, config, **start)[0]

    run(default_config(), "circuit")  # whatever this path compiles, compiled (or loaded) now
    compiled: list[str] = []

    class Compiles(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            compiled.append(str(ev.data.get("dispatcher", ev.data)))

        def on_end(self, ev: event.Event) -> None:
            pass

    for name, config in _variant_configs().items():
        with event.install_listener("numba:compile", Compiles()):
            log, est, smoothed = run(config, "tour" if name == "polygon" else "circuit")
        assert compiled == [], f"{name}: compiled {compiled}"
        # and it ran that robot: every rangefinder's readings applied, the pose where the truth is
        d = est.diagnostics
        used = set(d["sensor"][(d["kind"] == TOF) & (d["reason"] == Reason.ACCEPTED)].astype(int).tolist())
        assert used == set(range(len(config.tof.sensors))), name
        for X in (est.X, smoothed.X):
            assert accuracy(X, log.ground_truth).position_rmse_m < 0.05, name


def test_a_snapshot_restores_only_into_a_filter_of_as_many_rangefinders():
    """The memory records of every robot share one layout, so the count of rangefinders, not the
    record type, tells a snapshot of another robot's filter."""
    three = default_config()
    four = _variant_configs()["four"]
    P0 = np.eye(10) * 1e-4
    a, b = Estimator(three, 0.0, (0.0, -0.9, 0.0), P0), Estimator(four, 0.0, (0.0, -0.9, 0.0), P0)
    with pytest.raises(ValueError, match="another number of ToF sensors"):
        b.restore(a.snapshot())
    Estimator(three, 0.0, (0.1, -0.8, 0.0), P0).restore(a.snapshot())
