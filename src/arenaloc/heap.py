"""Returning freed memory to the system between the large steps of a long run."""

from __future__ import annotations


def return_freed_memory() -> None:
    """Give the C heap's free pages back to the system (glibc's ``malloc_trim``; a no-op elsewhere).

    Arrays below glibc's mmap threshold (which rises to 32 MB once a large block is freed) come
    from the heap, whose freed pages stay in the process's resident memory: reading a long log,
    building its filter events and the filter run each leave many of them.
    ``run`` returns them between its large steps, so that its peak is what it holds, not what it
    once held.
    """
    import ctypes

    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (AttributeError, OSError, TypeError):  # not glibc
        return
    trim(0)
