"""Nothing lost: outputs are renamed into place whole, failures name the output, workers die with their parent.

Issue 19 found a CSV of 49,522 of 233,963 rows after a kill, a valid .mat replaced by an
unreadable one on a full disk (the error naming the input), interleaved CSVs from two runs into
one folder, and ``--jobs`` workers writing files after their parent was killed.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from arenaloc.io.atomic import (OutputError, OutputKind, atomic_folder, atomic_output, output_file, output_folder,
                                write_text_atomic)

from .conftest import arenaloc, log_path, needs_data

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc for child processes")

#: Kinds whose earlier output is anything, and nothing (what a test of the writing itself needs).
ANYTHING = OutputKind("test output", lambda _: True)
NOTHING = OutputKind("test output", lambda _: False)


def _own_estimates(out: Path, stem: str, text: str) -> dict[str, Path]:
    """``<stem>_estimated.mat/.csv/.tum`` that arenaloc recognises as its own earlier estimates,
    each holding ``text`` (the MAT file in a variable): what a second run may replace."""
    import scipy.io

    from arenaloc.estimator.state import STATE_NAMES
    from arenaloc.io.estimates import TUM_HEADER, estimate_csv_header

    files = {ext: out / f"{stem}_estimated.{ext}" for ext in ("mat", "csv", "tum")}
    scipy.io.savemat(files["mat"], {"t": [[0.0]], "state_names": list(STATE_NAMES), "frame_yaw_offset_rad": 0.0,
                                    "X_Est": [[0.0] * 8], "note": text})
    files["csv"].write_text(f"{estimate_csv_header(True)}\n{text}\n")
    files["tum"].write_text(f"{TUM_HEADER}\n{text}\n")
    return files


def _leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if ".tmp" in p.name]


def test_write_replaces_whole_and_keeps_permissions(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    write_text_atomic(target, "new", ANYTHING)
    assert target.read_text() == "new"
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask
    assert not _leftovers(tmp_path)


@pytest.mark.parametrize("error", [OSError(errno.ENOSPC, "No space left on device"), KeyboardInterrupt()])
def test_failed_write_keeps_the_previous_file(tmp_path, error):
    target = tmp_path / "est.csv"
    target.write_text("previous, complete")

    def torn_writer(tmp: Path) -> None:
        tmp.write_text("half of the new")
        raise error

    expected = OutputError if isinstance(error, OSError) else KeyboardInterrupt
    with pytest.raises(expected) as info:
        with atomic_output(target, ANYTHING) as tmp:
            torn_writer(tmp)
    if expected is OutputError:
        assert str(target) in str(info.value) and "No space left on device" in str(info.value)
    assert target.read_text() == "previous, complete"
    assert not _leftovers(tmp_path)


@pytest.mark.parametrize("error", [OSError(errno.ENOSPC, "No space left on device"), KeyboardInterrupt()])
def test_failed_folder_write_keeps_the_previous_folder(tmp_path, error):
    """A bag directory is replaced only by a complete one; a failed write leaves the old one and no temp."""
    target = tmp_path / "run.bag"
    target.mkdir()
    (target / "metadata.yaml").write_text("old")
    expected = OutputError if isinstance(error, OSError) else KeyboardInterrupt
    with pytest.raises(expected):
        with atomic_folder(target, ANYTHING) as new:
            new.mkdir()
            (new / "metadata.yaml").write_text("half")
            raise error
    assert [p.name for p in target.iterdir()] == ["metadata.yaml"] and (target / "metadata.yaml").read_text() == "old"
    assert not _leftovers(tmp_path)
    with atomic_folder(target, ANYTHING) as new:
        new.mkdir()
        (new / "metadata.yaml").write_text("new")
        (new / "run_0.db3").write_text("data")
    assert sorted(p.name for p in target.iterdir()) == ["metadata.yaml", "run_0.db3"]
    assert (target / "metadata.yaml").read_text() == "new"
    assert not _leftovers(tmp_path)


def test_bag_outputs_replace_the_previous_one_whole(tmp_path):
    """Writing a bag or an MCAP file where one exists replaces it, and leaves no temporary beside it."""
    pytest.importorskip("rosbags")
    from arenaloc.config import default_config
    from arenaloc.io import load_log
    from arenaloc.io.rosbag import write_bag
    from arenaloc.simulation import simulate

    config = default_config()
    short, long = simulate("still", seed=0, duration_s=2.0), simulate("still", seed=1, duration_s=4.0)
    for name, storage in (("a", "sqlite3"), ("b.mcap", "mcap-file")):
        write_bag(short, tmp_path / name, config, storage=storage)
        write_bag(long, tmp_path / name, config, storage=storage)
        back = load_log(tmp_path / name, config)
        assert back.streams["gyro"].n_readings == long.streams["gyro"].n_readings
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b.mcap"]


def test_unwritable_targets_name_the_output(tmp_path):
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        output_folder(tmp_path / "a_file")
    with pytest.raises(OutputError, match="is a folder, not a file"):
        output_file(tmp_path, ANYTHING)
    with pytest.raises(OutputError, match=f"{tmp_path / 'a_file' / 'x.toml'}"):
        write_text_atomic(tmp_path / "a_file" / "x.toml", "x", ANYTHING)
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(OutputError, match="Permission denied"):
            write_text_atomic(ro / "x.txt", "x", ANYTHING)


@needs_data
def test_file_size_limit_keeps_the_previous_estimate_and_names_it(tmp_path):
    """A full disk, as the kernel's file-size limit gives it (EFBIG; Python ignores SIGXFSZ)."""
    import resource

    out = tmp_path / "o"
    out.mkdir()
    mat = _own_estimates(out, "task1_1", "previous complete file")["mat"]
    previous = mat.read_bytes()
    limit = 200_000  # the .mat needs 1.2 MB

    def small_files() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    # Compile (and cache) the filter first: numba's cache files are outputs too, and on a fresh
    # clone their first write would meet the limit before the estimate's does.
    arenaloc("run", str(log_path("task1_1")), "--no-write", "--json")
    proc = subprocess.run([sys.executable, "-m", "arenaloc", "run", str(log_path("task1_1")), "-o", str(out), "--json"],
                          capture_output=True, text=True, timeout=600, preexec_fn=small_files)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("arenaloc: error")]
    assert len(errors) == 1 and str(mat) in errors[0] and "File too large" in errors[0], proc.stderr
    assert mat.read_bytes() == previous
    assert not _leftovers(out)


