"""Live localization: protocol, late readings, every source, recording, bad input (network on 127.0.0.1 only)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from arenaloc.config import default_config
from arenaloc.estimator.batch import apply_event, events_from_log, localize
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.history import Arrival, LateTolerantEstimator, Reading
from arenaloc.estimator.state import GYRO, TOF
from arenaloc.evaluation.metrics import accuracy
from arenaloc.live.loop import ListSink, LiveLocalizer, LiveOptions, run_live
from arenaloc.live.protocol import Invalid, Message, format_message, parse_line
from arenaloc.live.recording import Recorder
from arenaloc.live.rehearsal import rehearsal_from_log
from arenaloc.live.send import schedule, send_log
from arenaloc.live.sources import FdSource, LineFramer, ReplaySource, SerialSource, TcpSource, UdpSource

from .conftest import TASK_LOGS, arenaloc, log_path, needs_data, slow_except

SRC = str(Path(__file__).resolve().parents[1] / "src")
ENV = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
QUIET = LiveOptions(status_every_s=0)


@pytest.fixture(scope="module")
def config():
    return default_config()


@pytest.fixture(scope="module")
def task1(config):
    """task1_1, its `arenaloc run` estimate, filter-clock row times and rehearsal lines."""
    from arenaloc.io import load_log

    log = load_log(log_path("task1_1"))
    est = localize(log, config, "gt")
    rows_t = log.physical_time(log.t_s)
    lines = [format_message(m).encode("ascii") for m in rehearsal_from_log(log, config).messages]
    return log, est, rows_t, lines


def max_pose_difference(records: list[dict], est, rows_t: np.ndarray, n_times: int) -> float:
    """Largest difference between the last pose emitted at each reading time and `arenaloc run`'s
    estimate at the row with that time; every reading time must have a pose."""
    last = {r["t_s"]: r["state"] for r in records if r["type"] == "pose"}
    t = np.array(sorted(last))
    assert t.size == n_times
    rows = np.searchsorted(rows_t, t)
    assert np.array_equal(rows_t[rows], t), "a pose at a time that is no row of the log"
    d = np.array([last[x] for x in t]) - est.X[rows]
    d[:, 6] = np.mod(d[:, 6] + np.pi, 2 * np.pi) - np.pi
    return float(np.abs(d).max())


class UntilIdle:
    """A live source that ends once ``feeder`` (a thread) has finished and reads come back empty."""

    def __init__(self, source, feeder: threading.Thread) -> None:
        self.source, self.feeder, self.name, self._idle = source, feeder, source.name, 0

    def read(self, timeout_s: float):
        out = self.source.read(timeout_s)
        self._idle = self._idle + 1 if out == [] and not self.feeder.is_alive() else 0
        return None if self._idle >= 3 else out

    def close(self) -> None:
        self.source.close()


# --- protocol -----------------------------------------------------------------------------------

def test_protocol_round_trip_is_bit_exact():
    m = Message("tof2", 12.345678901234567, (0.1 + 0.2, float("nan"), 1e-300, 0.0))
    for checksum in (False, True):
        back = parse_line(format_message(m, with_checksum=checksum).rstrip("\n").encode())
        assert back.kind == m.kind and back.t_s == m.t_s
        assert back.values[0] == m.values[0] and np.isnan(back.values[1]) and back.values[2:] == m.values[2:]


@pytest.mark.parametrize("line, reason", [
    (b"\xff\xfe\x00garbage", Invalid.NOT_TEXT),
    (b"AL2,gyro,1.0,0,0,0", Invalid.BAD_VERSION),
    (b"gyro,1.0,0,0,0", Invalid.BAD_VERSION),
    (b"AL1,lidar,1.0,0", Invalid.UNKNOWN_KIND),
    (b"AL1,gyro,1.0,0,0", Invalid.FIELD_COUNT),
    (b"AL1,tof1,1.0,0.5,1", Invalid.FIELD_COUNT),
    (b"AL1", Invalid.FIELD_COUNT),
    (b"AL1,gyro,1.0,0,x,0", Invalid.NOT_A_NUMBER),
    (b"AL1,gyro,1_0,0,0,0", Invalid.NOT_A_NUMBER),  # Python's float() reads 10.0
    (b"AL1,gyro,1.0, 0,0,0", Invalid.NOT_A_NUMBER),
    (b"AL1,gyro,1.0,0,0,", Invalid.NOT_A_NUMBER),
    (b"AL1,gyro,nan,0,0,0", Invalid.BAD_TIME),
    (b"AL1,gyro,1.0,0,0,0*00", Invalid.BAD_CHECKSUM),
    (b"A" * 600, Invalid.TOO_LONG),
])
def test_protocol_names_why_a_line_is_invalid(line, reason):
    assert parse_line(line) is reason


def test_protocol_ignores_blank_and_comment_lines():
    assert parse_line(b"") is None and parse_line(b"  \r") is None and parse_line(b"# hello") is None


def test_framer_passes_a_garbage_burst_on_as_one_long_line_and_recovers():
    f = LineFramer()
    out = f.feed(b"AL1,gyro,1.0,0,0,0\n" + b"z" * 3000, 0.0)
    out += f.feed(b"z" * 3000 + b"\nAL1,gyro,2.0,0,0,0\n", 1.0)
    assert [parse_line(line) for _, line in out][1] is Invalid.TOO_LONG
    assert [parse_line(line).t_s for _, line in out if isinstance(parse_line(line), Message)] == [1.0, 2.0]
    assert len(out) == 3


# --- late readings --------------------------------------------------------------------------------

def test_snapshot_restore_gives_bit_identical_replay(config):
    est = Estimator(config, 0.0, (0.0, -0.9, -1.57))
    for k in range(5):
        est.update_gyro(0.01 * (k + 1), (0.1, 0.0, 0.0))
    snap = est.snapshot()
    est.update_tof(0.06, 0, 0.3, 5.0, 0.0)
    est.update_gyro(0.07, (0.2, 0.0, 0.0))
    first = (est.x.copy(), est.P.copy(), est.t_s)
    est.restore(snap)
    assert est.t_s == snap.t_s == 0.05
    with pytest.raises(ValueError):
        snap.x[0] = 1.0  # frozen
    est.update_tof(0.06, 0, 0.3, 5.0, 0.0)
    est.update_gyro(0.07, (0.2, 0.0, 0.0))
    assert np.array_equal(est.x, first[0]) and np.array_equal(est.P, first[1]) and est.t_s == first[2]


@pytest.fixture(scope="module")
def task2_events(config):
    from arenaloc.io import load_log

    log = load_log(log_path("task2_1"))
    return events_from_log(log, config)


def _reading(events, j: int) -> Reading:
    return Reading(float(events.t_s[j]), int(events.kind[j]), int(events.sensor[j]),
                   tuple(float(v) for v in events.values[j]))


@pytest.mark.slow
@needs_data
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(start=st.integers(0, 14000), seed=st.integers(0, 2**32 - 1), max_delay_s=st.floats(0.0, 0.3),
       shuffle_tof_only=st.booleans())
def test_any_arrival_order_within_history_gives_the_batch_estimate(config, task2_events, start, seed,
                                                                 max_delay_s, shuffle_tof_only):
    ev = task2_events
    # (task2_1 has 12,324 events since a disabled magnetometer contributes none.)
    j0 = min(start, len(ev) - 400)
    j1 = j0 + 400
    rng = np.random.default_rng(seed)
    x0 = (0.1, -0.5, 1.0)
    batch = Estimator(config, float(ev.t_s[j0]), x0)
    for j in range(j0, j1):
        apply_event(batch, ev, j)
    delay = rng.uniform(0.0, max_delay_s, j1 - j0)
    if shuffle_tof_only:
        delay[ev.kind[j0:j1] != TOF] = 0.0
    arrival = np.argsort(ev.t_s[j0:j1] + delay, kind="stable") + j0
    live = LateTolerantEstimator(Estimator(config, float(ev.t_s[j0]), x0), history_s=0.3)
    outcomes = [live.add(_reading(ev, int(j))) for j in arrival]
    assert not any(o.arrival is Arrival.TOO_LATE for o in outcomes)
    np.testing.assert_allclose(live.estimator.x, batch.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(live.estimator.P, batch.P, rtol=0, atol=1e-9)
    assert live.estimator.t_s == batch.t_s


def test_a_reading_older_than_history_is_rejected_as_too_late_and_changes_nothing(config):
    live = LateTolerantEstimator(Estimator(config, 0.0, (0.0, -0.9, -1.57)), history_s=0.1)
    for k in range(1, 30):
        assert live.add(Reading(0.01 * k, GYRO, 0, (0.1, 0.0, 0.0, np.nan))).arrival is Arrival.IN_ORDER
    before = live.estimator.snapshot()
    out = live.add(Reading(0.15, TOF, 0, (0.3, np.nan, 5.0, 0.0)))
    assert out.arrival is Arrival.TOO_LATE and out.arrival.value == "too late" and out.diagnostic is None
    assert np.array_equal(live.estimator.x, before.x) and np.array_equal(live.estimator.P, before.P)
    late = live.add(Reading(0.2, TOF, 0, (0.3, np.nan, 5.0, 0.0)))
    # Re-applied: the 9 gyro readings after it and the one at its own time (0.01 * 20), which
    # sorts before a range but is replayed too, so every reading at 0.2 s is applied again.
    assert late.arrival is Arrival.REWOUND and late.replayed == 10 and abs(late.lateness_s - 0.09) < 1e-12


def test_a_history_snapshot_restores_the_filter_and_the_readings_behind_it(config):
    """LateTolerantEstimator.snapshot/restore: after a restore, late and in-order readings added
    again give the very numbers and outcomes they gave the first time (a rewind replays the kept
    readings, so they must be back too, not only the filter's state)."""
    live = LateTolerantEstimator(Estimator(config, 0.0, (0.0, -0.9, -1.57)), history_s=0.2)
    for k in range(1, 100):
        live.add(Reading(0.01 * k, GYRO, 0, (0.1 * np.sin(k), 0.0, 0.0, np.nan)))
    snap = live.snapshot()
    later = [Reading(1.0, GYRO, 0, (0.2, 0.0, 0.0, np.nan)), Reading(0.93, TOF, 0, (0.3, np.nan, 5.0, 0.0)),
             Reading(0.955, TOF, 1, (0.7, np.nan, 5.0, 0.0))]
    # And enough in order to pass the history's periodic forget (every 64 appends): where it falls
    # is part of the state, so the number of readings kept after them must come out the same.
    later += [Reading(1.0 + 0.01 * k, GYRO, 0, (0.1, 0.0, 0.0, np.nan)) for k in range(1, 70)]

    def add_all():
        outcomes = [live.add(r) for r in later]
        return outcomes, live.estimator.x.copy(), live.estimator.P.copy(), len(live), live.newest_s

    first = add_all()
    assert [o.arrival for o in first[0][:3]] == [Arrival.IN_ORDER, Arrival.REWOUND, Arrival.REWOUND]
    live.restore(snap)
    assert len(live) == len(snap.readings) > 0 and live.newest_s == snap.newest_s == 0.01 * 99
    assert np.array_equal(live.estimator.x, snap.estimator.x)
    again = add_all()
    assert again[0] == first[0] and again[3:] == first[3:]
    assert np.array_equal(again[1], first[1]) and np.array_equal(again[2], first[2])


# --- every source gives `arenaloc run`'s estimates ----------------------------------------------

def _distinct_reading_times(config, log) -> int:
    return np.unique(events_from_log(log, config).t_s).size


@needs_data
@pytest.mark.parametrize("kind", ["pipe", "udp", "tcp", "serial", "replay"])
def test_every_source_gives_the_estimates_of_arenaloc_run(config, task1, kind):
    log, est, rows_t, lines = task1
    data = b"".join(line + b"\n" for line in lines)
    if kind == "pipe":
        r, w = os.pipe()
        feeder = threading.Thread(target=lambda: (_write_all(w, data), os.close(w)))
        source = FdSource(r, "pipe")
    elif kind == "serial":
        master, slave = os.openpty()
        source = SerialSource(os.ttyname(slave), 115200)
        feeder = threading.Thread(target=_write_all, args=(master, data))
    elif kind in ("udp", "tcp"):
        source = (UdpSource if kind == "udp" else TcpSource)("127.0.0.1", 0)
        speed = 10.0 if kind == "udp" else float("inf")  # UDP drops what the receive buffer cannot hold
        to = f"{kind}://127.0.0.1:{source.port}"
        feeder = threading.Thread(target=send_log, args=(log_path("task1_1"), to, config, speed))
    else:
        source, feeder = ReplaySource(log_path("task1_1"), float("inf"), config), None
    sink = ListSink()
    if feeder is not None:
        feeder.start()
        source = UntilIdle(source, feeder)
    summary = run_live(source, config, QUIET, [sink])
    if feeder is not None:
        feeder.join(10)
    if kind == "pipe":
        os.close(r)
    if kind == "serial":
        os.close(master), os.close(slave)
    assert summary.lines == len(lines) and not summary.invalid and not summary.not_applied
    assert max_pose_difference(sink.records, est, rows_t, _distinct_reading_times(config, log)) <= 1e-9


@needs_data
def test_a_late_gyro_gives_the_estimates_of_arenaloc_run_live_too():
    """gyro.latency_s is modelled in the gyro update, not by moving readings in time: a live run
    of a log (every reading at its own time) gives `arenaloc run`'s estimates with it on too."""
    from arenaloc.io import load_log

    base = default_config()
    late = base.model_copy(update={"gyro": base.gyro.model_copy(update={"latency_s": 0.0072})})
    log = load_log(log_path("task1_1"))
    est = localize(log, late, "gt")
    sink = ListSink()
    summary = run_live(ReplaySource(log_path("task1_1"), float("inf"), late), late, QUIET, [sink])
    assert not summary.invalid and not summary.not_applied
    assert max_pose_difference(sink.records, est, log.physical_time(log.t_s), _distinct_reading_times(late, log)) <= 1e-9
    # ... and the latency is in use: the estimate differs from an on-time gyro's.
    assert np.abs(est.X[:, 6] - localize(log, base, "gt").X[:, 6]).max() > 1e-4


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view[:4096])
        view = view[n:]


