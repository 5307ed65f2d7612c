"""Banded matrices in LAPACK's storage: both Newton systems of the solver are banded.

The shooting Jacobian is block bidiagonal (segment k couples z_k and z_k+1), the direct method's
Hessian couples each B-spline control point with its degree neighbours on either side; both are
assembled and solved in banded form (LU with partial pivoting, and Cholesky), never as dense
matrices.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg
from scipy.linalg.lapack import dpbtrf, dpbtrs

__all__ = ['solve_banded', 'cholesky_banded_solve']


def solve_banded(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, b: np.ndarray,
                 lower: int, upper: int) -> np.ndarray:
    """Solve A x = b for A given by its entries A[rows, cols] = vals, with ``lower`` and
    ``upper`` bandwidths (LAPACK gbsv, partial pivoting); A is never formed densely.

    Raises np.linalg.LinAlgError when A is singular.
    """
    size = b.shape[0]
    lower, upper = min(lower, size - 1), min(upper, size - 1)
    band = np.zeros((lower + upper + 1, size))
    band[upper + rows - cols, cols] = vals
    x = scipy.linalg.solve_banded((lower, upper), band, b, check_finite=False)
    if not np.all(np.isfinite(x)):
        raise np.linalg.LinAlgError('singular')
    return x


def cholesky_banded_solve(band: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve A x = b for a symmetric positive definite A in upper band storage (LAPACK pbtrf,
    pbtrs, called directly: the scipy wrappers' checks cost more than the factorisation at
    the direct method's sizes).

    Raises np.linalg.LinAlgError when A is not positive definite.
    """
    factor, info = dpbtrf(band, lower=0)
    if info != 0:
        raise np.linalg.LinAlgError('not positive definite')
    x, info = dpbtrs(factor, b, lower=0)
    if info != 0 or not np.all(np.isfinite(x)):
        raise np.linalg.LinAlgError('singular')
    return x
