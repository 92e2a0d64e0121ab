"""One library function per job of the command line, each returning a typed, frozen result.

``cli`` parses options, calls one of these and prints what it returns; scripts call them the
same way (evo's split: core maths, a library function per job, a thin CLI). Each result's
``to_dict()`` is what ``--json`` prints for it.

============================  ==============================================================
:func:`run_log`               one log: read, estimate, write estimates, measure (``run``)
:func:`run_logs`              many logs through an executor, in order, a bad log never lost
:func:`write_run_report`      the HTML report of kept runs (``run --report``, ``report``)
:func:`report_from_estimates` the report again from saved ``<log>_estimated.mat`` (``report``)
:func:`demo`                  simulate a circuit, estimate, evaluate, report (``demo``)
:func:`simulate_log`          write a simulated log (``simulate``)
:func:`inspect_logs`          stream summaries (``inspect``)
:func:`bench_throughput`      compiled vs reference vs FilterPy timings (``bench``)
:func:`bench_faults`          RMSE clean vs with faults injected (``bench --faults``)
:func:`calibrate_logs`        a calibrated profile (``calibrate``)
:func:`tune_logs`             an Optuna study and the tuned config (``tune``)
============================  ==============================================================

Human-facing messages (warnings, one-line notices of slow steps) go through a ``notify``
callback, one line per call: the CLI passes one that writes to stderr; the default drops them.
Estimate files are written in one place, :func:`write_estimates` (and its streaming twin in
:func:`run_log`).
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .compiling import compile_notice, compiled_clock
from .config import EstimatorConfig, default_config, require_config
from .errors import ArenalocError
from .estimator.start import Start, StartKind, as_start
from .io.own import OutputKind, first_line_starts

if TYPE_CHECKING:
    from .arena import Arena
    from .bench import BenchResult, FaultResult, LogBench
    from .calibration.core import Calibration
    from .estimator.batch import ChosenStart, Estimate, Events
    from .estimator.globalloc import GlobalStart
    from .evaluation.consistency import ConsistencyFlag
    from .evaluation.metrics import Accuracy, Evaluation, SmoothedFigures
    from .executor import Workers
    from .inspection import LogSummary
    from .live.bench import LiveBenchResult
    from .log import SensorLog
    from .tuning.study import Fold, TuneResult

#: A callback taking one human-readable line (a warning or a progress notice).
Notify = Callable[[str], None]


def _silent(_line: str) -> None:
    """The default ``notify``: library callers get results, not chatter."""


@contextmanager
def notice_after(delay_s: float, line: str, notify: Notify) -> Iterator[None]:
    """Send ``line`` to ``notify`` if the block is still running after ``delay_s`` (one line, once).

    Slow steps that are usually quick (the first run's compile of the filter, which later runs
    load from numba's cache) say what they are doing only when they are actually slow.
    """
    timer = threading.Timer(delay_s, notify, (line,))
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


def load_checked(path: Path, valid_status: tuple[int, ...] | Mapping[str, tuple[int, ...]] | None = (0,), notify: Notify = _silent,
                 config: EstimatorConfig | None = None) -> SensorLog:
    """Read a log (mapped by ``config.input``) and pass each of its warnings to ``notify`` as ``"<path>: <warning>"``."""
    from .io import load_log
    from .validation import check_log

    log = load_log(path, config)
    for warning in check_log(log, valid_status, config.arena if config is not None else None):
        notify(f"{path}: {warning}")
    return log


#: The name part of the filter's estimate files (``<log>_estimated.*``) and of the smoother's.
FILTERED, SMOOTHED = "estimated", "smoothed"


def estimate_stem(out_dir: Path, log_name: str, kind: str = FILTERED) -> Path:
    """``<out_dir>/<log>_estimated`` (or ``<log>_smoothed`` with ``kind=SMOOTHED``): the stem of a log's estimate files."""
    return Path(out_dir) / f"{log_name}_{kind}"


def write_estimates(est: Estimate, out_dir: Path, log: SensorLog | None = None, kind: str = FILTERED,
                    compress: bool = False) -> tuple[Path, ...]:
    """Write ``<log>_estimated.mat`` / ``.csv`` / ``.tum`` (``<log>_smoothed.*`` with ``kind=SMOOTHED``) into
    ``out_dir``, and ``<log>_groundtruth.tum`` where ``log`` has ground truth (:func:`write_groundtruth_tum`);
    the one place a whole estimate is written. ``compress`` zlib-compresses the ``.mat`` file (see
    :func:`arenaloc.io.estimates.write_estimate_mat`)."""
    from concurrent.futures import ThreadPoolExecutor

    from .io.atomic import output_folder
    from .io.estimates import write_estimate_csv, write_estimate_mat, write_tum

    output_folder(out_dir)
    stem = estimate_stem(out_dir, est.log, kind)

    def tum_files() -> tuple[Path, Path | None]:
        return (write_tum(est, stem.with_suffix(".tum")),
                write_groundtruth_tum(log, out_dir) if log is not None else None)

    # The .mat is mostly bytes copied to the file and the wait for the disk (its fsync), the text
    # files compiled formatting that releases the GIL: the estimate CSV is formatted here while the
    # TUM files are in a second thread and the .mat in a third (a 1 h log's three text files took
    # 3.0 s one after another). Each file is still whole or absent; an error is raised once the
    # files before it are done, the first in file order (.mat, .csv, .tum, ground truth's .tum).
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="arenaloc-out") as pool:
        mat = pool.submit(write_estimate_mat, est, stem.with_suffix(".mat"), compress=compress)
        tum = pool.submit(tum_files)
        try:
            csv = write_estimate_csv(est, stem.with_suffix(".csv"))
        except BaseException:
            if mat.exception() is not None:
                raise mat.exception() from None
            raise
        mat_path = mat.result()  # the .mat's error before the TUM files'
        tum_path, gt = tum.result()
    return (mat_path, csv, tum_path) + ((gt,) if gt is not None else ())


def write_groundtruth_tum(log: SensorLog, out_dir: Path) -> Path | None:
    """``<log>_groundtruth.tum`` beside the estimate, for ``evo_ape tum <log>_groundtruth.tum <log>_estimated.tum``
    (None when the log has no ground truth; see :func:`arenaloc.io.estimates.write_groundtruth_tum`)."""
    from .io.estimates import write_groundtruth_tum as write

    return write(log, Path(out_dir) / f"{log.name}_groundtruth.tum")