@needs_data
def test_cli_send_piped_into_live_on_stdin_gives_the_estimates_of_arenaloc_run(config, task1, tmp_path):
    log, est, rows_t, _ = task1
    cmd = (f"{sys.executable} -m arenaloc send {log_path('task1_1')} --to - --speed inf | "
           f"{sys.executable} -m arenaloc live --source - --status 0 > {tmp_path / 'out.jsonl'}")
    subprocess.run(cmd, shell=True, check=True, env=ENV, timeout=120, capture_output=True)
    records = [json.loads(line) for line in (tmp_path / "out.jsonl").read_text().splitlines()]
    assert records[-1]["type"] == "summary" and records[-1]["ended"] == "end of source"
    assert max_pose_difference(records, est, rows_t, _distinct_reading_times(config, log)) <= 1e-9


# --- bad input never stops it ---------------------------------------------------------------------

@needs_data
def test_malformed_truncated_and_garbage_lines_are_counted_and_the_estimates_unchanged(config, task1):
    log, est, rows_t, lines = task1
    rng = np.random.default_rng(3)
    stream = []
    for k, line in enumerate(lines):
        stream.append(line + b"\n")
        if k % 50 == 7:
            stream.append(b",".join(line.split(b",")[:4]) + b"\n")  # truncated: whole fields lost
        if k % 97 == 11:
            stream.append(bytes(rng.integers(0, 256, 40, dtype=np.uint8)).replace(b"\n", b"") + b"\n")
    stream.insert(100, b"\x00" * 5000)  # a burst without newlines, glued to the next line
    stream.insert(101, b"\n")
    stream.insert(300, b"AL1,gyro,1000000000.0,0.1,0.0,0.0\n")  # a valid line with a corrupted time
    framer = LineFramer()
    sink = ListSink()
    loc = LiveLocalizer(config, QUIET, [sink])
    for _, raw in framer.feed(b"".join(stream), 0.0):
        loc.handle(time.perf_counter(), raw)
    s = loc.summary("test", "end of source", 0.0, None)
    n_truncated = sum(1 for k in range(len(lines)) if k % 50 == 7)
    assert s.invalid[Invalid.FIELD_COUNT.value] == n_truncated
    assert s.invalid[Invalid.TOO_LONG.value] == 1
    assert s.not_applied == {"time jump": 1}
    assert sum(s.invalid.values()) == n_truncated + 1 + sum(1 for k in range(len(lines)) if k % 97 == 11)
    assert max_pose_difference(sink.records, est, rows_t, _distinct_reading_times(config, log)) <= 1e-9


