"""Optuna studies over the estimator configuration: tune on a set of logs, and leave-one-out.

A study lives in an Optuna storage (by default an SQLite file), so it survives a crash: every
finished trial is committed as it finishes. ``resume=True`` continues a study: trials that a
killed process left running are marked failed and their parameters queued again, and only the
trials missing to reach ``trials`` finished ones (complete or pruned) are run; finished trials are
never repeated. The study records its logs, search space, objective and base configuration, and
refuses a resume with different ones.

Trial 0 of a new study is the base configuration itself (recorded with the base's values as
the search space sees them: clipped into range, several ToF sensors' noise averaged), so the best
trial is never worse than the base on the logs tuned on, and is the base when nothing beats it.
Sampling is Optuna's multivariate TPE with a fixed seed; each trial scores the logs in the given
order, reporting the objective over the logs so far after each (pruned when it is worse than 75%
of the complete trials at that step, after 10 complete trials). Logs run on an
:class:`~.executor.Workers`; the decisions and numbers do not depend on where they run.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import re
import sys
import time
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import EstimatorConfig, config_to_toml
from ..errors import ArenalocError
from ..io.own import OutputKind, first_line_starts
from . import objective as obj
from ..executor import LOCAL, Workers
from .objective import LogScore
from .space import DEFAULT_SEARCH_SPACE, SearchSpace, apply_params
from .work import LogJob, evaluate_log

#: Pruner settings (see the module docstring).
PRUNE_PERCENTILE = 75.0
PRUNE_STARTUP_TRIALS = 10
#: Random trials before TPE models the objective.
TPE_STARTUP_TRIALS = 10
#: Trials within this fraction of the lowest objective count as equal (see :func:`choose_trial`);
#: 0: the lowest trial is the best. (Leave-one-out on the five task logs showed no gain from 0.5-2%.)
DEFAULT_TOLERANCE = 0.0
#: Schema of the metadata a study keeps (a resume with another schema is refused).
META_VERSION = 1


def default_storage(out_path: str | Path | None = None) -> str:
    """``sqlite:///arenaloc_tune.db`` next to ``out_path`` (the tuned file), else in the cwd."""
    folder = Path(out_path).parent if out_path is not None else Path(".")
    return f"sqlite:///{folder / 'arenaloc_tune.db'}"


def redact(url: str) -> str:
    """A storage URL without its password (for headers and reports)."""
    return re.sub(r"(://[^:/@]+:)[^@]*@", r"\1***@", url)


@dataclass(frozen=True)
class TrialRecord:
    """One finished (or failed) trial as the report shows it."""

    number: int
    state: str
    value: float | None
    params: dict[str, float]
    per_log: list[dict]
    failure: str | None = None

    def to_dict(self) -> dict:
        """Plain dict."""
        return {"number": self.number, "state": self.state, "value": self.value, "params": self.params,
                "per_log": self.per_log, "failure": self.failure}


