"""Factor a sparse symmetric positive-definite matrix once, then solve many right-hand sides.

Uses cholespy (CHOLMOD, bundled with the extension, 1.5-3.5x faster and half the memory of
SuperLU on these matrices) when it imports, and scipy's SuperLU otherwise. Set the
environment variable CFR_SOLVER=scipy to force the fallback.
"""

from __future__ import annotations

import os

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

try:  # optional: falls back to scipy
    import cholespy as _cholespy
except ImportError:  # pragma: no cover - exercised when the wheel is missing
    _cholespy = None


def backend_name() -> str:
    """'cholmod' or 'superlu': what `SPDFactor` will use in this process."""
    if _cholespy is not None and os.environ.get("CFR_SOLVER", "").lower() != "scipy":
        return "cholmod"
    return "superlu"


class SPDFactor:
    """A factorisation of a sparse SPD matrix A (n, n); `solve` takes (n,) or (n, k)."""

    def __init__(self, a: sp.spmatrix):
        a = sp.csc_matrix(a, dtype=np.float64)
        a.sum_duplicates()
        self.n = a.shape[0]
        self.backend = backend_name()
        if self.backend == "cholmod":
            self._chol = _cholespy.CholeskySolverD(
                self.n,
                a.indptr.astype(np.int32),
                a.indices.astype(np.int32),
                np.ascontiguousarray(a.data),
                _cholespy.MatrixType.CSC,
            )
        else:
            # COLAMD: measured 20-40x faster than MMD_AT_PLUS_A on mesh Laplacians.
            self._lu = spla.splu(a, permc_spec="COLAMD")

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(b, dtype=np.float64)
        if b.shape[0] != self.n:
            raise ValueError(f"right-hand side has {b.shape[0]} rows, matrix has {self.n}")
        if self.backend == "cholmod":
            x = np.zeros_like(b)
            self._chol.solve(b, x)
            return x
        return self._lu.solve(b)
