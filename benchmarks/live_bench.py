"""Latency and throughput of `arenaloc live` on loopback UDP, and the cost of a rewind.

    PYTHONPATH=src python benchmarks/live_bench.py [--log ../shared/data/task1_1.mat] [--fast-log ...task2_1.mat]

1. Replay at 1x through UDP (``arenaloc send`` in another process -> ``UdpSource``): time from a
   datagram's arrival (taken as ``recv`` returns) to its pose written to the sink (JSON lines to
   /dev/null): median, p99, max.
2. As fast as possible: in-process replay (``replay:LOG?speed=inf``, the live path minus the
   socket) in readings per second and times real time; then UDP from another process at 50x and
   100x real time, with the lag of each pose behind its reading's send schedule at the start and
   the end of the run (a backlog that grows shows as a lag that grows) and lines lost.
3. Rewind cost: adding one ToF reading 50 / 200 ms late to a filter fed task2_1 in order, against
   adding an in-order reading, and the plain Estimator update as the baseline.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from arenaloc.config import default_config
from arenaloc.estimator.batch import apply_event, events_from_log
from arenaloc.estimator.filter import Estimator
from arenaloc.estimator.history import LateTolerantEstimator, Reading
from arenaloc.estimator.state import TOF
from arenaloc.io import load_log
from arenaloc.live.loop import JsonLinesSink, LiveOptions, run_live, warm_up
from arenaloc.live.sources import ReplaySource, UdpSource

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


class _Done:
    """Ends a UDP source once the sender process has exited and reads come back empty."""

    def __init__(self, source: UdpSource, proc: subprocess.Popen) -> None:
        self.source, self.proc, self.name, self._idle = source, proc, source.name, 0

    def read(self, timeout_s: float):
        out = self.source.read(timeout_s)
        self._idle = self._idle + 1 if out == [] and self.proc.poll() is not None else 0
        return None if self._idle >= 4 else out

    def close(self) -> None:
        self.source.close()


class _Timing:
    """A sink that keeps (wall time, pose time) per pose, writing JSON lines to /dev/null too."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, float]] = []
        self._null = JsonLinesSink(open(os.devnull, "w"))  # noqa: SIM115 - lives as long as the bench

    def write(self, record: dict) -> None:
        self._null.write(record)
        if record.get("type") == "pose":
            self.rows.append((time.perf_counter(), record["t_s"]))

    def flush(self) -> None:
        self._null.flush()


def udp_run(log: Path, speed: float, config):  # noqa: ANN001, ANN201
    source = UdpSource("127.0.0.1", 0)
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.Popen([sys.executable, "-m", "arenaloc", "send", str(log), "--to",
                             f"udp://127.0.0.1:{source.port}", "--speed", repr(speed)], env=env,
                            stderr=subprocess.PIPE)
    sink = _Timing()
    summary = run_live(_Done(source, proc), config, LiveOptions(status_every_s=0), [sink])
    sent = int(proc.stderr.read().split()[1])
    w = np.array([r[0] for r in sink.rows])
    t = np.array([r[1] for r in sink.rows])
    lag = (w - w[0]) - (t - t[0]) / speed
    lag -= lag.min()
    k = max(1, lag.size // 10)
    return summary, sent, float(np.median(lag[:k]) * 1e3), float(np.median(lag[-k:]) * 1e3), float(lag.max() * 1e3)


def rewind_costs(config, repeats: int = 200) -> dict[str, float]:  # noqa: ANN001
    ev = events_from_log(load_log(DATA / "task2_1.mat"), config)
    j_stop = 8000
    rng = np.random.default_rng(0)

    def fed() -> LateTolerantEstimator:
        est = LateTolerantEstimator(Estimator(config, float(ev.t_s[0]), (0.0, -0.9, -1.57)), history_s=0.5)
        for j in range(j_stop):
            est.add(Reading(float(ev.t_s[j]), int(ev.kind[j]), int(ev.sensor[j]), tuple(ev.values[j])))
        return est

    base = fed()
    snap = base.estimator.snapshot()
    keys, readings, before = list(base._keys), list(base._readings), list(base._before)
    out: dict[str, float] = {}
    t_new = float(ev.t_s[j_stop - 1])
    for label, late_s in (("in order", 0.0), ("50 ms late", 0.05), ("200 ms late", 0.2)):
        times, replayed = [], []
        for _ in range(repeats):
            base.estimator.restore(snap)
            base._keys, base._readings, base._before = list(keys), list(readings), list(before)
            r = Reading(t_new - late_s, TOF, 0, (float(rng.uniform(0.3, 1.5)), np.nan, 5.0, 0.0))
            t0 = time.perf_counter()
            o = base.add(r)
            times.append(time.perf_counter() - t0)
            replayed.append(o.replayed)
        out[label] = float(np.median(times) * 1e6)
        out[label + " replayed"] = float(np.median(replayed))
    est = Estimator(config, float(ev.t_s[0]), (0.0, -0.9, -1.57))
    t0 = time.perf_counter()
    for j in range(j_stop):
        apply_event(est, ev, j)
    out["plain update"] = (time.perf_counter() - t0) / j_stop * 1e6
    return out


def main() -> None:
    """Run the three measurements and print them."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--log", type=Path, default=DATA / "task1_1.mat", help="log replayed at 1x")
    p.add_argument("--fast-log", type=Path, default=DATA / "task2_1.mat", help="log replayed as fast as possible")
    args = p.parse_args()
    config = default_config()
    warm_up(config)

    s, sent, *_ = udp_run(args.log, 1.0, config)
    lat = s.latency_ms
    print(f"1x UDP replay of {args.log.name}: {s.lines}/{sent} lines, arrival-to-pose latency "
          f"median {lat['median']:.3f} ms, p99 {lat['p99']:.3f} ms, max {lat['max']:.3f} ms")

    duration = load_log(args.fast_log).duration_s
    walls, cpus = [], []
    for _ in range(3):
        source = ReplaySource(args.fast_log, float("inf"), config)  # reads the log: not timed
        t0, c0 = time.perf_counter(), time.process_time()
        s = run_live(source, config, LiveOptions(status_every_s=0), [JsonLinesSink(open(os.devnull, "w"))])  # noqa: SIM115
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    w, c = float(np.median(walls)), float(np.median(cpus))
    # CPU time as well as wall time: on a shared machine the wall time includes waiting for a core.
    print(f"in-process replay of {args.fast_log.name} at speed=inf: {s.lines} lines in {w:.3f} s wall, {c:.3f} s CPU "
          f"(medians of 3): {duration / w:.1f}x real time by wall clock, {duration / c:.1f}x per CPU-second "
          f"({s.lines / c:.0f} lines per CPU-second)")
    for speed in (50.0, 100.0):
        s, sent, lag0, lag1, lagmax = udp_run(args.fast_log, speed, config)
        print(f"UDP at {speed:g}x ({args.fast_log.name}): {s.lines}/{sent} lines received; lag behind the send "
              f"schedule: first tenth {lag0:.2f} ms, last tenth {lag1:.2f} ms, max {lagmax:.2f} ms")

    c = rewind_costs(config)
    print(f"add a reading (task2_1, 0.5 s history): in order {c['in order']:.1f} us; 50 ms late "
          f"{c['50 ms late']:.0f} us ({c['50 ms late replayed']:.0f} re-applied); 200 ms late "
          f"{c['200 ms late']:.0f} us ({c['200 ms late replayed']:.0f} re-applied); "
          f"plain Estimator update {c['plain update']:.1f} us")


if __name__ == "__main__":
    main()
