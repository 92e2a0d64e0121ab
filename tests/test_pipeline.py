"""The library functions behind each command (arenaloc.pipeline), tested without the CLI."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from arenaloc.arena import Arena
from arenaloc.config import EstimatorConfig, default_config
from arenaloc.errors import ArenalocError
from arenaloc.estimator.start import Start, StartKind
from arenaloc.evaluation import metrics
from arenaloc.io.csv import write_csv_log
from arenaloc.pipeline import (RunJob, RunOptions, RunResult, exit_code, inspect_logs, notice_after,
                               report_from_estimates, run_log, run_log_job, run_logs, simulate_log, write_run_report)
from arenaloc.simulation import simulate

from .conftest import TASK_LOGS, log_path, needs_data

#: The keys `run --json` has always printed for a log with ground truth, in order (README contract).
RUN_KEYS_BEFORE = ["log", "samples", "duration_s", "runtime_s", "init", "frame_yaw_offset_deg", "divergence",
                   "covariance_repairs", "position_rmse_m", "yaw_rmse_deg", "max_position_error_m",
                   "final_position_error_m"]


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "straight.csv"
    return write_csv_log(simulate("straight", seed=1), path)


def test_run_log_result_keeps_the_json_contract(straight, tmp_path):
    result = run_log(straight, RunOptions(default_config(), out_dir=tmp_path))
    assert isinstance(result, RunResult) and result.ok and result.init == "gt"
    d = result.to_dict()
    keys = list(d)
    assert keys[:len(RUN_KEYS_BEFORE)] == RUN_KEYS_BEFORE
    # Additions come last, in the order they came.
    assert keys[-3:] == ["wall_time_s", "consistency_flags", "unconstrained"]
    assert d["samples"] == result.samples > 0 and 0 < d["position_rmse_m"] < 0.05
    # The estimate's three files, and the ground truth as TUM beside it (issue 15).
    assert sorted(Path(p).name for p in result.outputs) == ["straight_estimated.csv", "straight_estimated.mat",
                                                            "straight_estimated.tum", "straight_groundtruth.tum"]
    assert all((tmp_path / f"straight_estimated.{ext}").is_file() for ext in ("mat", "csv", "tum"))
    # The streaming form gives the same accuracy keys.
    streamed = run_log(straight, RunOptions(default_config(), stream=True)).to_dict()
    assert list(streamed)[:len(RUN_KEYS_BEFORE)] == RUN_KEYS_BEFORE
    assert streamed["position_rmse_m"] == pytest.approx(d["position_rmse_m"], abs=1e-9)


def test_a_bad_log_gives_an_error_entry_and_an_exit_code(straight, tmp_path):
    bad = tmp_path / "empty.mat"
    bad.write_bytes(b"")
    results = list(run_logs([straight, bad], RunOptions(default_config())))
    assert [r.log for r in results] == ["straight", "empty"]
    assert results[1].to_dict() == {"log": "empty", "path": str(bad), "error": f"{bad}: file is empty",
                                    "internal": False}
    assert exit_code(results) == 2 and exit_code(results[:1]) == 0
    assert run_log_job(RunJob(str(bad), RunOptions(default_config()))).error == f"{bad}: file is empty"
    with pytest.raises(ArenalocError, match="file is empty"):
        run_log(bad, RunOptions(default_config()))


def test_start_types_and_labels(straight):
    config = default_config()
    assert Start.from_truth().label == "gt" and Start.parse("gt") == Start.from_truth()
    assert Start.blind().label == "blind" and Start.blind((-0.3, 0.3, -1.1, -0.7)).region_m == (-0.3, 0.3, -1.1, -0.7)
    pose = Start.pose(0.1, -0.5, math.pi / 2)
    assert pose.kind is StartKind.POSE and Start.parse("0.1,-0.5,90", config).pose_m_rad == pytest.approx(pose.pose_m_rad)
    # A typed start and its old string give the same run.
    log = simulate("straight", seed=1)
    gt = log.ground_truth
    x0, y0, yaw0 = float(gt.position_m[0, 0]), float(gt.position_m[0, 1]), float(gt.yaw_rad()[0])
    a = run_log(straight, RunOptions(config, start=Start.pose(x0, y0, yaw0)))
    b = run_log(straight, RunOptions(config, start=Start.parse(f"{x0!r},{y0!r},{math.degrees(yaw0)!r}", config)))
    assert a.init == b.init == "pose" and a.to_dict()["position_rmse_m"] == pytest.approx(b.to_dict()["position_rmse_m"])


def _l_shaped() -> EstimatorConfig:
    """A square arena, 2.44 m, without its top-right quadrant."""
    walls = ((-1.22, -1.22, 1.22, -1.22), (1.22, -1.22, 1.22, 0.0), (1.22, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.22),
             (0.0, 1.22, -1.22, 1.22), (-1.22, 1.22, -1.22, -1.22))
    return default_config().model_copy(update={"arena": default_config().arena.model_copy(update={"walls": walls})})


def _with_obstacle() -> EstimatorConfig:
    square = Arena.rectangle(-1.22, 1.22, -1.22, 1.22).walls
    box = Arena.rectangle(0.2, 0.6, 0.2, 0.6).walls
    walls = tuple(tuple(float(v) for v in w) for w in np.vstack([square, box]))
    return default_config().model_copy(update={"arena": default_config().arena.model_copy(update={"walls": walls})})


def test_arena_contains_polygon_obstacle_and_margin():
    l_arena = Arena.from_config(_l_shaped().arena)
    assert l_arena.contains(-0.5, 0.5) and l_arena.contains(0.5, -0.5)
    assert not l_arena.contains(0.6, 0.6)  # the missing quadrant, inside the bounding box
    assert not l_arena.contains(2.0, 0.0)
    ob = Arena.from_config(_with_obstacle().arena)
    assert not ob.contains(0.4, 0.4) and ob.contains(0.0, 0.0)
    assert ob.contains(0.15, 0.4) and not ob.contains(0.15, 0.4, margin_m=0.1)  # 5 cm from the box


def test_start_pose_contradicting_the_arena_is_refused():
    """The old check used the walls' bounding box: these all passed it."""
    with pytest.raises(ArenalocError, match="not inside the arena walls"):
        Start.parse("0.6,0.6,0", _l_shaped())
    with pytest.raises(ArenalocError, match="not inside the arena walls"):
        Start.pose(0.4, 0.4, 0.0).check(_with_obstacle())
    Start.parse("-0.6,0.6,0", _l_shaped())  # the L's own corner is fine
    config = default_config()
    outside = config.model_copy(update={"init": config.init.model_copy(update={"blind_region_m": (1.0, 1.5, 0.0, 0.5)})})
    with pytest.raises(ArenalocError, match=r"\[init\] blind_region_m .* reaches outside the arena walls"):
        Start.blind().check(outside)
    with pytest.raises(ArenalocError, match="blind start region .* reaches outside"):
        Start.blind((0.5, 0.7, 0.5, 0.7)).check(_l_shaped())


