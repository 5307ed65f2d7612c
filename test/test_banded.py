"""The banded solvers against dense linear algebra."""
import numpy as np
import pytest

from riemannian_planner.compiled.banded import cholesky_banded_solve, damped_cholesky_steps, \
    solve_banded


def _upper_band(A, bw):
    m = len(A)
    band = np.zeros((bw + 1, m))
    for k in range(bw + 1):
        band[bw - k, k:] = np.diag(A, k)
    return band


def _banded_symmetric(rng, m, bw, definite):
    A = rng.normal(size=(m, m))
    A = A + A.T
    A[np.abs(np.subtract.outer(np.arange(m), np.arange(m))) > bw] = 0.0
    if definite:
        A += (np.abs(A).sum(axis=1).max() + 1.0) * np.eye(m)  # diagonally dominant
    return A


def test_banded_cholesky_and_lu_solve_as_dense():
    rng = np.random.default_rng(0)
    A = _banded_symmetric(rng, 30, 4, True)
    b = rng.normal(size=30)
    np.testing.assert_allclose(cholesky_banded_solve(_upper_band(A, 4), b),
                               np.linalg.solve(A, b), rtol=1e-12)
    rows, cols = np.nonzero(A)
    np.testing.assert_allclose(solve_banded(rows, cols, A[rows, cols], b, 4, 4),
                               np.linalg.solve(A, b), rtol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        cholesky_banded_solve(_upper_band(-A, 4), b)


@pytest.mark.parametrize('compiled', [True, False])
def test_damped_steps_are_the_dense_damped_solves(compiled):
    """Each system's step solves the shifted system with the smallest lam * 10^k that makes it
    positive definite; a system that stays indefinite up to lam_max gives up."""
    rng = np.random.default_rng(1)
    m, bw = 24, 5
    systems = [_banded_symmetric(rng, m, bw, definite=k % 2 == 0) for k in range(5)]
    systems.append(-np.eye(m))
    bands = np.array([_upper_band(A, bw) for A in systems])
    shifts = np.maximum(1.0, np.abs(bands).max(axis=(1, 2)))
    shifts[-1] = 1e-9  # the last stays indefinite for every lam below lam_max
    g = rng.normal(size=(len(systems), m))
    lam = np.full(len(systems), 1e-6)
    d, ok = damped_cholesky_steps(bands, shifts, lam, g, lam_max=1e3, compiled=compiled)
    assert ok.tolist() == [True] * 5 + [False]
    for s, A in enumerate(systems[:5]):
        shifted = A + lam[s] * shifts[s] * np.eye(m)
        assert np.linalg.eigvalsh(shifted).min() > 0
        if lam[s] > 1e-6:  # the previous lam was not enough
            assert np.linalg.eigvalsh(A + lam[s] / 10 * shifts[s] * np.eye(m)).min() <= 0
        np.testing.assert_allclose(d[s], -np.linalg.solve(shifted, g[s]), rtol=1e-9,
                                   atol=1e-12)
    assert any(lam[s] > 1e-6 for s in range(5)) and lam[5] >= 1e3


def test_compiled_and_lapack_damped_steps_agree():
    rng = np.random.default_rng(2)
    bands = np.array([_upper_band(_banded_symmetric(rng, 36, 17, k < 3), 17)
                      for k in range(6)])
    bands[5, -1, 3] = np.nan  # a non-finite Hessian never gives a step
    shifts = np.maximum(1.0, np.abs(np.nan_to_num(bands)).max(axis=(1, 2)))
    g = rng.normal(size=(6, 36))
    la, lb = np.full(6, 1e-6), np.full(6, 1e-6)
    da, oka = damped_cholesky_steps(bands, shifts, la, g, compiled=True)
    db, okb = damped_cholesky_steps(bands, shifts, lb, g, compiled=False)
    assert oka.tolist() == okb.tolist() and not oka[5]
    np.testing.assert_array_equal(la, lb)
    np.testing.assert_allclose(da, db, rtol=1e-10, atol=1e-13)
