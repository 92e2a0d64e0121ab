"""Moved to :mod:`arenaloc.executor` (``run --jobs/--dask`` uses it too); kept so old imports work."""

from ..executor import DaskExecutor, Executor, LocalExecutor, ProcessExecutor, make_executor

__all__ = ["DaskExecutor", "Executor", "LocalExecutor", "ProcessExecutor", "make_executor"]