def test_notice_after_only_when_slow():
    lines: list[str] = []
    with notice_after(0.05, "slow step ...", lines.append):
        time.sleep(0.3)
    with notice_after(5.0, "quick step ...", lines.append):
        pass
    assert lines == ["slow step ..."]


def test_simulate_with_holes_writes_a_log(tmp_path):
    r = simulate_log("circuit", tmp_path / "h.csv", seed=0, holes=True)
    plain = simulate_log("circuit", tmp_path / "p.csv", seed=0)
    assert (tmp_path / "h.csv").is_file() and r.samples == plain.samples > 0
    # The holes change what the beams see.
    assert (tmp_path / "h.csv").read_bytes() != (tmp_path / "p.csv").read_bytes()
    with pytest.raises(ArenalocError, match="unknown output format"):
        simulate_log("circuit", tmp_path / "h.txt")


def test_inspect_and_report_from_results(straight, tmp_path):
    warnings: list[str] = []
    (summary,) = inspect_logs([straight], notify=warnings.append)
    assert summary.to_dict()["log"] == "straight"
    results = [run_log(straight, RunOptions(default_config(), keep=True))]
    progress: list[str] = []
    index = write_run_report(results, tmp_path / "report", default_config(), notify=progress.append)
    assert index.is_file() and (tmp_path / "report" / "straight.html").is_file()
    assert progress == ["writing report page 1/1: straight ..."]


