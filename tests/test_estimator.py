"""The estimator on the real logs: accuracy bars, the stored figures, streaming == batch, covariance health."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from arenaloc.config import default_config
from arenaloc.estimator.batch import apply_event, events_from_log, localize, run_estimator, run_streaming
from arenaloc.estimator.common import initial_covariance
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.init import frame_yaw_offset, pose_from_truth
from arenaloc.estimator.state import ACCEL, GYRO, N_STATES

from .conftest import ALL_LOGS, DATA_DIR, TASK_LOGS, arenaloc, needs_data, slow_except
from .oracles import reference_run

# The estimator issue's bars, per log: position RMSE [m], yaw RMSE [deg].
BARS = {"task1": (0.020, 2.0), "task2": (0.035, 3.0)}

#: What `arenaloc run --init gt --json` reported on each real log, stored (tests/expected/regenerate.py).
EXPECTED = Path(__file__).parent / "expected" / "real_logs.json"
STORED_LOGS = (*ALL_LOGS, *(f"measured/{n}" for n in TASK_LOGS))
#: The filter is deterministic: on one machine a run gives the stored figures bit for bit. The
#: tolerance leaves room only for rounding that differs between machines and library versions (the
#: order NumPy or the compiler sums in): such differences are 1e-15 of the state, which a 50 s log
#: does not amplify to 1e-9, while a change of the filter moves the figures by far more (the jerk
#: PSD changed by one part in a million moves task1_1's and task2_1's by 4e-9 to 4e-8).
STORED_RTOL = 1e-9


@pytest.fixture(scope="module")
def run_json(tmp_path_factory):
    if not DATA_DIR.is_dir():
        pytest.skip(f"real logs not found at {DATA_DIR}")
    out = tmp_path_factory.mktemp("run")
    proc = arenaloc("run", *[str(DATA_DIR / f"{n}.mat") for n in TASK_LOGS], "-o", str(out), "--json")
    return {r["log"]: r for r in json.loads(proc.stdout)}, out, proc


@needs_data
@pytest.mark.parametrize("name", TASK_LOGS)
def test_accuracy_bars_default_settings(run_json, name):
    results, _, _ = run_json
    r = results[name]
    pos_bar, yaw_bar = BARS[name[:5]]
    assert r["position_rmse_m"] <= pos_bar, r
    assert r["yaw_rmse_deg"] <= yaw_bar, r
    for key in ("log", "samples", "duration_s", "runtime_s", "max_position_error_m", "final_position_error_m"):
        assert key in r


@pytest.fixture(scope="module")
def stored_runs(run_json, tmp_path_factory):
    """``arenaloc run --init gt --json`` on every log of :data:`STORED_LOGS`: the task logs' from
    :func:`run_json` (the same command), the others run here, one folder per call."""
    results = dict(run_json[0])
    for folder, names in (("", [n for n in ALL_LOGS if n not in TASK_LOGS]),
                          ("measured", [n.split("/")[1] for n in STORED_LOGS if n.startswith("measured/")])):
        paths = [DATA_DIR / folder / f"{n}.mat" for n in names]
        if not all(p.is_file() for p in paths):
            continue  # the test of such a log skips, naming it
        proc = arenaloc("run", *map(str, paths), "--init", "gt", "--json", "--no-write",
                        "-o", str(tmp_path_factory.mktemp("stored")))
        results.update({f"{folder}/{r['log']}".lstrip("/"): r for r in json.loads(proc.stdout)})
    return results


@needs_data
@pytest.mark.parametrize("name", STORED_LOGS)
def test_real_log_figures_are_the_stored_ones(stored_runs, name):
    """Position RMSE, largest and final position error and yaw RMSE of every real log (the
    regenerated and the measured task logs, shipped profile, started from ground truth) are the
    stored ones to :data:`STORED_RTOL`. After a change meant to move them, regenerate the file
    (``python tests/expected/regenerate.py``) and commit the diff with the change."""
    if name not in stored_runs:
        pytest.skip(f"{name}.mat not found in {DATA_DIR}")
    stored = json.loads(EXPECTED.read_text(encoding="utf-8"))["logs"]
    assert name in stored, f"{name} is not in {EXPECTED.name}: regenerate it (tests/expected/regenerate.py)"
    got, want = stored_runs[name], stored[name]
    assert got["samples"] == want["samples"]
    moved = {k: (got[k], v) for k, v in want.items()
             if k != "samples" and got[k] != pytest.approx(v, rel=STORED_RTOL, abs=1e-15)}
    assert not moved, f"{name}: figures moved from the stored ones (got, stored): {moved}; if the change is " \
                      "meant to move them, regenerate tests/expected/real_logs.json"


@needs_data
def test_run_writes_mat_csv_tum(run_json):
    results, out, proc = run_json
    mat = scipy.io.loadmat(out / "task1_1_estimated.mat")
    n = results["task1_1"]["samples"]
    assert mat["X_Est"].shape == (n, 8)
    assert mat["P_Est"].shape == (8, 8, n)
    assert np.all(np.isfinite(mat["X_Est"]))
    assert (out / "task1_1_estimated.csv").stat().st_size > 0
    tum = np.loadtxt(out / "task1_1_estimated.tum")
    assert tum.shape == (n, 8)
    np.testing.assert_allclose(np.hypot(tum[:, 6], tum[:, 7]), 1.0, atol=1e-6)
    assert "pos_rmse" in proc.stderr  # human table on stderr with --json


@needs_data
@pytest.mark.parametrize("name", TASK_LOGS)
def test_covariance_symmetric_positive_definite(real_logs, name):
    est = localize(real_logs[name], default_config(), "gt")
    assert np.all(np.isfinite(est.X)) and np.all(np.isfinite(est.P))
    np.testing.assert_array_equal(est.P, np.transpose(est.P, (0, 2, 1)))
    assert np.linalg.eigvalsh(est.P).min() > 0


@needs_data
def test_streaming_api_gives_the_batch_numbers(real_logs):
    """Feeding readings one at a time to the Estimator reproduces the batch run exactly."""
    log = real_logs["task2_3"]
    config = default_config()
    batch = localize(log, config, "gt")
    pose = pose_from_truth(log)
    X = streamed_states(log, config, pose, frame_yaw_offset(log, config, pose))
    np.testing.assert_allclose(X, batch.X, rtol=0, atol=1e-12)


def streamed_states(log, config, pose, frame_yaw_offset_rad: float) -> np.ndarray:
    """The estimate at every row of ``log``, from readings fed one at a time to the Estimator."""
    rows_t = log.physical_time(log.t_s)
    est = Estimator(config, float(rows_t[0]), pose, initial_covariance(config), frame_yaw_offset_rad=frame_yaw_offset_rad)
    X, _, _ = run_streaming(est, events_from_log(log, config), rows_t, covariance=False)
    X[:, 6] = np.angle(np.exp(1j * X[:, 6]))
    return X


@needs_data
def test_each_reading_used_once(real_logs):
    log = real_logs["task2_1"]
    est = localize(log, default_config(), "gt")
    kinds = est.diagnostics["kind"]
    n_tof = sum(log.streams[s].n_readings for s in ("tof1", "tof2", "tof3"))
    assert np.sum(kinds == 3) == n_tof
    assert np.sum(kinds == GYRO) == log.streams["gyro"].n_readings
    assert np.sum(kinds == ACCEL) == 2 * log.streams["accel"].n_readings  # forward and left


def test_bad_init_is_one_line(tmp_path):
    proc = arenaloc("run", str(tmp_path / "x.mat"), "--init", "nonsense", check=False)
    assert proc.returncode != 0 and "X,Y,YAW" in proc.stderr and "Traceback" not in proc.stderr


@needs_data
@pytest.mark.parametrize("name", [*TASK_LOGS, *slow_except(["calib1_rotate", "calib2_straight"], None)])
def test_compiled_filter_matches_reference(real_logs, name):
    """The compiled kernels and the dense textbook filter agree to 1e-9 on every real log."""
    log = real_logs[name]
    config = default_config()
    pose = pose_from_truth(log)
    offset = frame_yaw_offset(log, config, pose)
    fast = run_estimator(log, config, np.array(pose), frame_yaw_offset_rad=offset)
    slow = reference_run(log, config, np.array(pose), frame_yaw_offset_rad=offset)
    np.testing.assert_allclose(fast.X, slow.X, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.P, slow.P, rtol=1e-9, atol=1e-12)
    for key in ("kind", "sensor", "reason"):
        np.testing.assert_array_equal(fast.diagnostics[key], slow.diagnostics[key])
    np.testing.assert_allclose(fast.diagnostics["S"], slow.diagnostics["S"], rtol=1e-9, equal_nan=True)


@needs_data
def test_covariance_storage_modes(real_logs):
    log = real_logs["task1_2"]
    config = default_config()
    pose = np.array(pose_from_truth(log))
    full = run_estimator(log, config, pose)
    diag = run_estimator(log, config, pose, covariance="diag")
    none = run_estimator(log, config, pose, covariance="none")
    np.testing.assert_array_equal(diag.P, np.einsum("nii->ni", full.P))
    assert none.P is None
    np.testing.assert_array_equal(none.X, full.X)


@needs_data
def test_streamed_chunks_equal_the_batch_run(real_logs):
    from arenaloc.estimator.batch import best_start, stream_estimates

    log = real_logs["task2_2"]
    config = default_config()
    batch = localize(log, config, "gt", covariance="diag")
    chunks = list(stream_estimates(log, config, **best_start(log, config, "gt").run_kwargs(), covariance="diag",
                                   chunk_rows=777))
    assert len(chunks) == -(-log.n_samples // 777)
    np.testing.assert_array_equal(np.concatenate([c[1] for c in chunks]), batch.X)
    np.testing.assert_array_equal(np.concatenate([c[2] for c in chunks]), batch.P)
    np.testing.assert_array_equal(np.concatenate([c[0] for c in chunks]), log.t_s)
    np.testing.assert_array_equal(np.concatenate([c[3] for c in chunks]), batch.frame_yaw_rad)


@needs_data
@pytest.mark.parametrize("name", TASK_LOGS)
def test_gyro_bias_state_tracks_a_bias_step(real_logs, name):
    """The fault bench's +0.02 rad/s gyro step halfway: the bias state follows it by the end of the log."""
    from arenaloc.estimator.batch import best_start
    from arenaloc.faults import gyro_bias_step

    config = default_config()
    log = gyro_bias_step(real_logs[name])
    start = best_start(log, config, "gt")
    pose, offset = start.pose, start.frame_yaw_offset_rad
    events = events_from_log(log, config)
    est = Estimator(config, float(log.physical_time(log.t_s[:1])[0]), pose, frame_yaw_offset_rad=offset)
    half = float(log.physical_time(np.array([log.t_s[0] + 0.5 * log.duration_s]))[0])
    before = None
    for j in range(len(events)):
        if before is None and events.t_s[j] >= half:
            before = est.gyro_bias_radps
        apply_event(est, events, j)
    assert abs(before - config.gyro.bias_radps) < 0.002  # the calibrated bias, give or take its drift
    assert est.gyro_bias_radps - before == pytest.approx(0.02, abs=0.001)


