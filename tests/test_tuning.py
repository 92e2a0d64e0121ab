"""arenaloc tune: objective, search space, executors (local, processes, Dask), resume, leave-one-out."""

from __future__ import annotations

import json
import math
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from arenaloc.config import load_config
from arenaloc.errors import InputError
from arenaloc.tuning import objective as obj
from arenaloc.executor import LOCAL, make_executor
from arenaloc.tuning.space import (
    DEFAULT_SEARCH_SPACE,
    Param,
    SearchSpace,
    apply_params,
    load_search_space,
    parse_search_space,
)

from .conftest import TASK_LOGS, arenaloc, log_path, needs_data

SHORT = ("task1_1", "task1_2")


# --- objective ---------------------------------------------------------------------------------

def test_objective_value_is_mean_plus_half_worst_plus_yaw_term():
    v = obj.objective_value([0.010, 0.012, 0.008], [0.2, 0.4, 0.3])
    assert v == pytest.approx(0.010 + 0.5 * 0.012 + 0.005 * 0.3)
    assert math.isnan(obj.objective_value([0.01, float("nan")], [0.2, 0.3]))
    assert math.isnan(obj.objective_value([0.01, 0.01], [0.2, float("inf")]))
    with pytest.raises(ValueError):
        obj.objective_value([], [])
    with pytest.raises(ValueError):
        obj.objective_value([0.01], [0.2, 0.3])


def test_failures_non_finite_over_one_metre_or_filter_error():
    ok = obj.LogScore("a", 0.01, 0.3)
    assert obj.failure(ok) is None
    assert "non-finite" in obj.failure(obj.LogScore("b", float("nan"), 0.3))
    assert "1 m" in obj.failure(obj.LogScore("c", 1.5, 0.3))
    assert obj.failure(obj.LogScore("d", 0.99, 0.3)) is None
    assert "LinAlgError" in obj.failure(obj.LogScore("e", 0.01, 0.3, error="LinAlgError: singular"))
    assert math.isnan(obj.score([ok, obj.LogScore("c", 1.5, 0.3)]))
    assert obj.score([ok]) == pytest.approx(1.5 * 0.01 + 0.005 * 0.3)


# --- search space ------------------------------------------------------------------------------

def test_default_space_brackets_the_shipped_profile():
    base = load_config()
    values = DEFAULT_SEARCH_SPACE.values_of(base)
    data = base.model_dump()
    for p in DEFAULT_SEARCH_SPACE:
        assert p.log and p.low < values[p.key] < p.high, p.key
        assert 3.0 <= p.high / p.low <= 16.5, p.key  # about x0.25..x4 around the shipped value
    # The ToF key stands for all three sensors (their mean is the base value).
    noises = [s["noise_m"] for s in data["tof"]["sensors"]]
    assert values["tof.sensors.noise_m"] == pytest.approx(sum(noises) / 3)


def test_apply_params_sets_every_sensor_or_one_and_validates():
    base = load_config()
    cfg = apply_params(base, {"tof.sensors.noise_m": 0.03, "gating.chi2_gate": 20.0})
    assert [s.noise_m for s in cfg.tof.sensors] == [0.03, 0.03, 0.03]
    assert cfg.gating.chi2_gate == 20.0 and base.gating.chi2_gate == 16.0
    one = apply_params(base, {"tof.sensors.1.noise_m": 0.05})
    assert [s.noise_m for s in one.tof.sensors][1] == 0.05
    assert one.tof.sensors[0].noise_m == base.tof.sensors[0].noise_m
    with pytest.raises(KeyError):
        apply_params(base, {"process.no_such_key": 1.0})


def test_parse_search_space_forms_and_merge():
    base = load_config()
    space = parse_search_space({"process": {"jerk_psd_m2ps5": [5.0, 50.0],
                                            "velocity_damping_tau_s": {"low": 10, "high": 400, "log": False}},
                                "gating": {"chi2_gate": [4, 30, "linear"], "reacquire_after": [3, 20]}}, base)
    by_key = {p.key: p for p in space}
    assert list(by_key) == ["process.jerk_psd_m2ps5", "process.velocity_damping_tau_s", "gating.chi2_gate",
                            "gating.reacquire_after"]
    assert by_key["process.jerk_psd_m2ps5"].log and not by_key["gating.chi2_gate"].log
    assert by_key["gating.reacquire_after"].integer and not by_key["gating.chi2_gate"].integer
    merged = parse_search_space({"include_defaults": True, "gating": {"chi2_gate": [6.0, 20.0]},
                                 "stillness": {"max_gyro_radps": False}, "init": {"yaw_std_deg": [0.05, 1.0]}}, base)
    keys = merged.keys
    assert "stillness.max_gyro_radps" not in keys and keys[-1] == "init.yaw_std_deg"
    assert len(keys) == len(DEFAULT_SEARCH_SPACE)
    assert {p.key: (p.low, p.high) for p in merged}["gating.chi2_gate"] == (6.0, 20.0)