@dataclass
class TuneResult:
    """What a tune found, with the base configuration's figures beside it."""

    study_name: str
    storage: str
    logs: list[str]
    space: SearchSpace
    trials_requested: int
    new_trials: int
    elapsed_s: float
    best_number: int
    best_value: float
    best_params: dict[str, float]
    best_config: EstimatorConfig
    best_scores: list[LogScore]
    base_params: dict[str, float]
    base_value: float
    base_scores: list[LogScore]
    trials: list[TrialRecord]
    executor: str = "local"
    seed: int | None = None
    tolerance: float = 0.0
    robust_weight: float = 0.0
    best_faulted: list[LogScore] = field(default_factory=list)
    base_faulted: list[LogScore] = field(default_factory=list)
    lowest_number: int = -1
    lowest_value: float = float("nan")
    study: Any = field(default=None, repr=False)  # the optuna.Study (in-process use only)

    @property
    def counts(self) -> dict[str, int]:
        """Trials by state: complete, pruned, failed, plus finished (complete + pruned)."""
        c = {"complete": 0, "pruned": 0, "failed": 0}
        for t in self.trials:
            key = {"COMPLETE": "complete", "PRUNED": "pruned", "FAIL": "failed"}.get(t.state)
            if key:
                c[key] += 1
        c["finished"] = c["complete"] + c["pruned"]
        return c

    @property
    def trials_per_s(self) -> float:
        """New trials per second of this call (NaN when none ran)."""
        return self.new_trials / self.elapsed_s if self.new_trials and self.elapsed_s > 0 else float("nan")

    def to_dict(self) -> dict:
        """Plain dict for JSON."""
        return {
            "study": self.study_name, "storage": redact(self.storage), "logs": self.logs,
            "objective": obj.describe(self.robust_weight), "robust_weight": self.robust_weight,
            "seed": self.seed, "executor": self.executor,
            "search_space": self.space.to_dict(),
            "trials": {"requested": self.trials_requested, "new": self.new_trials, **self.counts},
            "elapsed_s": self.elapsed_s, "trials_per_s": self.trials_per_s,
            "tolerance": self.tolerance,
            "best": {"number": self.best_number, "value": self.best_value, "params": self.best_params,
                     "per_log": [s.to_dict() for s in self.best_scores]},
            "lowest": {"number": self.lowest_number, "value": self.lowest_value},
            "base": {"value": self.base_value, "params": self.base_params,
                     "per_log": [s.to_dict() for s in self.base_scores]},
            **({"robust": {"best_per_log": [s.to_dict() for s in self.best_faulted],
                           "base_per_log": [s.to_dict() for s in self.base_faulted]}} if self.robust_weight else {}),
        }


def _quiet_optuna():  # noqa: ANN202 - module
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    return optuna


def _sqlite_path(url: str) -> Path | None:
    """The file of an ``sqlite:///`` storage URL (None for other storages)."""
    return Path(url[len("sqlite:///"):]) if url.startswith("sqlite:///") and len(url) > len("sqlite:///") else None


@contextlib.contextmanager
def _file_lock(path: Path, blocking: bool) -> Iterator[bool]:
    """An exclusive ``flock`` on ``path`` while the block runs; yields False if ``blocking`` is off and it is held.

    Where ``fcntl`` is missing (Windows) no lock is taken and it yields True.
    """
    try:
        import fcntl
    except ImportError:
        yield True
        return
    with open(path, "a+") as fh:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        try:
            fh.seek(0)
            fh.truncate()
            fh.write(f"{os.getpid()}\n")
            fh.flush()
            yield True
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


@contextlib.contextmanager
def study_lock(storage: str, study_name: str) -> Iterator[None]:
    """Hold the study for this process: a second ``tune`` of the same study in an SQLite storage is refused.

    A resume marks the trials it finds running as failed (a killed process left them), so two
    processes on one study would kill each other's live trials (``UpdateFinishedTrialError``).
    The lock is a file beside the database (``<db>.<study>.lock``), released when the process
    ends however it ends. Other storages (PostgreSQL, memory) are not locked.
    """
    path = _sqlite_path(storage)
    if path is None or not path.parent.is_dir():
        yield
        return
    lock = path.with_name(f"{path.name}.{re.sub(r'[^A-Za-z0-9_.-]', '_', study_name)}.lock")
    with _file_lock(lock, blocking=False) as held:
        if not held:
            raise ArenalocError(f"study {study_name!r} in {redact(storage)} is being tuned by another process "
                                f"(lock {lock}): wait for it, or use another --study")
        yield


