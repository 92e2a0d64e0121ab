"""`arenaloc bench --live`: latency and throughput of the live loop on loopback UDP, and the cost of a rewind.

Every figure comes from this process (the sender is ``arenaloc send`` in a child process, as a
robot would be another machine), in one run, so ratios compare like with like:

1. Replay at 1x through UDP: the time from a datagram's arrival (taken as ``recv`` returns) to
   its pose written to the sink (JSON lines to the null device): median, p99, max.
2. As fast as possible: the live path fed in-process (``replay:LOG?speed=inf``, the loop minus
   the socket), in real-time factor by wall clock and per CPU-second (on a shared machine the
   wall clock includes waiting for a core); then UDP from the child process at several times
   real time: lines lost, the time from the sender's last line to the last pose (a backlog shows
   as poses still leaving after the sender is done), and the lag of each pose behind its
   reading's send schedule in the first and the last tenth of the run (which also grows when the
   sender itself falls behind its schedule).
3. The cost of a rewind: adding one ToF reading 50 / 200 ms late to a filter fed the log in
   order, against an in-order reading, with the plain :class:`~arenaloc.estimator.filter.Estimator`
   update as the baseline.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..config import EstimatorConfig
from ..estimator.batch import apply_event, events_from_log
from ..estimator.filter import Estimator
from ..estimator.history import LateTolerantEstimator, Reading
from ..estimator.state import TOF
from .loop import JsonLinesSink, LiveOptions, LiveSummary, run_live
from .sources import ReplaySource, UdpSource

_POSE_T_AT = len('{"type": "pose", "t_s": ')  # where a pose line's time starts (see loop._pose_line)
#: Poses still leaving this long after the sender's last line mean a backlog [ms].
BACKLOG_MS = 20.0


@dataclass(frozen=True)
class UdpRun:
    """One replay through loopback UDP.

    Attributes
    ----------
    speed : float
        Times real time the sender played the log at.
    sent, received : int
        Lines sent, and received by the live loop.
    offered_per_s : float
        Readings per second the sender was asked for (lines over the log's duration / speed).
    sent_per_s : float
        Readings per second it achieved (lines over its sending time; lower than offered when
        the sender itself cannot keep up, e.g. on a busy machine).
    drain_ms : float
        Time from the sender's last line to the last pose leaving: about the latency when the
        loop keeps up, growing with the backlog when it does not [ms].
    latency_median_ms, latency_p99_ms, latency_max_ms : float
        Arrival-to-pose latency [ms].
    lag_first_ms, lag_last_ms, lag_max_ms : float
        Lag of the poses behind the send schedule, median over the first and the last tenth, and
        the largest [ms] (relative to the smallest lag of the run).
    """

    speed: float
    sent: int
    received: int
    offered_per_s: float
    sent_per_s: float
    drain_ms: float
    latency_median_ms: float
    latency_p99_ms: float
    latency_max_ms: float
    lag_first_ms: float
    lag_last_ms: float
    lag_max_ms: float

    @property
    def backlog(self) -> bool:
        """Whether the loop fell behind: lines lost, or poses still leaving more than
        :data:`BACKLOG_MS` after the sender's last line."""
        return self.received < self.sent or self.drain_ms > BACKLOG_MS


@dataclass(frozen=True)
class LiveBenchResult:
    """What ``arenaloc bench --live`` measured (see the module docstring).

    Attributes
    ----------
    realtime_log, fast_log : str
        The logs replayed at 1x and as fast as possible.
    realtime : UdpRun
        The 1x replay through UDP.
    inprocess_lines : int
        Lines of the in-process replay at ``speed=inf``.
    inprocess_wall_s, inprocess_cpu_s : float
        Its wall and CPU time (medians over repeats) [s].
    realtime_factor_wall, realtime_factor_cpu : float
        Log duration over those times.
    fast : tuple of UdpRun
        UDP replays at increasing speeds.
    sustained_readings_per_s : float
        The highest rate achieved by a UDP replay with no backlog (``sent_per_s``; 0 if every one had one).
    rewind_us : dict
        Median time to add one reading [us]: ``in order``, ``50 ms late``, ``200 ms late``, and
        ``plain update`` (the Estimator alone); ``... replayed``: readings re-applied.
    """

    realtime_log: str
    fast_log: str
    realtime: UdpRun
    inprocess_lines: int
    inprocess_wall_s: float
    inprocess_cpu_s: float
    realtime_factor_wall: float
    realtime_factor_cpu: float
    fast: tuple[UdpRun, ...]
    sustained_readings_per_s: float
    rewind_us: dict[str, float]

    def to_dict(self) -> dict:
        """JSON-ready form."""
        out = asdict(self)
        out["realtime"]["backlog"] = self.realtime.backlog
        for d, r in zip(out["fast"], self.fast):
            d["backlog"] = r.backlog
        return out


class _UntilSenderExits:
    """Ends a UDP source once the sender process has exited and reads come back empty."""

    def __init__(self, source: UdpSource, proc: subprocess.Popen) -> None:
        self.source, self.proc, self.name, self._idle = source, proc, source.name, 0

    def read(self, timeout_s: float):  # noqa: ANN201 - list of arrivals or None (Source.read)
        out = self.source.read(timeout_s)
        self._idle = self._idle + 1 if out == [] and self.proc.poll() is not None else 0
        return None if self._idle >= 4 else out

    def close(self) -> None:
        self.source.close()


class _Timing(JsonLinesSink):
    """JSON lines to the null device, keeping (wall time, pose time) of each pose line."""

    def __init__(self, stream) -> None:  # noqa: ANN001 - text stream
        super().__init__(stream)
        self.rows: list[tuple[float, float]] = []

    def write(self, record: dict) -> None:
        super().write(record)
        if record.get("type") == "pose":
            self.rows.append((time.perf_counter(), record["t_s"]))

    def write_line(self, line: str) -> None:
        super().write_line(line)
        # The line starts '{"type": "pose", "t_s": T, ...': its time without parsing the JSON.
        self.rows.append((time.perf_counter(), float(line[_POSE_T_AT:line.index(",", _POSE_T_AT)])))


def udp_replay(log: Path, speed: float, config: EstimatorConfig, duration_s: float) -> UdpRun:
    """Replay ``log`` through ``arenaloc send`` (a child process) to a UDP source on 127.0.0.1 at ``speed``."""
    source = UdpSource("127.0.0.1", 0)
    package_root = str(Path(__file__).resolve().parents[2])  # the arenaloc being measured, in the child too
    env = {**os.environ, "PYTHONPATH": package_root + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "arenaloc", "send", str(log), "--to",
                             f"udp://127.0.0.1:{source.port}", "--speed", repr(speed)], env=env,
                            stderr=subprocess.PIPE, text=True)
    with open(os.devnull, "w") as null:
        sink = _Timing(null)
        summary: LiveSummary = run_live(_UntilSenderExits(source, proc), config, LiveOptions(status_every_s=0), [sink])
    err = proc.stderr.read()
    proc.wait()
    done = re.search(r"send: (\d+) lines to \S+ in ([0-9.]+) s", err)  # the send command's last line
    if done is None:
        raise RuntimeError(f"arenaloc send failed: {err.strip()}")
    sent, send_s = int(done.group(1)), float(done.group(2))
    w = np.array([r[0] for r in sink.rows])
    t = np.array([r[1] for r in sink.rows])
    lag = (w - w[0]) - (t - t[0]) / speed
    lag -= lag.min()
    k = max(1, lag.size // 10)
    lat = summary.latency_ms
    # The first pose left about when the first line arrived (latency well under a millisecond).
    drain_s = (w[-1] - w[0]) - send_s
    return UdpRun(speed, sent, summary.lines, sent / (duration_s / speed), sent / send_s, max(0.0, drain_s) * 1e3,
                  lat["median"], lat["p99"], lat["max"],
                  float(np.median(lag[:k]) * 1e3), float(np.median(lag[-k:]) * 1e3), float(lag.max() * 1e3))


def inprocess_replay(log: Path, config: EstimatorConfig, repeats: int = 3) -> tuple[int, float, float]:
    """Lines, median wall and median CPU seconds of the live loop fed ``replay:LOG?speed=inf``."""
    walls, cpus, lines = [], [], 0
    with open(os.devnull, "w") as null:
        for _ in range(repeats):
            source = ReplaySource(log, float("inf"), config)  # reads the log: not timed
            t0, c0 = time.perf_counter(), time.process_time()
            s = run_live(source, config, LiveOptions(status_every_s=0), [JsonLinesSink(null)])
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            lines = s.lines
    return lines, float(np.median(walls)), float(np.median(cpus))


def rewind_costs(log, config: EstimatorConfig, repeats: int = 200, n_readings: int = 8000) -> dict[str, float]:  # noqa: ANN001 - SensorLog
    """Median time [us] to add one ToF reading in order, 50 ms and 200 ms late, after ``n_readings`` of ``log``."""
    ev = events_from_log(log, config)
    n = min(n_readings, len(ev))
    rng = np.random.default_rng(0)
    base = LateTolerantEstimator(Estimator(config, float(ev.t_s[0]), (0.0, -0.9, -1.57)), history_s=0.5)
    for j in range(n):
        base.add(Reading(float(ev.t_s[j]), int(ev.kind[j]), int(ev.sensor[j]), tuple(ev.values[j])))
    snap = base.snapshot()  # the filter and its history, put back before each timed add (the add changes both)
    out: dict[str, float] = {}
    t_new = float(ev.t_s[n - 1])
    for label, late_s in (("in order", 0.0), ("50 ms late", 0.05), ("200 ms late", 0.2)):
        times, replayed = [], []
        for _ in range(repeats):
            base.restore(snap)
            r = Reading(t_new - late_s, TOF, 0, (float(rng.uniform(0.3, 1.5)), np.nan, 5.0, 0.0))
            t0 = time.perf_counter()
            o = base.add(r)
            times.append(time.perf_counter() - t0)
            replayed.append(o.replayed)
        out[label] = float(np.median(times) * 1e6)
        out[label + " replayed"] = float(np.median(replayed))
    est = Estimator(config, float(ev.t_s[0]), (0.0, -0.9, -1.57))
    t0 = time.perf_counter()
    for j in range(n):
        apply_event(est, ev, j)
    out["plain update"] = (time.perf_counter() - t0) / n * 1e6
    return out


def live_bench(realtime_log: Path, fast_log: Path, config: EstimatorConfig,
               speeds: tuple[float, ...] = (10.0, 25.0, 50.0, 100.0), notify=None) -> LiveBenchResult:  # noqa: ANN001 - Notify
    """Measure everything in the module docstring (the filter's kernels must be compiled already)."""
    from ..io import load_log

    say = notify or (lambda _line: None)
    rt_log, fast = load_log(realtime_log, config), load_log(fast_log, config)
    say(f"replaying {realtime_log.name} at 1x through UDP ({rt_log.duration_s:.0f} s) ...")
    realtime = udp_replay(realtime_log, 1.0, config, rt_log.duration_s)
    lines, wall, cpu = inprocess_replay(fast_log, config)
    runs = []
    for speed in speeds:
        say(f"replaying {fast_log.name} at {speed:g}x through UDP ...")
        runs.append(udp_replay(fast_log, speed, config, fast.duration_s))
    sustained = max((r.sent_per_s for r in runs if not r.backlog), default=0.0)
    return LiveBenchResult(realtime_log.name, fast_log.name, realtime, lines, wall, cpu, fast.duration_s / wall,
                           fast.duration_s / cpu, tuple(runs), sustained, rewind_costs(fast, config))
