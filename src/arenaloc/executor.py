"""Where per-log work runs: in this process, in local worker processes, or on a Dask cluster.

One interface for every batch job of the package (``arenaloc run --jobs/--dask`` and the trials
of ``arenaloc tune``): :func:`make_executor` returns an :class:`Executor` whose ``map(fn, items)``
yields ``fn(item)`` for each item, in the items' order, whatever order the workers finish in.
``fn`` must be a module-level function (workers import it by name) and items small (paths and
configs, not arrays): workers read the logs themselves. An exception raised by ``fn`` on a worker
is raised again in the caller, at its item's place in the order.

Dask workers must see the same files at the same paths (a shared filesystem), and have arenaloc
installed in the same version.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any

from .errors import ArenalocError


class Executor:
    """Runs ``fn`` over items; subclasses decide where. Use as a context manager or call close()."""

    #: How many items run at once.
    workers: int = 1
    #: One line saying where work runs (``local``, ``2 processes``, ``dask tcp://...``).
    description: str = "local"

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
        """``fn(item)`` for each item, in order (lazily: a local executor stops where the caller stops)."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the workers (a Dask cluster is left running; only the connection closes)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LocalExecutor(Executor):
    """In this process, one item after the other (the default, and the reference for the others)."""

    workers = 1
    description = "local"

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
        for item in items:
            yield fn(item)


def _die_with_parent(parent_pid: int) -> None:
    """Worker initializer: end this worker when the process that started it ends.

    A worker left running after its parent was killed would go on writing outputs nobody asked
    for any more. On Linux the kernel sends SIGTERM at the parent's death (``PR_SET_PDEATHSIG``,
    which also covers ``kill -9``); elsewhere a daemon thread polls the parent's pid.
    """
    import os
    import signal
    import sys
    import threading
    import time

    if sys.platform.startswith("linux"):
        import ctypes

        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before the line above took effect
        os._exit(1)
    # SIGTERM (the parent's death, or the parent stopping its workers) ends the task as an
    # exception, so that a file being written is abandoned cleanly (its temporary file removed).
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="arenaloc-parent-watch").start()


class ProcessExecutor(Executor):
    """``jobs`` local worker processes (started with ``spawn`` on first use and kept).

    Workers end with their parent (see :func:`_die_with_parent`), and are terminated, not
    waited for, when the parent stops early (an error, Ctrl-C, SIGTERM).
    """

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ArenalocError(f"--jobs must be at least 1, got {jobs}")
        self.workers = jobs
        self.description = f"{jobs} local processes"
        self._pool = None

    def _get_pool(self):  # noqa: ANN202 - ProcessPoolExecutor
        if self._pool is None:
            import multiprocessing
            import os
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_die_with_parent, initargs=(os.getpid(),))
        return self._pool

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
        pool = self._get_pool()
        futures = [pool.submit(fn, item) for item in items]
        try:
            for f in futures:
                yield f.result()
        finally:
            for f in futures:
                f.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def terminate(self) -> None:
        """Stop the workers now, mid-task (the caller is giving up: their results would be lost)."""
        if self._pool is not None:
            for process in list(getattr(self._pool, "_processes", {}).values()):
                process.terminate()
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.terminate()


#: Protocols of a dask.distributed scheduler address that arenaloc accepts.
DASK_PROTOCOLS = ("tcp", "tls", "ucx", "ws", "wss")


def check_dask_address(address: str) -> str:
    """``address`` as ``protocol://host:port``, or an :class:`ArenalocError` saying what is wrong.

    Checked before connecting: a malformed address (``127.0.0.1`` without its port,
    ``foo://...``) made the dask client retry for 20 s and print a traceback on exit.
    """
    from urllib.parse import urlsplit

    text = address if "://" in address else f"tcp://{address}"
    parts = urlsplit(text)
    example = "e.g. tcp://127.0.0.1:8786"
    if parts.scheme not in DASK_PROTOCOLS:
        raise ArenalocError(f"--dask {address}: unknown protocol {parts.scheme!r} (one of {', '.join(DASK_PROTOCOLS)}; "
                            f"{example})")
    try:
        port = parts.port
    except ValueError:
        port = -1
    if not parts.hostname or port is None or not 0 < port < 65536 or parts.path not in ("", "/"):
        raise ArenalocError(f"--dask {address}: not a scheduler address protocol://host:port ({example})")
    return text


class DaskExecutor(Executor):
    """Tasks submitted to a running ``dask.distributed`` scheduler at ``address``."""

    def __init__(self, address: str, timeout_s: float = 10.0) -> None:
        address = check_dask_address(address)
        self._client = None
        try:
            from distributed import Client
        except ImportError:
            raise ArenalocError("--dask needs dask.distributed: pip install 'arenaloc[tune]'") from None
        try:
            self._client = Client(address, timeout=f"{timeout_s}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ArenalocError(f"cannot reach the dask scheduler at {address}: {exc}") from None
        self.address = address
        self.workers = max(1, len(self._client.scheduler_info().get("workers", {})))
        self.description = f"dask {address} ({self.workers} workers)"

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Iterator[Any]:
        items = list(items)
        futures = self._client.map(fn, items, pure=False)
        try:
            for f in futures:
                yield f.result()
        finally:
            self._client.cancel([f for f in futures if not f.done()])

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None


def make_executor(jobs: int = 1, dask_address: str | None = None) -> Executor:
    """An executor for ``--jobs N`` (1: this process) or ``--dask ADDRESS`` (not both)."""
    if dask_address:
        if jobs != 1:
            raise ArenalocError("--jobs and --dask are alternatives: give one of them")
        return DaskExecutor(dask_address)
    if jobs < 1:
        raise ArenalocError(f"--jobs must be at least 1, got {jobs}")
    return LocalExecutor() if jobs == 1 else ProcessExecutor(jobs)