def _storage(url: str):  # noqa: ANN202 - an optuna storage
    optuna = _quiet_optuna()
    if url in ("memory", ":memory:"):
        return optuna.storages.InMemoryStorage()
    if url.startswith("sqlite:///"):
        path = _sqlite_path(url) or Path("")
        if str(path) and not path.parent.is_dir():
            raise ArenalocError(f"{url}: folder {path.parent} does not exist")
        if path.is_dir():
            raise ArenalocError(f"{path}: is a folder, not an SQLite database (--storage)")
        # Two processes creating the tables of a new database at once race (IntegrityError on
        # alembic_version): one at a time, the second then finds them made.
        with _file_lock(path.with_name(path.name + ".lock"), blocking=True):
            try:
                # Wait for a lock instead of failing at once (a reader such as a second tune or a test).
                store = optuna.storages.RDBStorage(url, engine_kwargs={"connect_args": {"timeout": 60}})
            except Exception as exc:  # noqa: BLE001 - sqlalchemy/alembic raise many types for a bad file
                detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise ArenalocError(f"{path}: not an Optuna storage (damaged, or another program's SQLite "
                                    f"database?): {detail}") from None
        _sqlite_wal(store.engine)
        return store
    try:
        return optuna.storages.RDBStorage(url)
    except Exception as exc:  # noqa: BLE001 - bad URL, missing driver, unreachable database
        raise ArenalocError(f"storage {redact(url)}: {type(exc).__name__}: {exc}") from None


def _sqlite_wal(engine) -> None:  # noqa: ANN001 - sqlalchemy Engine
    """Write-ahead log, synced at checkpoints: a commit costs no fsync, and a killed process loses
    nothing committed (only a power cut can lose the last commits); readers never block the writer."""
    from sqlalchemy import event

    def on_connect(dbapi_connection, _record) -> None:  # noqa: ANN001
        cur = dbapi_connection.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    event.listen(engine, "connect", on_connect)
    engine.dispose()  # connections opened while creating the tables get the pragmas too


def _config_digest(config: EstimatorConfig) -> str:
    return hashlib.sha1(config_to_toml(config).encode()).hexdigest()[:16]


def evaluate(config: EstimatorConfig, paths: Sequence[str | Path], executor: Workers | None = None,
             init: str = "gt", fault: str | None = None) -> list[LogScore]:
    """Score every log under one configuration (all logs, no pruning)."""
    executor = executor or LOCAL
    return list(executor.map(evaluate_log, [LogJob(str(p), config, init, fault) for p in paths]))


def _metadata(names: Sequence[str], space: SearchSpace, base: EstimatorConfig,
              robust_weight: float) -> dict[str, Any]:
    return {"arenaloc_meta_version": META_VERSION, "logs": list(names), "search_space": space.to_dict(),
            "objective": obj.describe(robust_weight), "base_config_sha1": _config_digest(base)}


def _check_resume(study, meta: dict[str, Any], name: str) -> None:  # noqa: ANN001 - optuna.Study
    have = study.user_attrs
    if have.get("arenaloc_meta_version") != META_VERSION:
        raise ArenalocError(f"study {name!r} was not made by this version of arenaloc tune: use another --study")
    for key, what in (("logs", "other logs"), ("search_space", "another search space"),
                      ("objective", "another objective"), ("base_config_sha1", "another base configuration")):
        if have.get(key) != meta[key]:
            extra = f" ({have.get(key)}, not {meta[key]})" if key == "logs" else ""
            raise ArenalocError(f"study {name!r} was tuned with {what}{extra}: cannot resume it with these; "
                                "use another --study")


def _check_stored_trials(study, name: str, storage: str) -> None:  # noqa: ANN001 - optuna.Study
    """An :class:`ArenalocError` unless every stored trial can be read and every finished one has a
    finite objective and numeric parameters (a table edited by hand, or damaged, made optuna fail
    deep inside with an AssertionError or a TypeError)."""
    from optuna.trial import TrialState

    where = f"study {name!r} in {redact(storage)}"
    try:
        trials = study.get_trials(deepcopy=False)
    except Exception as exc:  # noqa: BLE001 - whatever optuna raises on rows it cannot rebuild
        raise ArenalocError(f"{where}: its stored trials cannot be read ({type(exc).__name__}"
                            f"{': ' + str(exc) if str(exc) else ''}); use another --storage or --study") from None
    for t in trials:
        if t.state is not TrialState.COMPLETE:
            continue
        numbers = [t.value, *t.params.values()]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in numbers):
            raise ArenalocError(f"{where}: trial {t.number} holds a value that is not a finite number "
                                f"(objective {t.value!r}); use another --storage or --study")


