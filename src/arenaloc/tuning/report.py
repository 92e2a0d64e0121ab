"""The report of a tune: PNG plots and an index.html beside them (matplotlib Agg, imported here only).

- ``history.png``: the objective of every complete trial, the best so far, the base config's;
- ``importance.png``: parameter importances (``optuna.importance``, PED-ANOVA), when the study has
  enough complete trials to estimate them (otherwise the page says why there are none);
- ``per_log.png``: position and yaw RMSE per log, base config vs tuned;
- ``cv.png`` (with leave-one-out): per fold, the held-out log's RMSE under the base config and
  the config tuned without it, and the tuned config's mean RMSE on its training logs.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from . import objective as obj
from .study import Fold, TuneResult, redact

from ..evaluation.report import STYLE
from ..io.atomic import check_outputs, output_folder, write_atomic, write_text_atomic
from ..io.own import GENERATOR_META, PNG_SOFTWARE, REPORT_FIGURE, REPORT_PAGE, OutputKind

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: Fewer complete trials than this: no importances.
MIN_TRIALS_FOR_IMPORTANCE = 5



def param_importances(result: TuneResult) -> tuple[dict[str, float] | None, str]:
    """Importances of the searched parameters, or None and the reason there are none."""
    complete = result.counts["complete"]
    if result.study is None:
        return None, "no study object (importances need the Optuna study)"
    if complete < MIN_TRIALS_FOR_IMPORTANCE:
        return None, f"only {complete} complete trials: importances need at least {MIN_TRIALS_FOR_IMPORTANCE}"
    import warnings

    import optuna

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            imp = optuna.importance.get_param_importances(result.study)
    except Exception as exc:  # noqa: BLE001 - too few or degenerate trials: say so, keep the report
        return None, f"importances could not be estimated: {type(exc).__name__}: {exc}"
    if not imp:
        return None, "importances could not be estimated (no parameter varied)"
    return {k: float(v) for k, v in imp.items()}, "PED-ANOVA (optuna.importance.get_param_importances)"


def _history_png(result: TuneResult, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    done = [t for t in result.trials if t.state == "COMPLETE" and t.value is not None]
    pruned = [t for t in result.trials if t.state == "PRUNED"]
    values = [t.value * 1e3 for t in done]
    lowest = min(values + [result.base_value * 1e3])
    # The interesting range: from the best to a little above the base; worse trials sit on the top edge.
    top = max(result.base_value * 1e3, lowest) * 1.25
    bottom = lowest - 0.1 * (top - lowest)
    if done:
        xs = [t.number for t in done]
        inside = [(x, y) for x, y in zip(xs, values) if y <= top]
        above = [x for x, y in zip(xs, values) if y > top]
        if inside:
            ax.plot(*zip(*inside), "o", ms=4, color="#1f77b4", label="complete trial")
        if above:
            ax.plot(above, [top] * len(above), "^", ms=6, color="#1f77b4", alpha=0.5,
                    label=f"complete, above {top:.1f} mm")
        best, run = [], float("inf")
        for y in values:
            run = min(run, y)
            best.append(run)
        ax.step(xs, best, where="post", color="#d62728", label="best so far")
    if pruned:
        ax.plot([t.number for t in pruned], [top] * len(pruned), "x", color="#888", label="pruned")
    ax.set_ylim(bottom, top * 1.02)
    ax.axhline(result.base_value * 1e3, color="#2ca02c", ls="--", lw=1, label="base config")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective [mm]")
    ax.set_title(f"study {result.study_name}: optimisation history")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _importance_png(importances: dict[str, float], path: Path) -> None:
    import matplotlib.pyplot as plt

    items = sorted(importances.items(), key=lambda kv: kv[1])
    fig, ax = plt.subplots(figsize=(8, 0.4 * len(items) + 1.2))
    ax.barh([k for k, _ in items], [v for _, v in items], color="#1f77b4")
    ax.set_xlabel("importance (normalised)")
    ax.set_title("parameter importances")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _per_log_png(result: TuneResult, path: Path) -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    names = [s.log for s in result.base_scores]
    x = np.arange(len(names))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, attr, scale, unit in ((a1, "position_rmse_m", 1e3, "position RMSE [mm]"),
                                  (a2, "yaw_rmse_deg", 1.0, "yaw RMSE [deg]")):
        ax.bar(x - 0.2, [getattr(s, attr) * scale for s in result.base_scores], 0.4, label="base config",
               color="#2ca02c")
        ax.bar(x + 0.2, [getattr(s, attr) * scale for s in result.best_scores], 0.4, label="tuned", color="#1f77b4")
        ax.set_xticks(x, names, rotation=20)
        ax.set_ylabel(unit)
        ax.grid(axis="y", alpha=0.3)
    a1.legend(fontsize=8, loc="lower left")
    fig.suptitle("best trial vs base config, per log")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _cv_png(folds: Sequence[Fold], path: Path) -> None:
    import matplotlib.pyplot as plt
    import numpy as np

    x = np.arange(len(folds))
    fig, ax = plt.subplots(figsize=(10, 3.8))
    ax.bar(x - 0.27, [f.default_test.position_rmse_m * 1e3 for f in folds], 0.27, label="held out, base config",
           color="#2ca02c")
    ax.bar(x, [f.test.position_rmse_m * 1e3 for f in folds], 0.27, label="held out, tuned without it",
           color="#1f77b4")
    ax.bar(x + 0.27, [f.train_position_rmse_m * 1e3 for f in folds], 0.27, label="training logs (mean), tuned",
           color="#aec7e8")
    ax.set_xticks(x, [f.held_out for f in folds], rotation=20)
    ax.set_ylabel("position RMSE [mm]")
    ax.set_title("leave-one-out")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _save(fig: Figure, path: Path) -> None:
    """``fig`` as a PNG marked as arenaloc's (:data:`~arenaloc.io.own.PNG_SOFTWARE`), atomically."""
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, metadata={"Software": PNG_SOFTWARE}), REPORT_FIGURE)


