"""Scratch arrays kept from one fit to the next, one set per thread.

A fit of some thousands of samples makes its large temporaries (the (9, N) Jacobians, their
weighted copy, the quadric's design) afresh on every call. Above the C allocator's threshold
each fresh array is memory that the kernel faults in page by page, and on a fit of 11 373
samples that cost about as much as all its arithmetic (BENCHMARKS.md, issue 30). Taken from
here, the next fit in the same thread writes into the pages the last one used.

Only temporaries that never leave the function that takes them come from here (a result's
arrays never do), and a name is used at one place, so that two holders of one name never
overlap. At most :data:`KEEP_MAX` bytes are kept per name; larger arrays are made afresh and
not kept, so that the memory held between fits stays within some 14 MB per thread (the
names in use, each at its largest). Arrays below
:data:`KEEP_MIN` bytes are made afresh too (their memory is reused by the allocator anyway).
"""

from __future__ import annotations

import math
import threading

import numpy as np
from numpy.typing import NDArray

#: Largest scratch array kept between fits [bytes], per name (a (9, 32768) array fits).
KEEP_MAX = 1 << 22
#: Smaller arrays are made afresh [bytes]: the C allocator reuses such blocks without
#: touching the kernel (glibc serves them from its heap below its 128 KiB threshold), and a
#: fresh ``np.empty`` costs less than the lookup.
KEEP_MIN = 1 << 17

_LOCAL = threading.local()


def scratch(name: str, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """Return an uninitialized C-contiguous float64 array of ``shape`` for temporary use.

    Its memory is that of the last array of the same ``name`` taken in this thread when that
    was at least as large (its values are whatever was left in it), else fresh (always fresh
    below :data:`KEEP_MIN` bytes).
    """
    size = math.prod(shape)
    if size < KEEP_MIN // 8:
        return np.empty(shape)
    pool = getattr(_LOCAL, 'pool', None)
    if pool is None:
        pool = _LOCAL.pool = {}
    kept = pool.get(name)
    if kept is None or kept.size < size:
        kept = np.empty(size)
        if kept.nbytes <= KEEP_MAX:
            pool[name] = kept
    return kept[:size].reshape(shape)


def scratch_like(name: str, a: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return :func:`scratch` with the shape and memory layout of ``a`` (C or its transpose).

    Any other layout gets a fresh ``np.empty_like(a)``.
    """
    if a.flags.c_contiguous:
        return scratch(name, a.shape)
    if a.T.flags.c_contiguous:
        return scratch(name, a.T.shape).T
    return np.empty_like(a)


def kept_bytes() -> int:
    """Return the bytes of scratch this thread keeps between fits."""
    pool = getattr(_LOCAL, 'pool', None) or {}
    return sum(a.nbytes for a in pool.values())
