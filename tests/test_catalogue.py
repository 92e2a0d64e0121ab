"""The bad-input catalogue: every case gives its documented outcome, never a traceback.

Each case builds a file, runs `arenaloc run --json` on it as a user would, and checks the exit
code, that stderr names the file, and the documented message; where the documented outcome is a
degradation, that the estimate is still finite.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.io

from .conftest import log_path, needs_data
from .test_cli import arenaloc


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
    ("[gyro]\nbias = 0.1\n", "gyro.bias: Extra inputs are not permitted"),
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
    ("[health]\nreinit_when_still = 'yes'\n", "health.reinit_when_still: Input should be a valid boolean"),
    ("[gyro]\naxis = 1.0\n", "gyro.axis: Input should be a valid integer"),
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