@needs_data
def test_consistency_flags_on_the_real_logs():
    """calib1_rotate from ground truth's start is flagged (position, frame offset); task2_1's gyro is
    flagged (NIS mean about 12); no clean task log is flagged for position."""
    options = RunOptions(default_config())
    calib = run_log(log_path("calib1_rotate"), options)
    (flag,) = [f for f in calib.flags if f.subject == "position"]
    assert flag.value > 300 and flag.cause.value == "frame offset"
    task = run_log(log_path("task2_1"), options)
    gyro = [f for f in task.flags if f.subject == "gyro"]
    assert len(gyro) == 1 and 11 < gyro[0].value < 14 and gyro[0].cause.value == "model mismatch"
    assert task.to_dict()["consistency_flags"][0]["subject"] == "gyro"
    for name in TASK_LOGS:
        flags = run_log(log_path(name), options).flags
        assert not [f for f in flags if f.subject == "position" or f.subject.startswith("tof")], name


def test_start_cache_keys_on_what_the_search_reads(tmp_path):
    from arenaloc.estimator.batch import start_candidates as search
    from arenaloc.tuning import work

    path = write_csv_log(simulate("circuit", seed=2), tmp_path / "c.csv")
    log = work.cached_log(str(path))
    config = default_config()
    first = work.start_candidates(str(path), log, config, "gt")
    (entry,) = [e for k, v in work._STARTS.items() if k[0][0] == str(path.resolve()) for e in v]
    reads = entry[0]
    assert "tof.sensors[0].angle_deg" in reads and not any(k.startswith("process") for k in reads)
    # A setting the search does not read: the cached candidates.
    other = config.model_copy(update={"gating": config.gating.model_copy()})
    assert work.start_candidates(str(path), log, other, "gt") is first
    # A setting it reads: searched again, and the same as an uncached search.
    sensors = list(config.tof.sensors)
    sensors[0] = sensors[0].model_copy(update={"angle_deg": sensors[0].angle_deg + 3.0})
    moved = config.model_copy(update={"tof": config.tof.model_copy(update={"sensors": tuple(sensors)})})
    again = work.start_candidates(str(path), log, moved, "gt")
    assert again is not first and again == search(log, moved, "gt")


@needs_data
def test_run_smooth_from_the_filters_start(tmp_path, monkeypatch):
    """`run --smooth` through the library: one start search for both, the smoothed files beside the filter's,
    a smoothed RMSE below the filtered, the `smoothed` object last in the JSON and the .mat read back."""
    from arenaloc.estimator import batch, smoother
    from arenaloc.io.estimates import read_estimate_mat

    searches = []
    real_best = batch.best_start
    monkeypatch.setattr(batch, "best_start", lambda *a, **k: searches.append("run") or real_best(*a, **k))
    monkeypatch.setattr(smoother, "best_start", lambda *a, **k: searches.append("smoother") or real_best(*a, **k))
    plain = run_log(log_path("task1_1"), RunOptions(default_config()))
    result = run_log(log_path("task1_1"), RunOptions(default_config(), out_dir=tmp_path, smooth=True, keep=True))
    assert searches == ["run", "run"]  # the smoother took the filter's start, no search of its own
    d = result.to_dict()
    assert list(d) == list(plain.to_dict()) + ["smoothed"]
    assert d["position_rmse_m"] == plain.to_dict()["position_rmse_m"]  # the filter's figures unchanged
    s = d["smoothed"]
    assert s["position_rmse_m"] < 0.8 * d["position_rmse_m"]
    est = result.smoothed_estimate
    assert np.array_equal(est.x0, result.estimate.x0) and est.init == result.estimate.init == "gt"
    names = sorted(Path(p).name for p in result.outputs)
    assert names == sorted([f"task1_1_{k}.{e}" for k in ("estimated", "smoothed") for e in ("mat", "csv", "tum")]
                           + ["task1_1_groundtruth.tum"])
    back = read_estimate_mat(tmp_path / "task1_1_smoothed.mat")
    assert np.allclose(back.X, est.X, rtol=0, atol=1e-12) and back.P.shape == est.P.shape
    index = report_from_estimates([log_path("task1_1")], tmp_path, tmp_path / "rep", default_config())
    assert "task1_1 (smoothed)" in index.read_text()
    with pytest.raises(ArenalocError, match="--smooth needs the whole log"):
        run_log(log_path("task1_1"), RunOptions(default_config(), stream=True, smooth=True))


