"""Ordering nodes linked by a successor map into chains and cycles (vectorised list ranking).

Boundary loops (nodes = boundary half-edges) and iso-geodesics (nodes = edge crossings) are
both "each node has at most one successor and at most one predecessor" graphs. Ordering them
by walking node to node is a Python loop over vertices; this module does it with pointer
doubling instead, O(N log N) in numpy. Written by hand because neither scipy nor numpy ships
list ranking.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


@dataclass(frozen=True)
class Chain:
    """One ordered chain of nodes. `nodes` (K,) int64; `closed` is True for a cycle."""

    nodes: np.ndarray
    closed: bool


def order_chains(succ: np.ndarray) -> list[Chain]:
    """Split a successor map into ordered chains.

    succ: (N,) int, succ[i] is the node after i, or -1 where a chain ends. Every node must
    have at most one predecessor. Returns the chains, open ones from head to tail and cycles
    starting at their smallest node, sorted by their first node.
    """
    succ = np.asarray(succ, dtype=np.int64)
    n = succ.size
    if n == 0:
        return []
    has_next = succ >= 0
    n_pred = np.bincount(succ[has_next], minlength=n)
    if np.any(n_pred > 1):
        bad = int(np.flatnonzero(n_pred > 1)[0])
        raise ValueError(f"node {bad} has {n_pred[bad]} predecessors; chains cannot branch")

    src = np.flatnonzero(has_next)
    graph = coo_matrix((np.ones(src.size), (src, succ[src])), shape=(n, n))
    n_comp, label = connected_components(graph, directed=True, connection="weak")

    # Cut every cycle after its smallest node's predecessor, so all components are open.
    is_open = np.zeros(n_comp, dtype=bool)
    is_open[label[~has_next]] = True
    cut = succ.copy()
    first = np.full(n_comp, n, dtype=np.int64)
    np.minimum.at(first, label, np.arange(n))
    pred_of_first = np.flatnonzero(has_next & ~is_open[label] & (succ == first[label]))
    cut[pred_of_first] = -1

    # Pointer doubling: rank[i] = number of steps from i to its chain's tail.
    rank = (cut >= 0).astype(np.int64)
    nxt = cut.copy()
    while True:
        live = nxt >= 0
        if not live.any():
            break
        idx = np.flatnonzero(live)
        rank[idx] += rank[nxt[idx]]
        nxt[idx] = nxt[nxt[idx]]

    order = np.lexsort((-rank, label))
    bounds = np.flatnonzero(np.diff(label[order])) + 1
    groups = np.split(order, bounds)
    chains = [Chain(nodes=g, closed=not bool(is_open[label[g[0]]])) for g in groups]
    chains.sort(key=lambda c: int(c.nodes[0]))
    return chains