def test_udp_truncated_datagrams_and_garbage_are_counted(config):
    source = UdpSource("127.0.0.1", 0)
    import socket

    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    good = [format_message(Message("gyro", 0.01 * k, (0.0, 0.0, 0.0))).encode() for k in range(1, 21)]
    datagrams = [format_message(Message("pose", 0.0, (0.0, -0.9, 0.0))).encode()] + good
    datagrams += [good[0][:9], b"\xff" * 300, b"AL1,gyro,1e400,0,0,0\n"]
    for d in datagrams:
        tx.sendto(d, ("127.0.0.1", source.port))
    tx.close()
    feeder = threading.Thread(target=lambda: None)
    feeder.start(), feeder.join()
    s = run_live(UntilIdle(source, feeder), config, QUIET, [ListSink()])
    assert s.messages == {"pose": 1, "gyro": 20}
    assert s.invalid == {Invalid.FIELD_COUNT.value: 1, Invalid.NOT_TEXT.value: 1, Invalid.BAD_TIME.value: 1}
    assert s.poses == 20


class _Scripted:
    """A source that sends a few lines, goes silent for ``gap_s``, sends again, then ends."""

    name = "scripted"

    def __init__(self, gap_s: float) -> None:
        lines = [format_message(Message("pose", 0.0, (0.0, -0.9, 0.0))).encode()]
        lines += [format_message(Message("gyro", 0.01 * k, (0.0, 0.0, 0.0))).encode() for k in range(1, 6)]
        self._parts = [lines, "gap", [format_message(Message("gyro", 0.1, (0.0, 0.0, 0.0))).encode()]]
        self._gap_s, self._until = gap_s, None

    def read(self, timeout_s: float):
        if not self._parts:
            return None
        part = self._parts[0]
        if part == "gap":
            self._until = self._until or time.perf_counter() + self._gap_s
            time.sleep(min(timeout_s, 0.01))
            if time.perf_counter() < self._until:
                return []
        self._parts.pop(0)
        return [] if part == "gap" else [(time.perf_counter(), line) for line in part]

    def close(self) -> None:
        pass


def test_a_silent_source_is_reported_and_the_loop_carries_on(config):
    sink = ListSink()
    options = LiveOptions(status_every_s=0, silent_after_s=0.1)
    loc = LiveLocalizer(config, options, [sink])
    s = run_live(_Scripted(0.3), config, options, localizer=loc)
    last = [r for r in sink.records if r["type"] == "pose"][-1]
    assert loc.latest.t_s == 0.1 and list(loc.latest.state) == last["state"]
    health = [r for r in sink.records if r["type"] == "health"]
    assert {"event": "silent", "sensor": "gyro"}.items() <= health[0].items()
    assert any(r["event"] == "resumed" and r["sensor"] == "gyro" for r in health)
    assert s.ended == "end of source" and s.poses == 6


# --- recording ------------------------------------------------------------------------------------

