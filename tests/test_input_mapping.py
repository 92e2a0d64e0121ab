"""Input mapping: a CSV with its own column names and units reads as the original log."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from arenaloc.config import load_config
from arenaloc.errors import InputError
from arenaloc.estimator.batch import localize
from arenaloc.io import load_log
from arenaloc.io.csv import write_csv_log
from arenaloc.simulation import simulate

from .conftest import log_path, needs_data

MAPPED_TOML = """
[input]
time_column = "t_ns"
time_unit = "ns"
clock_column = "board_ns"
ground_truth_columns = ["px", "py", "pz", "qw", "qx", "qy", "qz"]

[input.streams.gyro]
columns = ["wx", "wy", "wz"]
unit = "deg/s"

[input.streams.accel]
columns = ["ax_g", "ay_g", "az_g"]
unit = "g"

[input.streams.tof1]
columns = ["left_mm", "", "left_signal", "left_status"]
unit = "mm"

[input.streams.tof2]
columns = ["back_mm", "back_ambient", "back_signal", "back_status"]
unit = "mm"

[input.streams.tof3]
columns = ["right_mm", "right_ambient", "right_signal", "right_status"]
unit = "mm"
"""

RENAME = {"gyro.x_radps": "wx", "gyro.y_radps": "wy", "gyro.z_radps": "wz",
          "accel.x_mps2": "ax_g", "accel.y_mps2": "ay_g", "accel.z_mps2": "az_g",
          "gt.x_m": "px", "gt.y_m": "py", "gt.z_m": "pz", "gt.qw": "qw", "gt.qx": "qx", "gt.qy": "qy", "gt.qz": "qz"}
for _tof, _side in (("tof1", "left"), ("tof2", "back"), ("tof3", "right")):
    RENAME.update({f"{_tof}.range_m": f"{_side}_mm", f"{_tof}.ambient_kcps": f"{_side}_ambient",
                   f"{_tof}.signal_kcps": f"{_side}_signal", f"{_tof}.status": f"{_side}_status"})


def _robot_csv(original, out):
    """The original CSV as another robot's logger writes it: own names, ns, deg/s, g, mm; no tof1 ambient."""
    df = pd.read_csv(original, comment="#")
    df["time_s"] = np.round(df["time_s"].to_numpy() * 1e9).astype(np.int64)
    df["clock_s"] = df["clock_s"] * 1e9
    for c in ("gyro.x_radps", "gyro.y_radps", "gyro.z_radps"):
        df[c] = np.degrees(df[c])
    for c in ("accel.x_mps2", "accel.y_mps2", "accel.z_mps2"):
        df[c] = df[c] / 9.80665
    for t in ("tof1", "tof2", "tof3"):
        df[f"{t}.range_m"] = df[f"{t}.range_m"] * 1000.0
    df = df.drop(columns=["tof1.ambient_kcps"] + [c for c in df.columns if c.startswith(("mag.", "lp_accel.", "temp."))])
    df = df.rename(columns={"time_s": "t_ns", "clock_s": "board_ns", **RENAME})
    df.to_csv(out, index=False, na_rep="")
    return out


def _same_estimates(original, mapped, config_path, original_config):
    a = localize(original, original_config, "gt", covariance="diag")
    b = localize(mapped, load_config(config_path), "gt", covariance="diag")
    assert a.X.shape == b.X.shape
    assert np.max(np.abs(a.X - b.X)) <= 1e-9
    assert np.max(np.abs(a.P - b.P)) <= 1e-9
    return float(np.max(np.abs(a.X - b.X)))


def _drop_unmapped(log):
    from dataclasses import replace

    return replace(log, streams={k: v for k, v in log.streams.items() if k not in ("mag", "lp_accel", "temp")})


@pytest.mark.parametrize("source", ["sim", pytest.param("task2_1", marks=needs_data)])
def test_mapped_csv_gives_the_same_estimates(tmp_path, source):
    log = simulate("circuit", seed=3) if source == "sim" else load_log(log_path(source))
    original = write_csv_log(log, tmp_path / "original.csv")
    mapped = _robot_csv(original, tmp_path / "robot.csv")
    cfg = tmp_path / "robot.toml"
    cfg.write_text(MAPPED_TOML)
    back = load_log(mapped, load_config(cfg))
    assert back.streams["tof1"].n_readings == log.streams["tof1"].n_readings
    # The filter does not use mag (off in the profile), lp_accel or temp: the mapped file lacks them.
    _same_estimates(_drop_unmapped(load_log(original)), back, cfg, load_config())


