"""The command line: outputs, JSON, and one-line errors without tracebacks."""

from __future__ import annotations

import json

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
