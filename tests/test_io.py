"""Readers: the real Simulink logs, plain-struct MAT files, CSV, and their error messages."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io

from arenaloc.errors import InputError
from arenaloc.io import load_log
from arenaloc.io.csv import write_csv_log
from arenaloc.log import TOF_STREAMS, change_mask

from .conftest import ALL_LOGS, log_path, needs_data

# Sample counts and lengths from ../shared/data/README.md.
EXPECTED_ROWS = {"calib1_rotate": 13489, "calib2_straight": 14583}


@needs_data
@pytest.mark.parametrize("name", ALL_LOGS)
def test_real_log_shapes_and_timebase(real_logs, name):
    log = real_logs[name]
    if name in EXPECTED_ROWS:
        assert log.n_samples == EXPECTED_ROWS[name]
    dt = np.diff(log.t_s)
    assert np.allclose(dt, 0.005, atol=1e-9), "200 Hz timebase"
    for stream in ("accel", "gyro", "mag", "lp_accel", "temp", *TOF_STREAMS):
        s = log.streams[stream]
        assert s.values.shape[0] == log.n_samples
        assert s.values.shape[1] == (4 if stream.startswith("tof") else 1 if stream == "temp" else 3)
        assert not s.values.flags.writeable
    gt = log.ground_truth
    assert gt is not None and gt.position_m.shape == (log.n_samples, 3)
    assert gt.quaternion_wxyz.shape == (log.n_samples, 4)


@needs_data
@pytest.mark.parametrize("name", ALL_LOGS)
def test_event_extraction_rates(real_logs, name):
    """ToF distances at 10 Hz (rows changing in any column: ~13.5 Hz, the data README's figure),
    accelerometer ~100 Hz, magnetometer ~50 Hz."""
    log = real_logs[name]
    for tof in TOF_STREAMS:
        t, _ = log.streams[tof].readings()
        rate = (t.size - 1) / (t[-1] - t[0])
        assert 9.9 < rate < 10.1, (tof, rate)
        s = log.streams[tof]
        any_change = s.t_s[change_mask(s.values)]
        assert 12.5 < (any_change.size - 1) / (any_change[-1] - any_change[0]) < 14.5
        # Every distance reading sits on the 20-row (0.1 s) grid.
        rows = np.flatnonzero(s.is_reading)
        assert np.all(np.diff(rows) % 20 == 0)
        # Readings are held for many 200 Hz rows, so hardly any arrive in consecutive rows.
        assert np.mean(np.diff(t) <= 0.005) < 0.05
    t, _ = log.streams["accel"].readings()
    assert 90 < (t.size - 1) / (t[-1] - t[0]) < 106
    t, _ = log.streams["mag"].readings()
    assert 48 < (t.size - 1) / (t[-1] - t[0]) < 56


@needs_data
@pytest.mark.parametrize("name", ALL_LOGS)
def test_sample_clock(real_logs, name):
    """Sensor_Time counts board samples at 104 Hz; the row clock loses the dropped packets."""
    log = real_logs[name]
    gyro = log.streams["gyro"]
    clock = log.clock_s[gyro.is_reading]
    period = np.diff(clock)
    ticks = period * 104.0
    assert np.allclose(ticks, np.round(ticks), atol=1e-3), "packet times are whole board samples"
    assert np.mean(np.round(ticks) == 1) > 0.95
    # Physical duration exceeds the row clock's by the lost packets (0.9-3.7 % per the data analysis).
    ratio = (log.clock_s[-1] - log.clock_s[0]) / log.duration_s
    assert 1.005 < ratio < 1.045
    assert np.all(np.diff(log.clock_s) >= 0)


@needs_data
def test_board_on_its_side(real_logs):
    """Accelerometer column 1 reads gravity (data README)."""
    _, acc = real_logs["calib2_straight"].streams["accel"].readings()
    assert 9.5 < np.median(acc[:, 0]) < 10.5


@needs_data
def test_ground_truth_glitches_found(real_logs):
    """Invalid quaternion rows listed in the data README are flagged."""
    gt = real_logs["task1_1"].ground_truth
    assert list(np.flatnonzero(~gt.valid_quaternion())[:2]) == [0, 1]
    assert np.sum(~real_logs["task2_1"].ground_truth.valid_quaternion()) == 2
    assert np.sum(~real_logs["task2_2"].ground_truth.valid_quaternion()) == 1
    assert np.isnan(gt.yaw_rad()[0])


def test_change_mask_marks_new_rows_only():
    v = np.array([[1, 2], [1, 2], [1, 3], [1, 3], [0, 3]], dtype=float)
    assert change_mask(v).tolist() == [True, False, True, False, True]


def _plain_struct(path, n=50, with_gt=True):
    t = np.arange(n) * 0.005
    hold = np.repeat(np.arange(n // 2), 2)[:n].astype(float)
    fields = {
        "Sensor_GYRO": {"time": t, "signals": {"values": np.stack([hold * 0.01, hold, hold]).reshape(1, 3, n)}},
        "Sensor_ToF1": {"time": t, "signals": {"values": np.column_stack([1 + hold * 0.001, hold, hold, 0 * hold])}},
    }
    if with_gt:
        fields["GT_position"] = {"time": t, "signals": {"values": np.column_stack([t, t, t])}}
        fields["GT_rotation"] = {"time": t, "signals": {"values": np.tile([1.0, 0, 0, 0], (n, 1))}}
    scipy.io.savemat(path, {"out": fields})
    return t


@pytest.mark.parametrize("name, values, error, match", [
    ("tof1", np.zeros((4, 1)), ValueError, r"stream 'tof1': values must be \(N, columns\) with 4 \(range_m, ambient_kcps, "
                                           r"signal_kcps, status\) columns, got shape \(4, 1\)"),  # IndexError in localize
    ("gyro", np.zeros((4, 0)), ValueError, r"'gyro': .*with 3 \(x_radps, y_radps, z_radps\) columns"),  # ran silently
    ("gyro", np.zeros((4, 3, 1)), ValueError, r"'gyro': .*got shape \(4, 3, 1\)"),  # 3-D was taken
    ("wheel", np.zeros((4, 0)), ValueError, "'wheel': .*with at least one columns"),
    ("gyro", np.full((4, 3), "0.1"), TypeError, "stream 'gyro': values must be numbers"),
    ("gyro", np.zeros((4, 3), dtype=bool), TypeError, "stream 'gyro': values must be numbers, got an array of bool"),
], ids=["tof-1-column", "gyro-0-columns", "gyro-3-d", "other-0-columns", "strings", "bools"])
def test_a_stream_of_the_wrong_shape_or_kind_is_refused_where_it_is_built(name, values, error, match):
    from arenaloc.log import Stream

    with pytest.raises(error, match=match):
        Stream(name, np.arange(4) * 0.01, values, np.ones(4, dtype=bool))


def test_a_log_or_stream_with_non_finite_times_is_refused_where_it_is_built():
    """A SensorLog with NaN or inf in t_s, or a stream with a NaN time, localized silently."""
    from arenaloc.log import SensorLog, Stream

    t = np.arange(4) * 0.01
    gyro = Stream("gyro", t, np.zeros((4, 3)), np.ones(4, dtype=bool))
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match=r"t_s: 1 non-finite time\(s\); times must be finite"):
            SensorLog("x", np.where(np.arange(4) == 2, bad, t), {"gyro": gyro})
        with pytest.raises(ValueError, match=r"stream 'gyro': 1 non-finite time\(s\)"):
            Stream("gyro", np.where(np.arange(4) == 2, bad, t), np.zeros((4, 3)), np.ones(4, dtype=bool))
    with pytest.raises(TypeError, match="t_s must be numbers"):
        SensorLog("x", [str(v) for v in t], {"gyro": gyro})
    with pytest.raises(TypeError, match=r"streams\['gyro'\] must be a Stream, got dict"):
        SensorLog("x", t, {"gyro": {"t_s": t}})
    assert SensorLog("x", t.astype(np.float32), {"gyro": gyro}).t_s.dtype == float  # numbers of any width pass


def test_plain_struct_mat(tmp_path):
    path = tmp_path / "plain.mat"
    t = _plain_struct(path)
    log = load_log(path)
    assert log.name == "plain"
    assert np.allclose(log.t_s, t)
    gyro = log.streams["gyro"]
    assert gyro.values.shape == (50, 3)
    # values 0,0,1,1,2,2...: the leading zero rows are Simulink's "no message yet".
    assert gyro.n_readings == 24
    assert log.ground_truth is not None


def test_plain_struct_bare_matrices_with_tout(tmp_path):
    n = 20
    t = np.arange(n) * 0.01
    scipy.io.savemat(tmp_path / "bare.mat", {"out": {"tout": t, "Sensor_GYRO": np.ones((n, 3)) * np.arange(n)[:, None]}})
    log = load_log(tmp_path / "bare.mat")
    assert log.streams["gyro"].values.shape == (n, 3)
    assert np.allclose(log.t_s, t)


def test_csv_round_trip(tmp_path):
    _plain_struct(tmp_path / "p.mat")
    log = load_log(tmp_path / "p.mat")
    path = write_csv_log(log, tmp_path / "p.csv")
    back = load_log(path)
    assert set(back.streams) == set(log.streams)
    for name, s in log.streams.items():
        t1, v1 = s.readings()
        t2, v2 = back.streams[name].readings()
        assert np.allclose(t1, t2) and np.allclose(v1, v2)
    assert np.allclose(back.ground_truth.position_m, log.ground_truth.position_m)


@needs_data
def test_real_log_csv_round_trip(real_logs, tmp_path):
    log = real_logs["task1_1"]
    back = load_log(write_csv_log(log, tmp_path / "task1_1.csv"))
    assert np.array_equal(back.clock_s, log.clock_s)
    for name, s in log.streams.items():
        assert np.array_equal(s.readings()[0], back.streams[name].readings()[0])
        assert np.allclose(s.readings()[1], back.streams[name].readings()[1], rtol=0, atol=0)


@needs_data
def test_csv_round_trip_keeps_non_finite_readings(real_logs, tmp_path):
    from dataclasses import replace

    from arenaloc.log import Stream

    log = real_logs["task1_1"]
    g = log.streams["gyro"]
    rows = np.flatnonzero(g.is_reading)[[100, 200, 300]]
    values = g.values.copy()
    values[rows, 0] = [np.nan, np.inf, -np.inf]
    bad = replace(log, streams={**log.streams, "gyro": Stream("gyro", g.t_s, values, g.is_reading)})
    back = load_log(write_csv_log(bad, tmp_path / "nan.csv"))
    t1, v1 = bad.streams["gyro"].readings()
    t2, v2 = back.streams["gyro"].readings()
    np.testing.assert_array_equal(t1, t2)
    np.testing.assert_array_equal(v1, v2)  # NaN and inf included: they stay (rejected) readings


ERROR_CASES = {
    "missing": (None, "no such file"),
    "empty": (b"", "empty"),
    "random": (bytes(range(256)) * 8, "not a readable MAT file"),
}


@pytest.mark.parametrize("case", sorted(ERROR_CASES))
def test_bad_files_give_one_line_naming_the_file(tmp_path, case):
    content, expected = ERROR_CASES[case]
    path = tmp_path / f"{case}.mat"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError) as err:
        load_log(path)
    msg = str(err.value)
    assert str(path) in msg and expected in msg and "\n" not in msg


@needs_data
def test_truncated_mat(tmp_path):
    data = log_path("task1_1").read_bytes()
    path = tmp_path / "trunc.mat"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="truncated or damaged"):
        load_log(path)


def test_mat_without_out_or_signals(tmp_path):
    scipy.io.savemat(tmp_path / "other.mat", {"data": np.ones(3)})
    with pytest.raises(InputError, match="no variable 'out'.*data"):
        load_log(tmp_path / "other.mat")
    scipy.io.savemat(tmp_path / "nosig.mat", {"out": {"Foo": {"time": np.arange(3.0), "signals": {"values": np.ones(3)}}}})
    with pytest.raises(InputError, match="missing signal Sensor_GYRO"):
        load_log(tmp_path / "nosig.mat")


def test_directory_and_unknown_suffix(tmp_path):
    with pytest.raises(InputError, match="is a directory"):
        load_log(tmp_path)
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(InputError, match="unknown log format"):
        load_log(tmp_path / "x.txt")


@pytest.mark.parametrize(
    "text, expected",
    [
        ("", "empty"),
        ("a,b\n1,2\n", "no 'time_s' column"),
        ("time_s,gyro.x_radps,gyro.y_radps,gyro.z_radps\n0,1,2,x\n", "line 2, column gyro.z_radps: 'x' is not a number"),
        ("time_s,gyro.x_radps\n0,1\n", "lacks column"),
        ("time_s,gyro.x_radps,gyro.y_radps,gyro.z_radps\n0.1,1,2,3\n0.0,1,2,3\n", "time_s runs backwards at line 3"),
        ("time_s,bogus\n0,1\n", "unknown column"),
    ],
)
def test_csv_errors(tmp_path, text, expected):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=expected) as err:
        load_log(path)
    assert str(path) in str(err.value)






@needs_data
def test_csv_stray_empty_cell_keeps_zero_order_hold_detection(real_logs, tmp_path):
    """One blank cell in a held stream must not turn every held row into a reading."""
    log = real_logs["task1_1"]
    path = tmp_path / "held.csv"
    # A zero-order-hold export: every row of every stream filled.
    t = log.t_s
    cols = ["time_s"] + [f"tof1.{c}" for c in ("range_m", "ambient_kcps", "signal_kcps", "status")] + \
        [f"gyro.{c}" for c in ("x_radps", "y_radps", "z_radps")]
    table = np.column_stack([t, log.streams["tof1"].values, log.streams["gyro"].values])
    lines = [",".join(cols)] + [",".join(repr(float(v)) for v in row) for row in table]
    lines[500] = lines[500].split(",", 1)[0] + ",," + ",".join(lines[500].split(",")[2:])
    path.write_text("\n".join(lines) + "\n")
    back = load_log(path)
    assert abs(back.streams["tof1"].n_readings - log.streams["tof1"].n_readings) <= 2


def test_mat_signal_time_backwards_and_different_timebases(tmp_path):
    n = 40
    t = np.arange(n) * 0.005
    vals = {"signals": {"values": np.cumsum(np.ones((n, 3)), axis=0)}}
    bad = t.copy()
    bad[20] = 0.0
    scipy.io.savemat(tmp_path / "back.mat", {"out": {"Sensor_GYRO": {"time": bad, **vals}}})
    with pytest.raises(InputError, match="Sensor_GYRO: time runs backwards at row 20"):
        load_log(tmp_path / "back.mat")
    scipy.io.savemat(tmp_path / "two.mat", {"out": {
        "Sensor_GYRO": {"time": t, **vals},
        "Sensor_ToF1": {"time": t + 0.001, "signals": {"values": np.ones((n, 4))}}}})
    from arenaloc.validation import check_log

    log = load_log(tmp_path / "two.mat")
    assert any("different time vectors" in w for w in check_log(log))


def test_save_rows_writes_what_savetxt_writes():
    """The block writer behind the estimate CSV/TUM files is byte for byte np.savetxt (nan, inf,
    -0.0, constant zero columns, more rows than one block, no rows)."""
    import io as _io

    from arenaloc.io.estimates import _ROWS_PER_BLOCK, save_rows

    rng = np.random.default_rng(3)
    big = rng.normal(size=(_ROWS_PER_BLOCK + 7, 9)) * 10.0 ** rng.integers(-12, 12, size=(_ROWS_PER_BLOCK + 7, 9))
    big[:, 4] = 0.0
    big[5, 2] = -0.0
    odd = np.array([[np.nan, -0.0, 0.0, np.inf, -np.inf, 1e300, 5e-324, 1.0]])
    for rows in (big, odd, np.zeros((3, 8)), np.zeros((0, 8))):
        for fmt, delimiter, header in (("%.9g", ",", "a,b"), ("%.9f", " ", None)):
            want = _io.StringIO()
            np.savetxt(want, rows, fmt=fmt, delimiter=delimiter, **({"header": header, "comments": ""} if header else {}))
            got = _io.StringIO()
            save_rows(got, rows, fmt, delimiter, header)
            assert got.getvalue() == want.getvalue()