def open_study(name: str, storage: str, names: Sequence[str], space: SearchSpace, base: EstimatorConfig,
               seed: int | None, resume: bool, robust_weight: float = 0.0):  # noqa: ANN201 - optuna.Study
    """Create the study (trial 0 queued: the base config), or load it for a resume."""
    optuna = _quiet_optuna()
    store = _storage(storage)
    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=TPE_STARTUP_TRIALS)
    pruner = optuna.pruners.PercentilePruner(PRUNE_PERCENTILE, n_startup_trials=PRUNE_STARTUP_TRIALS)
    meta = _metadata(names, space, base, robust_weight)
    try:
        study = optuna.load_study(study_name=name, storage=store, sampler=sampler, pruner=pruner)
    except KeyError:
        study = None
    if study is not None:
        if not resume:
            raise ArenalocError(f"study {name!r} already exists in {redact(storage)}: give --resume to continue it "
                                "or --study NAME for a new one")
        _check_resume(study, meta, name)
        from optuna.trial import TrialState

        _check_stored_trials(study, name, storage)
        for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            # Left running by a process that died: not finished, so run its parameters again.
            study.tell(t.number, state=TrialState.FAIL)
            attrs = {"retry_of": t.number}
            if t.user_attrs.get("base_config"):
                attrs["base_config"] = True
            study.enqueue_trial(dict(t.params), user_attrs=attrs)
        return study
    study = optuna.create_study(study_name=name, storage=store, sampler=sampler, pruner=pruner,
                                direction="minimize")
    for key, value in meta.items():
        study.set_user_attr(key, value)
    study.enqueue_trial(space.values_of(base), user_attrs={"base_config": True})
    return study


def _run_trial(study, space: SearchSpace, base: EstimatorConfig, paths: Sequence[str],  # noqa: ANN001
               executor: Workers, init: str, robust_weight: float = 0.0) -> None:
    from optuna.trial import TrialState

    trial = study.ask()
    params = space.suggest(trial)
    try:
        # The queued base trial runs the base config itself (its parameters are the base's values
        # as the search space sees them: clipped into range, several sensors' values averaged).
        config = base if trial.user_attrs.get("base_config") else apply_params(base, params)
    except Exception as exc:  # noqa: BLE001 - a combination the config rejects fails the trial
        trial.set_user_attr("failure", f"invalid configuration: {exc}")
        study.tell(trial, state=TrialState.PRUNED)
        return
    robust = bool(robust_weight)
    jobs = []
    for p in paths:
        jobs.append(LogJob(p, config, init))
        if robust:
            jobs.append(LogJob(p, config, init, fault=obj.ROBUST_FAULT))
    scores: list[LogScore] = []
    faulted: list[LogScore] = []
    results = executor.map(evaluate_log, jobs)

    def record() -> None:
        trial.set_user_attr("per_log", [x.to_dict() for x in scores])
        if robust:
            trial.set_user_attr("per_log_faulted", [x.to_dict() for x in faulted])

    try:
        for step in range(len(paths)):
            s = next(results)
            scores.append(s)
            if robust:
                faulted.append(next(results))
            why = obj.failure(s) or (obj.robust_failure(faulted[-1]) if robust else None)
            if why:
                record()
                trial.set_user_attr("failure", why)
                study.tell(trial, state=TrialState.PRUNED)
                return
            value = obj.score(scores, faulted, robust_weight)
            if step + 1 == len(paths):
                record()
                study.tell(trial, value)
                return
            trial.report(value, step)
            if trial.should_prune():
                record()
                study.tell(trial, state=TrialState.PRUNED)
                return
    finally:
        results.close()


