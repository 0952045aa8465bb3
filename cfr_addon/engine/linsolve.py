"""Factor a sparse symmetric positive-definite matrix once, then solve many right-hand sides.

Two backends, chosen per matrix size by measurement (docs/geodesics.md, "Solvers"):
- "superlu" (scipy): SuperLU in symmetric mode (minimum degree on A + A^T, no pivoting, which
  is stable for SPD matrices). Fastest here below 10^5 unknowns, and its ordering can be
  handed to a second matrix with the same pattern (the heat method's two matrices), which
  then skips the ordering step.
- "cholmod" (cholespy, bundled with the extension): CHOLMOD with its own ordering; about half
  the memory of SuperLU and faster on large meshes (1.3 s vs 1.4 s at 173k, 8.8 s / 1.3 GB at
  690k, where SuperLU ran out of time and memory).

Several matrices at once (`factor_together`, e.g. the heat method's two): SuperLU releases
the GIL while it factors (its error state is per thread), so on a machine with more than one
core they are factored in threads, which also moves the crossover with CHOLMOD (cholespy
holds the GIL) up to SUPERLU_PAIR_MAX_N: two factorisations in 0.22 s instead of 0.28 s at
42k unknowns, 1.9 s instead of CHOLMOD's 2.55 s at 166k (open CT faces, 2 cores).

Set the environment variable CFR_SOLVER to "scipy" or "cholmod" to force a backend (read when
each factor is made); "auto" or unset chooses by size. Without cholespy, "superlu" is used
throughout (with COLAMD ordering above SUPERLU_PAIR_MAX_N, where minimum degree degrades).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

try:  # optional: falls back to scipy
    import cholespy as _cholespy
except ImportError:  # pragma: no cover - exercised when the wheel is missing
    _cholespy = None

#: Up to this many unknowns SuperLU (symmetric mode) beats CHOLMOD here: 0.16 vs 0.26 s at
#: 42k, 0.33 vs 0.55 s at 80k (open faces); CHOLMOD ahead at 121k (a closed head: 1.7 vs
#: 1.0 s) and 166k (1.8 vs 1.4 s), with half the memory.
SUPERLU_MAX_N = 100_000
#: Up to this many unknowns, matrices factored together in threads use SuperLU: at 166k two
#: take 1.9 s in two threads against 2.55 s for CHOLMOD one after the other. Above ~200k
#: minimum degree degrades (minutes and > 4 GB at 690k).
SUPERLU_PAIR_MAX_N = 200_000

# narrow panels and wider relaxed supernodes: 0.155 s instead of 0.19 s at 42k unknowns
_SYMMETRIC = dict(diag_pivot_thresh=0.0, options=dict(SymmetricMode=True), panel_size=4,
                  relax=16)


def backend_name(n: int | None = None, threaded: bool = False) -> str:
    """'cholmod' or 'superlu': what `SPDFactor` uses for an n x n matrix in this process
    (n=None: for a large matrix); threaded: for matrices factored together in threads."""
    choice = os.environ.get("CFR_SOLVER", "auto").strip().lower()
    if choice == "scipy" or _cholespy is None:
        return "superlu"
    if choice == "cholmod":
        return "cholmod"
    if choice not in ("", "auto"):
        raise ValueError(f"CFR_SOLVER must be scipy, cholmod or auto, not {choice!r}")
    limit = SUPERLU_PAIR_MAX_N if threaded else SUPERLU_MAX_N
    return "superlu" if n is not None and n <= limit else "cholmod"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def factor_together(matrices: list[sp.spmatrix]) -> list[SPDFactor]:
    """Factors of several sparse SPD matrices of one size and pattern (n, n), in order.

    With SuperLU and more than one core, in threads (each with its own ordering); else one
    after the other, the later ones reusing the first one's elimination order."""
    n = matrices[0].shape[0]
    threads = min(len(matrices), _cores())
    backend = backend_name(n, threaded=threads > 1)
    if backend == "superlu" and threads > 1:
        with ThreadPoolExecutor(threads) as pool:
            return list(pool.map(lambda a: SPDFactor(a, backend="superlu"), matrices))
    first = SPDFactor(matrices[0], backend=backend)
    return [first, *(SPDFactor(a, order=first.order, backend=backend) for a in matrices[1:])]


class SPDFactor:
    """A factorisation of a sparse SPD matrix A (n, n); `solve` takes (n,) or (n, k).

    order: optional elimination order (n,) to reuse (see `order`), e.g. from a matrix with
    the same pattern; used by the SuperLU backend, ignored by CHOLMOD (it orders itself).
    backend: "superlu" or "cholmod" (default: `backend_name` for this size).
    """

    def __init__(self, a: sp.spmatrix, order: np.ndarray | None = None,
                 backend: str | None = None):
        a = sp.csc_matrix(a, dtype=np.float64, copy=True)
        a.sum_duplicates()
        if a.shape[0] != a.shape[1]:
            raise ValueError(f"matrix must be square, got {a.shape}")
        self.n = a.shape[0]
        self.backend = backend_name(self.n) if backend is None else backend
        if self.backend == "cholmod" and _cholespy is None:
            raise ValueError("the cholmod backend needs cholespy, which is not installed")
        self._order: np.ndarray | None = None
        if self.backend == "cholmod":
            # cholespy sorts the arrays it is given in place: they are private copies here
            self._chol = _cholespy.CholeskySolverD(
                self.n,
                a.indptr.astype(np.int32),
                a.indices.astype(np.int32),
                a.data.copy(),
                _cholespy.MatrixType.CSC,
            )
        elif order is not None:
            p = np.asarray(order, dtype=np.int64)
            if p.shape != (self.n,):
                raise ValueError(f"order has shape {p.shape}, expected ({self.n},)")
            self._lu = spla.splu(a[p][:, p].tocsc(), permc_spec="NATURAL", **_SYMMETRIC)
            self._order = p
        elif self.n <= SUPERLU_PAIR_MAX_N:
            self._lu = spla.splu(a, permc_spec="MMD_AT_PLUS_A", **_SYMMETRIC)
            # symmetric mode: rows and columns share one permutation; as an elimination
            # order (k-th eliminated unknown) it is the inverse of perm_c
            self._reusable = np.argsort(self._lu.perm_c)
        else:
            # minimum degree degrades on large matrices (minutes, > 4 GB at 690k): COLAMD
            self._lu = spla.splu(a, permc_spec="COLAMD")

    @property
    def order(self) -> np.ndarray | None:
        """(n,) elimination order that a matrix with the same pattern can reuse, or None."""
        if self._order is not None:
            return self._order
        return getattr(self, "_reusable", None)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x with A x = b; b (n,) or (n, k) float64, not modified."""
        b = np.ascontiguousarray(b, dtype=np.float64)
        if b.shape[0] != self.n:
            raise ValueError(f"right-hand side has {b.shape[0]} rows, matrix has {self.n}")
        if self.backend == "cholmod":
            x = np.zeros_like(b)
            self._chol.solve(b, x)
            return x
        if self._order is None:
            return self._lu.solve(b)
        p = self._order
        x = np.empty_like(b)
        x[p] = self._lu.solve(np.ascontiguousarray(b[p]))
        return x

