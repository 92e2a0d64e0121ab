"""The command line: outputs, JSON, and one-line errors without tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from .conftest import ALL_LOGS, arenaloc, arenaloc_subprocess, log_path, needs_data


def simulated_log(path, scenario: str = "straight", seed: int = 1):  # noqa: ANN001, ANN201 - Path
    """Write a simulated log to ``path`` as ``arenaloc simulate SCENARIO --seed SEED -o PATH`` does,
    in this process: the input of a command under test, not the command tested (that is
    ``test_simulate_then_run_round_trip``), so it skips a Python start-up per test."""
    from arenaloc.pipeline import simulate_log

    simulate_log(scenario, path, seed=seed)
    return path


@needs_data
def test_inspect_all_logs_json_agrees_with_data_readme():
    proc = arenaloc("inspect", "--json", *[str(log_path(n)) for n in ALL_LOGS])
    summaries = {s["log"]: s for s in json.loads(proc.stdout)}
    assert set(summaries) == set(ALL_LOGS)
    for name, s in summaries.items():
        streams = {x["name"]: x for x in s["streams"]}
        for tof in ("tof1", "tof2", "tof3"):
            # The data README's ~13.5 Hz counts rows where any column changes; new distances
            # come at exactly 10 Hz (ambient and signal update on their own in between).
            assert 12.5 < streams[tof]["any_change_rate_hz"] < 14.5
            assert 9.9 < streams[tof]["rate_hz"] < 10.1
            assert streams[tof]["status_histogram"] == {"0": streams[tof]["readings"]}  # status 0 everywhere
        assert 48 < streams["mag"]["rate_hz"] < 56
    assert summaries["task1_1"]["ground_truth"]["invalid_quaternion_rows"][:2] == [0, 1]
    assert len(summaries["task2_1"]["ground_truth"]["invalid_quaternion_rows"]) == 2
    assert len(summaries["task2_2"]["ground_truth"]["invalid_quaternion_rows"]) == 1
    # Standstill-then-jump glitches of 2-4 cm (data README) are flagged in task1_1.
    assert summaries["task1_1"]["ground_truth"]["position_jump_rows"]
    assert 0.02 < summaries["task1_1"]["ground_truth"]["max_step_m"] < 0.045


@needs_data
def test_inspect_reports_the_status_codes_of_rangefinders_with_any_name():
    """A robot whose rangefinders are called ``left`` and ``right`` gets their status histogram too
    (it came only for streams named ``tof*``); other streams get none."""
    from dataclasses import replace

    from arenaloc.inspection import summarize_log
    from arenaloc.simulation import simulate

    log = simulate("random", seed=0, duration_s=8.0)
    renamed = {("left" if k == "tof1" else k): (replace(v, name="left") if k == "tof1" else v)
               for k, v in log.streams.items()}
    log = replace(log, streams=renamed)
    streams = {s.name: s for s in summarize_log(log, {"left", "tof2", "tof3"}).streams}
    assert streams["left"].status_histogram == {"0": streams["left"].readings}
    assert streams["gyro"].status_histogram is None
    assert summarize_log(log).streams[0].status_histogram is None  # no rangefinders named: none


def test_inspect_text():
    proc = arenaloc("inspect", str(log_path("task1_1")))
    assert "tof1" in proc.stdout and "invalid quaternion rows: 2" in proc.stdout


@pytest.mark.parametrize("content", [None, b"", b"\x00garbage" * 100])
def test_inspect_bad_file_one_line(tmp_path, content):
    path = tmp_path / "bad.mat"
    if content is not None:
        path.write_bytes(content)
    proc = arenaloc("inspect", str(path), check=False)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0]
    assert "Traceback" not in proc.stderr


def test_help_lists_commands():
    proc = arenaloc("--help")
    assert "inspect" in proc.stdout


# --- the real entry point (`python -m arenaloc` in a subprocess): the rest run in this process ---

def test_entry_point_help_and_one_line_error(tmp_path):
    """`python -m arenaloc` starts, lists its commands, and a bad file is one line on stderr, exit 2."""
    assert "inspect" in arenaloc_subprocess("--help").stdout
    path = tmp_path / "bad.mat"
    path.write_bytes(b"")
    proc = arenaloc_subprocess("run", str(path), "--no-write", check=False)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [f"arenaloc: error: {path}: file is empty"]


def test_entry_point_simulate_then_run(tmp_path):
    """A real process simulates a log and runs the compiled filter on it (loaded from its cache)."""
    path = tmp_path / "straight.csv"
    assert "rows" in arenaloc_subprocess("simulate", "straight", "--seed", "3", "-o", str(path)).stdout
    a = json.loads(arenaloc_subprocess("run", str(path), "--json", "--no-write").stdout)[0]
    assert a["position_rmse_m"] < 0.02 and a["yaw_rmse_deg"] < 1.0


def test_simulate_then_run_round_trip(tmp_path):
    path = tmp_path / "straight.csv"
    proc = arenaloc("simulate", "straight", "--seed", "3", "-o", str(path))
    assert path.is_file() and "rows" in proc.stdout
    mat = tmp_path / "straight.mat"
    arenaloc("simulate", "straight", "--seed", "3", "-o", str(mat))
    a = json.loads(arenaloc("run", str(path), "--json", "--no-write").stdout)[0]
    b = json.loads(arenaloc("run", str(mat), "--json", "--no-write").stdout)[0]
    assert a["position_rmse_m"] < 0.02 and a["yaw_rmse_deg"] < 1.0
    assert a["position_rmse_m"] == pytest.approx(b["position_rmse_m"], abs=1e-9)


def test_simulate_unknown_scenario_one_line():
    proc = arenaloc("simulate", "bogus", check=False)
    assert proc.returncode != 0 and "valid scenarios: circuit" in proc.stderr and "Traceback" not in proc.stderr


def test_demo_writes_report_and_prints_metrics(tmp_path):
    proc = arenaloc("demo", "--out", str(tmp_path / "demo"))
    assert "position RMSE" in proc.stdout
    index = tmp_path / "demo" / "report" / "index.html"
    assert index.is_file() and "sim_circuit_s0" in index.read_text()
    assert (tmp_path / "demo" / "sim_circuit_s0_estimated.mat").is_file()


def test_usage_errors_are_one_line(tmp_path):
    proc = arenaloc("run", "x.mat", "--covariance", "bogus", check=False)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "bogus" in proc.stderr
    proc = arenaloc("run", "x.mat", "--stream", "--report", str(tmp_path), check=False)
    assert proc.returncode == 2 and "--stream" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    proc = arenaloc("run", "x.mat", "--stream", "--smooth", check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == ["arenaloc: error: --smooth needs the whole log (its backward pass "
                                                "starts from the last reading), so it cannot run with --stream"]


def test_one_bad_log_does_not_lose_the_others(tmp_path):
    """`run good bad good --json`: the two results and an entry with `error` for the bad one (in
    order, so a script can tell which log failed and why), one error line, exit code 2."""
    good = tmp_path / "straight.csv"
    simulated_log(good, seed=1)
    bad = tmp_path / "empty.mat"
    bad.write_bytes(b"")
    proc = arenaloc("run", str(good), str(bad), str(good), "--json", "--no-write", check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    entries = json.loads(proc.stdout)
    assert [r["log"] for r in entries] == ["straight", "empty", "straight"]
    assert entries[1] == {"log": "empty", "path": str(bad), "error": f"{bad}: file is empty", "internal": False}
    assert "error" not in entries[0] and entries[0] == entries[2] | {"runtime_s": entries[0]["runtime_s"],
                                                                    "wall_time_s": entries[0]["wall_time_s"]}
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("arenaloc: error")]
    assert errors == [f"arenaloc: error: {bad}: file is empty"]
    # Only a bad log: no table header on stdout, only the error.
    proc = arenaloc("run", str(bad), "--no-write", check=False)
    assert proc.returncode == 2 and proc.stdout == ""


def test_start_pose_outside_the_arena_is_an_error():
    proc = arenaloc("run", "whatever.mat", "--init", "5,5,0", check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == ("arenaloc: error: --init '5,5,0': position outside the arena less its 0.05 m "
                                   "margin (x -1.150 to 1.150 m, y -1.150 to 1.150 m)")
    proc = arenaloc("run", "whatever.mat", "--init", "1.16,0,0", check=False)  # inside the walls, not the margin
    assert proc.returncode == 2 and "position outside the arena" in proc.stderr


def test_a_bug_on_one_log_does_not_lose_the_others(tmp_path, monkeypatch):
    """An unexpected exception while running one log: an internal-error line for it, the others'
    results, exit code 70 (run in-process, with the filter made to fail on one log)."""
    from click.testing import CliRunner

    from arenaloc.cli import cli
    from arenaloc.estimator import batch
    from arenaloc.io.csv import write_csv_log
    from arenaloc.simulation import simulate

    paths = [write_csv_log(simulate("straight", seed=s), tmp_path / f"{name}.csv") for s, name in ((1, "good"), (2, "bad"))]
    real_run = batch.run_estimator

    def flaky(log, *args, **kwargs):
        if log.name == "bad":
            raise RuntimeError("boom")
        return real_run(log, *args, **kwargs)

    monkeypatch.setattr(batch, "run_estimator", flaky)
    monkeypatch.delenv("ARENALOC_DEBUG", raising=False)
    result = CliRunner().invoke(cli, ["run", str(paths[1]), str(paths[0]), "--json", "--no-write"])
    assert result.exit_code == 70
    entries = json.loads(result.stdout)
    assert [r["log"] for r in entries] == ["bad", "good"]
    assert entries[0]["internal"] is True and entries[0]["error"] == "RuntimeError: boom"
    assert f"arenaloc: internal error: {paths[1]}: RuntimeError: boom" in result.stderr


def test_calibrate_a_log_without_turns_prints_what_it_cannot_tell(tmp_path):
    """No turns: the gyro axis score and scale are unknown (NaN in the summary); the text says so."""
    log = tmp_path / "straight.csv"
    simulated_log(log, seed=3)
    proc = arenaloc("calibrate", str(log), "-o", str(tmp_path / "p.toml"))
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr
    assert "(corr n/a)" in proc.stdout and "scale - (not calibrated" in proc.stdout
    assert (tmp_path / "p.toml").is_file()


def test_calibrate_json_prints_the_figures_as_text_on_stderr(tmp_path):
    """`calibrate --json`: the JSON alone on stdout, the human-readable figures on stderr, as every
    command's --json (it had printed nothing but the profile's path there)."""
    log = tmp_path / "straight.csv"
    simulated_log(log, seed=3)
    proc = arenaloc("calibrate", str(log), "-o", str(tmp_path / "p.toml"), "--json")
    assert "gyro" in json.loads(proc.stdout)
    assert "gyro:  yaw = " in proc.stderr and "accel: gravity = " in proc.stderr


def test_option_values_that_look_like_options_are_refused(tmp_path):
    """`run LOG --report -o DIR` must not take `-o` as the report folder and DIR as a second log."""
    log = tmp_path / "straight.csv"
    simulated_log(log, seed=1)
    proc = arenaloc("run", str(log), "--report", "-o", str(tmp_path / "out"), check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [
        f"arenaloc: error: option --report needs a value, got the option '-o' (a file or folder whose name "
        f"starts with '-': write ./-o)"]
    assert not (tmp_path / "-o").exists()
    # A negative number is a value, not an option.
    proc = arenaloc("run", str(log), "--init", "-0.5,-0.9,0", "--no-write", "--json")
    assert json.loads(proc.stdout)[0]["init"] == "pose"


def test_simulate_with_holes(tmp_path):
    proc = arenaloc("simulate", "circuit", "--holes", "-o", str(tmp_path / "h.csv"))
    assert (tmp_path / "h.csv").is_file() and "rows" in proc.stdout


def test_calibrate_without_ground_truth_says_what_it_did_not_calibrate(tmp_path):
    """No ground truth: the gyro axis comes from the turning seen (radians, not a correlation), and the
    sections that need ground truth say "not calibrated" instead of vanishing."""
    import dataclasses

    from arenaloc.io.csv import write_csv_log
    from arenaloc.simulation import simulate

    paths = [write_csv_log(dataclasses.replace(simulate(s, seed=1), ground_truth=None), tmp_path / f"{s}.csv")
             for s in ("spin", "still")]
    proc = arenaloc("calibrate", *map(str, paths), "-o", str(tmp_path / "p.toml"))
    assert "corr" not in proc.stdout.splitlines()[1] + "".join(ln for ln in proc.stdout.splitlines() if "gyro:" in ln)
    gyro = next(ln for ln in proc.stdout.splitlines() if ln.startswith("gyro:  yaw"))
    assert "turned" in gyro and "rad" in gyro and "no ground truth" in gyro
    assert "mag:   not calibrated" in proc.stdout and "ToF:   not calibrated" in proc.stdout


def test_run_help_documents_smooth():
    out = " ".join(arenaloc("run", "--help").stdout.split())
    assert "--smooth" in out and "<log>_smoothed.mat" in out and "not with --stream" in out


@needs_data
def test_run_smooth_on_a_real_log_writes_reads_back_and_reports(tmp_path):
    """`run task1_1 --smooth --json`: the three smoothed files, a `smoothed` object whose RMSE is below the
    filter's, the filter's keys as without --smooth; `arenaloc report` reads the smoothed .mat back."""
    from arenaloc.io.estimates import read_estimate_mat

    out = tmp_path / "out"
    plain = json.loads(arenaloc("run", str(log_path("task1_1")), "--json", "--no-write").stdout)[0]
    proc = arenaloc("run", str(log_path("task1_1")), "--smooth", "--json", "-o", str(out))
    (d,) = json.loads(proc.stdout)
    assert list(d) == list(plain) + ["smoothed"]
    assert d["position_rmse_m"] == pytest.approx(plain["position_rmse_m"], abs=1e-12)
    s = d["smoothed"]
    assert list(s) == ["position_rmse_m", "yaw_rmse_deg", "max_position_error_m", "final_position_error_m",
                       "path_length_m", "runtime_s"]
    assert s["position_rmse_m"] < 0.8 * d["position_rmse_m"]
    assert s["runtime_s"] > 0 and 2.5 < s["path_length_m"] < 3.5  # task1_1 drives about 3 m
    assert all((out / f"task1_1_smoothed.{ext}").is_file() for ext in ("mat", "csv", "tum"))
    assert "  smoothed" in proc.stderr  # its row in the table, under the filter's
    est = read_estimate_mat(out / "task1_1_smoothed.mat")
    assert est.X.shape == (d["samples"], 8) and est.P is not None and est.P.shape == (d["samples"], 8, 8)
    rep = tmp_path / "rep"
    arenaloc("report", str(log_path("task1_1")), "--estimates", str(out), "-o", str(rep))
    index = (rep / "index.html").read_text()
    assert "task1_1 (smoothed)" in index and f"{s['position_rmse_m']:.4f}" in index
    assert "<td class='l'>smoothed</td>" in (rep / "task1_1.html").read_text()


def _main_in_child(argv: list[str], prelude: str = "", cwd=None) -> subprocess.CompletedProcess:  # noqa: ANN001
    """``arenaloc ARGV`` through ``main()`` in a child Python that runs ``prelude`` first and, after
    ``main`` exits, says on stdout's last line whether numba was ever imported."""
    code = (f"import sys\n{prelude}\nfrom arenaloc.cli import main\nsys.argv = ['arenaloc'] + {argv!r}\n"
            "try:\n    main()\nfinally:\n    print('numba imported:', 'numba' in sys.modules)\n")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=cwd)


