import numpy as np
import pytest
import scipy.sparse as sp

from cfr_addon.engine import linsolve
from cfr_addon.engine.linsolve import SPDFactor, factor_together


def _spd(n: int, seed: int) -> sp.csc_matrix:
    """A sparse SPD matrix: a path-graph Laplacian plus a positive diagonal."""
    rng = np.random.default_rng(seed)
    w = rng.uniform(0.5, 2.0, n - 1)
    lap = sp.diags([np.r_[w, 0] + np.r_[0, w], -w, -w], [0, 1, -1])
    return (lap + sp.diags(rng.uniform(0.1, 1.0, n))).tocsc()


def test_factors_solve_like_a_dense_solver():
    a = _spd(300, 0)
    b = np.random.default_rng(1).normal(size=(300, 2))
    x = SPDFactor(a).solve(b)
    assert np.allclose(x, np.linalg.solve(a.toarray(), b))


@pytest.mark.parametrize("cores, threaded", [(1, False), (2, True)])
def test_factor_together_threads_superlu_only_with_cores_to_spare(monkeypatch, cores,
                                                                  threaded):
    pytest.importorskip("cholespy")
    monkeypatch.delenv("CFR_SOLVER", raising=False)
    monkeypatch.setattr(linsolve, "SUPERLU_MAX_N", 100)  # a single 300 x 300: CHOLMOD
    monkeypatch.setattr(linsolve, "SUPERLU_PAIR_MAX_N", 1000)  # a pair in threads: SuperLU
    monkeypatch.setattr(linsolve, "_cores", lambda: cores)
    mats = [_spd(300, 2), _spd(300, 3)]
    facs = factor_together(mats)
    assert [f.backend for f in facs] == ["superlu" if threaded else "cholmod"] * 2
    b = np.ones(300)
    for f, a in zip(facs, mats, strict=True):
        assert np.allclose(a @ f.solve(b), b)


def test_forcing_cholmod_without_cholespy_is_refused(monkeypatch):
    monkeypatch.setattr(linsolve, "_cholespy", None)
    with pytest.raises(ValueError, match="cholespy"):
        SPDFactor(_spd(10, 0), backend="cholmod")