def test_unmapped_nanosecond_time_is_an_error_naming_the_unit(tmp_path):
    log = simulate("still", seed=0, duration_s=5.0)
    path = write_csv_log(log, tmp_path / "ns.csv")
    df = pd.read_csv(path, comment="#")
    df["time_s"] = np.round(df["time_s"] * 1e9).astype(np.int64)
    df["clock_s"] = df["clock_s"] * 1e9
    df.to_csv(path, index=False, na_rep="")
    with pytest.raises(InputError) as err:
        load_log(path)
    msg = str(err.value)
    assert str(path) in msg and "\n" not in msg
    assert "time_s steps by 5e+06 s" in msg and "time unit 'ns'" in msg and 'input.time_unit = "ns"' in msg


def test_unmapped_renamed_columns_are_an_error(tmp_path):
    path = tmp_path / "renamed.csv"
    path.write_text("time_s,wx,wy,wz\n0,1,2,3\n0.01,1,2,3\n")
    with pytest.raises(InputError, match=r"unknown column\(s\): wx, wy, wz \(map them in the config's \[input\]"):
        load_log(path)


def test_unterminated_quote_and_huge_field_are_one_line(tmp_path):
    quote = tmp_path / "quote.csv"
    quote.write_text('time_s,gyro.x_radps,gyro.y_radps,gyro.z_radps\n0,1,2,3\n0.01,"1,2,3\n0.02,1,2,3\n')
    huge = tmp_path / "huge.csv"
    huge.write_text("time_s,gyro.x_radps,gyro.y_radps,gyro.z_radps\n0,1,2,3\n0.01,1,2," + "9" * 10 + "x" * 131072 + "\n")
    for path in (quote, huge):
        with pytest.raises(InputError) as err:
            load_log(path)
        msg = str(err.value)
        assert msg.startswith(str(path)) and "\n" not in msg and len(msg) < 300
    with pytest.raises(InputError, match="line 3, column gyro.z_radps: '9999999999xxx.*' is not a number"):
        load_log(huge)


def test_short_row_is_an_error(tmp_path):
    path = tmp_path / "short.csv"
    path.write_text("time_s,gyro.x_radps,gyro.y_radps,gyro.z_radps\n0,1,2,3\n# note\n0.01,1,2\n")
    with pytest.raises(InputError, match="line 4: 3 cells, header has 4"):
        load_log(path)


def test_absent_status_and_signal_columns_pass_the_checks(tmp_path):
    log = simulate("still", seed=1, duration_s=5.0)
    path = write_csv_log(log, tmp_path / "full.csv")
    df = pd.read_csv(path, comment="#")
    df = df.drop(columns=[c for c in df.columns if c.startswith("tof") and not c.endswith("range_m")])
    df.to_csv(tmp_path / "ranges.csv", index=False, na_rep="")
    back = load_log(tmp_path / "ranges.csv")
    ts, v = back.streams["tof2"].readings()
    assert ts.size == log.streams["tof2"].n_readings
    assert np.all(v[:, 3] == 0) and np.all(np.isinf(v[:, 2])) and np.all(np.isnan(v[:, 1]))
    from arenaloc.validation import check_log

    assert not [w for w in check_log(back) if "non-finite" in w]