def test_diagnostics_buffer_grows_without_changing_the_run():
    """The batch loop stops for a bigger diagnostics buffer when it runs low: same rows, same estimate."""
    from arenaloc.estimator import batch
    from arenaloc.simulation import simulate

    log = simulate("circuit", seed=0)
    config = default_config()
    events = events_from_log(log, config)
    rows_t = log.physical_time(log.t_s)
    x0 = np.array(pose_from_truth(log))
    runs = []
    for rows in (40, batch.diagnostics_buffer(events.kind).shape[0]):
        est = Estimator(config, float(rows_t[0]), x0, initial_covariance(config))
        X = np.empty((rows_t.size, N_STATES))
        P, frame = np.empty((1, 1, 1)), np.empty(rows_t.size)
        n, diag = batch.drive(est, events.t_s, events.kind, events.sensor, events.values, rows_t, X, P, frame,
                               np.empty((rows, 7)), 0)
        runs.append((n, diag[:n], X))
    (n_small, d_small, X_small), (n_big, d_big, X_big) = runs
    assert n_small == n_big > 40 * 1.5 ** 10  # the small buffer grew many times
    np.testing.assert_array_equal(d_small, d_big)
    np.testing.assert_array_equal(X_small, X_big)


@needs_data
def test_start_candidates_are_scored_without_relocalization(monkeypatch):
    """A wrong blind candidate of task2_2 diverges within its scoring run: its score must be that
    start's, not a search's rescue of it (before: 22 searches per wrong candidate, 5 s of CPU each),
    and the start chosen is the one the scores of the candidates' own runs pick."""
    from arenaloc.estimator import batch, health
    from arenaloc.io import load_log

    config = default_config()
    log = load_log(DATA_DIR / "task2_2.mat", config)
    starts = batch.start_candidates(log, config, "blind")
    assert len(starts) > 1
    searches = []
    real = health.relocalize
    monkeypatch.setattr(health, "relocalize", lambda *a, **k: searches.append(a[5]) or real(*a, **k))
    scores = batch.score_starts(log, config, starts)
    assert searches == []
    assert max(scores) > 2.0 * min(scores)  # the wrong candidates still score far worse
    # The chosen start's full run is a healthy one: it needs no search either.
    pose, blind, offset = starts[int(np.argmin(scores))]
    est = run_estimator(log, config, np.array(pose), blind=blind, frame_yaw_offset_rad=offset)
    assert est.relocalizations == () and searches == []


