"""The one-line notice that numba is compiling the filter, and a clock that leaves the compile out,
for every command that may compile it.

It lives below :mod:`arenaloc.estimator`, :mod:`arenaloc.pipeline` and :mod:`arenaloc.live` (which
the pipeline imports), so that none of them reaches up into another.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["COMPILING", "compile_notice", "compiled_clock"]

#: The notice of a compile of the filter (:func:`compile_notice`).
COMPILING = "compiling the filter (first run on this machine; later runs load it from the cache) ..."


@contextmanager
def compile_notice(notify: Callable[[str], None], line: str = COMPILING) -> Iterator[None]:
    """Send ``line`` to ``notify`` when numba starts compiling anything within the block (once).

    Driven by numba's own ``numba:compile`` event, which fires for a compile and not for a load
    from the on-disk cache: a warm run says nothing however slow it is, a cold one says so as
    its first compile starts however quick it is.
    """
    from numba.core import event

    class _FirstCompile(event.Listener):
        said = False

        def on_start(self, ev: event.Event) -> None:
            if not self.said:
                self.said = True
                notify(line)

        def on_end(self, ev: event.Event) -> None:
            pass

    with event.install_listener("numba:compile", _FirstCompile()):
        yield


class _CompileTime:
    """Seconds each thread has spent in numba compiles (the outermost ``numba:compile`` events:
    compiling a function compiles the ones it calls within its own event)."""

    def __init__(self) -> None:
        self._threads = threading.local()  # numba compiles on the thread that makes the call

    def on_start(self, ev: object) -> None:
        t = self._threads
        depth = getattr(t, "depth", 0)
        if depth == 0:
            t.began = time.perf_counter()
        t.depth = depth + 1

    def on_end(self, ev: object) -> None:
        t = self._threads
        depth = getattr(t, "depth", 0)
        if depth == 0:  # a compile that began before the listener was registered: not timed
            return
        t.depth = depth - 1
        if t.depth == 0:
            t.spent = getattr(t, "spent", 0.0) + time.perf_counter() - t.began

    def spent(self) -> float:
        """This thread's compile time so far [s], a compile under way included."""
        t = self._threads
        spent = getattr(t, "spent", 0.0)
        return spent + (time.perf_counter() - t.began if getattr(t, "depth", 0) else 0.0)


_compile_time: _CompileTime | None = None
_registering = threading.Lock()


def compiled_clock() -> float:
    """``time.perf_counter()`` less the time this thread has spent so far in numba compiles [s]:
    the difference of two readings is the wall time between them without the compiles in it.

    What the filter's and the smoother's run times are measured on (``run_s``, ``runtime_s``),
    so that a first run on a machine, which compiles them within the timed call, reports what a
    later run does; the compile is announced (:func:`compile_notice`) and counted in a run's
    ``wall_time_s``. Like the notice, it counts compiles (``numba:compile``), not loads from the
    cache, which a warm run's time always held. The listener is registered with numba once, at
    the first reading (before any compile it is to leave out).
    """
    global _compile_time
    if _compile_time is None:
        with _registering:
            if _compile_time is None:
                from numba.core import event

                class _Listener(_CompileTime, event.Listener):
                    pass

                timer = _Listener()
                event.register("numba:compile", timer)
                _compile_time = timer
    return time.perf_counter() - _compile_time.spent()