@needs_data
def test_report_failure_still_prints_the_json(tmp_path):
    (tmp_path / "report_is_a_file").write_text("x")
    proc = arenaloc("run", str(log_path("task1_1")), "--no-write", "--json", "--report",
                    str(tmp_path / "report_is_a_file"), check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"arenaloc: error: {tmp_path / 'report_is_a_file'}: is a file, not a folder" in proc.stderr
    import json

    assert json.loads(proc.stdout)[0]["log"] == "task1_1"


@needs_data
@pytest.mark.parametrize("command", ["run", "calibrate", "tune"])
def test_file_valued_output_is_an_error_naming_it(tmp_path, command):
    target = tmp_path / "plain_file"
    target.write_text("x")
    if command != "run":
        target = tmp_path  # a folder where the profile or tuned config file should go
    proc = arenaloc(command, str(log_path("task1_1")), "-o", str(target), check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"arenaloc: error: {target}: is a " in proc.stderr


def _mk(tmp_path: Path, name: str) -> Path:
    import scipy.io

    from arenaloc.io import load_log
    from arenaloc.io.simulink import plain_signals

    folder = tmp_path / name
    folder.mkdir()
    path = folder / "task.mat"
    scipy.io.savemat(path, {"out": plain_signals(load_log(log_path("task1_1")))})
    return path


@needs_data
def test_same_stem_logs_are_refused(tmp_path):
    a, b = _mk(tmp_path, "a"), _mk(tmp_path, "b")
    proc = arenaloc("run", str(a), str(b), "-o", str(tmp_path / "o"), check=False)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert f"{a} and {b}: these logs would all write task_estimated.mat/.csv/.tum" in proc.stderr
    assert not (tmp_path / "o" / "task_estimated.mat").exists()  # refused before any ran
    csv = tmp_path / "a" / "task.csv"
    csv.write_text("time_s\n0\n")
    proc = arenaloc("run", str(a), str(csv), "--no-write", "--report", str(tmp_path / "r"), check=False)
    assert proc.returncode == 2 and "would all write task.html" in proc.stderr
    proc = arenaloc("run", str(a), str(b), "--no-write", "--json", check=False)  # nothing written: fine
    assert proc.returncode == 0, proc.stderr


def _wait_for(predicate, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.02)
    return False


@needs_data
def test_kill_9_mid_write_leaves_the_previous_files(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    old = _own_estimates(out, "task2_1", "previous run")
    previous = {ext: p.read_bytes() for ext, p in old.items()}
    proc = subprocess.Popen([sys.executable, "-m", "arenaloc", "run", str(log_path("task2_1")), "-o", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert _wait_for(lambda: _leftovers(out), 300), "no temporary file appeared"
        proc.kill()
    finally:
        proc.wait(timeout=60)
    # The target is whole: the old content (or, had the rename been reached, the complete new file).
    for ext, p in old.items():
        assert p.read_bytes() == previous[ext] or p.stat().st_size > 100_000  # (a new .mat is binary)


@needs_data
def test_concurrent_runs_into_one_folder_never_interleave(tmp_path):
    """Two runs with different starts write one CSV: it is one run's file or the other's, whole."""
    log = str(log_path("task2_1"))
    inits = ("gt", "0.0,-0.9,-90")
    refs = []
    for i, init in enumerate(inits):
        arenaloc("run", log, "--init", init, "-o", str(tmp_path / f"ref{i}"))
        refs.append((tmp_path / f"ref{i}" / "task2_1_estimated.csv").read_bytes())
    assert refs[0] != refs[1]
    shared = tmp_path / "shared"
    procs = [subprocess.Popen([sys.executable, "-m", "arenaloc", "run", log, "--init", init, "-o", str(shared)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for init in inits]
    for p in procs:
        assert p.wait(timeout=600) == 0, p.stderr.read()
    assert (shared / "task2_1_estimated.csv").read_bytes() in refs
    assert not _leftovers(shared)


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@linux_only
@needs_data
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_jobs_workers_die_with_their_parent(tmp_path, sig):
    out = tmp_path / "o"
    logs = [str(log_path(n)) for n in ("task2_1", "task2_2", "task2_3", "task1_1", "task1_2")]
    parent = subprocess.Popen([sys.executable, "-m", "arenaloc", "run", *logs, "--jobs", "2", "-o", str(out)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        # The workers: spawned children that run Python (not the resource tracker, which exits by itself).
        assert _wait_for(lambda: len(_children(parent.pid)) >= 2, 120), "no workers started"
        time.sleep(1.0)
        workers = _children(parent.pid)
        parent.send_signal(sig)
        parent.wait(timeout=60)
        assert _wait_for(lambda: not any(_alive(w) for w in workers), 20), \
            f"workers still running after the parent's {sig.name}"
    finally:
        if parent.poll() is None:
            parent.kill()
    if sig == signal.SIGTERM:
        assert parent.returncode == 143 and "Traceback" not in parent.stderr.read().decode()
    written = sorted(p.name for p in out.iterdir()) if out.exists() else []
    time.sleep(1.0)
    assert (sorted(p.name for p in out.iterdir()) if out.exists() else []) == written  # nothing after death
    assert not [p for p in written if ".tmp" in p]  # the workers removed their temporary files


def test_second_tune_of_a_study_is_refused(tmp_path):
    """Two tune processes on one study killed each other's live trials (UpdateFinishedTrialError)."""
    pytest.importorskip("optuna")
    from arenaloc.errors import ArenalocError
    from arenaloc.tuning.study import study_lock

    storage = f"sqlite:///{tmp_path / 'tune.db'}"
    with study_lock(storage, "s"):
        with pytest.raises(ArenalocError, match="is being tuned by another process"):
            # The lock is per open file description: a second holder in this process is refused as
            # a second process would be.
            with study_lock(storage, "s"):
                pass
        with study_lock(storage, "other"):  # another study of the same storage is free
            pass
    with study_lock(storage, "s"):  # released with its holder
        pass


@pytest.mark.slow
@needs_data
def test_two_tune_processes_on_one_new_storage(tmp_path):
    """Two new studies created at once in one new SQLite file raced (IntegrityError on alembic_version)."""
    pytest.importorskip("optuna")
    storage = f"sqlite:///{tmp_path / 'tune.db'}"
    procs = [subprocess.Popen([sys.executable, "-m", "arenaloc", "tune", str(log_path("task1_1")), "--trials", "1",
                               "--storage", storage, "--study", name, "-o", str(tmp_path / f"{name}.toml")],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for name in ("a", "b")]
    for p in procs:
        assert p.wait(timeout=900) == 0, p.stderr.read()
    assert (tmp_path / "a.toml").exists() and (tmp_path / "b.toml").exists()


def test_a_folder_output_never_replaces_a_file_or_a_foreign_folder(tmp_path):
    from arenaloc.io.atomic import replaceable_folder

    (tmp_path / "file").write_text("mine")
    (tmp_path / "folder").mkdir()
    (tmp_path / "folder" / "thesis.tex").write_text("mine")
    for path in (tmp_path / "file", tmp_path / "folder"):
        with pytest.raises(OutputError, match="not replaced"):
            with atomic_folder(path, NOTHING) as new:
                new.mkdir()
    assert (tmp_path / "file").read_text() == "mine" and (tmp_path / "folder" / "thesis.tex").read_text() == "mine"
    (tmp_path / "empty").mkdir()
    assert replaceable_folder(tmp_path / "empty", NOTHING) == tmp_path / "empty"


# --- only arenaloc's own earlier output is replaced (issue 29) -------------------------------------

def _tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` and its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _sim_csv(path: Path, scenario: str = "straight", duration_s: float | None = None) -> Path:
    """A simulated log, written in this process (an input, not the command under test)."""
    from arenaloc.pipeline import simulate_log

    simulate_log(scenario, path, seed=1, duration_s=duration_s)
    return path


def _plain_mat_log(path: Path) -> bytes:
    """A MAT log with no arenaloc mark (as a real log converted with scipy, or an older simulation)."""
    import scipy.io

    from arenaloc.io.simulink import plain_signals
    from arenaloc.simulation import simulate

    scipy.io.savemat(path, {"out": plain_signals(simulate("still", seed=0, duration_s=2.0))})
    return path.read_bytes()


#: A command and the file of someone's it must not replace: (arguments, the file, its content).
#: ``{t}`` is the test's folder, ``{log}`` a simulated log in it.
FOREIGN = {
    "run: notes under the estimate CSV's name": (["run", "{log}", "-o", "{t}/E"], "E/t_estimated.csv", b"my notes\n"),
    "run: the TUM file": (["run", "{log}", "-o", "{t}/E"], "E/t_estimated.tum", b"x\n"),
    "run: the MAT file": (["run", "{log}", "-o", "{t}/E"], "E/t_estimated.mat", b"MATLAB 5.0 of mine\n"),
    "run: the ground truth's TUM file": (["run", "{log}", "-o", "{t}/E"], "E/t_groundtruth.tum", b"mine\n"),
    "run --stream: the CSV": (["run", "{log}", "--stream", "-o", "{t}/E"], "E/t_estimated.csv", b"mine\n"),
    "run --smooth: the smoothed TUM": (["run", "{log}", "--smooth", "-o", "{t}/E"], "E/t_smoothed.tum", b"mine\n"),
    "run --report: someone's site": (["run", "{log}", "--no-write", "--report", "{t}/rep"], "rep/index.html",
                                     b"<p>my site</p>\n"),
    "run --report: a page's name": (["run", "{log}", "--no-write", "--report", "{t}/rep"], "rep/t.html", b"<p>mine</p>"),
    "report: someone's site": (["report", "{log}", "--estimates", "{t}/E", "-o", "{t}/rep"], "rep/index.html", b"<p></p>"),
    "simulate: a real log": (["simulate", "still", "--duration", "2", "-o", "{t}/s.mat"], "s.mat", None),
    "simulate: a recording": (["simulate", "still", "--duration", "2", "-o", "{t}/s.csv"], "s.csv",
                              b"# arenaloc log recording (live recording)\ntime_s\n0\n"),
    "simulate: a log arenaloc converted": (["simulate", "still", "--duration", "2", "-o", "{t}/s.csv"], "s.csv",
                                           b"# arenaloc log task1_1\ntime_s\n0\n"),
    "simulate: its default name": (["simulate", "still", "--duration", "2"], "sim_still_s0.csv", b"mine\n"),
    "demo: someone's site": (["demo", "--out", "{t}/d"], "d/report/index.html", b"<p>mine</p>"),
    "calibrate: a tuned config": (["calibrate", "{log}", "-o", "{t}/p.toml"], "p.toml",
                                  b"# arenaloc configuration tuned by `arenaloc tune` on 2026-01-01\n"),
    "calibrate: my profile": (["calibrate", "{log}", "-o", "{t}/p.toml"], "p.toml", b"mine\n"),
    "calibrate --report: a figure": (["calibrate", "{log}", "-o", "{t}/p.toml", "--report", "{t}/cr"], "cr/tof.png",
                                     b"\x89PNG\r\n\x1a\nmine"),
    "calibrate --report: the page": (["calibrate", "{log}", "-o", "{t}/p.toml", "--report", "{t}/cr"], "cr/index.html",
                                     b"<p>mine</p>"),
    "tune: a profile": (["tune", "{log}", "--trials", "1", "--storage", "memory", "-o", "{t}/tuned.toml"], "tuned.toml",
                        b"# arenaloc robot profile, written by `arenaloc calibrate` on 2026-01-01\n"),
    "tune --report: a figure": (["tune", "{log}", "--trials", "1", "--storage", "memory", "-o", "{t}/tuned.toml",
                                 "--report", "{t}/tr"], "tr/importance.png", b"mine"),
    "live --record: the recording": (["live", "--source", "-", "--status", "0", "--record", "{t}/rec"],
                                     "rec/recording.csv", b"mine\n"),
    "live --record: a journal": (["live", "--source", "-", "--status", "0", "--record", "{t}/rec"],
                                 "rec/estimates.partial.csv", b"mine\n"),
}


def _cli(*args: str, cwd: Path, input: str = "", check: bool = False):  # noqa: ANN202 - a CliResult or CompletedProcess
    """``arenaloc ARGS``: in this process, but ``live`` in a subprocess (it reads stdin's file descriptor)."""
    if args[0] != "live":
        return arenaloc(*args, check=check, cwd=cwd, input=input)
    return subprocess.run([sys.executable, "-m", "arenaloc", *args], input=input, capture_output=True, text=True,
                          timeout=600, cwd=cwd, check=check)


@pytest.mark.parametrize("case", list(FOREIGN))
def test_no_writer_replaces_a_file_arenaloc_did_not_write(tmp_path, case):
    """Each writer refuses, before any work, a path holding what is not its own earlier output:
    exit 2, one error line naming the path, every file as it was (nothing written either)."""
    if case.startswith("tune"):
        pytest.importorskip("optuna")
    args, name, content = FOREIGN[case]
    log = _sim_csv(tmp_path / "t.csv")
    if case.startswith("report"):  # the estimates it reads, so that only the refusal can stop it
        arenaloc("run", str(log), "-o", str(tmp_path / "E"))
    # A live run records what arrives: the log's lines, as a robot sends them.
    lines = arenaloc("send", str(log), "--to", "-", "--speed", "inf").stdout if case.startswith("live") else ""
    foreign = tmp_path / name
    foreign.parent.mkdir(parents=True, exist_ok=True)
    if content is None:
        content = _plain_mat_log(foreign)
    foreign.write_bytes(content)
    before = _tree(tmp_path)
    proc = _cli(*(a.format(t=tmp_path, log=log) for a in args), cwd=tmp_path, input=lines)
    assert proc.returncode == 2, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("arenaloc: error: ")]
    assert errors == [proc.stderr.splitlines()[-1]], proc.stderr
    assert str(foreign if name != "sim_still_s0.csv" else name) in errors[0], errors[0]
    assert "not replaced (remove it or choose another path)" in errors[0], errors[0]
    assert _tree(tmp_path) == before  # the foreign file untouched, nothing else written


def test_every_writer_replaces_its_own_earlier_output(tmp_path):
    """The same commands twice into the same paths: the second replaces what the first wrote."""
    log = _sim_csv(tmp_path / "t.csv")
    run = ["run", str(log), "-o", str(tmp_path / "E"), "--smooth", "--report", str(tmp_path / "rep")]
    for args in (run, run, ["run", str(log), "-o", str(tmp_path / "E"), "--stream"],
                 ["report", str(log), "--estimates", str(tmp_path / "E"), "-o", str(tmp_path / "rep")]):
        arenaloc(*args)
    assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == ["index.html", "t.html"]
    for out in ("s.mat", "s.csv", None):
        for _ in range(2):
            arenaloc("simulate", "still", "--duration", "2", *(["-o", str(tmp_path / out)] if out else []), cwd=tmp_path)
    assert (tmp_path / "sim_still_s0.csv").is_file()
    still = _sim_csv(tmp_path / "still.csv", "still", 5.0)
    for _ in range(2):
        arenaloc("calibrate", str(still), "-o", str(tmp_path / "p.toml"), "--report", str(tmp_path / "cr"))
    assert (tmp_path / "cr" / "allan.png").is_file()
    lines = arenaloc("send", str(log), "--to", "-", "--speed", "inf").stdout
    for _ in range(2):
        _cli("live", "--source", "-", "--status", "0", "--record", str(tmp_path / "rec"), cwd=tmp_path, input=lines,
             check=True)
    assert sorted(p.name for p in (tmp_path / "rec").iterdir()) == ["estimates.csv", "recording.csv"]


def test_tune_replaces_its_own_tuned_config_and_report(tmp_path):
    pytest.importorskip("optuna")
    log = _sim_csv(tmp_path / "t.csv")
    for _ in range(2):
        arenaloc("tune", str(log), "--trials", "1", "--storage", "memory", "-o", str(tmp_path / "tuned.toml"),
                 "--report", str(tmp_path / "tr"))
    assert (tmp_path / "tr" / "history.png").is_file()


def test_outputs_of_older_versions_are_still_recognised(tmp_path):
    """Files written before the marks: the TUM rows, the pages' first bytes, the CSV log's first line by
    its writer's names, matplotlib's figures beside a report page."""
    from arenaloc.io.estimates import TUM_TRAJECTORY
    from arenaloc.io.own import LIVE_RECORDING, REPORT_FIGURE, REPORT_PAGE, SIMULATED_LOG, log_origin

    old = {"t.tum": b"0.010000000 0.023148591 -0.933231950 0.000000000 0.000000000 0.000000000 -0.7 0.698478394\n",
           "index.html": b"<!doctype html><html><head><meta charset='utf-8'><title>arenaloc report</title><style>",
           "sim.csv": b"# arenaloc log sim_circuit_s0\ntime_s\n",
           "recording.csv": b"# arenaloc log recording\ntime_s\n"}
    for name, content in old.items():
        (tmp_path / name).write_bytes(content)
    assert not TUM_TRAJECTORY.is_own(tmp_path / "t.tum")  # "-0.7": not the 9 decimals arenaloc wrote
    (tmp_path / "t.tum").write_bytes(old["t.tum"].replace(b" -0.7 ", b" -0.700000000 "))
    assert TUM_TRAJECTORY.is_own(tmp_path / "t.tum") and REPORT_PAGE.is_own(tmp_path / "index.html")
    assert SIMULATED_LOG.is_own(tmp_path / "sim.csv") and not SIMULATED_LOG.is_own(tmp_path / "recording.csv")
    assert LIVE_RECORDING.is_own(tmp_path / "recording.csv") and not LIVE_RECORDING.is_own(tmp_path / "sim.csv")
    assert log_origin("arenaloc log task1_1") == "" and log_origin("my log") is None
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    Figure().savefig(tmp_path / "allan.png")  # matplotlib's own Software text, as older reports had
    assert REPORT_FIGURE.is_own(tmp_path / "allan.png")
    (tmp_path / "index.html").write_text("<p>my site</p>")
    assert not REPORT_FIGURE.is_own(tmp_path / "allan.png")  # beside someone's page it is someone's figure