# ---------------------------------------------------------------------------------------- run


@dataclass(frozen=True)
class RunOptions:
    """How :func:`run_log` runs a log.

    Attributes
    ----------
    config : EstimatorConfig
    start : Start
        Where the filter starts (``Start.from_truth()`` by default).
    covariance : {"full", "diag", "none"}
        Covariance kept per row (see :func:`arenaloc.estimator.batch.run_estimator`).
    out_dir : Path or None
        Folder for the estimate files; None writes none.
    stream : bool
        Bounded memory: run in chunks, write CSV and TUM chunk by chunk (no .mat, no estimate kept).
    keep : bool
        Keep the log, estimate and evaluation in the result (for a report).
    mcap, rosbag : Path or None
        Also write the estimate as ROS 2 messages (:mod:`arenaloc.io.mcap_out`) into this MCAP file /
        ROS 2 bag directory; with ``per_log_outputs``, ``<stem>_<log>.mcap`` / ``<dir>_<log>`` beside it.
    per_log_outputs : bool
        Several logs share these options: name the MCAP file and bag after each log.
    compress : bool
        zlib-compress the ``.mat`` file (smaller, ten times slower to write).
    smooth : bool
        Also RTS-smooth the log from the filter's start (:func:`arenaloc.estimator.smoother.smooth`),
        write ``<log>_smoothed.*`` and measure it (:class:`~arenaloc.evaluation.metrics.SmoothedFigures`);
        not with ``stream``.
    """

    config: EstimatorConfig
    start: Start = field(default_factory=Start.from_truth)
    covariance: str = "full"
    out_dir: Path | None = None
    stream: bool = False
    keep: bool = False
    compress: bool = False
    mcap: Path | None = None
    rosbag: Path | None = None
    per_log_outputs: bool = False
    smooth: bool = False

    def __post_init__(self) -> None:
        require_config(self.config)  # None failed later, deep inside: 'NoneType' object has no attribute 'arena'

    def ros_outputs(self, log_name: str) -> list[tuple[Path, str]]:
        """``(path, storage)`` of each ROS output asked for, named for ``log_name`` when several logs run."""
        out = []
        for path, suffix, storage in ((self.mcap, ".mcap", "mcap-file"), (self.rosbag, "", "sqlite3")):
            if path is None:
                continue
            path = Path(path)
            if self.per_log_outputs:
                stem = path.name[: -len(suffix)] if suffix and path.name.endswith(suffix) else path.name
                path = path.with_name(f"{stem}_{log_name}{suffix}")
            out.append((path, storage))
        return out


def check_run_outputs(logs: Sequence[str | Path], options: RunOptions, report_dir: Path | None = None) -> None:
    """Refuse, before any log runs, a run whose outputs would replace what is not arenaloc's own
    earlier output of their kind (:mod:`arenaloc.io.atomic`): one of its inputs (``run t.mat
    t_estimated.csv``), a device, a pipe or a folder where a file goes, someone's file under an
    estimate's or a report page's name, a folder of someone's files or a foreign file where a bag
    goes; an :class:`~arenaloc.errors.OutputError` naming it. ``report_dir``: the ``--report`` folder."""
    from .io.atomic import check_outputs, refuse_inputs
    from .io.estimates import ESTIMATE_CSV, ESTIMATE_MAT, TUM_TRAJECTORY
    from .io.rosbag import check_replaceable

    names = [Path(p).stem for p in logs]
    planned: list[tuple[Path, OutputKind]] = []
    if options.out_dir is not None:
        kinds = {".mat": ESTIMATE_MAT, ".csv": ESTIMATE_CSV, ".tum": TUM_TRAJECTORY}
        if options.stream:
            del kinds[".mat"]
        for name in names:
            for kind in (FILTERED, SMOOTHED) if options.smooth else (FILTERED,):
                stem = estimate_stem(options.out_dir, name, kind)
                planned += [(stem.with_suffix(suffix), k) for suffix, k in kinds.items()]
            planned.append((Path(options.out_dir) / f"{name}_groundtruth.tum", TUM_TRAJECTORY))
    if report_dir is not None:
        from .evaluation.report import report_files

        planned += report_files(report_dir, names)
    ros = [(path, storage) for name in names for path, storage in options.ros_outputs(name)]
    # An input first: "is an input of this run" says more than "is not an estimate CSV".
    refuse_inputs([p for p, _ in planned] + [p for p, _ in ros], logs)
    check_outputs(planned)
    for path, storage in ros:
        check_replaceable(path, storage)