def test_unit_that_does_not_fit_the_stream_is_a_config_error(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[input.streams.gyro]\ncolumns = ["a", "b", "c"]\nunit = "mm"\n')
    with pytest.raises(InputError, match=r"input: .*streams.gyro.unit 'mm' is not a unit of gyro \(rad/s, deg/s\)"):
        load_config(cfg)


def test_mat_signals_mapped_by_config(tmp_path):
    """A MAT log whose rangefinder is another signal, in millimetres, reads as the original."""
    import scipy.io

    from arenaloc.io.simulink import plain_signals

    log = simulate("still", seed=3, duration_s=5.0)
    out = plain_signals(log)
    tof = out.pop("Sensor_ToF2")
    tof["signals"]["values"][:, 0] *= 1000.0
    out["Sensor_Left_mm"] = tof
    scipy.io.savemat(tmp_path / "robot.mat", {"out": out})
    cfg = tmp_path / "mat.toml"
    cfg.write_text('[input.mat_signals]\nSensor_Left_mm = "tof2"\n\n[input.streams.tof2]\n'
                   'columns = ["range", "ambient", "signal", "status"]\nunit = "mm"\n')
    back = load_log(tmp_path / "robot.mat", load_config(cfg))
    a, b = log.streams["tof2"].readings(), back.streams["tof2"].readings()
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_allclose(b[1], a[1], rtol=1e-15, atol=0)


def test_absent_status_column_reads_as_the_sensors_own_valid_code(tmp_path):
    """A sensor with its own ``valid_status`` and no status column: its readings get its own first
    code, so they pass its checks (the global first code would reject every one)."""
    log = simulate("still", seed=1, duration_s=2.0)
    path = write_csv_log(log, tmp_path / "full.csv")
    df = pd.read_csv(path, comment="#")
    df.drop(columns=[c for c in df.columns if c.startswith("tof") and not c.endswith("range_m")]).to_csv(
        tmp_path / "ranges.csv", index=False, na_rep="")
    cfg = tmp_path / "own.toml"
    cfg.write_text("".join(f'[[tof.sensors]]\nstream = "tof{i}"\nangle_deg = {a}\n' + ("valid_status = [5]\n" if i == 2 else "")
                           for i, a in ((1, 90), (2, 180), (3, -90))))
    back = load_log(tmp_path / "ranges.csv", config=load_config(cfg))
    assert np.all(back.streams["tof2"].readings()[1][:, 3] == 5)
    assert np.all(back.streams["tof1"].readings()[1][:, 3] == 0)


def test_a_config_with_unset_per_sensor_limits_writes_and_reads_back(tmp_path):
    """`tune -o` and `calibrate -o` write complete configs; TOML has no null, so a sensor's unset
    own limits (which follow `[tof]`) must be left out, and reading the file back gives the same config."""
    from arenaloc.config import config_to_toml, default_config, load_config

    config = default_config()
    assert config.tof.sensors[0].max_range_m is None
    path = tmp_path / "full.toml"
    path.write_text(config_to_toml(config))
    assert load_config(path) == config
    own = config.model_copy(update={"tof": config.tof.model_copy(update={"sensors": (
        config.tof.sensors[0].model_copy(update={"max_range_m": 2.5}),) + tuple(config.tof.sensors[1:])})})
    path.write_text(config_to_toml(own))
    assert load_config(path).tof.sensors[0].max_range_m == 2.5


def test_tuning_worker_reads_a_mapped_csv_with_the_trials_mapping(tmp_path):
    """`tune` on another robot's CSV: the worker reads it with the trial config's [input] mapping
    (an unmapped read of these columns is an error), and scores it as localize() does."""
    from arenaloc.evaluation.metrics import accuracy
    from arenaloc.tuning.work import LogJob, evaluate_log

    log = simulate("circuit", seed=3)
    mapped = _robot_csv(write_csv_log(log, tmp_path / "original.csv"), tmp_path / "robot.csv")
    cfg = tmp_path / "robot.toml"
    cfg.write_text(MAPPED_TOML)
    config = load_config(cfg)
    with pytest.raises(InputError):
        load_log(mapped)
    score = evaluate_log(LogJob(str(mapped), config))
    assert score.error is None
    back = load_log(mapped, config)
    a = accuracy(localize(back, config, "gt").X, back.ground_truth)
    assert (score.position_rmse_m, score.yaw_rmse_deg) == (a.position_rmse_m, a.yaw_rmse_deg)


def test_one_sensors_setting_is_overridden_without_its_whole_block(tmp_path):
    """A config naming one rangefinder by its stream with one setting changes that setting only;
    the other sensors and that sensor's other settings stay the profile's. A list of complete
    sensors is the robot's sensors, as before."""
    base = load_config()
    amend = tmp_path / "amend.toml"
    amend.write_text('[[tof.sensors]]\nstream = "tof2"\nnoise_m = 0.05\n')
    cfg = load_config(amend)
    assert [s.stream for s in cfg.tof.sensors] == [s.stream for s in base.tof.sensors]
    for got, was in zip(cfg.tof.sensors, base.tof.sensors):
        want = was.model_copy(update={"noise_m": 0.05}) if was.stream == "tof2" else was
        assert got == want
    two = tmp_path / "two.toml"
    two.write_text('[[tof.sensors]]\nstream = "front"\nangle_deg = 0.0\n\n[[tof.sensors]]\nstream = "back"\n'
                   'angle_deg = 180.0\n')
    assert [s.stream for s in load_config(two).tof.sensors] == ["front", "back"]
    new = tmp_path / "new.toml"
    new.write_text('[[tof.sensors]]\nstream = "tof9"\nnoise_m = 0.05\n')
    with pytest.raises(InputError, match=r"tof\.sensors\.3\.angle_deg"):
        load_config(new)
    twice = tmp_path / "twice.toml"
    twice.write_text('[[tof.sensors]]\nstream = "tof2"\nnoise_m = 0.05\n\n[[tof.sensors]]\nstream = "tof2"\n'
                     'noise_m = 0.06\n')
    with pytest.raises(InputError, match="tof2 named twice"):
        load_config(twice)
    odd = tmp_path / "odd.toml"
    odd.write_text('[[tof.sensors]]\nstream = ["tof2"]\nnoise_m = 0.05\n')
    with pytest.raises(InputError, match="stream"):
        load_config(odd)
