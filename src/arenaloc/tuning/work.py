"""What a worker does for a tune: run one log under one configuration and score it.

Workers get a path, not the log: each reads the file itself and keeps the last few logs it read
(keyed by path, size, modification time and the config's input mapping), so a worker that scores many trials reads each log
once. It also keeps the start candidates of each log (the start pose and the sensor frame's yaw
offset, found by a grid search over the first ToF readings that costs ten times the filter run),
keyed on what the search read: the first search runs on a config that records every value the
search reads (:class:`ReadRecorder`), and a later config reuses the candidates when it has the
same values there (a search that reads nothing the trials change is run once per log).
:func:`evaluate_log` then runs the filter from each candidate and keeps the best fit, or for a blind
start the candidate its scoring runs choose, moved as :func:`arenaloc.estimator.batch.chosen_blind_start`
moves it, as :func:`arenaloc.estimator.batch.localize` does (tests hold the two to the same
numbers). A global start is searched again for every trial (:func:`arenaloc.estimator.batch.best_start`).
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass

from ..config import EstimatorConfig
from .objective import LogScore

#: How many logs a worker keeps in memory.
CACHE_SIZE = 16
_CACHE: OrderedDict[tuple, object] = OrderedDict()
#: (log key, fault, start) -> list of (values the search read, its candidates).
_STARTS: OrderedDict[tuple, list] = OrderedDict()


class ReadRecorder:
    """A read-only view of a config (pydantic model) that records the dotted path and value of
    every leaf read through it (sub-models and tuples of sub-models are wrapped in turn)."""

    def __init__(self, model: object, reads: dict[str, object], prefix: str = "") -> None:
        object.__setattr__(self, "_model", model)
        object.__setattr__(self, "_reads", reads)
        object.__setattr__(self, "_prefix", prefix)

    def __getattr__(self, name: str) -> object:
        from pydantic import BaseModel

        value = getattr(self._model, name)
        path = f"{self._prefix}{name}"
        if isinstance(value, BaseModel):
            return ReadRecorder(value, self._reads, path + ".")
        if isinstance(value, tuple) and value and all(isinstance(v, BaseModel) for v in value):
            self._reads[path + ".__len__"] = len(value)
            return tuple(ReadRecorder(v, self._reads, f"{path}[{i}].") for i, v in enumerate(value))
        self._reads[path] = value
        return value

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("a recorded config is read-only")


def read_path(config: object, path: str) -> object:
    """The value at a path :class:`ReadRecorder` recorded (``tof.sensors[0].angle_deg``, ``tof.sensors.__len__``)."""
    import re

    value = config
    for part in path.split("."):
        if part == "__len__":
            return len(value)
        m = re.fullmatch(r"(\w+)\[(\d+)\]", part)
        value = getattr(value, m.group(1))[int(m.group(2))] if m else getattr(value, part)
    return value


def _log_key(path: str, config: EstimatorConfig | None) -> tuple:
    """The file (path, size, modification time) and what reading it takes from ``config``: the
    input mapping and the rangefinders (names and validity codes), as :func:`load_log` reads them."""
    st = os.stat(path)
    # Only what the readers take, so trials that tune noise or gates share one read.
    reading = None if config is None else (
        config.input.model_dump_json(), config.timing.use_sample_clock,
        tuple((s.stream, config.tof.limits(s).valid_status) for s in config.tof.sensors))
    return (os.path.abspath(path), st.st_size, st.st_mtime_ns, reading)


def cached_log(path: str, config: EstimatorConfig | None = None):  # noqa: ANN201 - SensorLog
    """The log at ``path`` read with ``config``'s input mapping, once per worker process (a changed
    file or mapping is read again)."""
    from ..io import load_log

    key = _log_key(path, config)
    log = _CACHE.get(key)
    if log is None:
        log = load_log(path, config)
        _CACHE[key] = log
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return log


def start_candidates(path: str, log, config: EstimatorConfig, init: str,  # noqa: ANN001 - SensorLog
                     fault: str | None = None) -> list:
    """``batch.start_candidates`` of the log (read from ``path``, with ``fault`` applied), cached per
    worker and keyed on the config values the search read (see the module docstring)."""
    from ..estimator.batch import start_candidates as search
    from ..estimator.start import StartKind, as_start

    start = as_start(init, config)
    if start.kind is StartKind.BLIND:
        return search(log, config, start)  # a blind search per trial, as before: its config is rebuilt inside
    key = (_log_key(path, config), fault, start)
    entries = _STARTS.setdefault(key, [])
    _STARTS.move_to_end(key)
    for reads, starts in entries:
        if all(_same(read_path(config, p), v) for p, v in reads.items()):
            return starts
    reads: dict[str, object] = {}
    starts = search(log, ReadRecorder(config, reads), start)
    entries.append((reads, starts))
    del entries[:-4]
    while len(_STARTS) > 4 * CACHE_SIZE:
        _STARTS.popitem(last=False)
    return starts


def _same(a: object, b: object) -> bool:
    try:
        return bool(a == b)
    except ValueError:  # arrays
        import numpy as np

        return bool(np.array_equal(a, b))


#: Faults a job may apply to its log before running it (name -> SensorLog -> SensorLog).
FAULTS = ("drop_tof",)


def faulted_log(path: str, fault: str | None, config: EstimatorConfig | None = None):  # noqa: ANN201 - SensorLog
    """The log at ``path`` (read with ``config``'s mapping) with ``fault`` applied (deterministic),
    cached like :func:`cached_log`."""
    log = cached_log(path, config)
    if fault is None:
        return log
    if fault not in FAULTS:
        raise ValueError(f"unknown fault {fault!r}")
    key = (*_log_key(path, config), fault)
    out = _CACHE.get(key)
    if out is None:
        from ..faults import drop_tof

        out = drop_tof(log, 0.5, seed=0)
        _CACHE[key] = out
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    return out


@dataclass(frozen=True)
class LogJob:
    """Score the log at ``path`` under ``config``, starting as ``init`` says (see ``localize``).

    ``fault``: ``"drop_tof"`` runs the log with half of every ToF sensor's readings dropped
    (:func:`arenaloc.faults.drop_tof`, seed 0), for the objective's robustness term.
    """

    path: str
    config: EstimatorConfig
    init: str = "gt"
    fault: str | None = None


def evaluate_log(job: LogJob) -> LogScore:
    """Position and yaw RMSE of one log under one configuration (deterministic).

    A log that cannot be read raises (the whole tune stops); a filter that fails on this
    configuration (any exception while estimating) gives a score with ``error`` set, which fails
    the trial.
    """
    import time

    import numpy as np

    from ..estimator.batch import best_start, chosen_blind_start, run_estimator, tof_consistency
    from ..estimator.start import StartKind, as_start
    from ..evaluation.metrics import accuracy

    log = faulted_log(job.path, job.fault, job.config)
    if log.ground_truth is None:
        return LogScore(log.name, float("nan"), float("nan"), error="no ground truth")
    start = time.perf_counter()
    try:
        with np.errstate(all="ignore"):
            kind = as_start(job.init, job.config).kind
            if kind is StartKind.GLOBAL:
                est = run_estimator(log, job.config, **best_start(log, job.config, job.init).run_kwargs(),
                                    covariance="none")
            elif kind is StartKind.BLIND:
                starts = start_candidates(job.path, log, job.config, job.init, job.fault)
                est = run_estimator(log, job.config, **chosen_blind_start(log, job.config, starts).run_kwargs(),
                                    covariance="none")
            else:
                starts = start_candidates(job.path, log, job.config, job.init, job.fault)
                runs = [run_estimator(log, job.config, np.array(pose), blind=blind, frame_yaw_offset_rad=offset,
                                      covariance="none") for pose, blind, offset in starts]
                est = min(runs, key=tof_consistency)
            acc = accuracy(est.X, log.ground_truth)
    except Exception as exc:  # noqa: BLE001 - a setting that breaks the filter fails its trial
        return LogScore(log.name, float("nan"), float("nan"), runtime_s=time.perf_counter() - start,
                        error=f"{type(exc).__name__}: {exc}")
    return LogScore(log.name, float(acc.position_rmse_m), float(acc.yaw_rmse_deg), float(acc.max_position_error_m),
                    time.perf_counter() - start)