BAD_PARAMS = {
    "unknown_key": ('[process]\nno_such = [1.0, 2.0]\n', "process.no_such: no such configuration key"),
    "unknown_section": ('[nope]\nx = [1.0, 2.0]\n', "nope.x: no such configuration key"),
    "not_a_number": ('[accel]\nenabled = [0.0, 1.0]\n', "accel.enabled: not a number"),
    "low_above_high": ('[gating]\nchi2_gate = [30.0, 4.0]\n', "low must be below high"),
    "log_of_zero": ('[process]\nposition_psd_m2ps = [0.0, 1e-3]\n', "log-scale range needs low > 0"),
    "invalid_value": ('[accel]\nnoise_mps2 = [-1.0, 2.0, "linear"]\n', "accel.noise_mps2: -1.0 is not a valid value"),
    "bad_scale": ('[gating]\nchi2_gate = [4.0, 30.0, "cubic"]\n', "scale must be"),
    "bad_spec": ('[gating]\nchi2_gate = 12.0\n', "gating.chi2_gate: expected [low, high]"),
    "bad_table": ('[gating.chi2_gate]\nlow = 4.0\nhigh = 30.0\nstep = 1\n', "unknown field(s) ['step']"),
    "integer_bounds": ('[gating]\nreacquire_after = [2.5, 9.0]\n', "integer setting needs integer bounds"),
    "index_out_of_range": ('[tof.sensors.7]\nnoise_m = [0.01, 0.02]\n', "index 7 out of range"),
    "empty": ("", "the search space is empty"),
    "drop_without_merge": ('[gating]\nchi2_gate = false\n', "only with include_defaults"),
    "not_toml": ("[process\njerk = 1", "not valid TOML"),
}


@pytest.mark.parametrize("case", sorted(BAD_PARAMS))
def test_bad_params_files_name_the_file_and_the_problem(tmp_path, case):
    text, message = BAD_PARAMS[case]
    path = tmp_path / "space.toml"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        load_search_space(path, load_config())
    assert str(path) in str(info.value) and message in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_params_file():
    with pytest.raises(InputError, match="no such file"):
        load_search_space("/nonexistent/space.toml", load_config())


@pytest.mark.parametrize("case", ["unknown_key", "not_toml", "low_above_high"])
def test_cli_bad_params_is_one_line(tmp_path, case):
    path = tmp_path / "space.toml"
    path.write_text(BAD_PARAMS[case][0])
    # A log that does not exist: the params file is checked first.
    proc = arenaloc("tune", str(tmp_path / "missing.mat"), "--params", str(path), "--storage", "memory",
                    "-o", str(tmp_path / "t.toml"), check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and BAD_PARAMS[case][1] in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


# --- executors ---------------------------------------------------------------------------------

def test_executors_keep_order_and_raise_at_the_item():
    from concurrent.futures import ProcessPoolExecutor

    from arenaloc.errors import ArenalocError

    with make_executor(1) as ex:
        assert ex is LOCAL and ex.executor is None and ex.description == "local"
        assert list(ex.map(math.sqrt, [4.0, 9.0, 16.0])) == [2.0, 3.0, 4.0]
        out = ex.map(math.sqrt, [1.0, -1.0, 4.0])
        assert next(out) == 1.0
        with pytest.raises(ValueError):
            next(out)
    with make_executor(2) as ex:
        assert isinstance(ex.executor, ProcessPoolExecutor) and ex.description == "2 local processes"
        assert list(ex.map(math.sqrt, [float(i * i) for i in range(8)])) == list(map(float, range(8)))
        out = ex.map(math.sqrt, [1.0, -1.0, 4.0])
        assert next(out) == 1.0
        with pytest.raises(ValueError):
            next(out)
    for jobs, address, message in ((2, "tcp://127.0.0.1:1", "alternatives"), (0, None, "at least 1")):
        with pytest.raises(ArenalocError, match=message), make_executor(jobs, address):
            pass


def test_process_workers_are_terminated_when_the_caller_gives_up():
    """An exception in the ``with`` block stops the workers mid-task: it does not wait for them."""
    import multiprocessing
    import time

    before = set(multiprocessing.active_children())
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt), make_executor(2) as ex:
        out = ex.map(time.sleep, [30.0, 30.0])
        while len(set(multiprocessing.active_children()) - before) < 2 and time.monotonic() - t0 < 20:
            time.sleep(0.05)
        raise KeyboardInterrupt
    assert time.monotonic() - t0 < 25
    assert not set(multiprocessing.active_children()) - before
    del out