@dataclass(frozen=True)
class RunResult:
    """One log's run. :meth:`to_dict` is its object in ``run --json``.

    A log that could not be read or run has ``error`` set (``internal`` when it was a bug, not
    the input) and only ``log``, ``path`` and ``error`` mean anything.
    """

    path: str
    log: str
    samples: int = 0
    duration_s: float = float("nan")
    runtime_s: float = float("nan")
    init: str = ""
    frame_yaw_offset_deg: float = float("nan")
    divergence: tuple[dict, ...] = ()
    covariance_repairs: int = 0
    relocalizations: tuple[dict, ...] = ()
    accuracy: Accuracy | None = None
    wall_time_s: float = float("nan")
    flags: tuple[ConsistencyFlag, ...] = ()
    unconstrained: tuple[dict, ...] = ()
    warnings: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    error: str | None = None
    internal: bool = False
    smoothed: SmoothedFigures | None = None
    global_start: GlobalStart | None = None
    sensor_log: SensorLog | None = field(default=None, repr=False, compare=False)
    estimate: Estimate | None = field(default=None, repr=False, compare=False)
    evaluation: Evaluation | None = field(default=None, repr=False, compare=False)
    smoothed_estimate: Estimate | None = field(default=None, repr=False, compare=False)

    @property
    def ok(self) -> bool:
        """Whether the log ran."""
        return self.error is None

    def to_dict(self) -> dict:
        """The JSON contract of ``run --json``: the keys ``run`` has always printed, in that order, then
        ``consistency_flags``, then ``unconstrained`` (stretches where the ranges left a direction
        of the position undetermined, :class:`~arenaloc.evaluation.observability.Unconstrained`),
        then ``smoothed`` (``run --smooth`` only, :meth:`SmoothedFigures.to_dict`),
        then ``global_start`` (``--init global`` only: ``ambiguous``, ``reason`` and the ``hypotheses``,
        :meth:`~arenaloc.estimator.globalloc.GlobalStart.to_dict`), then ``relocalizations`` (only
        when the filter diverged and searched: each search's time, outcome, hypotheses,
        :meth:`~arenaloc.estimator.health.Relocalization.to_dict`);
        a failed log is ``{"log", "path", "error", "internal"}``."""
        if self.error is not None:
            return {"log": self.log, "path": self.path, "error": self.error, "internal": self.internal}
        out: dict[str, Any] = {"log": self.log, "samples": self.samples, "duration_s": self.duration_s,
                               "runtime_s": self.runtime_s, "init": self.init,
                               "frame_yaw_offset_deg": self.frame_yaw_offset_deg,
                               "divergence": [dict(e) for e in self.divergence],
                               "covariance_repairs": self.covariance_repairs}
        if self.accuracy is not None:
            out.update(self.accuracy.to_dict())
        out["wall_time_s"] = self.wall_time_s
        out["consistency_flags"] = [f.to_dict() for f in self.flags]
        out["unconstrained"] = [dict(u) for u in self.unconstrained]
        if self.smoothed is not None:
            out["smoothed"] = self.smoothed.to_dict()
        if self.global_start is not None:
            out["global_start"] = self.global_start.to_dict()
        if self.relocalizations:
            out["relocalizations"] = [dict(r) for r in self.relocalizations]
        return out

    def health_warnings(self) -> list[str]:
        """One line per divergence episode, and one for covariance repairs."""
        out = [f"filter diverging from {e['start_s']:.1f} s to {e['end_s']:.1f} s (median ToF NIS "
               f"{e['median_tof_nis']:.1f}; {e['ended_by']})" for e in self.divergence]
        if self.covariance_repairs:
            out.append(f"covariance repaired {self.covariance_repairs} times (numerical trouble: the "
                       "reported uncertainty is not to be trusted there)")
        for r in self.relocalizations:
            if r["outcome"] in ("relocalized", "ambiguous"):
                out.append(f"relocalization at {r['t_s']:.1f} s: {r['outcome']}"
                           + (f" (moved {r['moved_m']:.2f} m, turned {r['turned_deg']:.0f} deg)" if r["outcome"] == "relocalized"
                              else f" ({len(r['hypotheses'])} poses fit; {r['reason'].replace('_', ' ')})"))
        return out


def _relocalization_dicts(relocalizations, row_time: Callable[[np.ndarray], np.ndarray]) -> tuple[dict, ...]:  # noqa: ANN001
    """The JSON form of a run's relocalizations, their times on the log's row time."""
    if not relocalizations:
        return ()
    times = row_time(np.array([r.t_s for r in relocalizations]))
    return tuple(r.to_dict(float(t)) for r, t in zip(relocalizations, times))


def run_log(path: str | Path, options: RunOptions, notify: Notify = _silent) -> RunResult:
    """Read the log at ``path``, estimate it, write its estimates, measure it against ground truth.

    Raises :class:`ArenalocError` for a log that cannot be read or run (see :func:`run_log_job`
    for the form that never raises). Warnings (log checks, divergence, covariance repairs) are in
    the result's ``warnings``; ``notify`` gets only the compile notice (:func:`compile_notice`).
    """
    with compile_notice(notify):  # whatever compiles: the start search, the filter, the smoother
        return _run_log(path, options, notify)


def _run_log(path: str | Path, options: RunOptions, notify: Notify) -> RunResult:
    from .arena import Arena
    from .estimator import batch
    from .io import load_log
    from .validation import check_log

    start = time.perf_counter()
    config = options.config
    arena = Arena.from_config(config.arena)  # once: the start, the filter and the smoother share it
    init = as_start(options.start, config, arena=arena)
    log = load_log(path, config)
    warnings = list(check_log(log, config.tof.status_codes(), arena))
    if options.stream:
        if options.mcap is not None or options.rosbag is not None:
            raise ArenalocError("--stream keeps no estimate in memory, so it cannot write --mcap or --rosbag")
        if options.smooth:
            raise ArenalocError(STREAM_SMOOTH_ERROR)
        return _run_streaming(path, log, options, init, warnings, start, notify, arena)
    # localize's two steps, so that the smoother starts where the filter did without a second search.
    found = None
    if init.kind is StartKind.GLOBAL:
        found = batch.global_start(log, config, arena=arena)
        if found.ambiguous:
            warnings.append(f"--init global is ambiguous ({found.reason.value}): "
                            f"{len(found.hypotheses)} start poses fit; the estimate starts from the best-scoring one")
        first = batch.ChosenStart.of_global(found)
    else:
        first = batch.best_start(log, config, init, arena=arena)
    if (line := init.region_warning(config, first.pose)) is not None:
        warnings.append(line)
    # Unless a report or a ROS output shows the log itself, only the filter and the smoother
    # read it from here on, and both get its readings as events: a 1 h run's peaks (the
    # estimate being filled, the smoother's outputs) then hold no stream beside them (a blind
    # start without its heading uncertainty reads the first ToF readings again for it: the
    # filter's streams stay).
    shows_log = options.keep or bool(options.ros_outputs(log.name))
    events = batch.events_from_log(log, config)
    if not shows_log:
        read = batch.filter_streams(config) if first.blind and first.heading_std_rad is None else frozenset()
        log = replace(log, streams={name: s for name, s in log.streams.items() if name in read})
    if not options.smooth:
        est = replace(batch.run_estimator(log, config, **first.run_kwargs(), covariance=options.covariance,
                                          events=events, arena=arena),
                      init=init.label)
        del events
    measured: list[_FilterMeasured] = []

    def measure(est: Estimate) -> None:
        measured.append(_write_and_measure(replace(est, init=init.label), log, options, arena))

    smoothed = smoothed_est = None
    if options.smooth:
        # One forward pass is the filter's run and the smoother's record: the filter's estimate is
        # written, measured and let go (in ``measure``) before the smoothed arrays are made.
        smoothed, smoothed_est = _smooth_run(log, config, first, options.covariance, init.label, notify, events,
                                             measure, arena)
        del events
        if not shows_log and log.streams:  # smoothed and measured: the streams' last reader is done
            log = replace(log, streams={})
    else:
        if not shows_log and log.streams:
            log = replace(log, streams={})
        measure(est)
        del est
    filtered = measured[0]
    outputs = filtered.outputs
    if smoothed_est is not None and options.out_dir is not None:
        outputs += write_estimates(smoothed_est, options.out_dir, kind=SMOOTHED, compress=options.compress)
    outputs += filtered.ros_outputs
    result = RunResult(
        path=str(path), log=log.name, samples=log.n_samples, duration_s=log.duration_s, **filtered.figures,
        flags=tuple(filtered.flags), outputs=tuple(str(p) for p in outputs), smoothed=smoothed, global_start=found,
        sensor_log=log if options.keep else None, estimate=filtered.estimate, evaluation=filtered.evaluation,
        smoothed_estimate=smoothed_est if options.keep else None)
    return _finish(result, warnings, start)


