"""Arrival orders of several message streams, for the tests of out-of-step delivery."""

from __future__ import annotations

import numpy as np


def random_interleave(streams: dict, seed: int) -> list:
    """A random interleaving of the streams that keeps each stream's own order.

    One DDS topic delivers in order, the topics relative to each other in any order:
    ``streams`` maps a name to its list of events; the pick is weighted by what is left.
    """
    rng = np.random.default_rng(seed)
    lists = [list(s) for s in streams.values()]
    pos = [0] * len(lists)
    out = []
    while any(p < len(s) for p, s in zip(pos, lists)):
        left = np.array([len(s) - p for p, s in zip(pos, lists)], dtype=float)
        j = rng.choice(len(lists), p=left / left.sum())
        out.append(lists[j][pos[j]])
        pos[j] += 1
    return out