def _events_by_sorting(log, config):
    """The event list as its definition reads: every reading the filter uses, sorted stably by (time,
    order_key) (``np.lexsort``), values padded with NaN to four columns."""
    from arenaloc.estimator.batch import order_key
    from arenaloc.estimator.state import MAG, TOF

    rows_t = log.physical_time(log.t_s) if config.timing.use_sample_clock else log.t_s
    names = [("gyro", GYRO, 0), ("accel", ACCEL, 0)] + ([("mag", MAG, 0)] if config.mag.enabled else [])
    names += [(s.stream, TOF, i) for i, s in enumerate(config.tof.sensors)]
    t, kind, sensor, values = [], [], [], []
    for name, k, i in names:
        s = log.stream(name)
        if s is None:
            continue
        t.append(np.interp(s.t_s, log.t_s, rows_t)[s.is_reading] if config.timing.use_sample_clock
                 else s.t_s[s.is_reading])
        v = np.full((t[-1].size, 4), np.nan)
        v[:, :s.values.shape[1]] = s.values[s.is_reading]
        values.append(v)
        kind.append(np.full(t[-1].size, k))
        sensor.append(np.full(t[-1].size, i))
    t, kind, sensor, values = (np.concatenate(a) for a in (t, kind, sensor, values))
    order = np.lexsort((np.array([order_key(a, b) for a, b in zip(kind, sensor)]), t))
    return t[order], kind[order], sensor[order], values[order]