#: Why ``run --smooth --stream`` is refused.
STREAM_SMOOTH_ERROR = ("--smooth needs the whole log (its backward pass starts from the last reading), so it "
                       "cannot run with --stream")


def _smooth_run(log: SensorLog, config: EstimatorConfig, first: ChosenStart, covariance: str, label: str,
                notify: Notify, events: Events,
                on_filtered: Callable[[Estimate], None], arena: Arena) -> tuple[SmoothedFigures, Estimate]:
    """The RTS smoother from the filter's start ``first`` (``best_start``'s)
    over ``events``, its forward pass the filter's run, whose estimate goes to ``on_filtered`` first. The
    smoothed estimate keeps no diagnostics: they are the filter's, written with its estimate."""
    from .estimator.smoother import smooth
    from .evaluation.metrics import SmoothedFigures

    with notice_after(2.0, f"{log.name}: filtering, writing the filter's estimate, then smoothing ...", notify):
        est, _ = smooth(log, config, **first.run_kwargs(), covariance=covariance, keep_diagnostics=False,
                        events=events, on_filtered=on_filtered, arena=arena)
    est = replace(est, init=label)
    return SmoothedFigures.of(est.X, est.P, est.runtime_s, log.ground_truth), est


@dataclass(frozen=True)
class _FilterMeasured:
    """What :func:`_write_and_measure` gives back of the filter's estimate."""

    outputs: tuple[Path, ...]  # files written with -o
    ros_outputs: tuple[Path, ...]  # --mcap / --rosbag files
    figures: dict[str, Any]  # the filter's fields of RunResult
    flags: list[ConsistencyFlag]
    estimate: Estimate | None = None  # with options.keep
    evaluation: Evaluation | None = None  # with options.keep


def _write_and_measure(est: Estimate, log: SensorLog, options: RunOptions, arena: Arena) -> _FilterMeasured:
    """The filter's estimate of ``log`` written (``-o``, ROS outputs) and measured, holding nothing of it after
    unless ``options.keep``."""
    from .evaluation.consistency import consistency_flags
    from .evaluation.metrics import accuracy, evaluate, sensor_stats
    from .evaluation.observability import unconstrained_stretches

    outputs = (write_estimates(est, options.out_dir, log, compress=options.compress)
               if options.out_dir is not None else ())
    ros_outputs = ()
    for ros_path, storage in options.ros_outputs(log.name):
        from .io.mcap_out import write_estimate_bag

        ros_outputs += (write_estimate_bag(log, est, options.config, ros_path, storage=storage),)
    ev = None
    if log.ground_truth is not None and est.P is not None and est.P.ndim == 3:
        ev = evaluate(est.X, est.P, log.ground_truth, log.t_s, est.diagnostics, tof_names=est.tof_names)
    flags = consistency_flags(ev.sensors if ev is not None else sensor_stats(est.diagnostics, est.tof_names), ev)
    filtered = dict(runtime_s=est.runtime_s, init=est.init, frame_yaw_offset_deg=float(np.degrees(est.frame_yaw_offset_rad)),
                    divergence=tuple(asdict(e) for e in est.divergence_episodes()),
                    covariance_repairs=est.covariance_repairs,
                    relocalizations=_relocalization_dicts(est.relocalizations, est.row_time),
                    unconstrained=tuple(u.to_dict() for u in unconstrained_stretches(est, options.config,
                                                                                       log.ground_truth,
                                                                                       arena=arena)),
                    accuracy=ev.accuracy if ev is not None else (accuracy(est.X, log.ground_truth, est.P)
                                                                 if log.ground_truth is not None else None))
    kept = dict(estimate=est, evaluation=ev) if options.keep else {}
    return _FilterMeasured(outputs, ros_outputs, filtered, flags, **kept)


def _finish(result: RunResult, warnings: list[str], start: float) -> RunResult:
    return replace(result, warnings=tuple(warnings + result.health_warnings()),
                   wall_time_s=time.perf_counter() - start)