@needs_data
@pytest.mark.parametrize("name", TASK_LOGS)
def test_run_on_the_recording_of_a_rehearsal_gives_the_original_accuracy(config, name, tmp_path):
    from arenaloc.io import load_log

    summary = run_live(ReplaySource(log_path(name), float("inf"), config), config, QUIET, [], Recorder(tmp_path))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["estimates.csv", "recording.csv"]
    original = load_log(log_path(name))
    recorded = load_log(summary.recording.log_path)
    assert recorded.n_samples == original.n_samples  # ground truth on every row: the same timebase
    ran, reran = localize(original, config), localize(recorded, config)
    # The start search reads its window on the filter's clock, so the recording (timed by the
    # board's clock) starts exactly as the original (timed by the logger's rows) does, and the
    # whole run is the original's.
    np.testing.assert_allclose(reran.X, ran.X, rtol=0, atol=1e-9)
    a, b = accuracy(ran.X, original.ground_truth), accuracy(reran.X, recorded.ground_truth)
    assert b.position_rmse_m == pytest.approx(a.position_rmse_m, rel=1e-9, abs=1e-12)
    assert b.yaw_rmse_deg == pytest.approx(a.yaw_rmse_deg, rel=1e-9, abs=1e-12)
    assert b.yaw_aligned_rmse_deg == pytest.approx(a.yaw_aligned_rmse_deg, rel=1e-9, abs=1e-12)


@needs_data
def test_sigterm_mid_run_leaves_a_recording_with_every_reading_that_arrived(config, task1, tmp_path):
    import socket

    from arenaloc.io.csv import read_csv_log

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    rec = tmp_path / "rec"
    out_file = (tmp_path / "out.jsonl").open("wb")  # a file, not a pipe nobody drains while it runs
    proc = subprocess.Popen([sys.executable, "-m", "arenaloc", "live", "--source", f"udp://127.0.0.1:{port}",
                             "--record", str(rec), "--status", "0"], env=ENV, stdout=out_file,
                            stderr=subprocess.PIPE)
    try:
        assert proc.stderr.readline().startswith(b"live: reading udp://127.0.0.1:")
        line = proc.stderr.readline()
        while line.startswith(b"live: compiling"):  # a cold numba cache
            line = proc.stderr.readline()
        assert line.startswith(b"live: ready: "), line  # the recording is open from here
        feeder = threading.Thread(target=send_log, args=(log_path("task1_1"), f"udp://127.0.0.1:{port}", config, 2.0))
        feeder.start()
        journal = rec / "recording.partial.csv"
        deadline = time.monotonic() + 60
        while journal.read_bytes().count(b"\n") < 1500 and time.monotonic() < deadline:
            time.sleep(0.1)  # flushed as it grows: the journal shows the run is under way
        assert sorted(p.name for p in rec.iterdir()) == ["estimates.partial.csv", "recording.partial.csv"]
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
        feeder.join(10)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    out_file.close()
    summary = json.loads((tmp_path / "out.jsonl").read_text().splitlines()[-1])
    assert summary["ended"] == "stopped" and summary["lines"] < len(task1[3])  # stopped mid-run
    assert sorted(p.name for p in rec.iterdir()) == ["estimates.csv", "recording.csv"]
    log = read_csv_log(rec / "recording.csv")
    got = {name: s.n_readings for name, s in log.streams.items()}
    sent = {k: v for k, v in summary["messages"].items() if k not in ("pose", "gt")}
    assert got == sent and sum(sent.values()) > 800
    assert int(log.ground_truth.valid_position().sum()) == summary["messages"]["gt"]
    run = arenaloc("run", str(rec / "recording.csv"), "--no-write", "--json")
    assert json.loads(run.stdout)[0]["position_rmse_m"] < 0.05


# --- ToF late by 0-200 ms -------------------------------------------------------------------------

def _first_pose_rmse_m(records: list[dict], log, rows_t: np.ndarray) -> float:
    """Position RMSE of the first pose emitted at each time (what a consumer saw first)."""
    seen: dict[float, float] = {}
    gt = log.ground_truth.position_m
    for r in records:
        if r["type"] == "pose" and r["t_s"] not in seen:
            row = int(np.searchsorted(rows_t, r["t_s"]))
            seen[r["t_s"]] = float(np.hypot(r["x_m"] - gt[row, 0], r["y_m"] - gt[row, 1]))
    e = np.array([v for v in seen.values() if np.isfinite(v)])
    return float(np.sqrt(np.mean(e ** 2)))


def _estimates_csv_rmse_m(path: Path, log, rows_t: np.ndarray) -> float:
    """Position RMSE of a recording's estimates.csv: the last row at each time against the truth there."""
    rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    last = {t: (x, y) for t, x, y in rows[:, [0, 1, 4]]}
    t = np.array(sorted(last))
    at = np.clip(np.searchsorted(rows_t, t), 1, rows_t.size - 1)
    at -= (t - rows_t[at - 1]) < (rows_t[at] - t)  # the nearest row: the file has 9 digits
    assert np.abs(rows_t[at] - t).max() < 1e-6, "an estimate at a time that is no row of the log"
    gt = log.ground_truth.position_m[at]
    e = np.hypot(*(np.array([last[x] for x in t]) - gt[:, :2]).T)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2)))


@needs_data
@pytest.mark.parametrize("name", slow_except(TASK_LOGS, "task1_1"))
def test_tof_late_by_up_to_200_ms_gives_the_in_order_run_accuracy(config, name, tmp_path):
    """With every ToF reading 0-200 ms late, no reading is lost; the run's trajectory (`run`
    on the recording) has exactly the in-order accuracy, and so has the live estimate the user
    keeps, the recording's estimates.csv (rewritten by every rewind: in fact the in-order rows);
    poses as first emitted are worse (they cannot know a range that has not arrived) but far
    better than without a history."""
    from arenaloc.io import load_log

    log = load_log(log_path(name))
    rows_t = log.physical_time(log.t_s)
    tof = {s.stream for s in config.tof.sensors}
    msgs = rehearsal_from_log(log, config).messages
    lines = [(m.t_s, m.kind in tof, format_message(m).rstrip("\n").encode()) for m in msgs]
    rmse, first, kept, rows = {}, {}, {}, {}
    lagged = {}
    for delay_ms, history_s, lag_s in ((0.0, 0.5, 0.0), (200.0, 0.5, 0.0), (200.0, 0.0, 0.0), (0.0, 0.5, 0.2),
                                       (200.0, 0.5, 0.2)):
        plan, _, delayed = schedule(lines, delay_ms, 0.0, np.random.default_rng(7))
        sink = ListSink()
        folder = tmp_path / f"d{delay_ms:g}h{history_s:g}l{lag_s:g}"
        loc = LiveLocalizer(config, LiveOptions(status_every_s=0, history_s=history_s, lag_s=lag_s), [sink],
                            Recorder(folder))
        for _, line in plan:
            loc.handle(time.perf_counter(), line)
        s = loc.summary(name, "end", 0.0, loc.recorder.close())
        if history_s > 0:
            assert not s.not_applied and (delay_ms == 0 or s.rewinds > 0.9 * delayed)
        if lag_s > 0:  # --lag: every emitted pose already holds the readings up to lag_s late
            lagged[delay_ms] = _first_pose_rmse_m(sink.records, log, rows_t)
            continue
        recorded = load_log(s.recording.log_path)
        rmse[delay_ms, history_s] = accuracy(localize(recorded, config).X, recorded.ground_truth).position_rmse_m
        first[delay_ms, history_s] = _first_pose_rmse_m(sink.records, log, rows_t)
        kept[delay_ms, history_s] = _estimates_csv_rmse_m(s.recording.estimates_path, log, rows_t)
        rows[delay_ms, history_s] = np.loadtxt(s.recording.estimates_path, delimiter=",", skiprows=1)
    assert rmse[200.0, 0.5] == rmse[0.0, 0.5]  # within 5%: in fact the same readings, the same run
    assert abs(kept[200.0, 0.5] / kept[0.0, 0.5] - 1) <= 0.05
    assert rows[200.0, 0.5].shape == rows[0.0, 0.5].shape
    assert np.allclose(rows[200.0, 0.5], rows[0.0, 0.5], rtol=0, atol=1e-9, equal_nan=True)
    assert kept[200.0, 0.0] > 1.05 * kept[0.0, 0.5]  # without a history the recording cannot be corrected
    assert abs(lagged[200.0] / lagged[0.0] - 1) <= 0.05
    assert first[200.0, 0.5] < 0.5 * first[200.0, 0.0]  # without a history the late ranges are lost


