"""The bad-input catalogue: every case gives its documented outcome, never a traceback.

Each case builds a file, runs `arenaloc run --json` on it as a user would, and checks the exit
code, that stderr names the file, and the documented message; where the documented outcome is a
degradation, that the estimate is still finite. Outputs (atomic writes under kill -9, a full
disk, concurrent runs, same-name logs, workers dying with their parent) are in test_atomic.py.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io

from .conftest import arenaloc, log_path, needs_data


def _signals(name: str = "task1_1", clock: bool = True) -> dict:
    """The real log as a plain struct of Simulink signals (what `save` of extracted signals gives),
    with the board's ``Sensor_Time`` counter as real logs have it, or without."""
    from arenaloc.io import load_log
    from arenaloc.io.simulink import plain_signals

    out = plain_signals(load_log(log_path(name)))
    if not clock:
        del out["Sensor_Time"]
    return out


def _values(out: dict, signal: str) -> np.ndarray:
    return out[signal]["signals"]["values"]


def _save(tmp_path, out, name="case.mat"):
    path = tmp_path / name
    scipy.io.savemat(path, {"out": out})
    return path


def _run(path, *extra):
    proc = arenaloc("run", str(path), "--json", "--no-write", *extra, check=False)
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc


def _fails(proc, path, message):
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("arenaloc: error")]
    assert len(lines) == 1, proc.stderr
    assert str(path) in lines[0] and message in lines[0], lines[0]


def _degrades(proc, path, warning):
    assert proc.returncode == 0, proc.stderr
    warns = [ln for ln in proc.stderr.splitlines() if ln.startswith("arenaloc: warning")]
    assert any(str(path) in w and warning in w for w in warns), proc.stderr
    return json.loads(proc.stdout)[0]


# --- files that are not logs -------------------------------------------------------------------

def test_missing_file(tmp_path):
    path = tmp_path / "nope.mat"
    _fails(_run(path), path, "no such file")


def test_directory(tmp_path):
    _fails(_run(tmp_path), tmp_path, "is a directory")


def test_empty_file(tmp_path):
    path = tmp_path / "empty.mat"
    path.write_bytes(b"")
    _fails(_run(path), path, "empty")


def test_random_bytes(tmp_path):
    path = tmp_path / "random.mat"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    _fails(_run(path), path, "not a readable MAT file")