def _run_streaming(path: str | Path, log: SensorLog, options: RunOptions, init: Start, warnings: list[str],
                   start: float, notify: Notify, arena: Arena) -> RunResult:
    """``run --stream``: estimates written chunk by chunk; only x, y, yaw kept for the metrics."""
    from .estimator.batch import best_start, diagnostics_dict, stream_estimates
    from .estimator.common import filter_times
    from .estimator.health import covariance_repairs, divergence_episodes
    from .estimator.state import X as IX, Y as IY, YAW as IYAW
    from .evaluation.consistency import consistency_flags
    from .evaluation.metrics import accuracy, sensor_stats
    from .io.atomic import atomic_output, output_folder
    from .io.estimates import (ESTIMATE_CSV, TUM_HEADER, TUM_TRAJECTORY, estimate_csv_header, estimate_csv_rows,
                               save_rows, tum_rows)

    config, covariance = options.config, options.covariance
    first = best_start(log, config, init, arena=arena)
    if (line := init.region_warning(config, first.pose)) is not None:
        warnings.append(line)
    pose_rows = np.empty((log.n_samples, 8))
    csv_fh = tum_fh = None
    outputs: tuple[str, ...] = ()
    with contextlib.ExitStack() as files:
        if options.out_dir is not None:
            # Each file is complete or absent: renamed into place only after its last chunk.
            stem = estimate_stem(output_folder(options.out_dir), log.name)
            csv_tmp = files.enter_context(atomic_output(stem.with_suffix(".csv"), ESTIMATE_CSV))
            tum_tmp = files.enter_context(atomic_output(stem.with_suffix(".tum"), TUM_TRAJECTORY))
            csv_fh, tum_fh = files.enter_context(csv_tmp.open("w")), files.enter_context(tum_tmp.open("w"))
            outputs = (str(stem.with_suffix(".csv")), str(stem.with_suffix(".tum")))
            csv_fh.write(estimate_csv_header(covariance != "none") + "\n")
            tum_fh.write(TUM_HEADER + "\n")
            gt = write_groundtruth_tum(log, options.out_dir)
            outputs += (str(gt),) if gt is not None else ()
        t0 = compiled_clock()  # as run_estimator times the filter: without a first run's compile
        row = 0
        final_offset = first.frame_yaw_offset_rad
        kept: list = []
        relocalizations: list = []
        for t, X, P, frame in stream_estimates(log, config, **first.run_kwargs(), covariance=covariance,
                                               keep_diagnostics=kept, keep_relocalizations=relocalizations,
                                               arena=arena):
            final_offset = float(frame[-1])
            pose_rows[row:row + t.size, [IX, IY, IYAW]] = X[:, [IX, IY, IYAW]]
            row += t.size
            if csv_fh is not None:
                save_rows(csv_fh, estimate_csv_rows(t, X, P if covariance != "none" else None), "%.9g", ",")
                save_rows(tum_fh, tum_rows(t, X), "%.9f", " ")
    diag = diagnostics_dict(np.concatenate(kept) if kept else np.zeros((0, 7)))
    clock = filter_times(log, config)
    episodes = divergence_episodes(diag, np.interp(diag["t_s"], clock, log.t_s), float(log.t_s[-1]))
    result = RunResult(
        path=str(path), log=log.name, samples=log.n_samples, duration_s=log.duration_s,
        runtime_s=compiled_clock() - t0, init=init.label, frame_yaw_offset_deg=float(np.degrees(final_offset)),
        divergence=tuple(asdict(e) for e in episodes), covariance_repairs=covariance_repairs(diag),
        relocalizations=_relocalization_dicts(relocalizations, lambda t: np.interp(t, clock, log.t_s)),
        accuracy=accuracy(pose_rows, log.ground_truth) if log.ground_truth is not None else None,
        # Only ToF and health rows are kept in a stream: the ToF sensors' NIS flags, no NEES.
        flags=tuple(consistency_flags(sensor_stats(diag, [s.stream for s in config.tof.sensors]))), outputs=outputs)
    return _finish(result, warnings, start)


@dataclass(frozen=True)
class RunJob:
    """One log for :func:`run_log_job` (small and picklable: workers read the log themselves)."""

    path: str
    options: RunOptions


def run_log_job(job: RunJob, notify: Notify = _silent) -> RunResult:
    """:func:`run_log` that never raises: a log that fails gives a result with ``error`` set.

    An :class:`ArenalocError` is the input's fault; any other exception is a bug on that log
    (``internal``), which must not lose the other logs' results (with ``ARENALOC_DEBUG`` set it
    is raised, for its traceback).
    """
    try:
        return run_log(job.path, job.options, notify)
    except ArenalocError as exc:
        return RunResult(path=job.path, log=Path(job.path).stem, error=str(exc))
    except Exception as exc:  # noqa: BLE001 - see the docstring
        if os.environ.get("ARENALOC_DEBUG"):
            raise
        return RunResult(path=job.path, log=Path(job.path).stem, error=f"{type(exc).__name__}: {exc}", internal=True)


def run_logs(paths: Sequence[str | Path], options: RunOptions, executor: Workers | None = None,
             notify: Notify = _silent) -> Iterator[RunResult]:
    """:func:`run_log_job` of each path, in the paths' order, on ``executor`` (default: this process).

    With a remote executor, give absolute paths (workers must see the same files). ``notify``
    gets slow-step notices of runs in this process (workers' own are not forwarded).
    """
    jobs = [RunJob(str(p), options) for p in paths]
    if executor is None or executor.executor is None:
        for job in jobs:
            yield run_log_job(job, notify)
        return
    yield from executor.map(run_log_job, jobs)


def exit_code(results: Iterable[RunResult]) -> int:
    """0 when every log ran, 2 when one could not be read or run, 70 when one hit a bug."""
    code = 0
    for r in results:
        if r.error is not None:
            code = 70 if r.internal else max(code, 2)
    return code


def write_run_report(results: Sequence[RunResult], report_dir: Path, config: EstimatorConfig,
                     notify: Notify = _silent) -> Path:
    """The HTML report (one page per run, ``index.html``) of runs kept with ``RunOptions(keep=True)``;
    a run's smoothed estimate (``RunOptions(smooth=True)``) is drawn and measured beside the filter's."""
    from .arena import Arena
    from .evaluation.metrics import evaluate
    from .evaluation.report import write_report

    items, smoothed, unconstrained = [], [], []
    for r in results:
        if r.estimate is None or r.sensor_log is None:
            continue
        unconstrained.append(r.unconstrained)
        ev = r.evaluation
        if ev is None and r.sensor_log.ground_truth is not None:
            ev = evaluate(r.estimate.X, r.estimate.P, r.sensor_log.ground_truth, r.sensor_log.t_s,
                          r.estimate.diagnostics, tof_names=r.estimate.tof_names)
        items.append((r.sensor_log, r.estimate, ev))
        smoothed.append(r.smoothed_estimate)
    return write_report(items, report_dir, Arena.from_config(config.arena).walls, len(config.tof.sensors),
                        progress=notify, smoothed=smoothed, unconstrained=unconstrained)


def report_from_estimates(paths: Sequence[Path], est_dir: Path, out_dir: Path, config: EstimatorConfig,
                          notify: Notify = _silent) -> Path:
    """The report of ``run --report`` again, from each log and its saved ``<log>_estimated.mat`` (and
    ``<log>_smoothed.mat`` beside it, where ``run --smooth`` wrote one)."""
    from .evaluation.report import report_files
    from .io.atomic import check_outputs
    from .io.estimates import read_estimate_mat

    check_outputs(report_files(out_dir, [Path(p).stem for p in paths]))  # before reading the logs

    def read(path: Path, log: SensorLog, kind: str) -> Estimate:
        mat = estimate_stem(est_dir, log.name, kind).with_suffix(".mat")
        est = read_estimate_mat(mat)
        if kind == FILTERED and not est.diagnostics:
            raise ArenalocError(f"{mat}: no diagnostics (the per-reading record the report's figures come from): "
                                "run `arenaloc run` on the log again")
        if est.X.shape[0] != log.n_samples:
            raise ArenalocError(f"{mat}: {est.X.shape[0]} rows, but {path} has {log.n_samples}")
        return est

    results = []
    for path in paths:
        log = load_checked(path, config.tof.status_codes(), notify, config)
        smoothed = (read(path, log, SMOOTHED) if estimate_stem(est_dir, log.name, SMOOTHED).with_suffix(".mat").is_file()
                    else None)
        results.append(RunResult(path=str(path), log=log.name, sensor_log=log, estimate=read(path, log, FILTERED),
                                 smoothed_estimate=smoothed))
    return write_run_report(results, out_dir, config, notify)


