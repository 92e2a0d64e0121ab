"""The one-line notice that numba is compiling the filter, for every command that may compile it.

It lives below both :mod:`arenaloc.pipeline` and :mod:`arenaloc.live` (which the pipeline
imports), so that neither reaches up into the other.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["COMPILING", "compile_notice"]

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
