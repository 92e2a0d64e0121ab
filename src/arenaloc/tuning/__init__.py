"""Tuning the estimator's settings on logs with ground truth, and running logs in parallel.

- :mod:`.space`: the search space (dotted config keys and ranges), ``--params`` files;
- :mod:`.objective`: the one number a configuration is judged by;
- :mod:`arenaloc.executor` (re-exported): where per-log work runs (this process, local processes, a Dask cluster);
- :mod:`.work`: what a worker does (read a log by path, run it, score it);
- :mod:`.study`: Optuna studies (tune, resume, leave-one-out) and the tuned TOML file;
- :mod:`.report`: plots and an HTML page of a tune.

Optuna, Dask and tqdm (``pip install 'arenaloc[tune]'``) are imported only where they are used,
so importing this package costs nothing.
"""

from ..executor import Workers, make_executor
from .objective import DESCRIPTION as OBJECTIVE, LogScore, objective_value
from .space import DEFAULT_SEARCH_SPACE, Param, SearchSpace, apply_params, load_search_space

__all__ = ["DEFAULT_SEARCH_SPACE", "OBJECTIVE", "LogScore", "Param", "SearchSpace", "apply_params",
           "load_search_space", "make_executor", "objective_value", "Workers"]
