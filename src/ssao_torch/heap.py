"""Returning the C heap's free memory to the system while autograd records a large graph.

A soft forward pass under autograd allocates, band after band, small tensors that the
backward pass keeps (each a few hundred KiB) between temporaries of the same order that it
frees. glibc's ``malloc`` serves both from its heap (its ``mmap`` threshold is dynamic: it
rises to the size of the largest mapped chunk freed, up to 32 MiB, so that soon every tensor
of the pass lands in the heap), and the kept tensors scattered through it leave the
temporaries' holes unused: the heap grows while little of it is in use, and the process's
resident memory keeps every page of it. ``malloc_trim`` gives those free pages back (it
also releases whole free pages inside the heap, not only at its top).

:func:`release_free_heap` does that when the heap's free bytes exceed a threshold, so that
it runs once per that much growth (a trim costs the page faults of reusing the pages it
gave back). It changes no value; it does nothing where the C library is not glibc (another
``malloc`` has its own policy) and sets no allocator option: the process's allocator
behaves as before between calls. The peak resident memory it gives is row 6 of
docs/BENCHMARKS.md (``python -m benchmarks.probe --backward``).
"""

from __future__ import annotations

import ctypes
import sys
from functools import lru_cache

__all__ = ["free_heap_bytes", "release_free_heap"]


class _MallInfo2(ctypes.Structure):
    """glibc's ``struct mallinfo2`` (glibc >= 2.33): byte counts of the heap, as ``size_t``."""

    _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                      "fsmblks", "uordblks", "fordblks", "keepcost")]


def _glibc():
    """The process's glibc with ``mallinfo2`` and ``malloc_trim``, or None (another C
    library, or a glibc older than 2.33)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None)
        mallinfo2, trim = libc.mallinfo2, libc.malloc_trim
    except (OSError, AttributeError):
        return None
    mallinfo2.restype, mallinfo2.argtypes = _MallInfo2, []
    trim.restype, trim.argtypes = ctypes.c_int, [ctypes.c_size_t]
    return libc


_libc = lru_cache(maxsize=1)(_glibc)  # looked up once per process


def free_heap_bytes() -> int | None:
    """Bytes of the C heap that are free but still mapped (``mallinfo2().fordblks``, over all
    arenas), or None where that cannot be read (not glibc >= 2.33)."""
    libc = _libc()
    return None if libc is None else int(libc.mallinfo2().fordblks)


def release_free_heap(threshold: int) -> bool:
    """``malloc_trim(0)`` if more than ``threshold`` bytes of the C heap are free.

    Args:
        threshold: bytes (an int >= 0): the free memory tolerated before a trim.

    Returns:
        Whether it trimmed (False where the heap cannot be read, see :func:`free_heap_bytes`).

    Example:
        >>> release_free_heap(2**62)
        False
    """
    if isinstance(threshold, bool) or not isinstance(threshold, int) or threshold < 0:
        raise ValueError(f"threshold must be an int >= 0 (bytes), got {threshold!r}")
    free = free_heap_bytes()
    if free is None or free <= threshold:
        return False
    _libc().malloc_trim(0)
    return True