def test_run_smooth_without_ground_truth(tmp_path):
    """No ground truth: the `smoothed` object has only its path length and time; the report still draws it."""
    import dataclasses

    log = dataclasses.replace(simulate("straight", seed=1), ground_truth=None)
    path = write_csv_log(log, tmp_path / "blindfold.csv")
    x = simulate("straight", seed=1).ground_truth
    start = Start.pose(float(x.position_m[0, 0]), float(x.position_m[0, 1]), float(x.yaw_rad()[0]))
    result = run_log(path, RunOptions(default_config(), start=start, smooth=True, keep=True))
    s = result.to_dict()["smoothed"]
    assert list(s) == ["path_length_m", "runtime_s"]
    assert s["path_length_m"] == pytest.approx(metrics.path_length_m(result.smoothed_estimate.X))
    index = write_run_report([result], tmp_path / "rep", default_config())
    page = (tmp_path / "rep" / "blindfold.html").read_text()
    assert "<h2>Smoothing</h2>" in page and "blindfold (smoothed)" in index.read_text()


def test_path_length_of_estimates_and_positions():
    X = np.zeros((4, 8))
    X[:, 0] = [0.0, 3.0, 3.0, np.nan]
    X[:, 3] = [0.0, 4.0, 5.0, 9.0]
    assert metrics.path_length_m(X) == pytest.approx(6.0)  # the NaN row skipped
    assert metrics.path_length_m(np.array([[0.0, 0.0, 1.0], [0.0, 2.0, 5.0]])) == pytest.approx(2.0)  # x, y, z
    assert metrics.path_length_m(X[:1]) == 0.0


def test_localize_smoothed_takes_a_typed_start():
    from arenaloc.estimator.smoother import localize_smoothed

    log = simulate("random", seed=0, duration_s=6.0)
    gt = log.ground_truth
    pose = (float(gt.position_m[0, 0]), float(gt.position_m[0, 1]), float(gt.yaw_rad()[0]))
    typed, _ = localize_smoothed(log, default_config(), Start.pose(*pose), covariance="none")
    text, _ = localize_smoothed(log, default_config(), ",".join(repr(v) for v in (pose[0], pose[1], math.degrees(pose[2]))),
                                covariance="none")
    assert typed.init == text.init == "pose" and np.allclose(typed.X, text.X, atol=1e-9)
    assert localize_smoothed(log, default_config(), Start.from_truth(), covariance="none")[0].init == "gt"
    with pytest.raises(ArenalocError, match="not inside the arena walls"):
        localize_smoothed(log, _l_shaped(), Start.pose(0.6, 0.6, 0.0))


def test_blind_start_outside_its_region_is_warned(tmp_path):
    """A robot that starts outside ``init.blind_region_m`` (the simulated spin starts at the centre) gets a
    warning naming the region; a start inside it (the straight drive's) gets none."""
    spin = write_csv_log(simulate("spin", seed=0, duration_s=26.0), tmp_path / "spin.csv")
    straight = write_csv_log(simulate("straight", seed=0, duration_s=14.0), tmp_path / "straight.csv")
    config = default_config()
    # Relocalization off: the wrongly started spin would search again and again (slow), and the
    # warning is the start's.
    config = config.model_copy(update={"health": config.health.model_copy(update={"relocalize": False})})
    for path, outside, stream in ((spin, True, False), (spin, True, True), (straight, False, False)):
        result = run_log(path, RunOptions(config, start=Start.blind(), stream=stream))
        lines = [w for w in result.warnings if "blind_region_m" in w]
        assert len(lines) == int(outside), (path, stream, result.warnings)
        assert all("probably started outside the region" in w for w in lines)
        # The CLI puts the log's path before a warning: the warning itself does not name the log again.
        assert not any(w.startswith(f"{path.stem}:") for w in result.warnings)


def test_the_compile_notice_is_said_for_a_compile_and_never_for_compiled_code():
    """The notice follows numba's own compile events, not a timer: a first call of a new
    function says it once (however quick), a call of compiled code says nothing (however slow)."""
    import time

    import numba

    from arenaloc.compiling import compile_notice

    @numba.njit(cache=False)
    def bump(x):  # noqa: ANN001, ANN202 - a throwaway kernel
        return x + 1

    said: list[str] = []
    with compile_notice(said.append, "compiling"):
        bump(1)
        bump(1.5)  # a second signature: a second compile, not a second notice
    assert said == ["compiling"]
    said.clear()
    with compile_notice(said.append, "compiling"):
        bump(2)
        time.sleep(2.5)  # longer than the old timer's 2 s
    assert said == []


