import numpy as np
import pytest

from cfr_addon.engine.chains import order_chains


def _walk(succ, start):
    out, seen = [start], {start}
    while succ[out[-1]] >= 0 and succ[out[-1]] not in seen:
        out.append(int(succ[out[-1]]))
        seen.add(out[-1])
    return out


def test_random_permutation_of_chains_and_cycles():
    rng = np.random.default_rng(3)
    n = 2000
    perm = rng.permutation(n)
    succ = np.full(n, -1)
    # lengths: open chains and cycles, including length-1 chains and a 1-cycle
    sizes = [1, 2, 5, 100, 3, 700, 1, 1188]
    closed = [False, True, False, True, False, False, True, True]
    pos = 0
    for size, cyc in zip(sizes, closed, strict=True):
        seg = perm[pos:pos + size]
        succ[seg[:-1]] = seg[1:]
        if cyc:
            succ[seg[-1]] = seg[0]
        pos += size
    chains = order_chains(succ)
    assert sorted(len(c.nodes) for c in chains) == sorted(sizes)
    assert sum(c.closed for c in chains) == sum(closed)
    for c in chains:
        assert c.nodes.tolist() == _walk(succ, int(c.nodes[0]))
        if c.closed:
            assert c.nodes[0] == c.nodes.min()
        else:
            assert succ[c.nodes[-1]] == -1


def test_branching_is_rejected():
    with pytest.raises(ValueError, match="predecessors"):
        order_chains(np.array([2, 2, -1]))


def test_empty():
    assert order_chains(np.zeros(0, dtype=int)) == []
