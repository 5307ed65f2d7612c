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
           'damped_cholesky_steps_library', 'band_hessians', 'band_hessians_library',
           'load_c_helper']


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


def load_c_helper(source_file: str, prefix: str, optimisation: str) -> ctypes.CDLL:
    """The shared library of one of the package's C helpers (a source file beside this
    module's), built for this processor into the compile cache at normal priority (a plan
    waits for it), or loaded from there.

    Raises:
        CompileError, OSError: no compiler, or the build or the load failed.
    """
    with open(source_file, encoding='utf-8') as f:
        source = f.read()
    return ctypes.CDLL(compile_source(prefix, source, flags=(
        optimisation, '-march=native', '-fPIC', '-shared'), quick=True))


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
                lib = load_c_helper(_STEPS_SOURCE_FILE, 'rpb', '-O2')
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


# The direct method's Hessians in band storage, in C: NumPy's assembly (the intervals'
# products, then a scatter of their upper-triangle entries by np.bincount) took twice as long
# as the per-point Hessians themselves on the Panda's 8 starts of 32 or 60 control points.
_BAND_HESSIAN_SOURCE = os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                    'band_hessian.c')
_band_hessian_lock = threading.Lock()
_band_hessian_fn = None


def band_hessians_library():
    """The C helper of :func:`band_hessians`, built once per machine into the compile cache;
    None without a compiler (the caller then assembles with NumPy)."""
    global _band_hessian_fn
    with _band_hessian_lock:
        if _band_hessian_fn is None:
            try:
                lib = load_c_helper(_BAND_HESSIAN_SOURCE, 'rph', '-O3')
                fn = lib.band_hessians
                fn.restype = None
                fn.argtypes = [ctypes.c_long] * 7 + [ctypes.c_void_p] * 5
                _band_hessian_fn = fn
            except (CompileError, OSError, AttributeError):
                _band_hessian_fn = False
        return _band_hessian_fn or None


def band_hessians(phi: np.ndarray, h: np.ndarray, starts: int, n: int, free: int,
                  bandwidth: int) -> np.ndarray:
    """The Hessians in the free control points of ``starts`` iterates, upper band storage
    (starts, bandwidth + 1, free n), or None without the C helper.

    ``phi`` (I, S^2, 9Q): each interval's basis products, weights and time scales; ``h``: the
    per-point Hessians (starts I Q points, (3n)^2 each, column-major), as
    ``DirectNewton._derivatives_many`` has them (the layouts: band_hessian.c)."""
    fn = band_hessians_library()
    if fn is None:
        return None
    intervals, S2, nine_q = phi.shape
    support = int(round(S2 ** 0.5))
    phi = np.ascontiguousarray(phi, dtype=float)
    h = np.ascontiguousarray(h, dtype=float)
    if h.size != starts * intervals * (nine_q // 9) * 9 * n * n:
        raise ValueError(f'{h.size} Hessian entries for {starts} iterates of '
                         f'{intervals * (nine_q // 9)} points and {n} joints')
    band = np.zeros((starts, bandwidth + 1, free * n))
    work = np.empty((nine_q + support) * starts * n * n)
    rows = np.empty(band.size)
    fn(starts, intervals, nine_q // 9, support, n, free, bandwidth, phi.ctypes.data,
       h.ctypes.data, band.ctypes.data, work.ctypes.data, rows.ctypes.data)
    return band
