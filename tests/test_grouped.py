import numpy as np

from cfr_addon.engine.grouped import best_per_owner


def test_best_per_owner_takes_the_first_of_the_highest_scores():
    rng = np.random.default_rng(3)
    owner = np.sort(rng.choice([0, 1, 2, 4, 5], 200))  # owner 3 and 6 have no entries
    score = rng.integers(0, 4, 200).astype(float)  # many ties
    score[owner == 5] = -np.inf
    got = best_per_owner(owner, score, 7)
    for o in range(7):
        rows = np.flatnonzero(owner == o)
        want = rows[np.argmax(score[rows])] if rows.size else -1  # argmax: first of equals
        assert got[o] == want