def test_send_schedule_delays_only_tof_drops_never_the_start_pose_and_sends_in_due_order():
    lines = [(0.0, False, "pose")] + [(0.01 * k, k % 4 == 0, f"r{k}") for k in range(1, 2001)]
    plan, dropped, delayed = schedule(lines, 200.0, 0.1, np.random.default_rng(1))
    assert plan[0] == (0.0, "pose")
    assert [d for d, _ in plan] == sorted(d for d, _ in plan)
    assert 150 < dropped < 250 and len(plan) == len(lines) - dropped
    due = dict((line, d) for d, line in plan)
    late = [due[f"r{k}"] - 0.01 * k for k in range(1, 2001) if f"r{k}" in due]
    tof_late = [due[f"r{k}"] - 0.01 * k for k in range(4, 2001, 4) if f"r{k}" in due]
    assert delayed == len(tof_late) and 0 <= min(tof_late) and max(tof_late) <= 0.2 and np.mean(tof_late) > 0.08
    assert sum(1 for x in late if x > 1e-12) == len(tof_late) - sum(1 for x in tof_late if x <= 1e-12)


def test_pose_line_is_the_json_of_the_pose_record_and_non_finite_numbers_become_null():
    import io

    from arenaloc.live.loop import JsonLinesSink

    config = default_config()
    text, listed = io.StringIO(), ListSink()
    loc = LiveLocalizer(config, LiveOptions(status_every_s=0, start=(0.5, -0.9, -1.57, 0.0)),
                        [JsonLinesSink(text), listed])
    for k in range(1, 40):
        loc.handle(0.0, format_message(Message("gyro", 0.01 * k, (0.1, -0.02, 0.3))).encode())
    poses = [r for r in listed.records if r["type"] == "pose"]
    assert len(poses) == 39
    assert text.getvalue().splitlines() == [json.dumps(r) for r in poses]  # the same bytes as json.dumps
    loc.filter.estimator.x[0] = np.nan  # a non-finite state is written as null, never as NaN
    loc.handle(0.0, format_message(Message("gyro", 0.5, (0.1, 0.0, 0.0))).encode())
    last = json.loads(text.getvalue().splitlines()[-1])
    assert last["x_m"] is None and last["state"][0] is None


def test_a_beam_sink_gets_each_tof_readings_corrected_range_beside_the_pose_record(config):
    """A BeamSink (Foxglove's) is given the ToF reading's range with its sensor's bias and scale
    applied (the filter's z, the range `run --mcap` writes), NaN after an IMU reading; the record
    it gets is the JSON line's, without the range (the stdout contract: docs/live_protocol.md)."""
    import math

    from arenaloc.config import EstimatorConfig
    from arenaloc.live.loop import BeamSink

    data = config.model_dump()
    data["tof"]["sensors"][1].update(range_bias_m=0.02, range_scale=1.05)
    biased = EstimatorConfig.model_validate(data)

    class Beams(ListSink):
        def __init__(self) -> None:
            super().__init__()
            self.ranges: list[tuple[str, float]] = []

        def write_pose(self, record: dict, range_m: float) -> None:
            self.records.append(record)
            self.ranges.append((record["reading"], range_m))

    beams, listed = Beams(), ListSink()
    assert isinstance(beams, BeamSink) and not isinstance(listed, BeamSink)
    loc = LiveLocalizer(biased, LiveOptions(status_every_s=0, start=(0.5, -0.9, -1.57, 0.0)), [beams, listed])
    loc.handle(0.0, format_message(Message("gyro", 0.01, (0.0, 0.0, 0.0))).encode())
    loc.handle(0.0, format_message(Message("tof2", 0.02, (0.73, 0.0, 5.0, 0.0))).encode())
    loc.handle(0.0, format_message(Message("tof2", 0.03, (9.0, 0.0, 5.0, 0.0))).encode())  # beyond max range
    assert [name for name, _ in beams.ranges] == ["gyro", "tof2", "tof2"]
    assert math.isnan(beams.ranges[0][1])
    assert beams.ranges[1][1] == pytest.approx((0.73 - 0.02) / 1.05, abs=1e-12)
    assert beams.ranges[2][1] == pytest.approx((9.0 - 0.02) / 1.05, abs=1e-12)
    assert listed.records[2]["verdict"] != "accepted"  # a rejected reading's range is given all the same
    assert beams.records == listed.records
    assert all(set(r) == set(loc.latest.to_dict()) for r in listed.records)  # no field beyond the JSON line's


def test_lag_beyond_the_history_or_with_a_rate_is_a_clear_error():
    from arenaloc.errors import ArenalocError

    with pytest.raises(ArenalocError, match="--lag 0.8: must be between 0 and --history"):
        LiveOptions(history_s=0.5, lag_s=0.8)
    with pytest.raises(ArenalocError, match="--lag and --rate"):
        LiveOptions(lag_s=0.1, rate_hz=10.0)
    run = arenaloc("live", "--source", "-", "--lag", "2", check=False, input="")
    assert run.returncode != 0 and "Traceback" not in run.stderr and "--lag 2: must be between" in run.stderr


@needs_data
def test_bench_live_udp_replay_receives_every_line_and_times_each_pose(config):
    """The `bench --live` machinery (not its figures): a loopback UDP replay through `arenaloc send`."""
    from arenaloc.io import load_log
    from arenaloc.live.bench import udp_replay

    from arenaloc.live.rehearsal import rehearsal_from_log

    path = log_path("task1_1")
    log = load_log(path)
    lines = len(rehearsal_from_log(log, config).messages)  # every line `send` writes (a disabled mag sends none)
    r = udp_replay(path, 20.0, config, log.duration_s)
    assert r.sent == lines and r.received <= r.sent and r.received > 0.9 * r.sent
    assert 0 < r.latency_median_ms <= r.latency_p99_ms <= r.latency_max_ms and r.drain_ms >= 0
    assert r.sent_per_s > 0 and abs(r.offered_per_s - lines / (log.duration_s / 20.0)) < 1e-6