# --------------------------------------------------------------------------------- demo, simulate


@dataclass(frozen=True)
class DemoResult:
    """What ``arenaloc demo`` made. :meth:`to_dict` gives its figures and files."""

    log: str
    samples: int
    duration_s: float
    runtime_s: float
    accuracy: Accuracy
    nees_mean: float
    rpe_translation_rmse_m: float
    log_path: str
    estimates: tuple[str, ...]
    report: str

    def to_dict(self) -> dict:
        """Plain JSON-ready dict."""
        return {"log": self.log, "samples": self.samples, "duration_s": self.duration_s,
                "runtime_s": self.runtime_s, **self.accuracy.to_dict(), "nees_mean": self.nees_mean,
                "rpe_translation_rmse_m": self.rpe_translation_rmse_m, "log_path": self.log_path,
                "estimates": list(self.estimates), "report": self.report}


def demo(out_dir: Path, seed: int = 0, notify: Notify = _silent) -> DemoResult:
    """Simulate a task2-like circuit, estimate it from ground truth's start, evaluate, write the report."""
    from .io.atomic import output_folder, replaceable_file, write_atomic
    from .io.csv import write_csv_log
    from .io.own import SIMULATED_LOG
    from .simulation import simulate as run_simulation
    from .simulation.scenarios import log_name

    out_dir = output_folder(out_dir)
    config = default_config()
    options = RunOptions(config, out_dir=out_dir, keep=True)
    # Every file the demo writes, checked before the simulation: the log, its estimates, the report.
    log_path = replaceable_file(out_dir / f"{log_name('circuit', seed)}.csv", SIMULATED_LOG)
    check_run_outputs([log_path], options, out_dir / "report")
    notify("simulating a task2-like circuit (IMU 104 Hz with dropped packets, 3 ToF at 10 Hz, mocap truth) ...")
    log = run_simulation("circuit", seed=seed)
    write_atomic(log_path, lambda tmp: write_csv_log(log, tmp), SIMULATED_LOG)
    notify("estimating (the first run compiles the filter; later runs load it from the cache) ...")
    result = run_log(log_path, options)
    index = write_run_report([result], out_dir / "report", config, notify)
    ev = result.evaluation
    return DemoResult(log.name, result.samples, result.duration_s, result.runtime_s, ev.accuracy, ev.nees_mean,
                      ev.rpe_translation_rmse_m, str(log_path), result.outputs, str(index))


@dataclass(frozen=True)
class SimulateResult:
    """A simulated log and where it was written."""

    path: str
    scenario: str
    seed: int
    samples: int
    duration_s: float

    def to_dict(self) -> dict:
        """Plain JSON-ready dict."""
        return asdict(self)


def simulate_log(scenario: str, out_path: Path | None = None, seed: int = 0, duration_s: float | None = None,
                 holes: bool = False, config: EstimatorConfig | None = None) -> SimulateResult:
    """Simulate ``scenario`` and write it as ``.csv`` or ``.mat`` (default ``<log name>.csv``).

    ``holes`` puts the example holes in the walls (:data:`arenaloc.simulation.sensors.EXAMPLE_HOLES`),
    through which a beam sees an outer wall. With ``config``, the robot rehearsed is that config's:
    its rangefinders and arena (:func:`arenaloc.simulation.simulate_config`; scenario ``tour`` drives
    anywhere in a polygon arena).
    """
    from .io.atomic import replaceable_file, write_atomic
    from .io.csv import write_csv_log
    from .io.own import SIMULATED_LOG
    from .io.simulink import write_plain_mat
    from .simulation import simulate as run_simulation
    from .simulation import simulate_config
    from .simulation.scenarios import log_name
    from .simulation.sensors import EXAMPLE_HOLES

    if out_path is not None and Path(out_path).suffix.lower() not in (".csv", ".mat"):
        raise ArenalocError(f"{out_path}: unknown output format {Path(out_path).suffix or '(no suffix)'}; "
                            "use .csv or .mat")
    path = Path(out_path) if out_path is not None else Path(f"{log_name(scenario, seed)}.csv")
    replaceable_file(path, SIMULATED_LOG)  # before a week of simulation, not after
    if config is not None:
        if holes:
            raise ArenalocError("--holes and --config: give the config's arena its holes as gaps between walls")
        log = simulate_config(config, scenario, seed=seed, duration_s=duration_s)
    else:
        options = {"wall_holes": EXAMPLE_HOLES} if holes else {}
        log = run_simulation(scenario, seed=seed, duration_s=duration_s, **options)
    if path.suffix.lower() == ".mat":
        others = [n for n in log.rangefinders if n not in ("tof1", "tof2", "tof3")]
        if others:
            raise ArenalocError(f"{path}: a MAT log holds only the Simulink signals Sensor_ToF1..3, not rangefinder(s) "
                                f"{', '.join(others)}; write .csv")
        write_plain_mat(log, path, SIMULATED_LOG)
    else:
        write_atomic(path, lambda tmp: write_csv_log(log, tmp), SIMULATED_LOG)
    return SimulateResult(str(path), scenario, seed, log.n_samples, log.duration_s)


def inspect_logs(paths: Sequence[Path], notify: Notify = _silent,
                 config: EstimatorConfig | None = None) -> list[LogSummary]:
    """The stream summary of each log (``inspect``), read through ``config.input``; ``to_dict()`` of
    each is its ``--json`` object."""
    from .inspection import summarize_log

    tof_streams = {sensor.stream for sensor in (config if config is not None else default_config()).tof.sensors}
    return [summarize_log(load_checked(p, config.tof.status_codes() if config is not None else (0,), notify, config),
                          tof_streams)
            for p in paths]


def bag_topics(path: Path, config: EstimatorConfig) -> list | None:
    """A bag's topics (type, messages, rate, what arenaloc reads from each), or None when ``path`` is no bag."""
    from .io.rosbag import bag_topics as topics, is_bag

    return topics(path, config) if is_bag(path) else None


# ------------------------------------------------------------------------------------------ bench


