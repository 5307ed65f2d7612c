"""Banded matrices in LAPACK's storage: both Newton systems of the solver are banded.

The shooting Jacobian is block bidiagonal (segment k couples z_k and z_k+1), the direct method's
Hessian couples each B-spline control point with its degree neighbours on either side; both are
assembled and solved in banded form (LU with partial pivoting, and Cholesky), never as dense
matrices.
"""
from __future__ import annotations

import ctypes
import os
import threading

import numpy as np
import scipy.linalg
from scipy.linalg.lapack import dpbtrf, dpbtrs

from .codegen import CompileError, compile_source

__all__ = ['solve_banded', 'cholesky_banded_solve', 'damped_cholesky_steps',
           'damped_cholesky_steps_library']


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


# Damped steps of several Newton systems at once, in C: on the paper's UR5 the exploration's
# 270 small factorisations a plan cost more in the calls to LAPACK and the Python loop around
# them than in arithmetic. The same unblocked algorithm as LAPACK's dpbtf2 (which dpbtrf uses
# at these bandwidths); a pivot that is not positive, or a non-finite step, fails the
# factorisation as there.
# The C helper's source, a package file beside this module.
_STEPS_SOURCE_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'damped_cholesky.c')
_steps_lock = threading.Lock()
_steps_fn = None


def damped_cholesky_steps_library():
    """The C helper of :func:`damped_cholesky_steps`, built once per machine into the compile
    cache (or loaded from it); None without a compiler (the callers then use LAPACK, system
    by system)."""
    global _steps_fn
    with _steps_lock:
        if _steps_fn is None:
            try:
                # Built before the first plan (with the quick build), at normal priority.
                with open(_STEPS_SOURCE_FILE, encoding='utf-8') as f:
                    source = f.read()
                lib = ctypes.CDLL(compile_source('rpb', source, flags=(
                    '-O2', '-march=native', '-fPIC', '-shared'), quick=True))
                fn = lib.damped_cholesky_steps
                fn.restype = None
                fn.argtypes = [ctypes.c_long] * 3 + [ctypes.c_void_p] * 3 + [ctypes.c_double] + \
                    [ctypes.c_void_p] * 4
                _steps_fn = fn
            except (CompileError, OSError):
                _steps_fn = False
        return _steps_fn or None


def damped_cholesky_steps(bands: np.ndarray, shifts: np.ndarray, lam: np.ndarray,
                          grads: np.ndarray, lam_max: float = 1e12, compiled: bool = True):
    """Levenberg-Marquardt steps of S symmetric banded systems at once.

    For each s: ``d_s = -(A_s + lam_s shift_s I)^-1 g_s`` (A_s in upper band storage,
    ``bands`` shape (S, bw + 1, m)), multiplying ``lam_s`` by ten while the shifted matrix is
    not positive definite (or the step is not finite), up to ``lam_max``. ``lam`` is updated
    in place. Returns (d shape (S, m), ok shape (S,) bool: False where lam reached lam_max).
    ``compiled``: the C helper (else LAPACK, system by system: the same steps to rounding).
    """
    bands = np.ascontiguousarray(bands, dtype=float)
    grads = np.ascontiguousarray(grads, dtype=float)
    shifts = np.ascontiguousarray(shifts, dtype=float)
    S, w, m = bands.shape
    d = np.zeros((S, m))
    fn = damped_cholesky_steps_library() if compiled else None
    if fn is not None:
        lam_c = np.ascontiguousarray(lam, dtype=float)
        ok = np.zeros(S, dtype=np.intc)
        work = np.empty(w * m)
        fn(S, m, w - 1, bands.ctypes.data, shifts.ctypes.data, lam_c.ctypes.data, lam_max,
           grads.ctypes.data, d.ctypes.data, ok.ctypes.data, work.ctypes.data)
        lam[:] = lam_c
        return d, ok.astype(bool)
    ok = np.zeros(S, dtype=bool)
    for i in range(S):
        while lam[i] < lam_max:
            shifted = bands[i].copy()
            shifted[w - 1] += lam[i] * shifts[i]
            try:
                d[i] = -cholesky_banded_solve(shifted, grads[i])
                ok[i] = True
                break
            except np.linalg.LinAlgError:
                lam[i] *= 10.0
    return d, ok
