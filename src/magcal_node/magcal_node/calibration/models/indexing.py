"""Where parameter names sit among a model's names, cached (part of a fit's fixed cost)."""

from __future__ import annotations

import functools
from typing import Optional

import numpy as np
from numpy.typing import NDArray


@functools.lru_cache(maxsize=64)
def positions(names: tuple[str, ...], universe: tuple[str, ...]) -> Optional[NDArray[np.intp]]:
    """Return the index of each of ``names`` in ``universe`` (a read-only array).

    None when a name is not in ``universe`` or repeats (the callers then take their general
    path, which says so or keeps their own rule for it).
    """
    where = {name: i for i, name in enumerate(universe)}
    if len(set(names)) != len(names) or any(name not in where for name in names):
        return None
    index = np.array([where[name] for name in names], dtype=np.intp)
    index.flags.writeable = False
    return index