def _records(study) -> list[TrialRecord]:  # noqa: ANN001 - optuna.Study
    out = []
    for t in study.get_trials(deepcopy=False):
        out.append(TrialRecord(t.number, t.state.name, t.value if t.state.name == "COMPLETE" else None,
                               dict(t.params), list(t.user_attrs.get("per_log", [])), t.user_attrs.get("failure")))
    return out


def _finished(study) -> int:  # noqa: ANN001 - optuna.Study
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))


def tune(paths: Sequence[str | Path], base: EstimatorConfig, *, trials: int, storage: str, study_name: str,
         space: SearchSpace = DEFAULT_SEARCH_SPACE, resume: bool = False, seed: int | None = 0,
         executor: Workers | None = None, init: str = "gt", progress: bool = False,
         names: Sequence[str] | None = None, tolerance: float = DEFAULT_TOLERANCE,
         robust_weight: float = 0.0) -> TuneResult:
    """Tune ``space`` over the logs at ``paths`` at once until the study has ``trials`` finished trials.

    ``names`` are the logs' names (default: file stems); the study records them. ``progress``
    shows a progress bar on stderr. The result's best trial is :func:`choose_trial`'s.
    """
    if trials < 1:
        raise ArenalocError(f"--trials must be at least 1, got {trials}")
    if not (0.0 <= tolerance < 1.0):
        raise ArenalocError(f"--tolerance must be in [0, 1), got {tolerance}")
    executor = executor or LOCAL
    paths = [str(p) for p in paths]
    names = list(names) if names is not None else [Path(p).stem for p in paths]
    if robust_weight < 0 or not math.isfinite(robust_weight):
        raise ArenalocError(f"--robust must be a finite weight >= 0, got {robust_weight}")
    with study_lock(storage, study_name):
        return _tune_locked(paths, base, trials, storage, study_name, space, resume, seed, executor, init, progress,
                            names, tolerance, robust_weight)


def _tune_locked(paths: list[str], base: EstimatorConfig, trials: int, storage: str, study_name: str,  # noqa: PLR0913
                 space: SearchSpace, resume: bool, seed: int | None, executor: Workers, init: str, progress: bool,
                 names: list[str], tolerance: float, robust_weight: float) -> TuneResult:
    """:func:`tune` once its study is held by this process."""
    study = open_study(study_name, storage, names, space, base, seed, resume, robust_weight)
    done = _finished(study)
    todo = max(0, trials - done)
    start = time.perf_counter()
    bar = None
    if progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=trials, initial=done, desc=study_name, unit="trial", file=sys.stderr, leave=False,
                   dynamic_ncols=True)
    try:
        for _ in range(todo):
            _run_trial(study, space, base, paths, executor, init, robust_weight)
            if bar is not None:
                bar.update(1)
                best = _best_value(study)
                if best is not None:
                    bar.set_postfix_str(f"best {best:.5f} m", refresh=False)
    finally:
        if bar is not None:
            bar.close()
    elapsed = time.perf_counter() - start
    records = _records(study)
    base_params = space.values_of(base)
    lowest = _best_trial(study)
    best_trial = choose_trial(study, space, base_params, tolerance)
    if best_trial is None:
        raise ArenalocError(f"study {study_name!r}: no trial completed ({len(records)} pruned or failed); "
                            "widen or move the search space")
    best_params = dict(best_trial.params)
    best_config = base if best_trial.user_attrs.get("base_config") else apply_params(base, best_params)
    robust = bool(robust_weight)
    base_scores = evaluate(base, paths, executor, init)
    base_faulted = evaluate(base, paths, executor, init, obj.ROBUST_FAULT) if robust else []
    best_scores = [LogScore(**d) for d in best_trial.user_attrs.get("per_log", [])]
    best_faulted = [LogScore(**d) for d in best_trial.user_attrs.get("per_log_faulted", [])]
    if len(best_scores) != len(paths):
        best_scores = evaluate(best_config, paths, executor, init)
    if robust and len(best_faulted) != len(paths):
        best_faulted = evaluate(best_config, paths, executor, init, obj.ROBUST_FAULT)
    return TuneResult(
        study_name=study_name, storage=storage, logs=names, space=space, trials_requested=trials, new_trials=todo,
        elapsed_s=elapsed, best_number=best_trial.number, best_value=float(best_trial.value),
        best_params=best_params, best_config=best_config, best_scores=best_scores,
        base_params=base_params, base_value=obj.score(base_scores, base_faulted, robust_weight),
        base_scores=base_scores, robust_weight=robust_weight,
        best_faulted=best_faulted, base_faulted=base_faulted,
        trials=records, executor=executor.description, seed=seed, tolerance=tolerance,
        lowest_number=lowest.number, lowest_value=float(lowest.value), study=study)