def test_run_on_missing_logs_answers_without_importing_the_filter(tmp_path):
    proc = _main_in_child(["run", "missing.mat", "other.csv", "--json"], cwd=tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == ["arenaloc: error: missing.mat: no such file",
                                        "arenaloc: error: other.csv: no such file"]
    lines = proc.stdout.splitlines()
    assert [e["error"] for e in json.loads(lines[0])] == ["missing.mat: no such file", "other.csv: no such file"]
    assert lines[-1] == "numba imported: False"


def test_live_record_over_a_foreign_file_answers_without_importing_the_filter(tmp_path):
    """live's checks, --record's files among them, come before the source is opened and import no
    compiled code (the recording's estimate writer had pulled in the filter and numba, a second
    in which a UDP robot's lines are lost)."""
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "recording.csv").write_text("mine\n")
    proc = _main_in_child(["live", "--source", "-", "--record", str(tmp_path / "rec")], cwd=tmp_path)
    assert proc.returncode == 2
    assert "recording.csv: is not arenaloc's own earlier live recording" in proc.stderr
    assert proc.stdout.splitlines()[-1] == "numba imported: False"
    assert (tmp_path / "rec" / "recording.csv").read_text() == "mine\n"


@pytest.mark.parametrize("option", ["--mcap", "--rosbag"])
def test_ros_outputs_without_the_ros_extra_are_refused_before_any_work(tmp_path, option):
    log = simulated_log(tmp_path / "sim.csv")
    out = tmp_path / "out"
    # `import rosbags` raises ImportError, as without the extra installed.
    proc = _main_in_child(["run", str(log), option, str(tmp_path / "ros.mcap"), "-o", str(out)],
                          prelude="sys.modules['rosbags'] = None", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == f"arenaloc: error: {option} needs the 'rosbags' package: pip install 'arenaloc[ros]'"
    assert proc.stdout.splitlines() == ["numba imported: False"]  # no table, no work
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["sim.csv"]


def _tree(folder) -> dict:  # noqa: ANN001 - Path
    """Every file under ``folder`` and its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("case", ["second input", "smoothed input", "rosbag over a folder", "rosbag over a file",
                                  "rosbag over the input bag", "mcap over the input", "mcap over a device"])
def test_no_output_replaces_what_arenaloc_did_not_write(tmp_path, case):
    log = simulated_log(tmp_path / "t.csv")
    args = ["run", str(log), "-o", str(tmp_path)]
    if case == "second input":
        (tmp_path / "t_estimated.csv").write_bytes(log.read_bytes())
        args = ["run", str(log), str(tmp_path / "t_estimated.csv"), "-o", str(tmp_path)]
    elif case == "smoothed input":
        (tmp_path / "t_smoothed.csv").write_bytes(log.read_bytes())
        args = ["run", str(tmp_path / "t_smoothed.csv"), str(log), "--smooth", "-o", str(tmp_path)]
    elif case == "rosbag over a folder":
        (tmp_path / "mine").mkdir()
        (tmp_path / "mine" / "thesis.tex").write_text("years of work")
        args += ["--rosbag", str(tmp_path / "mine")]
    elif case == "rosbag over a file":
        (tmp_path / "notes.txt").write_text("keep me")
        args += ["--rosbag", str(tmp_path / "notes.txt")]
    elif case == "rosbag over the input bag":
        from arenaloc.io import load_log
        from arenaloc.io.rosbag import write_bag

        bag = write_bag(load_log(log), tmp_path / "inbag", None)
        (bag / "metadata.yaml").write_text((bag / "metadata.yaml").read_text().replace("written_by: arenaloc", ""))
        args = ["run", str(bag), "--no-write", "--rosbag", str(bag)]
    elif case == "mcap over the input":
        from arenaloc.io import load_log
        from arenaloc.io.rosbag import write_bag

        mcap = write_bag(load_log(log), tmp_path / "in.mcap", None, storage="mcap-file")
        args = ["run", str(mcap), "--no-write", "--mcap", str(mcap)]
    else:
        args = ["run", str(log), "--no-write", "--mcap", "/dev/null"]
    before = _tree(tmp_path)
    proc = arenaloc(*args, check=False)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("arenaloc: error: ") and "not replaced" in proc.stderr
    assert proc.stdout == ""
    assert _tree(tmp_path) == before  # nothing written, nothing replaced


def test_a_second_run_replaces_its_own_earlier_bag_and_mcap(tmp_path):
    log = simulated_log(tmp_path / "t.csv")
    for _ in range(2):
        arenaloc("run", str(log), "--no-write", "--rosbag", str(tmp_path / "bag"), "--mcap", str(tmp_path / "t.mcap"))
    assert (tmp_path / "bag" / "metadata.yaml").exists() and (tmp_path / "t.mcap").stat().st_size > 1000


def test_a_log_pickles_for_a_process_pool_and_comes_back_frozen(tmp_path):
    import pickle

    from arenaloc.io import load_log

    log = load_log(simulated_log(tmp_path / "t.csv"))
    back = pickle.loads(pickle.dumps(log))  # was: cannot pickle 'mappingproxy' object
    assert back.name == log.name and list(back.streams) == list(log.streams) and dict(back.meta) == dict(log.meta)
    assert (back.t_s == log.t_s).all() and not back.t_s.flags.writeable
    with pytest.raises(TypeError):
        back.streams["x"] = None  # still read-only


def test_two_logs_with_jobs_and_a_report(tmp_path):
    a, b = simulated_log(tmp_path / "a.csv", seed=1), simulated_log(tmp_path / "b.csv", seed=2)
    proc = arenaloc("run", str(a), str(b), "--jobs", "2", "--no-write", "--report", str(tmp_path / "rep"), check=False)
    assert proc.returncode == 0, proc.stderr  # was exit 70: cannot pickle 'mappingproxy'
    assert "internal error" not in proc.stderr and any((tmp_path / "rep").rglob("*.html"))


@pytest.mark.parametrize("scale", [1e3, 1e300])
def test_ground_truth_in_another_unit_is_named_not_an_internal_error(tmp_path, scale):
    log = simulated_log(tmp_path / "t.csv")
    bad = tmp_path / "mm.csv"
    _scaled_columns(log, bad, ("gt.x_m", "gt.y_m", "gt.z_m"), scale)
    proc = arenaloc("run", str(bad), "--no-write", check=False)  # --init gt: was exit 70
    assert proc.returncode == 2 and "internal error" not in proc.stderr, proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("arenaloc: error: ") and "millimetres?" in proc.stderr
    proc = arenaloc("run", str(bad), "--no-write", "--init", "blind", check=False)  # ran, silently 696 m off
    assert "ground-truth rows lie outside the arena" in proc.stderr and "millimetres?" in proc.stderr, proc.stderr


def test_a_ground_truth_start_inside_an_obstacle_is_named(tmp_path):
    """A map whose obstacle covers where ground truth starts: --init gt is one error naming the map
    (it ran 0.9 m off, kept out of the obstacle, and blamed ground truth); --init blind still runs."""
    log = simulated_log(tmp_path / "t.csv")
    from arenaloc.io import load_log

    gt = load_log(log).ground_truth
    i = gt.start_row()
    x, y = gt.position_m[i, 0], gt.position_m[i, 1]
    config = tmp_path / "obstacle.toml"
    config.write_text("[arena]\noutline = [[-1.2, -1.2], [1.2, -1.2], [1.2, 1.2], [-1.2, 1.2]]\n"
                      f"obstacles = [[[{x - 0.1}, {y - 0.1}], [{x + 0.1}, {y - 0.1}], [{x + 0.1}, {y + 0.1}], "
                      f"[{x - 0.1}, {y + 0.1}]]]\n")
    proc = arenaloc("run", str(log), "--config", str(config), "--no-write", check=False)
    assert proc.returncode == 2 and "inside an obstacle" in proc.stderr and "internal error" not in proc.stderr, \
        proc.stderr


def _scaled_columns(src, dst, columns, factor):  # noqa: ANN001, ANN202 - Paths, column names, number
    lines = src.read_text().splitlines(keepends=True)
    k = next(i for i, line in enumerate(lines) if line.startswith("time_s"))
    header = lines[k].strip().split(",")
    idx = [header.index(c) for c in columns]
    out = lines[:k + 1]
    for line in lines[k + 1:]:
        cells = line.rstrip("\n").split(",")
        for c in idx:
            if cells[c]:
                cells[c] = repr(float(cells[c]) * factor)
        out.append(",".join(cells) + "\n")
    dst.write_text("".join(out))
    return dst


def test_an_accelerometer_in_g_is_named_and_its_unit_mapping_runs(tmp_path):
    log = simulated_log(tmp_path / "t.csv")
    cols = ["accel.x_mps2", "accel.y_mps2", "accel.z_mps2"]
    in_g = _scaled_columns(log, tmp_path / "g.csv", cols, 1 / 9.80665)
    proc = arenaloc("run", str(in_g), "--no-write", check=False)  # was: exit 0, 1.3 m off
    assert proc.returncode == 2 and "it is in g, not m/s^2" in proc.stderr, proc.stderr
    cfg = tmp_path / "g.toml"
    cfg.write_text(f'[input.streams.accel]\ncolumns = {json.dumps(cols)}\nunit = "g"\n')
    proc = arenaloc("run", str(in_g), "--no-write", "--config", str(cfg), "--json", check=False)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)[0]["position_rmse_m"] < 0.05


def test_an_accelerometer_forward_axis_equal_to_its_left_axis_is_refused(tmp_path):
    cfg = tmp_path / "ax.toml"
    cfg.write_text("[accel]\nforward_axis = 1\nleft_axis = 1\n")
    proc = arenaloc("run", "whatever.mat", "--config", str(cfg), check=False)
    assert proc.returncode == 2 and "forward_axis and left_axis are both column 1" in proc.stderr, proc.stderr


def test_a_stuck_rangefinder_and_a_missing_accelerometer_are_warned(tmp_path):
    log = simulated_log(tmp_path / "t.csv")
    stuck = _scaled_columns(log, tmp_path / "stuck.csv", ["tof2.range_m"], 0.0)
    proc = arenaloc("run", str(stuck), "--no-write", check=False)
    assert "tof2 reads 0 m in all of its" in proc.stderr, proc.stderr
    no_accel = _scaled_columns(log, tmp_path / "noacc.csv", [], 1.0)
    text = no_accel.read_text().splitlines(keepends=True)
    k = next(i for i, line in enumerate(text) if line.startswith("time_s"))
    header = text[k].strip().split(",")
    drop = [header.index(c) for c in ("accel.x_mps2", "accel.y_mps2", "accel.z_mps2")]
    no_accel.write_text("".join(text[:k]) + "".join(
        ",".join(c for j, c in enumerate(line.rstrip("\n").split(",")) if j not in drop) + "\n" for line in text[k:]))
    proc = arenaloc("run", str(no_accel), "--no-write", check=False)
    assert "no accelerometer readings" in proc.stderr, proc.stderr


def test_an_init_typo_lists_every_choice():
    proc = arenaloc("run", "x.mat", "--init", "gtt", check=False)
    assert proc.returncode == 2 and "expected gt, blind, global or X,Y,YAW" in proc.stderr, proc.stderr


@pytest.mark.parametrize("factor, said", [(1000.0, "clock_s is in ms, not seconds"),
                                          (2.0, "which no unit (s, ms, us, ns, min, ticks) explains: unusable")])
def test_a_csv_clock_in_another_unit_or_at_another_rate_is_named(tmp_path, factor, said):
    """clock_s in ms gave 1.46 m RMSE and 95 deg without a word; it is rescaled (or, at a rate no
    unit explains, left for the row clock) with one warning."""
    log = simulated_log(tmp_path / "t.csv")
    bad = _scaled_columns(log, tmp_path / "clock.csv", ["clock_s"], factor)
    proc = arenaloc("run", str(bad), "--no-write", "--json", check=False)
    assert proc.returncode == 0 and said in proc.stderr, proc.stderr
    assert json.loads(proc.stdout)[0]["position_rmse_m"] < 0.05