def default_data_dir() -> Path:
    """``$ARENALOC_DATA``, or ``../shared/data``: where ``bench`` looks for real logs."""
    return Path(os.environ.get("ARENALOC_DATA", "../shared/data"))


def _task_logs(data_dir: Path, needed_by: str | None) -> list[SensorLog]:
    from .io import load_log

    if not data_dir.is_dir():
        if needed_by:
            raise ArenalocError(f"{data_dir}: no such folder of real task logs ({needed_by} needs them)")
        return []
    paths = sorted(data_dir.glob("task*.mat"))
    if not paths and needed_by:
        raise ArenalocError(f"{data_dir}: no task*.mat logs in this folder ({needed_by} needs them)")
    return [load_log(p) for p in paths]


def bench_throughput(data_dir: Path | None = None, repeats: int = 5, long_hours: float = 1.0,
                     on_log: Callable[[LogBench], None] | None = None, notify: Notify = _silent) -> BenchResult:
    """Time the compiled runner, the streaming API, the reference and FilterPy on the real task logs
    (if ``data_dir`` has them) and the simulated circuit; ``on_log`` gets each log's figures as
    they come. With ``long_hours`` > 0, also the peak memory of a full-covariance run of a
    simulated log that long."""
    from dataclasses import replace

    from . import bench as b
    from .simulation import simulate as run_simulation

    config = default_config()
    data_dir = data_dir if data_dir is not None else default_data_dir()
    notes = [] if data_dir.is_dir() else [f"no real logs at {data_dir}: timing simulated data only"]
    logs = _task_logs(data_dir, None) + [run_simulation("circuit", seed=0)]
    filterpy = b.has_filterpy()
    if not filterpy:
        notes.append("FilterPy not installed (pip install 'arenaloc[bench]'): no baseline")
    rows = []
    with compile_notice(notify):  # around the first runs only: the timed repeats take long anyway
        b.warm_up(logs[-1], config)
    for log in logs:
        r = b.bench_log(log, config, repeats=repeats, filterpy=filterpy)
        rows.append(r)
        if on_log is not None:
            on_log(r)
    total = sum(r.samples for r in rows)

    def overall(attr: str) -> float | None:
        if any(getattr(r, attr) is None for r in rows):
            return None
        return total / sum(r.samples / getattr(r, attr) for r in rows)

    compiled, reference, fpy, compiled_none = (overall(a) for a in (
        "compiled_samples_per_s", "reference_samples_per_s", "filterpy_samples_per_s", "compiled_none_samples_per_s"))
    peak_mb, _ = b.peak_memory_of_run(max(logs, key=lambda lg: lg.n_samples), config)
    result = b.BenchResult(
        logs=rows, compiled_samples_per_s=compiled, reference_samples_per_s=reference,
        filterpy_samples_per_s=fpy, speedup_vs_filterpy=compiled / fpy if fpy else None,
        speedup_vs_reference=compiled / reference if reference else None, realtime_factor=compiled / 200.0,
        streaming_latency_median_us=float(np.median([r.streaming_latency_median_us for r in rows])),
        streaming_latency_p99_us=float(np.median([r.streaming_latency_p99_us for r in rows])),
        peak_memory_mb=peak_mb, notes=notes, compiled_none_samples_per_s=compiled_none,
        none_vs_full=compiled_none / compiled if compiled_none else None)
    if long_hours > 0:
        notify(f"simulating a {long_hours:g} h log for the memory test ...")
        # The circuit, as README's 1 h figures: over an hour the random drive's long stretches
        # with every beam on walls of one axis lose the filter for good (849 searches, 815 of them
        # ambiguous in the square), and the figure would time those searches, not the filter.
        long_log = run_simulation("circuit", seed=0, duration_s=3600.0 * long_hours)
        long_peak, long_rate = b.peak_memory_of_run(long_log, config, covariance="full")
        result = replace(result, long_log_hours=long_hours, long_log_peak_memory_mb=long_peak,
                         long_log_samples_per_s=long_rate, long_log_samples=long_log.n_samples)
    return result


def bench_faults(data_dir: Path | None = None, draws: int = 5,
                 on_row: Callable[[FaultResult], None] | None = None,
                 config: EstimatorConfig | None = None) -> list[FaultResult]:
    """Each real task log clean and with each fault injected (``bench --faults``), with ``config``
    (default: the shipped profile); needs the real logs."""
    from . import bench as b

    config = config or default_config()
    rows = []
    for log in _task_logs(data_dir if data_dir is not None else default_data_dir(), "--faults"):
        for r in b.fault_bench(log, config, draws=draws):
            rows.append(r)
            if on_row is not None:
                on_row(r)
    return rows


def bench_live(data_dir: Path | None = None, realtime_log: str = "task1_1", fast_log: str = "task2_1",
               notify: Notify = _silent) -> LiveBenchResult:
    """``bench --live``: the live loop on loopback UDP at 1x and as fast as possible, and the cost
    of a rewind (:mod:`arenaloc.live.bench`), on two real logs of ``data_dir``."""
    from .live.bench import live_bench
    from .live.loop import warm_up

    data_dir = data_dir if data_dir is not None else default_data_dir()
    paths = [data_dir / f"{name}.mat" for name in (realtime_log, fast_log)]
    for p in paths:
        if not p.is_file():
            raise ArenalocError(f"{p}: no such real log (bench --live replays it)")
    config = default_config()
    with compile_notice(notify):
        warm_up(config)
    return live_bench(paths[0], paths[1], config, notify=notify)


# -------------------------------------------------------------------------------------- calibrate


@dataclass(frozen=True)
class CalibrateResult:
    """A calibration, the profile written from it and its report. :meth:`to_dict` is ``calibrate --json``."""

    calibration: Calibration = field(repr=False)
    profile: str
    report: str | None = None
    #: Why the report could not be written (the profile was), or None.
    report_error: str | None = None

    def to_dict(self) -> dict:
        """Every calibrated figure with its uncertainty and source (``Calibration.summary``)."""
        return self.calibration.summary()


#: How a profile ``calibrate`` writes begins (what lets a later ``calibrate`` replace it, :data:`PROFILE`).
PROFILE_MARK = "# arenaloc robot profile, written by `arenaloc calibrate`"
#: A robot profile ``calibrate`` wrote.
PROFILE = OutputKind("robot profile (from `arenaloc calibrate`)", first_line_starts(PROFILE_MARK))