@pytest.mark.parametrize("repeat_a_time", [False, True])
def test_event_list_is_the_stable_time_sort_of_the_readings(repeat_a_time):
    """The one-pass event list of streams on the log's rows is the sorted readings; with two rows at one
    time (where a row-by-row pass would interleave them wrongly) the sorting path gives the same list."""
    from dataclasses import replace

    from arenaloc.estimator import kernels
    from arenaloc.estimator.batch import stream_table
    from arenaloc.log import Stream
    from arenaloc.simulation import simulate

    log = simulate("random", seed=0, duration_s=6.0)
    config = default_config()
    if repeat_a_time:
        t = log.t_s.copy()
        t[101] = t[100]
        log = replace(log, t_s=t, clock_s=None,
                      streams={k: Stream(s.name, t, s.values, s.is_reading) for k, s in log.streams.items()})
        config = config.model_copy(update={"timing": config.timing.model_copy(update={"use_sample_clock": False})})
    rows_t = log.physical_time(log.t_s) if config.timing.use_sample_clock else log.t_s
    ok = kernels.events_on_rows(np.asarray(rows_t, dtype=float),
                                *stream_table([log.stream(n) for n in ("gyro", "accel")]),
                                np.array([GYRO, ACCEL]), np.zeros(2, dtype=np.int64))[0]
    assert ok is (not repeat_a_time)  # the repeated time takes the sorting path
    events = events_from_log(log, config)
    for got, want in zip((events.t_s, events.kind, events.sensor, events.values), _events_by_sorting(log, config)):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("bad, message", [(-1.0, "positive semi-definite"), ("asym", "symmetric")])
def test_a_start_covariance_that_is_no_covariance_is_refused(bad, message):
    """A negative start variance was taken (the filter then trusted its start beyond any reading)."""
    from arenaloc.config import default_config
    from arenaloc.estimator.filter import Estimator

    config = default_config()
    P0 = np.eye(10) * 1e-4
    if bad == "asym":
        P0[0, 3] = 1e-5
    else:
        P0[6, 6] = bad
    with pytest.raises(ValueError, match=message):
        Estimator(config, 0.0, (0.0, -0.9, 0.0), P0)
    Estimator(config, 0.0, (0.0, -0.9, 0.0), np.eye(10) * 1e-4)  # a covariance is taken