def report_files(out_dir: str | Path, leave_one_out: bool = False) -> list[tuple[Path, OutputKind]]:
    """The files :func:`write_report` may write (or remove: an earlier ``importance.png``) into ``out_dir``,
    ``cv.png`` with ``leave_one_out``, each with its kind (for :func:`arenaloc.io.atomic.check_outputs`)."""
    out = Path(out_dir)
    figures = ("history", "per_log", "importance") + (("cv",) if leave_one_out else ())
    return [(out / f"{name}.png", REPORT_FIGURE) for name in figures] + [(out / "index.html", REPORT_PAGE)]


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], left: int = 1) -> str:
    th = "".join(f'<th class="l">{html.escape(h)}</th>' if i < left else f"<th>{html.escape(h)}</th>"
                 for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(f'<td class="l">{html.escape(c)}</td>' if i < left else f"<td>{html.escape(c)}</td>"
                                    for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><tr>{th}</tr>{body}</table>"


def write_report(result: TuneResult, out_dir: str | Path, folds: Sequence[Fold] | None = None) -> Path:
    """Write the plots and ``index.html`` into ``out_dir``; returns the index's path."""
    import matplotlib

    matplotlib.use("Agg")
    out = output_folder(out_dir, "report folder")
    check_outputs(report_files(out, bool(folds)))
    _history_png(result, out / "history.png")
    _per_log_png(result, out / "per_log.png")
    importances, how = param_importances(result)
    if importances is not None:
        _importance_png(importances, out / "importance.png")
    elif REPORT_FIGURE.is_own(out / "importance.png"):  # an earlier report's, never someone's
        (out / "importance.png").unlink()
    c = result.counts
    parts = [f"<!doctype html><html><head><meta charset='utf-8'>{GENERATOR_META}<title>arenaloc tune: "
             f"{html.escape(result.study_name)}"
             f"</title><style>{STYLE}</style></head><body>",
             f"<h1>arenaloc tune: study {html.escape(result.study_name)}</h1>",
             f"<p>Storage {html.escape(redact(result.storage))}; logs {html.escape(', '.join(result.logs))}; "
             f"{c['finished']} trials finished ({c['complete']} complete, {c['pruned']} pruned"
             + (f", {c['failed']} failed" if c["failed"] else "") + f"); seed {result.seed}; {html.escape(result.executor)}.</p>",
             f"<p>Objective: {html.escape(obj.describe(result.robust_weight))}. Best trial #{result.best_number}: "
             f"<b>{result.best_value * 1e3:.3f} mm</b> (base config {result.base_value * 1e3:.3f} mm).</p>",
             "<h2>Optimisation history</h2><img src='history.png' alt='optimisation history'>",
             "<h2>Parameters</h2>",
             _table(["parameter", "range", "scale", "base", "tuned"],
                    [[p.key, f"{p.low:.4g} .. {p.high:.4g}", "log" if p.log else "linear",
                      f"{result.base_params.get(p.key, float('nan')):.5g}",
                      f"{result.best_params.get(p.key, float('nan')):.5g}"] for p in result.space]),
             "<h2>Parameter importances</h2>"]
    if importances is not None:
        parts.append(f"<p class='note'>{html.escape(how)}.</p><img src='importance.png' alt='parameter importances'>")
        parts.append(_table(["parameter", "importance"], [[k, f"{v:.3f}"] for k, v in importances.items()]))
    else:
        parts.append(f"<p class='note'>None: {html.escape(how)}.</p>")
    parts.append("<h2>Best vs base config, per log</h2><img src='per_log.png' alt='per-log metrics'>")
    parts.append(_table(["log", "base RMSE [m]", "tuned RMSE [m]", "base yaw [deg]", "tuned yaw [deg]",
                         "base max [m]", "tuned max [m]"],
                        [[b.log, f"{b.position_rmse_m:.5f}", f"{t.position_rmse_m:.5f}", f"{b.yaw_rmse_deg:.3f}",
                          f"{t.yaw_rmse_deg:.3f}", f"{b.max_position_error_m:.4f}", f"{t.max_position_error_m:.4f}"]
                         for b, t in zip(result.base_scores, result.best_scores)]))
    if folds:
        _cv_png(folds, out / "cv.png")
        parts.append("<h2>Leave-one-out</h2><p class='note'>Each fold tunes on the other logs with the same trial "
                     "budget and scores the held-out log. The base config was chosen on all logs, held-out one "
                     "included.</p><img src='cv.png' alt='leave-one-out'>")
        parts.append(_table(["held out", "train RMSE tuned [m]", "train RMSE base [m]", "test RMSE tuned [m]",
                             "test RMSE base [m]", "tuned / base"],
                            [[f.held_out, f"{f.train_position_rmse_m:.5f}", f"{f.default_train_position_rmse_m:.5f}",
                              f"{f.test.position_rmse_m:.5f}", f"{f.default_test.position_rmse_m:.5f}",
                              f"{f.test_ratio:.3f}"] for f in folds]))
    parts.append("</body></html>\n")
    return write_text_atomic(out / "index.html", "\n".join(parts), REPORT_PAGE)