# --- a start that loses nothing, pauses and bad times -----------------------------------------------

def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class _Status:
    """A status stream a test can watch from another thread."""

    def __init__(self) -> None:
        self.text = ""

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None:
        pass

    def wait_for(self, what: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while what not in self.text and time.monotonic() < deadline:
            time.sleep(0.02)
        return what in self.text


@needs_data
def test_readings_sent_while_the_filter_gets_ready_are_all_applied(config, task1, monkeypatch):
    """The source is open and read while the filter compiles (here: until the test lets it go),
    so a robot that sends everything at once loses nothing, start pose included."""
    import socket

    import arenaloc.live.loop as loop
    from arenaloc.live.session import live_session

    log, est, rows_t, lines = task1
    compiled = threading.Event()
    real_warm_up = loop.warm_up
    monkeypatch.setattr(loop, "warm_up", lambda *a, **k: (compiled.wait(30), real_warm_up(*a, **k)))
    port = _free_udp_port()
    status, result = _Status(), {}
    stop = threading.Event()
    runner = threading.Thread(target=lambda: result.update(s=live_session(
        f"udp://127.0.0.1:{port}", config, LiveOptions(status_every_s=0.1), out="udp://127.0.0.1:9", status=status,
        stop=stop)))
    runner.start()
    try:
        assert status.wait_for("live: reading udp://", 10), status.text
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for line in lines:  # all at once, as fast as the socket takes them
                tx.sendto(line + b"\n", ("127.0.0.1", port))
        time.sleep(0.3)
        assert "live: ready" not in status.text  # still "compiling"
        compiled.set()
        assert status.wait_for("live: ready", 30), status.text
        assert status.wait_for(f"live: {len(lines)} lines,", 60), status.text  # the status line: all handled
    finally:
        compiled.set()
        stop.set()
        runner.join(30)
    s = result["s"]
    assert f"{len(lines)} lines kept meanwhile" in status.text
    assert s.lines == len(lines) and not s.not_applied and not s.invalid
    assert s.poses >= 1000


def _shifted(lines: list[bytes], after_s: float, by_s: float, only: int | None = None) -> list[bytes]:
    """The rehearsal lines with readings after ``after_s`` moved by ``by_s`` (all, or only the
    ``only``-th such reading), the start pose and ground truth unchanged."""
    out, k = [], 0
    for line in lines:
        m = parse_line(line)
        if m.kind not in ("pose", "gt") and m.t_s > after_s:
            if only is None or k == only:
                m = Message(m.kind, m.t_s + by_s, m.values)
            k += 1
        out.append(format_message(m).rstrip("\n").encode())
    return out


def _poses_error(records: list[dict], log, rows_t, after_s: float, by_s: float) -> float:
    """Largest position error against ground truth of the poses after ``after_s`` (their times
    taken back by ``by_s``, onto the log's clock)."""
    t = np.array([r["t_s"] for r in records if r["type"] == "pose"])
    xy = np.array([[r["x_m"], r["y_m"]] for r in records if r["type"] == "pose"])
    # The poses after the jump are those emitted after the first pose past it (in emission order:
    # a jump back puts them at times before the earlier poses), from 1 s after it on.
    jumped = np.flatnonzero(t > after_s)[:1] if by_s >= 0 else np.flatnonzero(t < after_s + by_s + 1.0)[:1]
    keep = np.arange(t.size) >= (jumped[0] if jumped.size else t.size)
    keep &= t > after_s + by_s + 1.0
    rows = np.clip(np.searchsorted(rows_t, t[keep] - by_s), 0, rows_t.size - 1)
    return float(np.nanmax(np.hypot(*(xy[keep] - log.ground_truth.position_m[rows, :2]).T)))


@needs_data
@pytest.mark.parametrize("by_s", [15.0, 600.0, -100.0])
def test_a_pause_or_a_clock_moved_loses_no_reading_and_localizing_goes_on(config, task1, by_s):
    log, est, rows_t, lines = task1
    sink = ListSink()
    loc = LiveLocalizer(config, QUIET, [sink])
    for raw in _shifted(lines, 7.0, by_s):
        loc.handle(0.0, raw)
    s = loc.summary("test", "end of source", 0.0, None)
    assert not s.not_applied
    assert sum(s.verdicts[k].get("accepted", 0) for k in ("tof1", "tof2", "tof3")) > 400
    assert any("time jumped" in n for n in loc.notices)
    assert _poses_error(sink.records, log, rows_t, 7.0, by_s) < 0.05  # the run without a pause: 0.037 m


@needs_data
def test_one_reading_stamped_5_s_ahead_costs_that_reading_only(config, task1):
    log, est, rows_t, lines = task1
    sink = ListSink()
    loc = LiveLocalizer(config, QUIET, [sink])
    for raw in _shifted(lines, 5.0, 5.0, only=0):
        loc.handle(0.0, raw)
    s = loc.summary("test", "end of source", 0.0, None)
    assert s.not_applied == {"time jump": 1}
    applied = sum(sum(v.values()) for v in s.verdicts.values())
    assert applied == len(lines) - 1 - s.messages.get("gt", 0) - 1  # all but the pose and the bad one
    assert _poses_error(sink.records, log, rows_t, 0.0, 0.0) < 0.05


@needs_data
def test_a_start_pose_stamped_100_s_early_still_starts_the_filter(config, task1):
    log, est, rows_t, lines = task1
    first = parse_line(lines[0])
    assert first.kind == "pose"
    early = format_message(Message("pose", first.t_s - 100.0, first.values)).rstrip("\n").encode()
    sink = ListSink()
    loc = LiveLocalizer(config, QUIET, [sink])
    for raw in [early, *lines[1:]]:
        loc.handle(0.0, raw)
    s = loc.summary("test", "end of source", 0.0, None)
    assert not s.not_applied and s.poses >= 1000
    assert _poses_error(sink.records, log, rows_t, 0.0, 0.0) < 0.05


def test_readings_before_any_start_pose_are_said_to_wait_for_one(config):
    loc = LiveLocalizer(config, QUIET, [])
    for k in range(5):
        loc.handle(0.0, f"AL1,gyro,{k * 0.01},0,0,0".encode())
    assert loc.summary("t", "end", 0.0, None).not_applied == {"before start pose": 5}
    assert len(loc.notices) == 1 and "no start pose" in loc.notices[0] and "--init X,Y,YAW" in loc.notices[0]


@needs_data
def test_an_idle_tcp_client_that_connects_first_does_not_starve_the_robot(config, task1):
    import socket

    log, est, rows_t, lines = task1
    source = TcpSource("127.0.0.1", 0)
    idle = socket.create_connection(("127.0.0.1", source.port))
    try:
        feeder = threading.Thread(target=send_log, args=(log_path("task1_1"), f"tcp://127.0.0.1:{source.port}",
                                                          config, float("inf")))
        feeder.start()
        sink = ListSink()
        summary = run_live(UntilIdle(source, feeder), config, QUIET, [sink])
        feeder.join(10)
    finally:
        idle.close()
    assert summary.lines == len(lines) and not summary.not_applied
    assert max_pose_difference(sink.records, est, rows_t, _distinct_reading_times(config, log)) <= 1e-9


@needs_data
def test_send_over_tcp_delivers_every_line_though_the_answer_to_its_pose_is_never_read(config, task1):
    """`arenaloc send` reads no answer, but `live` answers its `pose` line: a socket closed with
    unread bytes is reset, and the kernel then throws away what it had not sent yet (1088 of 6252
    lines arrived). The receiver here answers the pose and reads nothing more for 0.5 s through a
    small window, so most of the log is still in the sender's buffer when it is done writing."""
    import socket

    lines = task1[3]
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # inherited by the connection: a small window
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(10)
    feeder = threading.Thread(target=send_log, args=(log_path("task1_1"), f"tcp://127.0.0.1:{server.getsockname()[1]}",
                                                      config, float("inf")))
    feeder.start()
    conn, _ = server.accept()
    conn.settimeout(10)
    received = b""
    while b"\n" not in received:
        received += conn.recv(4096)
    conn.sendall(b"AL1,started,0.0\n")  # what live answers
    time.sleep(0.5)  # the sender finishes writing meanwhile
    reset = False
    while True:
        try:
            data = conn.recv(65536)
        except ConnectionResetError:
            reset = True
            break
        if not data:
            break
        received += data
    conn.close()
    server.close()
    feeder.join(10)
    assert not feeder.is_alive()
    assert not reset and received.count(b"\n") == len(lines)


def test_a_reset_tcp_connection_gives_every_line_received_before_the_reset():
    """A robot's connection that ends in a reset (it closed with unread answers, or aborted): on
    Linux the bytes already received stay readable, ahead of the reset's error; none is thrown away."""
    import socket
    import struct

    source = TcpSource("127.0.0.1", 0)
    lines = [b"AL1,gyro,%d.0,0.01,-0.02,0.003" % k for k in range(2000)]  # 70 kB: within the receive buffer
    robot = socket.create_connection(("127.0.0.1", source.port))
    got = [raw for _, raw in source.read(1.0)]  # accepts the connection
    robot.sendall(b"".join(line + b"\n" for line in lines) + b"AL1,gyro,2000.0,0.0")  # the last one cut off
    robot.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    robot.close()  # linger 0: the close is a reset, sent after the data
    time.sleep(0.2)  # the reset has arrived before anything is read
    deadline = time.monotonic() + 5
    while len(got) <= len(lines) and time.monotonic() < deadline:
        got += [raw for _, raw in source.read(0.05)]
    source.close()
    assert got[:-1] == lines and got[-1] == b"AL1,gyro,2000.0,0.0"  # the cut line too, for the parser to judge


def test_a_tcp_robot_that_never_reads_its_answers_does_not_stop_the_loop():
    """300000 answers (5 MB) to a robot that reads none: they used to be written waiting, and the
    loop stopped for good once the buffers were full (after 139301 here). Answers that do not fit
    now wait for the next one, and beyond a few kB are dropped; the stream stays whole lines."""
    import socket

    source = TcpSource("127.0.0.1", 0)
    robot = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    robot.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    robot.connect(("127.0.0.1", source.port))
    robot.sendall(b"AL1,pose,0.0,0.0,-0.9,0\n")
    deadline = time.monotonic() + 5
    while not source.read(0.05) and time.monotonic() < deadline:  # accepted, and the answer goes to it
        pass
    answering = threading.Thread(target=lambda: [source.reply(b"AL1,started,%d.0\n" % k) for k in range(300000)],
                                 daemon=True)
    answering.start()
    answering.join(30)
    stuck = answering.is_alive()
    robot.settimeout(5)
    received = b""
    while received.count(b"\n") < 100:
        received += robot.recv(4096)
    robot.close()  # unblocks a writer that waits
    source.close()
    assert not stuck
    first = received.split(b"\n")[:100]
    assert first == [b"AL1,started,%d.0" % k for k in range(100)]


def test_a_pose_line_is_answered_on_the_link_it_came_on(config):
    import socket

    source = UdpSource("127.0.0.1", 0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as robot:
        robot.settimeout(5)
        robot.sendto(b"AL1,pose,1.5,0.0,-0.9,-1.5708\n", ("127.0.0.1", source.port))
        loc = LiveLocalizer(config, QUIET, [], reply=source.reply)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            batch = source.read(0.1)
            for arrival, raw in batch:
                loc.handle(arrival, raw)
            if batch:
                break
        assert robot.recv(100) == b"AL1,started,1.5\n"
    source.close()


@pytest.mark.parametrize("args, what", [
    (["--rate", "nan"], "--rate"), (["--status", "nan"], "--status"), (["--silent-after", "nan"], "--silent-after"),
    (["--history", "inf"], "--history"), (["--out", "udp://999.1.1.1:9"], "--out 'udp://999.1.1.1:9': 999.1.1.1"),
    (["--source", "udp://127.0.0.1"], "--source 'udp://127.0.0.1': expected udp://HOST:PORT"),
])
def test_live_refuses_options_that_are_not_numbers_or_addresses(args, what):
    """Each refusal names the option and its value (an address without a port did not say --source)."""
    run = subprocess.run([sys.executable, "-m", "arenaloc", "live", "--source", "-", *args], env=ENV,
                         capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert run.returncode == 2, run.stderr
    assert what in run.stderr and "Traceback" not in run.stderr and len(run.stderr.strip().splitlines()) <= 2
    assert "live: reading" not in run.stderr  # refused before the source is opened


# --- start poses and recordings that used to end a live run as an internal error ------------------

@pytest.fixture
def l_config(tmp_path):
    from arenaloc.config import load_config

    from .test_arena_layout import L_ROBOT_TOML

    path = tmp_path / "l_robot.toml"
    path.write_text(L_ROBOT_TOML)
    return load_config(path), path


def test_a_wire_start_pose_off_the_free_space_is_not_used_and_the_next_one_is(l_config):
    config, _ = l_config
    loc = LiveLocalizer(config, QUIET, [])
    for raw in (b"AL1,pose,0.0,-0.6,-0.3,0",  # inside the obstacle
                b"AL1,pose,0.0,0.6,0.6,0",  # the L's missing quadrant: inside the bounding box
                b"AL1,pose,0.0,nan,0,0", b"AL1,pose,0.0,1e308,0,0",
                b"AL1,gyro,0.01,0,0,0"):
        loc.handle(0.0, raw)
    assert loc.filter is None
    assert loc.summary("t", "end", 0.0, None).not_applied == {"unusable start pose": 4, "before start pose": 1}
    assert sum("not used" in n for n in loc.notices) == 4
    loc.handle(0.0, b"AL1,pose,0.02,-0.6,0.6,0.1")
    loc.handle(0.0, b"AL1,gyro,0.03,0,0,0")
    assert loc.filter is not None and loc.summary("t", "end", 0.0, None).poses == 1


@pytest.mark.parametrize("yaw_rad, shown", [(1e308, "+147.8"), (1000.0, "+55.8"), (-3 * np.pi, "+180.0"),
                                             (np.pi, "+180.0")])
def test_live_shows_a_start_yaw_out_of_range_wrapped_to_plus_minus_180_degrees(config, yaw_rad, shown):
    """A pose line may give any finite yaw: 1e308 rad was said `yaw +inf deg`, 1000 rad +57295.8."""
    loc = LiveLocalizer(config, QUIET, [])
    loc.handle(0.0, b"AL1,pose,0.0,0,-0.9,%r" % yaw_rad)
    loc.handle(0.0, b"AL1,gyro,0.01,0,0,0")
    started = [n for n in loc.notices if n.startswith("live: started")]
    assert len(started) == 1 and started[0].endswith(f"yaw {shown} deg"), started
    assert f"yaw {shown} deg" in loc.status_line()


def test_a_huge_start_yaw_turns_as_the_same_heading_in_range_does(config):
    """1e308 rad is a heading, but a filter that kept it unwrapped could never turn (1e308 plus a
    turn is 1e308): the filter starts at the heading wrapped, bit for bit the in-range start's."""
    from arenaloc.angles import wrap_rad

    runs = []
    for yaw in (1e308, float(wrap_rad(1e308))):
        loc = LiveLocalizer(config, QUIET, [])
        loc.handle(0.0, b"AL1,pose,0.0,0,-0.9,%r" % yaw)
        for k in range(1, 101):
            loc.handle(0.0, b"AL1,gyro,%r,1.0,0,0" % (k * 0.01))  # the profile's yaw axis is the board's x
        runs.append(loc.latest.state)
    assert runs[0] == runs[1]
    assert abs(runs[0][6] - float(wrap_rad(1e308))) > 0.1  # it turned


def test_a_wire_yaw_must_be_finite_including_one_that_overflows_to_inf(config):
    loc = LiveLocalizer(config, QUIET, [])
    for yaw in (b"inf", b"-inf", b"nan", b"1e309"):  # float("1e309") is inf
        loc.handle(0.0, b"AL1,pose,0.0,0,-0.9," + yaw)
    assert loc.summary("t", "end", 0.0, None).not_applied == {"unusable start pose": 4}
    assert all("values must be finite: not used" in n for n in loc.notices) and loc.filter is None


def test_a_wire_start_pose_on_a_wall_is_refused_as_init_refuses_it(config):
    """One rule for a start pose: --init 0,-1.2,0 is refused (0.05 m from the wall at -1.22 m),
    and the same pose on the wire is not used, for the reason --init gives, in its words."""
    from arenaloc.errors import ArenalocError
    from arenaloc.estimator.start import Start

    with pytest.raises(ArenalocError) as refused:
        Start.parse("0,-1.2,0", config)
    reason = str(refused.value).removeprefix("--init '0,-1.2,0': ")
    loc = LiveLocalizer(config, QUIET, [])
    loc.handle(0.0, b"AL1,pose,0.0,0,-1.2,0")
    loc.handle(0.0, b"AL1,gyro,0.01,0,0,0")
    assert loc.filter is None
    assert loc.summary("t", "end", 0.0, None).not_applied == {"unusable start pose": 1, "before start pose": 1}
    said = [n for n in loc.notices if "not used" in n]
    assert len(said) == 1 and f": {reason}: not used" in said[0], said
    loc.handle(0.0, b"AL1,pose,0.02,0,-1.1,0")  # 0.1 m from the wall: --init takes it too
    loc.handle(0.0, b"AL1,gyro,0.03,0,0,0")
    assert loc.filter is not None
    Start.parse("0,-1.1,0", config)


@pytest.mark.parametrize("pose, what", [("-0.6,-0.3,0", "not inside the arena walls"), ("0.6,0.6,0", "not inside"),
                                        ("nan,0,0", "finite"), ("1e308,0,0", "outside the arena"),
                                        ("gt", "live starts at the robot's `pose` line")])
def test_live_refuses_a_start_pose_off_the_arena_in_one_line(l_config, pose, what):
    _, path = l_config
    run = subprocess.run([sys.executable, "-m", "arenaloc", "live", "--source", "-", "--config", str(path),
                          f"--init={pose}"], env=ENV, capture_output=True, text=True, timeout=300,
                         stdin=subprocess.DEVNULL)
    assert run.returncode == 2, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1, run.stderr  # refused before the source is opened
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith("arenaloc: error: ") and what in last and "Traceback" not in run.stderr, run.stderr


def test_a_recording_folder_that_cannot_be_written_is_a_clean_error_before_anything_runs(config, tmp_path, monkeypatch):
    import errno

    from arenaloc.errors import OutputError

    real_open = Path.open

    def read_only(self, mode="r", *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202 - Path.open's
        if "w" in mode:
            raise OSError(errno.EROFS, "Read-only file system", str(self))
        return real_open(self, mode, *args, **kwargs)

    monkeypatch.setattr(Path, "open", read_only)
    with pytest.raises(OutputError, match="cannot write the recording: Read-only file system"):
        Recorder(tmp_path / "rec")
    monkeypatch.undo()
    assert list((tmp_path / "rec").iterdir()) == []  # no journal left behind


def test_live_record_into_a_folder_that_cannot_be_made_is_exit_2():
    run = subprocess.run([sys.executable, "-m", "arenaloc", "live", "--source", "-", "--record", "/proc/arenaloc-rec"],
                         env=ENV, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert run.returncode == 2, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1, run.stderr  # refused before the source is opened
    last = run.stderr.strip().splitlines()[-1]
    assert last.startswith("arenaloc: error: /proc/arenaloc-rec") and "--record folder" in last, run.stderr



def test_warm_up_readies_the_live_views_ray_cast():
    """live --foxglove draws each beam to the map's wall with the compiled ray cast: warm_up
    readies it with the filter, so a cold machine does not compile it inside the running loop."""
    code = ("from arenaloc.config import default_config\n"
            "from arenaloc.live.loop import warm_up\n"
            "from arenaloc.estimator import raycast\n"
            "warm_up(default_config())\n"
            "print(len(raycast._cast_into.signatures))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, check=True)
    assert out.stdout.strip() == "1"