@pytest.mark.parametrize("late", [False, True])
@pytest.mark.parametrize("call, error, match", [
    # Recorded as a 'non-finite' reading, where docs/python.md promises an error.
    (lambda api: api.update_gyro(float("nan"), (0.0, 0.0, 0.0)), ValueError, "t_s must be finite, got nan"),
    (lambda api: api.update_tof(float("inf"), 0, 1.0), ValueError, "t_s must be finite, got inf"),
    # Converted and applied.
    (lambda api: api.update_gyro(0.1, ("0", "0", "0")), TypeError, r"rate_radps must be 3 numbers .*\('0', '0', '0'\)"),
    (lambda api: api.update_accel(0.1, (0.0, True, 9.8)), TypeError, "accel_mps2 must be 3 numbers"),
    (lambda api: api.update_tof(0.1, 0, "1.0"), TypeError, "range_m must be a number, got '1.0'"),
    (lambda api: api.update_tof(0.1, 0, 1.0, 900.0, False), TypeError, "status must be a number, got False"),
    (lambda api: api.update_tof(0.1, True, 1.0), TypeError, "ToF sensor must be an integer index, got True"),
    # The late-tolerant wrapper took 1.5 as sensor 1, and 9 left a snapshot with no reading behind.
    (lambda api: api.update_tof(0.1, 1.5, 1.0), TypeError, "ToF sensor must be an integer index, got 1.5"),
    (lambda api: api.update_tof(0.1, 9, 1.0), ValueError, r"ToF sensor 9 not in the config \(it has 3\)"),
], ids=["gyro-t-nan", "tof-t-inf", "gyro-strings", "accel-bool", "tof-range-string", "tof-status-bool",
        "tof-sensor-bool", "tof-sensor-1.5", "tof-sensor-9"])
def test_the_streaming_api_refuses_non_finite_times_and_non_numbers(late, call, error, match):
    from arenaloc.config import default_config
    from arenaloc.estimator.filter import Estimator
    from arenaloc.estimator.history import LateTolerantEstimator

    est = Estimator(default_config(), 0.0, (0.0, -0.9, 0.0))
    api = LateTolerantEstimator(est, 0.5) if late else est
    api.update_gyro(0.05, (0.0, 0.0, 0.0))
    before = est.snapshot()
    with pytest.raises(error, match=match):
        call(api)
    np.testing.assert_array_equal(est.snapshot().memory.view(np.uint8), before.memory.view(np.uint8))  # untouched
    if late:  # a later reading, then one older than it: the rewind restores the right state
        api.update_gyro(0.2, (0.0, 0.0, 0.1))
        api.update_gyro(0.1, (0.0, 0.0, 0.1))
        again = Estimator(default_config(), 0.0, (0.0, -0.9, 0.0))
        for t, w in ((0.05, 0.0), (0.1, 0.1), (0.2, 0.1)):
            again.update_gyro(t, (0.0, 0.0, w))
        np.testing.assert_array_equal(est.x, again.x)


def test_state_at_and_the_start_refuse_non_finite_times_and_non_numbers():
    from arenaloc.config import default_config
    from arenaloc.estimator.filter import Estimator
    from arenaloc.estimator.start import Start

    config = default_config()
    est = Estimator(config, 0.0, (0.0, -0.9, 0.0))
    with pytest.raises(ValueError, match="t_s must be finite, got nan"):
        est.state_at(float("nan"))  # returned the state at t0
    with pytest.raises(ValueError, match="t_s must be finite"):
        est.predict(float("inf"))
    with pytest.raises(TypeError, match="x0 must be numbers"):
        Estimator(config, 0.0, ("0", "-0.9", "0"))
    with pytest.raises(TypeError, match="t0_s must be a number, got '0'"):
        Estimator(config, "0", (0.0, -0.9, 0.0))
    with pytest.raises(TypeError, match="x_m must be a number, got '0'"):
        Start.pose("0", "-0.9", "0")
    with pytest.raises(TypeError, match="yaw_rad must be a number, got True"):
        Start.pose(0.0, -0.9, True)
    with pytest.raises(TypeError, match="region_m must be a number"):
        Start.blind(("-0.4", "0.4", "-1.0", "-0.6"))
    for not_four in (0.3, "-0.4,0.4,-1,-0.6", (-0.4, 0.4, -1.0)):  # was a traceback from unpacking
        with pytest.raises(TypeError, match=r"region_m must be four numbers \(x_min, x_max, y_min, y_max\)"):
            Start.blind(not_four)
    assert Start.blind(np.array([-0.4, 0.4, -1.0, -0.6])).region_m == (-0.4, 0.4, -1.0, -0.6)
    assert Start.pose(np.float64(0.0), np.int64(0), np.array(0.5)).pose_m_rad == (0.0, 0.0, 0.5)