@pytest.mark.parametrize("init,smooth", [("gt", False), ("blind", False), ("gt", True)])
def test_a_run_builds_its_arena_once(straight, monkeypatch, init, smooth):
    """The config's arena is built once per run and passed down: the start check, the start search,
    the filter and the smoother share it (a blind start's search and covariance built it again each time)."""
    built = []
    from_config = Arena.from_config.__func__

    def counted(cls, cfg):  # noqa: ANN001, ANN202
        built.append(cfg)
        return from_config(cls, cfg)

    monkeypatch.setattr(Arena, "from_config", classmethod(counted))
    start = Start.parse(init)  # unchecked: the run checks it against the config
    result = run_log(straight, RunOptions(default_config(), start=start, out_dir=None, smooth=smooth))
    assert result.ok, result.error
    assert len(built) == 1


# --- run times without a first run's compile --------------------------------------------------------

def _compiling(fn, seconds: float):  # noqa: ANN001, ANN202 - wraps any function
    """``fn``, each call of which first spends ``seconds`` inside a numba compile event, as a cold
    run's first compiled call does (numba fires ``numba:compile`` around each compile, on its
    thread). Every call: the start search calls the filter too, before the timed run."""
    from numba.core import event

    def wrapped(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        with event.trigger_event("numba:compile", data={"dispatcher": None, "args": (), "return_type": None}):
            time.sleep(seconds)
        return fn(*args, **kwargs)

    return wrapped


def test_the_compiled_clock_leaves_a_real_compile_out():
    from numba import njit

    from arenaloc.compiling import compiled_clock

    @njit(cache=False)
    def fresh(n):  # noqa: ANN001, ANN202 - compiled here, at its first call
        s = 0.0
        for i in range(n):
            s += i ** 0.5
        return s

    wall, clock = time.perf_counter(), compiled_clock()
    fresh(10)
    wall, clock = time.perf_counter() - wall, compiled_clock() - clock
    assert wall > 0.02 and clock < 0.2 * wall  # the compile took the time


def test_the_compile_timer_ignores_a_compile_that_began_before_it_listened():
    """The listener is registered once, at the first reading of the clock; a compile already under
    way on that thread then ends without having begun for it. That end is ignored (it had raised
    AttributeError inside numba's compile), and later compiles are timed as before."""
    from arenaloc.compiling import _CompileTime

    timer = _CompileTime()
    timer.on_end(None)  # the end of a compile it never saw begin
    assert timer.spent() == 0.0
    timer.on_start(None)
    time.sleep(0.01)
    timer.on_end(None)
    assert timer.spent() >= 0.01


@needs_data
@pytest.mark.parametrize("smooth", [False, True])
def test_run_and_smoothed_times_leave_a_first_runs_compile_out(monkeypatch, smooth):
    """A cold `run task1_1.mat --smooth` reported the compile as run time (run_s 6.2 s, smoothed
    23.4 s; warm 0.04 and 0.03): the compile is announced and belongs to the wall time only."""
    from arenaloc.estimator import batch, smoother

    targets = ([(smoother, "_record_compiled"), (smoother, "_smooth_chunk")] if smooth
               else [(batch, "_run_compiled")])
    for module, name in targets:
        monkeypatch.setattr(module, name, _compiling(getattr(module, name), 1.0))
    said = []
    result = run_log(log_path("task1_1"), RunOptions(default_config(), smooth=smooth), notify=said.append)
    assert result.ok and said  # the compile was announced
    assert result.runtime_s < 0.5  # warm: 0.04 s
    assert result.smoothed is None or result.smoothed.runtime_s < 0.5
    assert result.wall_time_s > 1.0 * len(targets)  # the wall time keeps it


def test_a_start_heading_out_of_range_is_wrapped_not_frozen():
    """``--init X,Y,YAW`` and ``Start.pose`` keep the heading in (-pi, pi]: a yaw of 1e308 degrees
    (finite) had started the filter at 1.7e306 rad, where no update could turn it (0.61 m RMSE on
    task1_1, blamed on ground truth)."""
    import math

    from arenaloc.estimator.start import Start, parse_pose

    assert -math.pi < parse_pose("0,0,1e308")[2] <= math.pi
    assert parse_pose("0,0,-93")[2] == math.radians(-93)  # in range: as given, bit for bit
    assert parse_pose("0,0,270")[2] == pytest.approx(math.radians(-90))
    pose = Start.pose(0.0, 0.0, 1e306).pose_m_rad
    assert -math.pi < pose[2] <= math.pi
    assert Start.pose(0.0, 0.0, 3 * math.pi).pose_m_rad[2] == pytest.approx(math.pi)