# --- on the real logs ---------------------------------------------------------------------------

@needs_data
def test_worker_scores_equal_localize(real_logs):
    """The tuning worker caches the start search; its numbers must be localize()'s exactly."""
    from arenaloc.estimator.batch import localize
    from arenaloc.evaluation.metrics import accuracy
    from arenaloc.tuning.work import LogJob, evaluate_log

    base = load_config()
    other = apply_params(base, {"tof.sensors.noise_m": 0.02, "gating.chi2_gate": 30.0, "accel.noise_mps2": 0.9})
    for name in ("task1_1", "task2_2"):
        log = real_logs[name]
        for cfg in (base, other, base):  # base again: served from the worker's cache
            s = evaluate_log(LogJob(str(log_path(name)), cfg))
            a = accuracy(localize(log, cfg, "gt").X, log.ground_truth)
            assert (s.position_rmse_m, s.yaw_rmse_deg, s.max_position_error_m) == \
                (a.position_rmse_m, a.yaw_rmse_deg, a.max_position_error_m)
    # A blind start: the worker's cached candidates, chosen and moved as localize moves them.
    log = real_logs["task1_1"]
    s = evaluate_log(LogJob(str(log_path("task1_1")), base, init="blind"))
    a = accuracy(localize(log, base, "blind").X, log.ground_truth)
    assert (s.position_rmse_m, s.yaw_rmse_deg, s.max_position_error_m) == \
        (a.position_rmse_m, a.yaw_rmse_deg, a.max_position_error_m)


def _trial_table(study) -> list[tuple]:
    return [(t.number, t.state.name, t.value, tuple(sorted(t.params.items())),
             tuple(sorted(t.intermediate_values.items()))) for t in study.get_trials()]


@pytest.mark.slow
@needs_data
def test_dask_cluster_gives_the_same_tune_and_run_as_local(tmp_path):
    distributed = pytest.importorskip("distributed")
    from click.testing import CliRunner

    from arenaloc.cli import cli
    from arenaloc.tuning.study import tune

    paths = [str(log_path(n)) for n in SHORT]
    base = load_config()
    local = tune(paths, base, trials=6, storage="memory", study_name="local", seed=3)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        with make_executor(dask_address=address) as ex:
            assert ex.description == f"dask {address} (2 workers)"
            remote = tune(paths, base, trials=6, storage="memory", study_name="dask", seed=3, executor=ex)
        runner = CliRunner()
        args = ["run", *paths, "--no-write", "--json", "--covariance", "none"]
        r_dask = runner.invoke(cli, [*args, "--dask", address])
        t_dask = runner.invoke(cli, ["tune", *paths, "--trials", "6", "--seed", "3", "--storage", "memory", "--json",
                                     "-o", str(tmp_path / "dask.toml"), "--dask", address])
    assert _trial_table(local.study) == _trial_table(remote.study)
    assert local.best_number == remote.best_number and local.best_value == remote.best_value
    assert [s.to_dict() for s in local.base_scores] == [
        {**s.to_dict(), "runtime_s": b.runtime_s} for s, b in zip(remote.base_scores, local.base_scores)]
    r_local = CliRunner().invoke(cli, args)
    assert r_dask.exit_code == 0 and r_local.exit_code == 0, (r_dask.output, r_local.output)
    timing = ("runtime_s", "wall_time_s")
    strip = lambda rows: [{k: v for k, v in r.items() if k not in timing} for r in rows]  # noqa: E731
    assert strip(json.loads(r_dask.stdout)) == strip(json.loads(r_local.stdout))
    assert [r["log"] for r in json.loads(r_dask.stdout)] == list(SHORT)
    assert t_dask.exit_code == 0, t_dask.output
    t_doc = json.loads(t_dask.stdout)
    assert t_doc["executor"].startswith("dask tcp://127.0.0.1:")
    assert (t_doc["best"]["number"], t_doc["best"]["value"], t_doc["best"]["params"]) == \
        (local.best_number, local.best_value, local.best_params)