def _best_trial(study):  # noqa: ANN001, ANN202 - optuna objects
    from optuna.trial import TrialState

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not complete:
        return None
    # Lowest value; ties go to the earliest trial (the base config first).
    return min(complete, key=lambda t: (t.value, t.number))


def distance_to_base(params: dict[str, float], base_params: dict[str, float], space: SearchSpace) -> float:
    """RMS over the parameters of the step from the base, each in units of its range on its scale."""
    total, n = 0.0, 0
    for p in space:
        if p.key not in params or p.key not in base_params:
            continue
        v, b = float(params[p.key]), float(base_params[p.key])
        if p.log:
            d = (math.log(v) - math.log(b)) / (math.log(p.high) - math.log(p.low))
        else:
            d = (v - b) / (p.high - p.low)
        total += d * d
        n += 1
    return math.sqrt(total / n) if n else 0.0


def choose_trial(study, space: SearchSpace, base_params: dict[str, float], tolerance: float):  # noqa: ANN001, ANN201
    """The trial a tune writes out: among complete trials whose objective is within ``tolerance``
    (a fraction) of the lowest, the one closest to the base config (:func:`distance_to_base`).

    Small differences in the objective are not to be trusted: a setting that lets two or three
    readings through the gate in one fast turn moves a log's RMSE by 15%, so the lowest of many
    trials is partly luck; among settings that score the same within the tolerance, the one that
    changes the base least is the safer guess. With ``tolerance = 0`` (the default) it is the
    lowest trial (the earliest of equal ones: the base config first).
    """
    from optuna.trial import TrialState

    lowest = _best_trial(study)
    if lowest is None:
        return None
    limit = float(lowest.value) + tolerance * abs(float(lowest.value))
    near = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.value <= limit]
    return min(near, key=lambda t: (0.0 if t.user_attrs.get("base_config") else
                                    distance_to_base(t.params, base_params, space), t.value, t.number))


def _best_value(study) -> float | None:  # noqa: ANN001
    t = _best_trial(study)
    return None if t is None else float(t.value)


@dataclass
class Fold:
    """One leave-one-out fold: tuned on all logs but one, scored on that one."""

    held_out: str
    result: TuneResult
    test: LogScore
    default_test: LogScore

    @property
    def train_position_rmse_m(self) -> float:
        """Mean position RMSE of the tuned config over the fold's training logs."""
        return _mean([s.position_rmse_m for s in self.result.best_scores])

    @property
    def default_train_position_rmse_m(self) -> float:
        """The same for the base config."""
        return _mean([s.position_rmse_m for s in self.result.base_scores])

    @property
    def test_ratio(self) -> float:
        """Held-out position RMSE, tuned / base (above 1: tuning made the held-out log worse)."""
        return self.test.position_rmse_m / self.default_test.position_rmse_m

    def to_dict(self) -> dict:
        """Plain dict for JSON."""
        return {
            "held_out": self.held_out, "study": self.result.study_name, "train_logs": self.result.logs,
            "best_value": self.result.best_value, "best_number": self.result.best_number,
            "params": self.result.best_params, "trials": {"new": self.result.new_trials, **self.result.counts},
            "train_position_rmse_m": self.train_position_rmse_m,
            "default_train_position_rmse_m": self.default_train_position_rmse_m,
            "test_position_rmse_m": self.test.position_rmse_m,
            "default_test_position_rmse_m": self.default_test.position_rmse_m,
            "test_yaw_rmse_deg": self.test.yaw_rmse_deg, "default_test_yaw_rmse_deg": self.default_test.yaw_rmse_deg,
            "test_ratio": self.test_ratio,
        }


