"""Fault injection: the faults do what they say, and the filter survives them."""

from __future__ import annotations

import numpy as np
import pytest

from arenaloc.bench import fault_bench, recovery_time_s
from arenaloc.config import default_config
from arenaloc.faults import (BLACKOUT_S, FAULTS, accel_spikes, blackout_window, drop_tof, gyro_bias_step,
                             spurious_tof, timestamp_jitter, tof_blackout)

from .conftest import TASK_LOGS, needs_data


@needs_data
def test_faults_do_what_they_say(real_logs):
    log = real_logs["task2_1"]
    n = log.streams["tof1"].n_readings
    assert abs(drop_tof(log).streams["tof1"].n_readings - n / 2) < 0.1 * n
    out = tof_blackout(log)
    start, end = blackout_window(log)
    assert end - start == BLACKOUT_S
    t, _ = out.streams["tof2"].readings()
    assert not np.any((t >= start) & (t < end)) and t.size > 0.8 * n
    sp = spurious_tof(log)
    changed = sp.streams["tof3"].readings()[1][:, 0] != log.streams["tof3"].readings()[1][:, 0]
    assert 0.02 < changed.mean() < 0.08
    g0, g1 = log.streams["gyro"].values, gyro_bias_step(log).streams["gyro"].values
    half = log.t_s >= log.t_s[0] + 0.5 * log.duration_s
    np.testing.assert_allclose((g1 - g0)[half, 0], 0.02)
    assert np.all(g1[~half] == g0[~half]) and np.all(g1[:, 1:] == g0[:, 1:])
    a0, a1 = log.streams["accel"].readings()[1], accel_spikes(log).streams["accel"].readings()[1]
    spiked = np.any(a1 != a0, axis=1)
    assert 0.005 < spiked.mean() < 0.02 and np.allclose(np.abs(a1 - a0)[spiked], 30.0)
    shift = timestamp_jitter(log).streams["gyro"].t_s - log.streams["gyro"].t_s
    assert np.abs(shift).max() <= 0.002 + 1e-12 and np.abs(shift).max() > 0.0015
    for name, fault in FAULTS.items():  # deterministic, and the input is untouched
        a, b = fault(log), fault(log)
        for s in a.streams:
            np.testing.assert_array_equal(a.streams[s].values, b.streams[s].values)
    assert np.array_equal(log.streams["tof3"].values, real_logs["task2_1"].streams["tof3"].values)


def test_recovery_time():
    t = np.arange(0, 10, 0.5)
    err = np.where((t >= 4) & (t < 6), 0.2, 0.01)
    assert recovery_time_s(t, err, 5.0) == pytest.approx(1.0)
    assert recovery_time_s(t, np.full(t.size, 0.01), 5.0) == 0.0
    assert recovery_time_s(t, np.full(t.size, 0.2), 5.0) == float("inf")


@needs_data
@pytest.mark.parametrize("name", TASK_LOGS)
def test_filter_survives_every_fault(real_logs, name):
    results = {r.fault: r for r in fault_bench(real_logs[name], default_config())}
    assert all(r.finite for r in results.values())
    # Bars of the reliability issue that the filter meets on every task log:
    assert results["tof_spurious_5pct"].ratio <= 1.5
    assert results["tof_blackout_3s"].recovery_s <= 2.0
    assert results["accel_spikes"].ratio <= 1.5
    assert results["timestamp_jitter_2ms"].ratio <= 1.5
    # The kidnap, in the square arena: a pose and its images under its rotations read the same
    # ranges; the filter's last trusted pose and its gyro since tell them apart (issue 16's bar).
    kidnap = results["kidnap"]
    assert kidnap.relocalizations > 0, kidnap
    assert kidnap.recovery_s <= 3.0, kidnap


def test_random_faults_are_drawn_several_times():
    """`bench --faults --draws N`: a random fault's figure is the median of N different draws."""
    from arenaloc.simulation import simulate

    log = simulate("circuit", seed=0)
    results = {r.fault: r for r in fault_bench(log, default_config(), draws=3)}
    drop = results["tof_drop_50pct"]
    assert len(drop.draw_ratios) == 3 and len(set(drop.draw_ratios)) == 3  # three different draws
    assert drop.ratio == pytest.approx(float(np.median(drop.draw_ratios)))
    assert results["tof_blackout_3s"].draw_ratios == ()  # deterministic: run once


def test_bench_faults_on_a_folder_without_task_logs_is_an_error(tmp_path):
    from .conftest import arenaloc

    proc = arenaloc("bench", "--faults", "--data", str(tmp_path), check=False)
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert f"{tmp_path}: no task*.mat logs" in proc.stderr
