"""The benchmark's baselines compute the same filter (so its ratios compare like with like)."""

from __future__ import annotations

import json

import numpy as np

from arenaloc.bench import _filterpy_estimator_class, _run_python_estimator
from arenaloc.config import default_config
from arenaloc.estimator.batch import run_estimator
from arenaloc.estimator.init import pose_from_truth
from arenaloc.estimator.reference import ReferenceEstimator

from .conftest import arenaloc, log_path, needs_data


@needs_data
def test_filterpy_baseline_is_the_same_filter(real_logs):
    log = real_logs["task1_2"]
    config = default_config()
    x0 = np.array(pose_from_truth(log))
    X_fp, _ = _run_python_estimator(_filterpy_estimator_class(), log, config, x0)
    X_ref, _ = _run_python_estimator(ReferenceEstimator, log, config, x0)
    fast = run_estimator(log, config, x0)
    np.testing.assert_allclose(X_fp[:, [0, 3]], X_ref[:, [0, 3]], atol=1e-9)
    np.testing.assert_allclose(fast.X[:, [0, 3]], X_ref[:, [0, 3]], atol=1e-9)


@needs_data
def test_bench_json_fields(tmp_path):
    # One real task log beside the simulated circuit: the fields are the same for any number of
    # logs, and each log costs a pass of the pure-Python reference and FilterPy filters.
    (tmp_path / "task1_1.mat").symlink_to(log_path("task1_1"))
    proc = arenaloc("bench", "--repeats", "1", "--json", "--long-hours", "0.03", "--data", str(tmp_path))
    result = json.loads(proc.stdout)
    for key in ("compiled_samples_per_s", "reference_samples_per_s", "filterpy_samples_per_s",
                "speedup_vs_filterpy", "streaming_latency_median_us", "streaming_latency_p99_us", "peak_memory_mb"):
        assert isinstance(result[key], float) and result[key] > 0, key
    assert "overall:" in proc.stderr
    assert result["long_log_peak_memory_mb"] > 0 and result["long_log_hours"] == 0.03
    assert [r["log"] for r in result["logs"]] == ["task1_1", "sim_circuit_s0"]
