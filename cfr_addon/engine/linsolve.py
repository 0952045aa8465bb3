"""Factor a sparse symmetric positive-definite matrix once, then solve many right-hand sides.

Three backends, the fastest available chosen (docs/geodesics.md, "Solvers"):
- "cvxopt": CHOLMOD's supernodal Cholesky (AMD ordering, optimised BLAS) through cvxopt,
  bundled with the extension where a wheel exists (all four platforms on Python 3.11; not
  macOS on 3.13). The fastest at every size measured: 0.11 s per factorisation at 42k
  unknowns against SuperLU's 0.29 s, 0.56 s at 166k against CHOLMOD-via-cholespy's 2.4 s
  (2 cores, open CT faces). It holds the GIL, so several matrices are factored one after
  the other, the later ones reusing the first one's AMD ordering. A matrix it finds not
  positive definite in floating point falls back to SuperLU.
- "superlu" (scipy): SuperLU in symmetric mode (minimum degree on A + A^T, no pivoting, which
  is stable for SPD matrices). Without cvxopt, fastest below 10^5 unknowns, and its ordering
  can be handed to a second matrix with the same pattern, which then skips the ordering.
- "cholespy": CHOLMOD with reference BLAS through cholespy (wheels everywhere): without
  cvxopt, about half the memory of SuperLU and faster on large meshes (8.8 s / 1.3 GB at
  690k, where SuperLU ran out of time and memory).

Several matrices at once (`factor_together`, e.g. the heat method's two): SuperLU releases
the GIL while it factors, so on a machine with more than one core they are factored in
threads, which moves its crossover with cholespy (which holds the GIL) up to
SUPERLU_PAIR_MAX_N.

Set the environment variable CFR_SOLVER to "scipy", "cholespy" or "cvxopt" to force a backend
(read when each factor is made); "auto" or unset chooses. Without cvxopt and cholespy,
"superlu" is used throughout (with COLAMD ordering above SUPERLU_PAIR_MAX_N, where minimum
degree degrades).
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

try:  # optional: the fastest backend where its wheel exists
    from cvxopt import amd as _cvx_amd
    from cvxopt import cholmod as _cvx_cholmod
    from cvxopt import matrix as _cvx_matrix
    from cvxopt import spmatrix as _cvx_spmatrix
except ImportError:  # pragma: no cover - exercised when the wheel is missing
    _cvx_cholmod = None

#: Without cvxopt: up to this many unknowns SuperLU (symmetric mode) beats cholespy: 0.16 vs
#: 0.26 s at 42k, 0.33 vs 0.55 s at 80k (open faces); cholespy ahead at 121k (a closed head:
#: 1.7 vs 1.0 s) and 166k (1.8 vs 1.4 s), with half the memory.
SUPERLU_MAX_N = 100_000
#: Without cvxopt: up to this many unknowns, matrices factored together in threads use
#: SuperLU: at 166k two took 1.9 s in two threads against 2.55 s for cholespy in turn. Above ~200k
#: minimum degree degrades (minutes and > 4 GB at 690k).
SUPERLU_PAIR_MAX_N = 200_000

# narrow panels and wider relaxed supernodes: 0.155 s instead of 0.19 s at 42k unknowns
_SYMMETRIC = dict(diag_pivot_thresh=0.0, options=dict(SymmetricMode=True), panel_size=4,
                  relax=16)


def backend_name(n: int | None = None, threaded: bool = False) -> str:
    """'cvxopt', 'cholespy' or 'superlu': what `SPDFactor` uses for an n x n matrix in this
    process (n=None: for a large matrix); threaded: for matrices factored together in
    threads (which only SuperLU can use)."""
    choice = os.environ.get("CFR_SOLVER", "auto").strip().lower()
    if choice == "scipy":
        return "superlu"
    if choice in ("cvxopt", "cholespy"):
        return choice
    if choice not in ("", "auto"):
        raise ValueError(f"CFR_SOLVER must be scipy, cholespy, cvxopt or auto, not {choice!r}")
    if _cvx_cholmod is not None:
        return "cvxopt"
    if _cholespy is None:
        return "superlu"
    limit = SUPERLU_PAIR_MAX_N if threaded else SUPERLU_MAX_N
    return "superlu" if n is not None and n <= limit else "cholespy"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def factor_together(matrices: list[sp.spmatrix]) -> list[SPDFactor]:
    """Factors of several sparse SPD matrices of one size and pattern (n, n), in order.

    With SuperLU and more than one core, in threads (each with its own ordering); else one
    after the other, the later ones reusing the first one's elimination order (cholespy
    orders each itself)."""
    n = matrices[0].shape[0]
    threads = min(len(matrices), _cores())
    backend = backend_name(n, threaded=threads > 1)
    if backend == "superlu" and threads > 1:
        with ThreadPoolExecutor(threads) as pool:
            return list(pool.map(lambda a: SPDFactor(a, backend="superlu"), matrices))
    first = SPDFactor(matrices[0], backend=backend)
    return [first, *(SPDFactor(a, like=first, backend=backend) for a in matrices[1:])]


class SPDFactor:
    """A factorisation of a sparse SPD matrix A (n, n); `solve` takes (n,) or (n, k).

    order: optional elimination order (n,) to reuse (see `order`), e.g. from a matrix with
    the same pattern; used by the cvxopt and SuperLU backends, ignored by cholespy (it
    orders itself). like: a factor of a matrix with the same pattern, whose order (and with
    cvxopt, sparse structure) is reused. backend: "cvxopt", "cholespy" or "superlu"
    (default: `backend_name`).
    """

    def __init__(self, a: sp.spmatrix, order: np.ndarray | None = None,
                 backend: str | None = None, like: SPDFactor | None = None):
        a = sp.csc_matrix(a, dtype=np.float64, copy=True)
        a.sum_duplicates()
        if like is not None and order is None:
            order = like.order
        if a.shape[0] != a.shape[1]:
            raise ValueError(f"matrix must be square, got {a.shape}")
        self.n = a.shape[0]
        self.backend = backend_name(self.n) if backend is None else backend
        if self.backend == "cholespy" and _cholespy is None:
            raise ValueError("the cholespy backend needs cholespy, which is not installed")
        if self.backend == "cvxopt" and _cvx_cholmod is None:
            raise ValueError("the cvxopt backend needs cvxopt, which is not installed")
        self._order: np.ndarray | None = None
        if order is not None and np.shape(order) != (self.n,):
            raise ValueError(f"order has shape {np.shape(order)}, expected ({self.n},)")
        if self.backend == "cvxopt":
            pattern = getattr(like, "_pattern", None)
            if pattern is None or not pattern.matches(a):
                pattern = _CvxPattern(a)
            got = _cvxopt_factor(pattern.with_values(a), order)
            if got is not None:
                (self._cvx, self._order), self._pattern = got, pattern
                return
            self.backend = "superlu"  # not positive definite in floating point
        if self.backend == "cholespy":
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
        if self.backend == "cvxopt":
            x = _cvx_matrix(b)  # a column-major copy, solved in place
            _cvx_cholmod.solve(self._cvx, x)
            return np.array(x).reshape(b.shape)
        if self.backend == "cholespy":
            x = np.zeros_like(b)
            self._chol.solve(b, x)
            return x
        if self._order is None:
            return self._lu.solve(b)
        p = self._order
        x = np.empty_like(b)
        x[p] = self._lu.solve(np.ascontiguousarray(b[p]))
        return x


class _CvxPattern:
    """The lower triangle of a canonical CSC matrix (n, n) as a cvxopt sparse matrix, whose
    values a matrix with the same pattern can replace (the heat method's two matrices):
    cvxopt sorts the triplets it is built from, 5 ms at 42k unknowns, once."""

    def __init__(self, a: sp.csc_matrix):
        self.indptr, self.indices = a.indptr, a.indices
        col = np.repeat(np.arange(a.shape[0]), np.diff(a.indptr))
        self.lower = a.indices >= col
        self.spmatrix = _cvx_spmatrix(_cvx_matrix(a.data[self.lower]),
                                      _cvx_matrix(a.indices[self.lower].astype(np.int64)),
                                      _cvx_matrix(col[self.lower].astype(np.int64)), a.shape)

    def matches(self, a: sp.csc_matrix) -> bool:
        return (np.array_equal(a.indptr, self.indptr)
                and np.array_equal(a.indices, self.indices))

    def with_values(self, a: sp.csc_matrix):
        """The cvxopt matrix holding a's lower triangle (a has this pattern)."""
        self.spmatrix.V = _cvx_matrix(a.data[self.lower])  # column-major, rows sorted
        return self.spmatrix


def _cvxopt_factor(s, order: np.ndarray | None):
    """(CHOLMOD factor, elimination order (n,)) of the SPD matrix whose lower triangle is
    the cvxopt sparse matrix `s`, or None when CHOLMOD finds it not positive definite in
    floating point.

    order: the elimination order to use; None computes one (AMD). CHOLMOD is told to take
    it as given (nmethods = 1), so a second matrix of the same pattern skips the ordering:
    0.02 s instead of 0.06 s of analysis at 42k unknowns, 0.08 s instead of 0.35 s at 166k.
    """
    p = (_cvx_amd.order(s) if order is None
         else _cvx_matrix(np.asarray(order, dtype=np.int64)))
    options = _cvx_cholmod.options  # module-wide: set for this call only
    saved = options.get("nmethods")
    options["nmethods"] = 1
    try:
        f = _cvx_cholmod.symbolic(s, p=p)
    finally:
        if saved is None:
            del options["nmethods"]
        else:
            options["nmethods"] = saved
    try:
        _cvx_cholmod.numeric(s, f)
    except ArithmeticError:
        return None
    return f, np.array(p, dtype=np.int64).ravel()
