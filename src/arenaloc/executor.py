"""Where per-log work runs: in this process, in local worker processes, or on a Dask cluster.

One interface for every batch job of the package (``arenaloc run --jobs/--dask`` and the trials
of ``arenaloc tune``): :func:`make_executor` opens :class:`Workers`, a :class:`concurrent.futures.Executor`
(a ``ProcessPoolExecutor``, or ``distributed``'s ``Client.get_executor()``; none for this process)
and a line saying where work runs. Its ``map(fn, items)`` yields ``fn(item)`` for each item, in the
items' order, whatever order the workers finish in. ``fn`` must be a module-level function (workers
import it by name) and items small (paths and configs, not arrays): workers read the logs themselves.
An exception raised by ``fn`` on a worker is raised again in the caller, at its item's place in the order.

Dask workers must see the same files at the same paths (a shared filesystem), and have arenaloc
installed in the same version.
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterable, Iterator
from concurrent.futures import Executor
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from .errors import ArenalocError


@dataclass(frozen=True)
class Workers:
    """Where batch work runs: ``executor`` (None: this process, one item after the other, the default
    and the reference for the others) and ``description``, one line saying where (``local``,
    ``2 local processes``, ``dask tcp://... (2 workers)``)."""

    executor: Executor | None = None
    description: str = "local"

    def map(self, fn: Callable[[Any], Any], items: Iterable[Any]) -> Generator[Any, None, None]:
        """``fn(item)`` for each item, in order (in this process lazily: it stops where the caller stops);
        ``close()`` it to cancel what has not started."""
        if self.executor is None:
            return (fn(item) for item in items)
        return self.executor.map(fn, items)


#: Work in this process.
LOCAL = Workers()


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
    # During an import (a worker still loading numpy for its first task) it ends the worker at
    # once: an exception there comes out as an ImportError traceback, and nothing is written yet.
    def on_sigterm(signum: int, frame) -> None:  # noqa: ANN001 - the interrupted frame
        while frame is not None:
            if frame.f_code.co_filename.startswith("<frozen importlib"):
                os._exit(128 + signum)
            frame = frame.f_back
        sys.exit(128 + signum)

    signal.signal(signal.SIGTERM, on_sigterm)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="arenaloc-parent-watch").start()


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


def _terminate_new_children(before: set) -> None:
    """Terminate the child processes started since ``before`` was taken (a pool's workers), mid-task."""
    import multiprocessing

    for process in multiprocessing.active_children():
        if process not in before:
            process.terminate()


@contextmanager
def _processes(jobs: int) -> Iterator[Workers]:
    """``jobs`` local worker processes (``spawn``ed as work arrives, kept to the end).

    Workers end with their parent (see :func:`_die_with_parent`), and are terminated, not
    waited for, when the parent stops early (an error, Ctrl-C, SIGTERM).
    """
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    before = set(multiprocessing.active_children())
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_die_with_parent, initargs=(os.getpid(),))
    try:
        yield Workers(pool, f"{jobs} local processes")
    except BaseException:
        _terminate_new_children(before)  # their task ends as an exception (see _die_with_parent)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


@contextmanager
def _dask(address: str, timeout_s: float = 10.0) -> Iterator[Workers]:
    """Tasks submitted to a running ``dask.distributed`` scheduler at ``address`` (left running after;
    only the connection closes)."""
    address = check_dask_address(address)
    try:
        from distributed import Client
    except ImportError:
        raise ArenalocError("--dask needs dask.distributed: pip install 'arenaloc[tune]'") from None
    try:
        client = Client(address, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ArenalocError(f"cannot reach the dask scheduler at {address}: {exc}") from None
    try:
        workers = max(1, len(client.scheduler_info().get("workers", {})))
        yield Workers(client.get_executor(pure=False), f"dask {address} ({workers} workers)")
    finally:
        client.close()


@contextmanager
def make_executor(jobs: int = 1, dask_address: str | None = None) -> Iterator[Workers]:
    """The :class:`Workers` of ``--jobs N`` (1: this process) or ``--dask ADDRESS`` (not both), open
    while the ``with`` block runs."""
    if dask_address:
        if jobs != 1:
            raise ArenalocError("--jobs and --dask are alternatives: give one of them")
        with _dask(dask_address) as workers:
            yield workers
        return
    if jobs < 1:
        raise ArenalocError(f"--jobs must be at least 1, got {jobs}")
    if jobs == 1:
        yield LOCAL
        return
    with _processes(jobs) as workers:
        yield workers