@needs_data
def test_run_jobs_two_processes_same_output_order_and_numbers(tmp_path):
    paths = [str(log_path(n)) for n in ("task2_1", "task1_1", "task1_2")]
    one = arenaloc("run", *paths, "--json", "-o", str(tmp_path / "a"))
    two = arenaloc("run", *paths, "--json", "--jobs", "2", "-o", str(tmp_path / "b"))
    timing = ("runtime_s", "wall_time_s")
    a = [{k: v for k, v in r.items() if k not in timing} for r in json.loads(one.stdout)]
    b = [{k: v for k, v in r.items() if k not in timing} for r in json.loads(two.stdout)]
    assert a == b and [r["log"] for r in a] == ["task2_1", "task1_1", "task1_2"]
    for name in ("task2_1", "task1_1", "task1_2"):
        assert (tmp_path / "a" / f"{name}_estimated.tum").read_bytes() == \
            (tmp_path / "b" / f"{name}_estimated.tum").read_bytes()


def _finished_trials(db: Path) -> dict[int, float | None]:
    """number -> value of COMPLETE/PRUNED trials, read straight from the SQLite file."""
    if not db.exists():
        return {}
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
        try:
            rows = con.execute("SELECT t.number, t.state, v.value FROM trials t LEFT JOIN trial_values v "
                               "ON v.trial_id = t.trial_id WHERE t.state IN ('COMPLETE', 'PRUNED')").fetchall()
        finally:
            con.close()
    except sqlite3.OperationalError:  # tables not created yet, or locked for a moment
        return {}
    return {n: v for n, _, v in rows}