def calibrate_logs(paths: Sequence[Path], out_path: Path, base: EstimatorConfig, report_dir: Path | None = None,
                   notify: Notify = _silent, progress: Notify = _silent) -> CalibrateResult:
    """Calibrate the sensors from the logs, write the profile (TOML) and, with ``report_dir``, its report.

    ``notify`` gets the warnings about the logs, ``progress`` a line when writing the report takes a while."""
    import datetime

    from .calibration import calibrate as run_calibration
    from .calibration.report import report_files
    from .io.atomic import check_outputs, output_file, write_text_atomic

    output_file(out_path, PROFILE)  # before the work, not after
    if report_dir is not None:
        check_outputs(report_files(report_dir))
    # No status check: calibration decides per sensor which codes carry good ranges.
    loaded = [load_checked(p, None, notify, base) for p in paths]
    cal = run_calibration(loaded, base=base)
    names = " ".join(str(p) for p in paths)
    header = (f"{PROFILE_MARK} on {datetime.date.today().isoformat()}\n"
              f"# from: {names}\n"
              "# Sensor and geometry values are calibrated (accel.noise_mps2: the noise while driving;\n"
              "# accel.mount_yaw_deg: the board's yaw in the rangefinders' frame;\n"
              "# process.turning_speed_*: the speed while turning); other filter settings\n"
              "# (process, gating, stillness, init, timing, ToF gates) are the base config's.\n")
    write_text_atomic(out_path, header + cal.to_toml(base), PROFILE)
    index = report_error = None
    if report_dir is not None:
        from .calibration.report import write_report

        try:
            with notice_after(1.5, f"writing the calibration report into {report_dir} ...", progress):
                index = str(write_report(cal, loaded, report_dir))
        except ArenalocError as exc:  # the calibrated figures are not lost with the report
            report_error = str(exc)
    return CalibrateResult(cal, str(out_path), index, report_error)


# ------------------------------------------------------------------------------------------- tune


@dataclass(frozen=True)
class TuneRun:
    """A tune: the study's result, the leave-one-out folds, the config and report written.

    :meth:`to_dict` is ``tune --json``.
    """

    result: TuneResult
    #: The tuned config written, or None when it could not be (see ``error``).
    output: str | None
    folds: tuple[Fold, ...] | None = None
    trials_per_fold: int = 0
    report: str | None = None
    #: Why the tuned config or the report could not be written, or None.
    error: str | None = None

    def to_dict(self) -> dict:
        """The study's figures, the output path, the folds (``cv``) and the report path."""
        doc = self.result.to_dict()
        doc["output"] = self.output
        doc["cv"] = None if self.folds is None else {"method": "leave-one-out", "trials_per_fold": self.trials_per_fold,
                                                     "folds": [f.to_dict() for f in self.folds]}
        if self.report is not None:
            doc["report"] = self.report
        return doc


def tune_logs(paths: Sequence[Path], base: EstimatorConfig, out_path: Path, *, trials: int, storage: str | None,
              study_name: str, params_path: Path | None = None, resume: bool = False, report_dir: Path | None = None,
              leave_one_out: bool = False, executor: Workers | None = None, seed: int = 0, tolerance: float = 0.0,
              robust_weight: float = 0.0, progress: bool = False, notify: Notify = _silent,
              on_result: Callable[[TuneResult], None] | None = None,
              on_folds: Callable[[list[Fold]], None] | None = None) -> TuneRun:
    """Tune the filter settings on logs with ground truth (Optuna TPE) and write the best config.

    ``on_result`` / ``on_folds`` get the study's result and the folds as soon as each is known
    (the CLI prints them while the rest runs).
    """
    import datetime

    try:
        import optuna  # noqa: F401
    except ImportError:
        raise ArenalocError("tune needs Optuna, Dask and tqdm: pip install 'arenaloc[tune]'") from None
    from .executor import LOCAL
    from .io.atomic import check_outputs, output_file, write_text_atomic
    from .tuning.report import report_files
    from .tuning.space import DEFAULT_SEARCH_SPACE, load_search_space
    from .tuning.study import (TUNED_CONFIG, default_storage, leave_one_out as run_loo, redact, tune as run_tune,
                               tuned_toml)

    space = load_search_space(params_path, base) if params_path is not None else DEFAULT_SEARCH_SPACE
    loaded = [load_checked(p, base.tof.status_codes(), notify, base) for p in paths]
    names = [log.name for log in loaded]
    for p, log in zip(paths, loaded):
        if log.ground_truth is None:
            raise ArenalocError(f"{p}: no ground truth: tune scores configurations against it")
    if len(set(names)) != len(names):
        raise ArenalocError(f"two logs have the same name: {sorted({n for n in names if names.count(n) > 1})}")
    if leave_one_out and len(paths) < 2:
        raise ArenalocError("--cv leave-one-out needs at least two logs")
    del loaded
    abs_paths = [os.path.abspath(p) for p in paths]
    output_file(out_path, TUNED_CONFIG)  # before hours of trials, not after
    if report_dir is not None:
        check_outputs(report_files(report_dir, leave_one_out))
    storage = storage or default_storage(out_path)
    executor = executor if executor is not None else LOCAL
    notify(f"tuning {len(space)} settings on {', '.join(names)}: {trials} trials, study {study_name!r} in "
           f"{redact(storage)}, {executor.description}")
    common = {"trials": trials, "storage": storage, "study_name": study_name, "space": space, "resume": resume,
              "seed": seed, "executor": executor, "progress": progress, "names": names, "tolerance": tolerance,
              "robust_weight": robust_weight}
    result = run_tune(abs_paths, base, **common)
    if on_result is not None:
        on_result(result)
    folds = None
    if leave_one_out:
        folds = run_loo(abs_paths, base, **common)
        if on_folds is not None:
            on_folds(folds)
    output, index, error = str(out_path), None, None
    try:
        write_text_atomic(out_path, tuned_toml(result, datetime.date.today().isoformat()), TUNED_CONFIG)
    except ArenalocError as exc:  # the trials are in the storage; the result is still returned
        output, error = None, str(exc)
    if report_dir is not None:
        from .tuning.report import write_report

        try:
            with notice_after(1.5, f"writing the tune report into {report_dir} ...", notify):
                index = str(write_report(result, report_dir, folds))
        except ArenalocError as exc:
            error = "; ".join(e for e in (error, str(exc)) if e)
    return TuneRun(result, output, tuple(folds) if folds is not None else None, trials, index, error)
