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
    monkeypatch.setattr(linsolve, "_cvx_cholmod", None)  # as on macOS with Python 3.13
    monkeypatch.setattr(linsolve, "SUPERLU_MAX_N", 100)  # a single 300 x 300: cholespy
    monkeypatch.setattr(linsolve, "SUPERLU_PAIR_MAX_N", 1000)  # a pair in threads: SuperLU
    monkeypatch.setattr(linsolve, "_cores", lambda: cores)
    mats = [_spd(300, 2), _spd(300, 3)]
    facs = factor_together(mats)
    assert [f.backend for f in facs] == ["superlu" if threaded else "cholespy"] * 2
    b = np.ones(300)
    for f, a in zip(facs, mats, strict=True):
        assert np.allclose(a @ f.solve(b), b)


@pytest.mark.parametrize("name, attr", [("cholespy", "_cholespy"), ("cvxopt", "_cvx_cholmod")])
def test_forcing_a_missing_backend_is_refused(monkeypatch, name, attr):
    monkeypatch.setattr(linsolve, attr, None)
    monkeypatch.setenv("CFR_SOLVER", name)
    with pytest.raises(ValueError, match=f"needs {name}"):
        SPDFactor(_spd(10, 0))


def test_cvxopt_is_chosen_when_present_and_solves_one_and_many_columns(monkeypatch):
    pytest.importorskip("cvxopt")
    monkeypatch.delenv("CFR_SOLVER", raising=False)
    a = _spd(400, 4)
    facs = factor_together([a, 2.0 * a])
    assert [f.backend for f in facs] == ["cvxopt", "cvxopt"]
    # the second took the first's AMD ordering as given
    assert np.array_equal(facs[0].order, facs[1].order)
    assert np.array_equal(np.sort(facs[0].order), np.arange(400))
    assert facs[1]._pattern is facs[0]._pattern  # and its sparse structure
    # a matrix of another pattern given the same `like` builds its own structure
    other = (a + sp.diags(np.ones(398), 2) + sp.diags(np.ones(398), -2)).tocsc()
    g = SPDFactor(other, like=facs[0])
    assert g._pattern is not facs[0]._pattern
    b = np.ones(400)
    assert np.allclose(other @ g.solve(b), b)
    assert np.allclose(2.0 * a @ facs[1].solve(b), b)  # the shared structure kept its values
    rng = np.random.default_rng(5)
    for b in (rng.normal(size=400), rng.normal(size=(400, 3))):
        before = b.copy()
        x = facs[1].solve(b)
        assert x.shape == b.shape and np.array_equal(b, before)
        assert np.allclose(x, np.linalg.solve(2.0 * a.toarray(), b), rtol=1e-10, atol=1e-12)


def test_cvxopt_falls_back_to_superlu_on_a_matrix_not_positive_definite():
    pytest.importorskip("cvxopt")
    a = (_spd(50, 6) - 0.2 * sp.eye(50)).tocsc()  # the diagonal shift makes it indefinite
    a = a - sp.diags(np.r_[np.zeros(49), 5.0])
    assert np.linalg.eigvalsh(a.toarray()).min() < 0
    f = SPDFactor(a, backend="cvxopt")
    assert f.backend == "superlu"
    b = np.ones(50)
    assert np.allclose(a @ f.solve(b), b)