@pytest.mark.slow
@needs_data
def test_killed_tune_resumes_without_losing_a_finished_trial(tmp_path):
    import optuna

    db = tmp_path / "study.db"
    url = f"sqlite:///{db}"
    args = ["tune", *[str(log_path(n)) for n in SHORT], "--trials", "20", "--storage", url, "--study", "s",
            "-o", str(tmp_path / "tuned.toml"), "--seed", "1"]
    proc = subprocess.Popen([sys.executable, "-m", "arenaloc", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    try:
        while len(_finished_trials(db)) < 4 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    before = _finished_trials(db)
    assert 4 <= len(before) < 20, f"kill came too late or too early: {len(before)} finished"
    assert not (tmp_path / "tuned.toml").exists()
    # Without --resume the study is not touched.
    again = arenaloc(*args, check=False)
    assert again.returncode == 2 and "--resume" in again.stderr and len(again.stderr.strip().splitlines()) <= 2
    done = arenaloc(*args, "--resume", "--json")
    doc = json.loads(done.stdout)
    study = optuna.load_study(study_name="s", storage=url)
    finished = {t.number: t.value for t in study.get_trials() if t.state.name in ("COMPLETE", "PRUNED")}
    assert len(finished) == 20 and doc["trials"]["finished"] == 20
    assert doc["trials"]["new"] == 20 - len(before)
    # The trial the kill interrupted (if one was running) is marked failed, and the parameters it had
    # drawn (all, some or none, wherever the kill came) ran again.
    failed = [t for t in study.get_trials() if t.state.name == "FAIL"]
    assert len(failed) <= 1 and doc["trials"]["failed"] == len(failed)
    if failed:
        retry = [t for t in study.get_trials() if t.user_attrs.get("retry_of") == failed[0].number]
        assert len(retry) == 1 and retry[0].state.name != "FAIL"
        assert all(retry[0].params[k] == v for k, v in failed[0].params.items())
    for number, value in before.items():  # every trial finished before the kill is kept as it was
        assert number in finished and finished[number] == value
    # A resumed, complete study runs nothing more.
    more = json.loads(arenaloc(*args, "--resume", "--json").stdout)
    assert more["trials"]["new"] == 0 and more["trials"]["finished"] == 20
    load_config(tmp_path / "tuned.toml")
    assert "# study: s in" in (tmp_path / "tuned.toml").read_text()
    # Resuming with other logs is refused.
    other = arenaloc("tune", str(log_path("task1_1")), "--trials", "20", "--storage", url, "--study", "s",
                     "--resume", "-o", str(tmp_path / "x.toml"), check=False)
    assert other.returncode == 2 and "other logs" in other.stderr and len(other.stderr.strip().splitlines()) <= 2


@needs_data
def test_tune_cli_cv_json_report_and_tuned_file(tmp_path):
    out = tmp_path / "cfg" / "tuned.toml"
    proc = arenaloc("tune", *[str(log_path(n)) for n in SHORT], "--trials", "6", "--cv", "leave-one-out",
                    "--json", "-o", str(out), "--report", str(tmp_path / "rep"), "--study", "t")
    doc = json.loads(proc.stdout)
    assert (out.parent / "arenaloc_tune.db").exists()  # default storage: next to -o
    assert doc["trials"]["finished"] == 6 and doc["best"]["value"] <= doc["base"]["value"]
    folds = doc["cv"]["folds"]
    assert [f["held_out"] for f in folds] == list(SHORT)
    for f in folds:
        assert f["train_logs"] == [n for n in SHORT if n != f["held_out"]]
        for key in ("train_position_rmse_m", "test_position_rmse_m", "default_test_position_rmse_m"):
            assert 0.005 < f[key] < 0.02
    tuned = load_config(out)
    assert tuned.gating.chi2_gate == pytest.approx(doc["best"]["params"]["gating.chi2_gate"]) or \
        doc["best"]["number"] == 0
    text = out.read_text()
    assert "# objective: mean position RMSE + 0.5 * worst position RMSE" in text
    index = (tmp_path / "rep" / "index.html").read_text()
    for png in ("history.png", "per_log.png", "cv.png", "importance.png"):
        assert (tmp_path / "rep" / png).stat().st_size > 1000, png
        assert png in index
    assert "Leave-one-out" in index and "task1_2" in index
    assert proc.stderr.count("\r") == 0  # --json: no progress bar


@needs_data
def test_report_without_enough_trials_says_why(tmp_path):
    from arenaloc.tuning.report import write_report
    from arenaloc.tuning.study import tune

    r = tune([str(log_path("task1_2"))], load_config(), trials=2, storage="memory", study_name="few",
             space=SearchSpace((Param("gating.chi2_gate", 6.0, 24.0),)))
    index = write_report(r, tmp_path / "rep").read_text()
    assert "only 2 complete trials" in index and not (tmp_path / "rep" / "importance.png").exists()
    assert (tmp_path / "rep" / "history.png").exists()


#: Trials per leave-one-out fold: TPE needs about this many on 8-9 settings before its best is more
#: than luck (at 30-40 trials 10-20% of the folds were >10% worse on their held-out log, all of
#: them task2_2; at 80, six seeds of seven passed: see README, 'Tuning').
LOO_TRIALS = 80


@pytest.mark.slow
@needs_data
def test_leave_one_out_on_the_task_logs_never_worse_than_default_by_10_percent():
    from arenaloc.tuning.study import leave_one_out

    paths = [str(log_path(n)) for n in TASK_LOGS]
    folds = leave_one_out(paths, load_config(), trials=LOO_TRIALS, storage="memory", study_name="loo", seed=0)
    table = "\n".join(f"{f.held_out}: train {f.train_position_rmse_m:.5f} (default {f.default_train_position_rmse_m:.5f})"
                      f" test {f.test.position_rmse_m:.5f} (default {f.default_test.position_rmse_m:.5f})"
                      f" ratio {f.test_ratio:.3f}" for f in folds)
    assert [f.held_out for f in folds] == list(TASK_LOGS)
    for f in folds:
        # Tuned on four logs, it is at least as good as the base on them (trial 0 is the base).
        assert f.result.best_value <= f.result.base_value, table
        assert f.test_ratio <= 1.10, table


@needs_data
@pytest.mark.parametrize("damage", ["NULL", "'NaN'"])
def test_a_damaged_study_is_one_error_naming_it(tmp_path, damage):
    """A study whose stored objective was edited to NULL (what sqlite makes of NaN) or a string:
    --resume is one error naming the study (optuna failed inside: exit 70)."""
    db = tmp_path / "study.db"
    args = ["tune", str(log_path("task1_1")), "--trials", "2", "--storage", f"sqlite:///{db}",
            "-o", str(tmp_path / "tuned.toml")]
    arenaloc(*args)
    with sqlite3.connect(db) as con:
        con.execute(f"update trial_values set value = {damage}")
    again = arenaloc(*args[:3], "4", *args[4:], "--resume", check=False)
    assert again.returncode == 2 and "internal error" not in again.stderr, again.stderr
    assert "use another --storage or --study" in again.stderr and len(again.stderr.strip().splitlines()) <= 2
