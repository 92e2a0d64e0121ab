"""Returning freed memory to the system between the large steps of a long run."""

from __future__ import annotations


def return_freed_memory() -> None:
    """Give the C heap's free pages back to the system (glibc's ``malloc_trim``; a no-op elsewhere).

    Arrays below glibc's mmap threshold (which rises to 32 MB once a large block is freed) come
    from the heap, whose freed pages stay in the process's resident memory: reading a 1 h log
    leaves about 250 MB of them, building its filter events 50 MB, the filter run 100 MB more.
    ``run`` returns them between its large steps, so that its peak is what it holds, not what it
    once held.
    """
    import ctypes

    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (AttributeError, OSError, TypeError):  # not glibc
        return
    trim(0)