@needs_data
def test_truncated_mat(tmp_path):
    path = tmp_path / "trunc.mat"
    data = log_path("task2_1").read_bytes()
    path.write_bytes(data[: len(data) // 3])
    _fails(_run(path), path, "truncated or damaged")


def test_mat_with_another_variable(tmp_path):
    path = tmp_path / "other.mat"
    scipy.io.savemat(path, {"data": np.ones(3)})
    _fails(_run(path), path, "no variable 'out'")


# --- logs with problems -------------------------------------------------------------------------

@needs_data
def test_missing_gyro_signal(tmp_path):
    out = _signals()
    del out["Sensor_GYRO"]
    path = _save(tmp_path, out)
    _fails(_run(path), path, "missing signal Sensor_GYRO")


@needs_data
def test_missing_tof_sensor_degrades(tmp_path):
    out = _signals()
    del out["Sensor_ToF1"]
    path = _save(tmp_path, out)
    # The right sensor still sees the x walls: accuracy holds.
    r = _degrades(_run(path), path, "no tof1 readings")
    assert r["position_rmse_m"] < 0.05
    out = _signals()
    del out["Sensor_ToF2"]
    path = _save(tmp_path, out, "no_back.mat")
    # Without the back sensor nothing sees the y walls in task1: y drifts, but stays a number.
    r = _degrades(_run(path), path, "no tof2 readings")
    assert r["position_rmse_m"] is not None and np.isfinite(r["position_rmse_m"])


@needs_data
@pytest.mark.parametrize("signal, columns, fatal, message", [
    ("Sensor_ToF1", 4, False, "no tof1 readings"),  # as if the sensor were absent
    ("Sensor_Time", 1, False, "Sensor_Time is empty"),  # the logger's row clock instead
    ("Sensor_ACCEL", 3, True, "signal Sensor_ACCEL is empty"),  # not silently run without it
])
def test_empty_signal(tmp_path, signal, columns, fatal, message):
    out = _signals()
    out[signal] = {"time": np.zeros((0, 1)), "signals": {"values": np.zeros((0, columns))}}
    path = _save(tmp_path, out)
    if fatal:
        _fails(_run(path), path, message)
    else:
        assert _degrades(_run(path), path, message)["position_rmse_m"] < 0.05


@needs_data
def test_wrong_shape(tmp_path):
    out = _signals()
    out["Sensor_ToF1"]["signals"]["values"] = _values(out, "Sensor_ToF1")[:, :3]
    path = _save(tmp_path, out)
    _fails(_run(path), path, "Sensor_ToF1 has 3 columns, expected 4")


@needs_data
@pytest.mark.parametrize("signal", ["Sensor_GYRO", "Sensor_ACCEL", "Sensor_ToF3", "Sensor_MAG"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
@pytest.mark.parametrize("clock", [True, False], ids=["with-Sensor_Time", "without"])
def test_non_finite_values_are_rejected(tmp_path, signal, bad, clock):
    out = _signals(clock=clock)
    v = _values(out, signal)
    v[1000:1040, 0] = bad
    path = _save(tmp_path, out)
    r = _degrades(_run(path), path, "non-finite")
    assert r["position_rmse_m"] is not None and r["position_rmse_m"] < 0.05


@needs_data
def test_sample_clock_running_backwards_warns(tmp_path):
    out = _signals()
    counter = _values(out, "Sensor_Time")
    counter[1500:] -= 5.0  # the board's counter jumps back 5 s
    path = _save(tmp_path, out)
    r = _degrades(_run(path), path, "Sensor_Time is unusable")
    assert r["position_rmse_m"] < 0.05


@needs_data
def test_time_running_backwards(tmp_path):
    out = _signals()
    for sig in out.values():
        sig["time"][1500:1510] -= 1.0
    path = _save(tmp_path, out)
    _fails(_run(path), path, "time runs backwards")


@needs_data
def test_repeated_timestamps_warn(tmp_path):
    out = _signals()
    for sig in out.values():
        sig["time"][1501] = sig["time"][1500]
    path = _save(tmp_path, out)
    _degrades(_run(path), path, "repeated timestamps")


@needs_data
def test_time_gap_warns(tmp_path):
    out = _signals()
    for sig in out.values():
        sig["time"][1500:] += 2.0
    path = _save(tmp_path, out)
    r = _degrades(_run(path), path, "time gap")
    assert r["position_rmse_m"] is not None


@needs_data
def test_out_of_range_values_warn(tmp_path):
    out = _signals()
    _values(out, "Sensor_GYRO")[800:804, 0] = 100.0
    _values(out, "Sensor_ToF1")[900:920, 0] = 50.0
    path = _save(tmp_path, out)
    proc = _run(path)
    _degrades(proc, path, "gyro reading(s) beyond")
    r = _degrades(proc, path, "tof1 range(s) outside")
    assert r["position_rmse_m"] < 0.05


@needs_data
@pytest.mark.parametrize("signal, name, rows, message", [
    # Held from 7 s of 14 s: 0.0975 m RMSE (max 0.386) and no word, against 0.0081 m clean.
    ("Sensor_ToF2", "tof2", slice(1400, None), "tof2: no reading from 6.9 s to the end (14.3 s)"),
    # The board's packets go on with one value: still readings, so a held value is the silence.
    ("Sensor_ACCEL", "accel", slice(1400, None), "accel: no reading from 7.0 s to the end (14.3 s)"),
    ("Sensor_ToF1", "tof1", slice(600, 1600), "tof1: no reading from 2.9 s to 8.0 s"),
], ids=["tof2-stops", "accel-stops", "tof1-pauses"])
def test_a_stream_that_stops_or_pauses_mid_log_warns(tmp_path, signal, name, rows, message):
    out = _signals()
    v = _values(out, signal)
    v[rows] = v[rows.start - 1]
    path = _save(tmp_path, out)
    r = _degrades(_run(path), path, message)
    assert r["position_rmse_m"] is not None and np.isfinite(r["position_rmse_m"])


@needs_data
def test_no_real_log_has_a_silent_stream():
    """The stream-silence check against every real log, simulated and measured (ToF at 4 Hz, with
    silences up to 0.97 s): none is flagged."""
    from arenaloc.io import load_log
    from arenaloc.validation import check_log

    paths = sorted(log_path("task1_1").parent.glob("*.mat")) + sorted((log_path("task1_1").parent / "measured").glob("*.mat"))
    for path in paths:
        flagged = [w for w in check_log(load_log(path), None) if "no reading from" in w]
        assert not flagged, (path, flagged)


@needs_data
def test_a_rangefinder_whose_range_is_always_zero_warns(tmp_path):
    """Range 0 on every row while ambient and signal change (0.0129 m RMSE, no word): the sensor reports no range."""
    out = _signals()
    _values(out, "Sensor_ToF3")[:, 0] = 0.0
    path = _save(tmp_path, out)
    proc = _run(path)
    r = _degrades(proc, path, "tof3 reads 0 m in all of its 2854 rows while its ambient and signal columns change: "
                              "the sensor reports no range at all")
    assert "tof3: no reading from" not in proc.stderr  # one warning for one problem
    assert r["position_rmse_m"] < 0.05
    # Stuck at a range: one reading in a MAT log (readings are where the range changes), warned all the same.
    _values(out, "Sensor_ToF3")[:, 0] = 1.5
    path = _save(tmp_path, out, "stuck.mat")
    _degrades(_run(path), path, "tof3 reads 1.5 m in all of its 2854 rows: unplugged or stuck?")


@needs_data
def test_invalid_status_codes_warn(tmp_path):
    out = _signals()
    _values(out, "Sensor_ToF2")[500:700, 3] = 4.0
    _values(out, "Sensor_ToF2")[900:950, 3] = 2.5  # not a status at all: named as it is
    path = _save(tmp_path, out)
    r = _degrades(_run(path), path, "range status 2.5, 4 (rejected)")
    assert r["position_rmse_m"] < 0.05


@needs_data
def test_ground_truth_missing(tmp_path):
    out = _signals()
    del out["GT_position"], out["GT_rotation"]
    path = _save(tmp_path, out)
    _fails(_run(path), path, "needs ground truth")
    proc = _run(path, "--init", "blind")
    assert proc.returncode == 0, proc.stderr
    r = json.loads(proc.stdout)[0]
    assert "position_rmse_m" not in r and r["samples"] > 0


@needs_data
def test_ground_truth_all_invalid(tmp_path):
    out = _signals()
    _values(out, "GT_rotation")[:] = 0.0
    path = _save(tmp_path, out)
    _fails(_run(path), path, "no valid row")
    r = _degrades(_run(path, "--init", "0.02,-0.93,-91"), path, "ground truth has no valid row")
    assert r["yaw_rmse_deg"] is None and r["position_rmse_m"] < 0.05


# --- CSV ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, message", [
    ("a,b\n1,2\n", "no 'time_s' column"),
    ("time_s,gyro.x_radps,gyro.y_radps,gyro.z_radps\n0,1,2,abc\n", "'abc' is not a number"),
    ("time_s,gyro.x_radps,gyro.y_radps,gyro.z_radps,bogus\n0,1,2,3,4\n", "unknown column"),
])
def test_bad_csv(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    _fails(_run(path), path, message)


def test_csv_with_a_column_twice(tmp_path):
    path = tmp_path / "twice.csv"
    path.write_text("time_s,gyro.x_radps,gyro.y_radps,gyro.z_radps,gyro.x_radps\n0,1,2,3,4\n")
    _fails(_run(path), path, "column(s) gyro.x_radps appear more than once")


@needs_data
@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_csv_with_non_finite_cells_warns(tmp_path, bad):
    from arenaloc.io import load_log
    from arenaloc.io.csv import write_csv_log

    path = write_csv_log(load_log(log_path("task1_1")), tmp_path / "nan.csv")
    lines = path.read_text().splitlines()
    header = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#"))
    col = lines[header].split(",").index("gyro.x_radps")
    changed = 0
    for k in range(header + 1000, len(lines)):
        cells = lines[k].split(",")
        if cells[col] and changed < 7:
            cells[col] = bad
            lines[k] = ",".join(cells)
            changed += 1
    path.write_text("\n".join(lines) + "\n")
    r = _degrades(_run(path), path, "7 non-finite gyro reading(s) (rejected)")
    assert r["position_rmse_m"] < 0.05


@needs_data
def test_csv_with_repeated_times_warns(tmp_path):
    from arenaloc.io import load_log
    from arenaloc.io.csv import write_csv_log

    path = write_csv_log(load_log(log_path("task1_1")), tmp_path / "repeated.csv")
    lines = path.read_text().splitlines()
    first = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#")) + 1  # after the header
    for k in range(first + 500, first + 510, 2):  # five rows take their predecessor's time
        lines[k + 1] = lines[k].split(",", 1)[0] + "," + lines[k + 1].split(",", 1)[1]
    path.write_text("\n".join(lines) + "\n")
    r = _degrades(_run(path), path, "5 repeated timestamps")
    assert r["position_rmse_m"] < 0.05


# --- configs -----------------------------------------------------------------------------------

@pytest.mark.parametrize("toml, message", [
    ("[gyro]\nbias = 0.1\n", "gyro.bias: no such setting; the settings of [gyro] are: axis, sign"),
    ("[gyro]\nbias_rad = 0.1\n", "gyro.bias_rad: no such setting; did you mean gyro.bias_radps?"),
    ("[gyroo]\naxis = 0\n", "gyroo: no such setting; did you mean gyro?"),
    ("[gyro]\nnoise_radps = 'loud'\n", "gyro.noise_radps"),
    ("[gyro]\nnoise_radps = -0.1\n", "greater than 0"),
    ("[arena]\nx_min_m = 1.0\nx_max_m = 1.0\n", "arena bounds"),
    # Any rangefinder name is allowed (issue 15), but not one that names another stream.
    ("[[tof.sensors]]\nstream = 'gyro'\nangle_deg = 0\n", "'gyro' names another stream"),
    ("this is not toml", "not valid TOML"),
    ("[init]\nblind_region_m = [0.4, -0.4, -1.1, -0.6]\n", "blind_region_m must be"),
    ("[arena]\nmargin_m = 2.0\n", "leaves no room"),
    ("[tof]\nmin_range_m = 4.0\n", "min_range_m must be below max_range_m"),
    # Non-finite settings: a heading offset of inf made every estimate NaN, an inf jerk PSD an inf P.
    ("[mag]\nenabled = true\nheading_offset_rad = inf\n", "mag.heading_offset_rad: Input should be a finite number"),
    ("[process]\njerk_psd_m2ps5 = inf\n", "process.jerk_psd_m2ps5: Input should be a finite number"),
    ("[gyro]\nbias_radps = nan\n", "gyro.bias_radps: Input should be a finite number"),
    ("[mag]\nhard_iron_T = [nan, 0.0]\n", "mag.hard_iron_T.0: Input should be a finite number"),
    ("[[tof.sensors]]\nstream = 'tof1'\nangle_deg = nan\n", "tof.sensors.0.angle_deg: Input should be a finite number"),
    # No coercion of quoted values: a typo'd quote is an error, not a silent conversion.
    ("[gyro]\nnoise_radps = '0.001'\n", "gyro.noise_radps: Input should be a valid number"),
    ("[health]\nrelocalize = 'yes'\n", "health.relocalize: Input should be a valid boolean"),
    ("[gyro]\naxis = 1.0\n", "gyro.axis: Input should be a valid integer"),
    # Physical bounds (issue 19): 1e307 rad/s of bias gave NaN everywhere, 1e-320 a ZeroDivisionError,
    # 1e-300 s a 296 s hang; TOML nested 400 deep a RecursionError naming no file.
    ("[gyro]\nbias_radps = 1e307\n", "gyro.bias_radps: Input should be less than or equal to 40"),
    ("[gyro]\nbias_radps = 1e50\n", "gyro.bias_radps: Input should be less than or equal to 40"),
    ("[process]\nposition_psd_m2ps = 1e308\n", "process.position_psd_m2ps: Input should be less than or equal to 1"),
    ("[gating]\naccel_huber_k = 1e-320\n", "gating.accel_huber_k: Input should be greater than or equal to 0.01"),
    ("[init]\nmax_frame_offset_deg = 1e308\n", "init.max_frame_offset_deg: Input should be less than or equal to 180"),
    ("[health]\nsustain_s = 1e-300\n", "health.sustain_s: Input should be greater than or equal to 0.01"),
    ("[arena]\nx_max_m = 1e300\n", "arena.x_max_m: Input should be less than or equal to 100"),
    ("a = " + "[" * 400 + "]" * 400 + "\n", "recursion limit"),
    ("notes = " + "{a=" * 400 + "1" + "}" * 400 + "\n", "nested too deep"),
])
def test_bad_config(tmp_path, toml, message):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(toml)
    proc = arenaloc("run", str(tmp_path / "whatever.mat"), "--config", str(cfg), check=False)
    assert "Traceback" not in proc.stderr
    _fails(proc, cfg, message)


@pytest.mark.parametrize("command", ["calibrate", "tune"])
def test_bad_base_profile_for_calibrate_and_tune(tmp_path, command):
    """The base config of `calibrate --config` / `tune --config` is validated like run's."""
    cfg = tmp_path / "profile.toml"
    cfg.write_text("[gyro]\nbias_radps = nan\n")
    proc = arenaloc(command, str(tmp_path / "whatever.mat"), "--config", str(cfg), check=False)
    assert "Traceback" not in proc.stderr
    _fails(proc, cfg, "gyro.bias_radps: Input should be a finite number")


# --- values of the wrong kind in a MAT file (issue 19: these were internal errors, exit 70) ------

def _kinds():
    import scipy.sparse

    cell = np.empty((2, 1), dtype=object)
    cell[0, 0], cell[1, 0] = 1.0, "x"
    return {"text": ("abc", "text"), "cell": (cell, "a cell array"), "struct": ({"a": 1.0}, "a struct"),
            "sparse": (None, "a sparse matrix"), "complex": (None, "complex numbers")}


@needs_data
@pytest.mark.parametrize("field", ["time", "values"])
@pytest.mark.parametrize("kind", ["text", "cell", "struct", "sparse", "complex"])
def test_mat_field_of_the_wrong_kind(tmp_path, field, kind):
    import scipy.sparse

    out = _signals()
    gyro = out["Sensor_GYRO"]
    current = gyro["time"] if field == "time" else gyro["signals"]["values"]
    value, words = _kinds()[kind]
    if kind == "sparse":
        value = scipy.sparse.csc_matrix(current)
    elif kind == "complex":
        value = current + 1j
    if field == "time":
        gyro["time"] = value
    else:
        gyro["signals"]["values"] = value
    path = _save(tmp_path, out)
    what = "time" if field == "time" else "signals.values"
    _fails(_run(path), path, f"signal Sensor_GYRO: {what} holds {words}, expected real numbers")


def test_fifo_is_refused_not_read(tmp_path):
    """A named pipe called x.csv blocked the reader forever."""
    import os

    path = tmp_path / "x.csv"
    os.mkfifo(path)
    _fails(_run(path), path, "is not a regular file")


@needs_data
def test_compression_bomb_is_refused_before_loading(tmp_path):
    """A small MAT with a huge compressed field took GBs of RAM; its declared size is checked first."""
    out = _signals()
    out["junk"] = np.zeros(300_000_000, dtype=np.uint8)  # 300 MB of zeros, ~0.3 MB compressed
    path = tmp_path / "bomb.mat"
    scipy.io.savemat(path, {"out": out}, do_compression=True)
    del out
    assert path.stat().st_size < 2_000_000
    _fails(_run(path), path, "refused as damaged or a compression bomb")


def test_compression_bomb_whose_header_understates_its_size_is_refused(tmp_path):
    """A compressed variable whose own header declares 16 bytes but inflates to 300 MB passed the
    declared-size check (4.56 GB peak and 54 s before an error): what it inflates to is counted."""
    import struct
    import time
    import zlib

    co = zlib.compressobj(9)
    parts = [co.compress(struct.pack("<II", 14, 16))]
    parts += [co.compress(bytes(1 << 20)) for _ in range(300)]
    data = b"".join(parts) + co.flush()
    head = b"MATLAB 5.0 MAT-file".ljust(116, b" ") + bytes(8) + struct.pack("<H", 0x0100) + b"IM"
    path = tmp_path / "bomb.mat"
    path.write_bytes(head + struct.pack("<II", 15, len(data)) + data)
    assert path.stat().st_size < 1_000_000
    began = time.monotonic()
    _fails(_run(path), path, "though its headers declare 2.4e-05 MB: refused as damaged or a compression bomb")
    assert time.monotonic() - began < 60


# --- clocks that contradict the sensors' own rates (issue 19: 78 m, 1.4 m, 2,147 m silently) ------

@needs_data
@pytest.mark.parametrize("unit, scale", [("ms", 1000.0), ("ticks of 1/104 s", 104.0)])
def test_sample_counter_in_another_unit_is_rescaled(tmp_path, unit, scale):
    out = _signals()
    counter = _values(out, "Sensor_Time")
    counter *= scale
    if unit.startswith("ticks"):
        counter[:] = np.round(counter)
    path = _save(tmp_path, out)
    r = _degrades(_run(path), path, f"Sensor_Time is in {unit}, not seconds")
    assert r["position_rmse_m"] < 0.05  # rescaled: as good as the clean log (0.008 m)


@needs_data
def test_sample_counter_jumping_ahead_is_refused(tmp_path):
    out = _signals()
    _values(out, "Sensor_Time")[1500:] += 1e6
    path = _save(tmp_path, out)
    r = _degrades(_run(path), path, "Sensor_Time jumps ahead 1 time(s), the first by 1e+06 s")
    assert r["position_rmse_m"] < 0.05  # on the row clock instead


def test_check_clock_fits_units():
    from arenaloc.validation import check_clock

    t = np.arange(500) / 104.0
    assert check_clock(t, 104.0, "x").message is None
    for factor, unit in ((1e3, "ms"), (1e6, "us"), (104.0, "ticks of 1/104 s")):
        c = check_clock(t * factor, 104.0, "time_s")
        assert c.unit == unit and c.scale_to_s == pytest.approx(1 / factor) and c.usable
        assert unit in c.message and "time_s" in c.message
    c = check_clock(t * 7.3, 104.0, "time_s")  # no unit is 7.3x a second
    assert c.unit is None and not c.usable
    jumped = t.copy()
    jumped[200:] += 5.0
    c = check_clock(jumped, 104.0, "time_s", reference_s=t)
    assert c.jump_rows == (200,) and not c.usable
    assert check_clock(jumped, 104.0, "time_s").jump_rows == (200,)  # without a reference: 5 s > 1 s


@needs_data
def test_pause_of_all_streams_warns(tmp_path):
    """Every stream and the counter shifted 30 s: a real logging pause, warned as a time gap.

    The estimate across the pause is dead reckoning; keeping it inside the arena is the filter's
    job (issue 17's keep_inside_arena after every update), so only finiteness is asserted here.
    """
    out = _signals()
    for sig in out.values():
        sig["time"][1500:] += 30.0
    _values(out, "Sensor_Time")[1500:] += 30.0
    path = _save(tmp_path, out)
    r = _degrades(_run(path), path, "the longest 30 s")
    assert r["position_rmse_m"] is not None and np.isfinite(r["position_rmse_m"])


# --- ground truth ------------------------------------------------------------------------------

@needs_data
def test_ground_truth_glitch_on_first_row_is_not_the_start(tmp_path):
    out = _signals()
    pos, quat = _values(out, "GT_position"), _values(out, "GT_rotation")
    ok = np.all(np.isfinite(pos), axis=1) & (np.abs(np.linalg.norm(quat, axis=1) - 1) < 0.05)
    first = int(np.argmax(ok))
    pos[first, :2] = [5.0, 5.0]  # outside the arena
    path = _save(tmp_path, out)
    r = _degrades(_run(path), path, f"ground-truth row {first} (5, 5) m disagrees with the rows after it")
    assert r["final_position_error_m"] < 0.05  # was 1.24 m, started at (5, 5)


@needs_data
def test_empty_ground_truth_signal_is_no_ground_truth(tmp_path):
    out = _signals()
    out["GT_position"] = {"time": np.zeros((0, 1)), "signals": {"values": np.zeros((0, 3))}}
    out["GT_rotation"] = {"time": np.zeros((0, 1)), "signals": {"values": np.zeros((0, 4))}}
    path = _save(tmp_path, out)
    _fails(_run(path), path, "--init gt needs ground truth")
    r = _degrades(_run(path, "--init", "blind"), path, "ground truth is empty")
    assert "position_rmse_m" not in r and r["samples"] > 0


# --- configs: physical bounds (error) and unit slips (warning) ----------------------------------

def _sensors(field: str, value: float) -> str:
    return "".join(f"[[tof.sensors]]\nstream = '{s}'\nangle_deg = {a}\n{field} = {value}\n"
                   for s, a in (("tof1", 90), ("tof2", 180), ("tof3", -90)))


@needs_data
@pytest.mark.parametrize("toml, warning", [
    (_sensors("latency_s", 30), "tof.sensors.0.latency_s = 30: above 1 s, more than any rangefinder's latency; "
                                "milliseconds given as seconds?"),
    (_sensors("noise_m", 10), "tof.sensors.0.noise_m = 10: above 0.2 m, more than any ToF rangefinder's noise; "
                              "centimetres given as metres?"),
    ("[gating]\nchi2_gate = 0.01\n", "gating.chi2_gate = 0.01: below 1"),
    ("[tof]\nmax_incidence_deg = 1\n", "tof.max_incidence_deg = 1: below 5 deg"),
    ("[tof]\nsensors = []\n", "tof.sensors = []: no ToF sensor"),
    ("[gating]\naccel_huber_k = 0.5\n", "gating.accel_huber_k = 0.5: below 1 sigma"),
    ("[gyro]\nbias_radps = 2.0\n", "gyro.bias_radps = 2: above 0.2 rad/s"),
    ("[health]\nsustain_s = 0.02\n", "health.sustain_s = 0.02: shorter than one ToF period"),
])
def test_config_unit_slip_warns(tmp_path, toml, warning):
    cfg = tmp_path / "slip.toml"
    cfg.write_text(toml)
    proc = _run(log_path("task1_1"), "--config", str(cfg))
    _degrades(proc, cfg, warning)


def test_config_with_a_byte_order_mark(tmp_path):
    from arenaloc.config import load_config

    cfg = tmp_path / "bom.toml"
    cfg.write_bytes(b"\xef\xbb\xbf[gyro]\nnoise_radps = 0.01\n")
    assert load_config(cfg).gyro.noise_radps == 0.01


# --- other commands: clean errors, not exit 70 ------------------------------------------------

def test_absurd_jobs_and_repeats(tmp_path):
    proc = arenaloc("run", str(tmp_path / "x.mat"), "--jobs", "99999999999999999999", check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "'--jobs'" in proc.stderr
    proc = arenaloc("bench", "--repeats", "0", check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "'--repeats'" in proc.stderr


@pytest.mark.parametrize("address, message", [
    ("127.0.0.1", "not a scheduler address protocol://host:port"),
    ("foo://127.0.0.1:1", "unknown protocol 'foo'"),
    ("tcp://127.0.0.1:99999", "not a scheduler address"),
])
def test_bad_dask_address_fails_at_once(tmp_path, address, message):
    import time

    start = time.monotonic()
    proc = arenaloc("run", str(tmp_path / "x.mat"), "--dask", address, check=False)
    assert time.monotonic() - start < 15  # no 20 s of retries
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr
    assert message in proc.stderr and address in proc.stderr


def _estimate_file(tmp_path, mutate) -> tuple:
    proc = arenaloc("run", str(log_path("task1_1")), "-o", str(tmp_path / "est"), check=False)
    assert proc.returncode == 0, proc.stderr
    path = tmp_path / "est" / "task1_1_estimated.mat"
    m = {k: v for k, v in scipy.io.loadmat(path).items() if not k.startswith("__")}
    mutate(m)
    scipy.io.savemat(path, m)
    return path


@needs_data
@pytest.mark.parametrize("case, mutate, message", [
    ("no_diagnostics", lambda m: m.pop("diagnostics"), "no diagnostics"),
    ("short_P", lambda m: m.update(P_Est=m["P_Est"][:, :, :100]), "P_Est is 8 x 8 x 100, expected 8 x 8 x 2854"),
    ("P_vector", lambda m: m.update(P_Est=np.ones(3)), "P_Est is 1 x 3, expected 8 x 8 x 2854"),
    ("X_text", lambda m: m.update(X_Est="abc"), "X_Est holds <U3 values"),
])
def test_report_on_damaged_estimates(tmp_path, case, mutate, message):
    path = _estimate_file(tmp_path, mutate)
    proc = arenaloc("report", str(log_path("task1_1")), "--estimates", str(path.parent), "-o",
                    str(tmp_path / "rep"), check=False)
    assert "Traceback" not in proc.stderr
    _fails(proc, path, message)


@needs_data
def test_calibrate_with_all_gyro_nan(tmp_path):
    from arenaloc.io import load_log
    from arenaloc.io.simulink import plain_signals

    out = plain_signals(load_log(log_path("calib1_rotate")))
    _values(out, "Sensor_GYRO")[:] = np.nan
    path = _save(tmp_path, out)
    proc = arenaloc("calibrate", str(path), "-o", str(tmp_path / "p.toml"), check=False)
    assert "Traceback" not in proc.stderr
    _fails(proc, path, "fewer than 104 finite gyro readings")
    assert not (tmp_path / "p.toml").exists()


@needs_data
def test_inspect_shows_the_good_log_beside_a_missing_one(tmp_path):
    missing = tmp_path / "missing.mat"
    proc = arenaloc("inspect", str(log_path("task1_1")), str(missing), check=False)
    _fails(proc, missing, "no such file")
    assert proc.returncode == 2 and proc.stdout.startswith("task1_1: 2854 rows")
    proc = arenaloc("inspect", "--json", str(log_path("task1_1")), str(missing), check=False)
    assert [s["log"] for s in json.loads(proc.stdout)] == ["task1_1"]


@pytest.mark.parametrize("content", [b"\x00garbage" * 512, b"foreign"])
def test_tune_storage_not_optuna(tmp_path, content):
    import sqlite3

    pytest.importorskip("optuna")
    db = tmp_path / "store.db"
    if content == b"foreign":  # another program's SQLite database, with an alembic_version of its own
        con = sqlite3.connect(db)
        con.execute("create table alembic_version (version_num varchar(32))")
        con.execute("insert into alembic_version values ('abc123')")
        con.commit()
        con.close()
    else:
        db.write_bytes(content)
    from arenaloc.errors import ArenalocError
    from arenaloc.tuning.study import _storage

    with pytest.raises(ArenalocError, match="not an Optuna storage"):
        _storage(f"sqlite:///{db}")


@needs_data
def test_csv_time_in_ms_is_an_error(tmp_path):
    """A CSV whose time_s column is in ms gave 45 m RMSE with no warning."""
    from arenaloc.io import load_log
    from arenaloc.io.csv import write_csv_log

    path = write_csv_log(load_log(log_path("task1_1")), tmp_path / "ms.csv")
    lines = path.read_text().splitlines()
    header = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#"))
    for k in range(header + 1, len(lines)):
        t, rest = lines[k].split(",", 1)
        lines[k] = f"{float(t) * 1000!r},{rest}"
    path.write_text("\n".join(lines) + "\n")
    # The CSV reader names the unit itself (issue 15); check_log's check_clock catches other readers' logs.
    _fails(_run(path), path, "fit time unit 'ms'")


# --- the streaming API (issue 19 item 7) -------------------------------------------------------

def _estimator(cls=None, t0_s=0.0, x0=(0.0, -0.9, -1.57)):
    from arenaloc.config import default_config
    from arenaloc.estimator.filter import Estimator

    return (cls or Estimator)(default_config(), t0_s, x0)


def test_streaming_reading_before_the_filter_time_is_rejected_as_out_of_order():
    from arenaloc.estimator.state import Reason

    est = _estimator()
    est.update_gyro(1.0, (0.0, 0.0, 0.2))
    x, t = est.x.copy(), est.t_s
    est.update_gyro(0.5, (0.0, 0.0, 3.0))
    assert Reason(est.last.reason) is Reason.LATE and est.last.reason_name == "out of order"
    assert np.array_equal(est.x, x) and est.t_s == t  # not applied now


@pytest.mark.parametrize("call, error, match", [
    (lambda: _estimator(t0_s=float("nan")), ValueError, "t0_s"),
    (lambda: _estimator(x0=(50.0, 50.0, 0.0)), ValueError, "outside the arena"),
    (lambda: _estimator().update_gyro(0.1, (0.1,)), ValueError, r"rate_radps must be 3 numbers .*got \(0\.1,\)"),
    (lambda: _estimator().update_gyro(0.1, tuple(range(10))), ValueError, "rate_radps must be 3 numbers"),
    (lambda: _estimator().update_gyro(0.1, 0.1), TypeError, "rate_radps must be 3 numbers .*got 0.1"),
    (lambda: _estimator().update_tof(0.1, 1.7, 0.5), TypeError, "ToF sensor must be an integer index, got 1.7"),
], ids=["t0-nan", "x0-outside", "gyro-1-tuple", "gyro-10-tuple", "gyro-scalar", "sensor-1.7"])
def test_streaming_malformed_input_raises_a_clear_exception(call, error, match):
    with pytest.raises(error, match=match) as info:
        call()
    assert "Traceback" not in str(info.value) and str(info.value)  # a message, one line of it
    assert "\n" not in str(info.value)


def test_streaming_one_accelerometer_reading_after_a_long_gap_stays_inside():
    """One accelerometer reading 1e7 s after the last (y went to -5.9 m before keep-inside ran after
    every update): the estimate is still inside the arena, by its margin, and finite."""
    from arenaloc.arena import Arena
    from arenaloc.config import default_config

    est = _estimator()
    est.update_accel(1e7, (0.5, 0.3, 9.81))
    config = default_config()
    assert np.all(np.isfinite(est.x)) and np.all(np.isfinite(est.P))
    assert Arena.from_config(config.arena).contains(est.x[0], est.x[3], config.arena.margin_m - 1e-9), est.x[[0, 3]]


@pytest.mark.slow
@needs_data
def test_pause_shifting_the_second_half_of_task2_1_stays_inside(tmp_path):
    """The second half of task2_1 shifted by a 30 s pause (X_Est went to 587 m): warned as a time
    gap, and every estimate row stays inside the arena by its margin."""
    from arenaloc.arena import Arena
    from arenaloc.config import default_config
    from arenaloc.estimator.batch import localize
    from arenaloc.io import load_log

    out = _signals("task2_1")
    half = len(out["Sensor_Time"]["time"]) // 2
    for sig in out.values():
        sig["time"][len(sig["time"]) // 2:] += 30.0  # each stream's second half, all at once in time
    _values(out, "Sensor_Time")[half:] += 30.0
    path = _save(tmp_path, out)
    r = _degrades(_run(path), path, "time gap")
    assert np.isfinite(r["position_rmse_m"])
    config = default_config()
    est = localize(load_log(path), config)
    arena = Arena.from_config(config.arena)
    outside = [(x, y) for x, y in est.X[:, [0, 3]] if not arena.contains(x, y, config.arena.margin_m - 1e-9)]
    assert not outside, outside[:3]


@pytest.mark.slow
def test_a_range_that_meets_no_wall_feeds_the_divergence_detector(tmp_path):
    """A beam the estimate cannot explain (it meets no wall from there) counts as a gate's worth in
    the moving mean NIS, as a gated-out reading does: the compiled and reference filters agree."""
    from arenaloc.arena import Arena
    from arenaloc.config import load_config
    from arenaloc.estimator.reference import ReferenceEstimator
    from arenaloc.estimator.filter import Estimator
    from arenaloc.estimator.state import Reason

    # An open arena: three walls, no wall behind the robot's left-pointing sensor.
    cfg_path = tmp_path / "open.toml"
    cfg_path.write_text("[arena]\nwalls = [[-1, -1, 1, -1], [1, -1, 1, 1], [-1, 1, -1, -1]]\n")
    config = load_config(cfg_path)
    assert len(Arena.from_config(config.arena).walls) == 3
    for cls in (Estimator, ReferenceEstimator):
        est = cls(config, 0.0, (0.0, 0.0, 0.0))  # sensor 0 points at +y: the open side
        before = est.mean_nis
        est.update_tof(0.1, 0, 1.0)
        assert Reason(est.last.reason) is Reason.NO_WALL, cls
        assert est.mean_nis == pytest.approx(before + (config.gating.chi2_gate - before) / config.health.nis_window)