def _mean(v: Sequence[float]) -> float:
    return sum(v) / len(v) if v else float("nan")


def fold_study_name(study_name: str, held_out: str) -> str:
    """Name of the leave-one-out study that holds out ``held_out``."""
    return f"{study_name}.loo.{held_out}"


def leave_one_out(paths: Sequence[str | Path], base: EstimatorConfig, *, trials: int, storage: str,
                  study_name: str, space: SearchSpace = DEFAULT_SEARCH_SPACE, resume: bool = False,
                  seed: int | None = 0, executor: Workers | None = None, init: str = "gt",
                  progress: bool = False, names: Sequence[str] | None = None,
                  tolerance: float = DEFAULT_TOLERANCE, robust_weight: float = 0.0) -> list[Fold]:
    """For each log: tune on the others (``trials`` each, study ``<study>.loo.<log>``), score it."""
    if len(paths) < 2:
        raise ArenalocError("leave-one-out needs at least two logs")
    executor = executor or LOCAL
    paths = [str(p) for p in paths]
    names = list(names) if names is not None else [Path(p).stem for p in paths]
    folds = []
    for i, (held_path, held) in enumerate(zip(paths, names)):
        train = paths[:i] + paths[i + 1:]
        train_names = names[:i] + names[i + 1:]
        r = tune(train, base, trials=trials, storage=storage, study_name=fold_study_name(study_name, held),
                 space=space, resume=resume, seed=seed, executor=executor, init=init, progress=progress,
                 names=train_names, tolerance=tolerance, robust_weight=robust_weight)
        test, default_test = evaluate(r.best_config, [held_path], executor, init)[0], \
            evaluate(base, [held_path], executor, init)[0]
        folds.append(Fold(held, r, test, default_test))
    return folds


#: How a tuned file begins (what lets a later ``tune`` replace it, :data:`TUNED_CONFIG`).
TUNED_MARK = "# arenaloc configuration tuned by `arenaloc tune`"
#: A tuned configuration ``tune`` wrote.
TUNED_CONFIG = OutputKind("tuned configuration (from `arenaloc tune`)", first_line_starts(TUNED_MARK))


def tuned_header(result: TuneResult, when: str) -> str:
    """Comment lines for the tuned TOML file: study, objective, date, what changed."""
    c = result.counts
    lines = [
        f"{TUNED_MARK} on {when}",
        f"# study: {result.study_name} in {redact(result.storage)}; best trial #{result.best_number} of "
        f"{c['finished']} finished ({c['complete']} complete, {c['pruned']} pruned); seed {result.seed}",
        f"# logs: {' '.join(result.logs)}",
        f"# objective: {obj.describe(result.robust_weight)}",
        f"# objective value: {result.best_value:.6f} m (base config {result.base_value:.6f} m)"
        + (f"; lowest trial #{result.lowest_number} {result.lowest_value:.6f} m, chosen as the closest to the "
           f"base within {result.tolerance:.1%} of it" if result.tolerance else ""),
        "# tuned values (base -> tuned):",
    ]
    for p in result.space:
        lines.append(f"#   {p.key} = {result.base_params.get(p.key, float('nan')):.6g} -> "
                     f"{result.best_params.get(p.key, float('nan')):.6g}")
    return "\n".join(lines) + "\n"


def tuned_toml(result: TuneResult, when: str) -> str:
    """The tuned configuration as a complete TOML file with :func:`tuned_header`."""
    return tuned_header(result, when) + config_to_toml(result.best_config)

