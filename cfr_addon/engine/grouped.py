"""Per-group reductions over entries listed group by group (as gathers over CSR rows give
them), without sorting: numpy has no grouped argmax."""

from __future__ import annotations

import numpy as np


def best_per_owner(owner: np.ndarray, score: np.ndarray, n: int) -> np.ndarray:
    """(n,) index into owner/score of the highest score of each owner 0..n-1 (the first of
    equal ones), -1 for owners without entries. owner (K,) int, non-decreasing; score (K,)
    float without NaN. One reduceat over the runs of equal owners instead of a lexsort."""
    out = np.full(n, -1, dtype=np.int64)
    if owner.size == 0:
        return out
    new_run = owner[1:] != owner[:-1]
    start = np.flatnonzero(np.r_[True, new_run])
    run = np.r_[0, np.cumsum(new_run)]
    top = np.maximum.reduceat(score, start)
    cand = np.where(score == top[run], np.arange(owner.size), owner.size)
    out[owner[start]] = np.minimum.reduceat(cand, start)
    return out