def test_localize_and_run_log_without_a_config_say_one_is_needed(tmp_path):
    """Both were AttributeError: 'NoneType' object has no attribute 'arena'."""
    from arenaloc.estimator.batch import localize
    from arenaloc.estimator.start import Start
    from arenaloc.pipeline import RunOptions
    from arenaloc.simulation import simulate

    log = simulate("still", seed=0, duration_s=3.0)
    with pytest.raises(TypeError, match="config must be an EstimatorConfig .*got NoneType"):
        localize(log, None, Start.from_truth())
    with pytest.raises(TypeError, match="config must be an EstimatorConfig .*got NoneType"):
        RunOptions(config=None)
    with pytest.raises(TypeError, match="log must be a SensorLog .*got NoneType"):
        localize(None, default_config(), Start.from_truth())


@pytest.mark.parametrize("late", [False, True])
def test_the_streaming_api_refuses_times_and_readings_that_are_not_numbers(late):
    """A string time was converted and a two-axis gyro reading taken (with the late-tolerant
    wrapper); a missing config was an AttributeError."""
    from arenaloc.config import default_config
    from arenaloc.estimator.filter import Estimator
    from arenaloc.estimator.history import LateTolerantEstimator

    config = default_config()
    est = Estimator(config, 0.0, (0.0, -0.9, 0.0))
    api = LateTolerantEstimator(est, 0.5) if late else est
    with pytest.raises(TypeError, match="t_s must be a number"):
        api.update_gyro("1.0", (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="must be 3 numbers"):
        api.update_gyro(0.1, (0.0, 0.0))
    api.update_gyro(0.1, (0.0, 0.0, 0.0))
    with pytest.raises(TypeError, match="config must be an EstimatorConfig"):
        Estimator(None, 0.0, (0.0, 0.0, 0.0))


@pytest.mark.parametrize("value, n, expected", [
    (1, 3, 1), (np.int64(2), 3, 2), (0, 1, 0),
    (True, 3, TypeError), (np.bool_(False), 3, TypeError), (1.0, 3, TypeError), ("1", 3, TypeError),
    (-1, 3, ValueError), (3, 3, ValueError), (np.int32(7), 3, ValueError),
])
def test_a_tof_sensor_index_is_an_integer_within_the_config(value, n, expected):
    """checks.as_sensor, the one check of a ToF sensor index (the filter's and the late-tolerant
    wrapper's): integers of any NumPy width pass as int; bools, floats and text are a TypeError;
    an index outside the config's sensors a ValueError naming it."""
    from arenaloc.checks import as_sensor

    if isinstance(expected, type):
        with pytest.raises(expected, match="ToF sensor"):
            as_sensor(value, n)
    else:
        got = as_sensor(value, n)
        assert got == expected and type(got) is int


def test_a_start_pose_must_be_finite_and_its_yaw_is_wrapped():
    """start.finite_pose, the rule of Start.pose and parse_pose: a non-finite value is an error
    naming where the pose came from; a yaw of any size is wrapped to (-pi, pi]."""
    from arenaloc.errors import ArenalocError
    from arenaloc.estimator.start import finite_pose

    for bad in ((math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, -math.inf)):
        with pytest.raises(ArenalocError, match=r"^--init 'x': values must be finite$"):
            finite_pose(*bad, where="--init 'x'")
    x, y, yaw = finite_pose(0.5, -0.25, 7 * math.pi, where="start pose")
    assert (x, y) == (0.5, -0.25) and yaw == pytest.approx(math.pi) and -math.pi < yaw <= math.pi
    assert -math.pi < finite_pose(0.0, 0.0, 1e306, where="w")[2] <= math.pi  # a heading it can turn from
