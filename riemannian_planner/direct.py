r"""A direct method for the same optimal control problem: warm starts and an independent check.

The trajectory is a clamped B-spline of degree 5, :math:`q(t) = \sum_i c_i B_i(t)`; the cost
:math:`\int_0^T K(u, u)\,dt` with :math:`u = \ddot q - a_{free}(q, \dot q)` (for the torque cost,
:math:`\tau^T C \tau` with :math:`\tau` the inverse-dynamics torque) is integrated by
Gauss-Legendre quadrature on every knot interval; the boundary states are linear equality
constraints; the joint position limits bound the control points, so by the convex-hull property of
B-splines the whole trajectory stays inside them (in :class:`DirectNewton`, the planner's solver,
the limits enter through the penalty instead). :class:`DirectNewton` solves the transcription by a
damped Newton method of its own on the banded Hessian; the IPOPT transcription of the same problem,
an independent solver for the tests, is :class:`riemannian_planner.reference.ipopt.DirectSolver`.

Its solutions seed the indirect solver's costates (:meth:`OptimalControlSystem.costate`), explore
the homotopy classes of the global search, and, in the tests, give the independent cost the
indirect optimum must not exceed.

Size: one transcription (the B-spline, its quadrature and its Newton solver) whose parts share
the basis and band layouts; split, each part would import the others' internals.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Optional, Sequence

import casadi as ca
import numpy as np
import scipy.interpolate
import scipy.sparse

from .compiled.banded import band_hessians, damped_cholesky_steps
from .compiled.codegen import BufferedCall, ParallelMap, submit
from .compiled.vectorised import VectorFunction
from .exceptions import InvalidRequest
from .limits import constraint_margins, relaxed_log_barrier
from .pmp import OptimalControlSystem

__all__ = ['BSpline', 'DirectSolution', 'DirectNewton', 'barrier_point_functions',
           'cubic_interpolation', 'direct_point_functions']


def lobatto(points: int):
    """Gauss-Lobatto nodes and weights on [-1, 1] (exact for polynomials of degree
    2 points - 3): the ends and the roots of the derivative of the Legendre polynomial
    P_{points-1}, weights 2 / (N (N - 1) P_{N-1}(x)^2)."""
    if points < 2:
        raise InvalidRequest('a Gauss-Lobatto rule needs at least 2 points', 'quadrature')
    N = points
    P = np.polynomial.legendre.Legendre.basis(N - 1)
    x = np.concatenate([[-1.0], np.sort(P.deriv().roots().real), [1.0]])
    return x, 2.0 / (N * (N - 1) * P(x) ** 2)


class BSpline:
    """Clamped uniform B-spline basis of degree ``degree`` with ``count`` control points on [0, T].

    ``basis(t, d)`` is the matrix of the d-th time derivatives of the basis functions at the times
    ``t``, shape (len(t), count), so that ``q^(d)(t) = basis(t, d) @ C`` for control points C
    shape (count, n).
    """

    def __init__(self, count: int, duration: float, degree: int = 5):
        if count < degree + 1:
            raise InvalidRequest('a B-spline needs at least degree + 1 control points',
                                 'control_points')
        self.count, self.degree, self.duration = count, degree, float(duration)
        inner = np.linspace(0.0, self.duration, count - degree + 1)
        self.knots = np.concatenate([[0.0] * degree, inner, [self.duration] * degree])
        self._cache = {}

    def basis(self, t, d: int = 0) -> np.ndarray:
        """The dense (len(t), count) matrix of :meth:`sparse_basis` (for small splines)."""
        return self.sparse_basis(t, d).toarray()

    def sparse_basis(self, t, d: int = 0) -> scipy.sparse.csr_matrix:
        """The d-th derivative basis matrix as a sparse matrix: each row has at most degree + 1
        non-zeros, so a long motion's thousands of control points cost O(len(t)), where the
        dense matrix took O(len(t) count) (1.2 GB for a 600 s motion's refinement).

        scipy's design matrix of the degree - d spline on the inner knots, times the
        difference matrices that map control points to the derivative's (as scipy's
        ``splder`` does to coefficients); at t = T it gives the left limit.
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        key = (d, t.tobytes())
        cached = self._cache.get(key)
        if cached is not None:  # the same times recur: quadrature points, node times
            return cached
        k, knots = self.degree, self.knots
        M = scipy.sparse.identity(self.count, format='csr')
        for j in range(d):
            kk, tk, m = k - j, knots[j:len(knots) - j], self.count - j
            w = kk / (tk[kk + 1:kk + m] - tk[1:m])
            M = scipy.sparse.diags([-w, w], [0, 1], shape=(m - 1, m), format='csr') @ M
        inner = knots[d:len(knots) - d]
        x = np.clip(t, inner[k - d], inner[-(k - d) - 1])
        B = (scipy.interpolate.BSpline.design_matrix(x, inner, k - d) @ M).tocsr()
        if len(self._cache) < 64:
            self._cache[key] = B
        return B

    def quadrature(self, points: int = 4, rule: str = 'gauss'):
        """Nodes and weights on every non-empty knot interval: Gauss-Legendre, or with
        ``rule='lobatto'`` Gauss-Lobatto (its nodes include every interval's ends: the knots,
        and t = 0 and T, where a barrier on the torque must hold too)."""
        x, w = lobatto(points) if rule == 'lobatto' else np.polynomial.legendre.leggauss(points)
        breaks = np.unique(self.knots)
        t, wt = [], []
        for a, b in zip(breaks[:-1], breaks[1:]):
            t.append(0.5 * (b - a) * x + 0.5 * (a + b))
            wt.append(0.5 * (b - a) * w)
        return np.concatenate(t), np.concatenate(wt)

    def fit(self, t: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Least-squares control points of samples q(t), shape (len(t), n) (scipy's banded
        normal equations: a dense least-squares solve took 0.12 s for 600 control points)."""
        t = np.asarray(t, dtype=float)
        return scipy.interpolate.make_lsq_spline(t, np.asarray(q, dtype=float), self.knots,
                                                 self.degree).c


@dataclasses.dataclass
class DirectSolution:
    """A direct-method solution: control points, cost, the solver's status."""

    spline: BSpline
    control_points: np.ndarray
    cost: float
    success: bool
    status: str
    iterations: int
    duplicate_of: Optional[int] = None

    def motion(self, t):
        """(q, v, a, jerk) at the times t, each shape (len(t), n)."""
        C = self.control_points
        return tuple(self.spline.sparse_basis(t, d) @ C for d in range(4))

    def positions(self, t):
        """q at the times t, shape (len(t), n)."""
        return self.spline.sparse_basis(t, 0) @ self.control_points


class DirectNewton:
    r"""The same B-spline transcription, solved by a damped Newton method of its own.

    The boundary states are linear constraints on the control points: a clamped B-spline's end
    position and velocity involve only its two first (last) control points, so those four are
    fixed by the boundary states and the others, :math:`Y`, are free. The joint limits enter
    through the penalty :math:`\mu B(q)` only (no bounds). Gradient and exact Hessian are
    assembled from one small SX function per quadrature point (value, gradient and Hessian of
    the running cost in :math:`(q, \dot q, \ddot q)`), using the B-spline basis' local support:
    on each knot interval the same degree + 1 basis functions are non-zero, so each point is
    evaluated from those control points only, and every interval adds one dense block (one
    matrix product of its basis products and its points' Hessians) to a banded Hessian, which
    is assembled directly in LAPACK's band storage. Nothing grows faster than the number of
    control points. Building costs milliseconds where an SX-expanded IPOPT problem with 60
    control points takes seconds. :meth:`solve_many` runs several starts in lockstep.

    Each step solves :math:`(H + \lambda s I)\delta = -g` (:math:`s` the largest Hessian entry)
    by banded Cholesky, with the Levenberg-Marquardt :math:`\lambda` raised until the matrix is
    positive definite and the step decreases the cost, and updated from the ratio of actual to
    predicted decrease (Nielsen's rule, H. B. Nielsen, "Damping parameter in Marquardt's
    method", IMM-REP-1999-05): on the bench problems that takes 14% fewer iterations than
    dividing and multiplying by ten.

    Args:
        system: the optimal control system.
        control_points: control points per joint.
        quadrature_points: Gauss-Legendre points per knot interval.
        threads: threads that share the per-point Hessians when they are large (ParallelMap).
        compiled_steps: solve the damped Newton systems of all starts in one call to compiled
            C (:func:`banded.damped_cholesky_steps`; built with the C compiler on first use),
            else with LAPACK start by start; and assemble their banded Hessians in C
            (:func:`banded.band_hessians`), else with NumPy.
        rule: the quadrature, ``'gauss'`` (Gauss-Legendre) or ``'lobatto'`` (Gauss-Lobatto:
            the points include the knots; the barrier problems' rule).
        scaled: damp with Marquardt's diagonal scaling (H + lam diag H) instead of a multiple
            of the identity (the barrier problems' choice: see the solve loop).
    """

    # Work (points x (3n)^2 Hessian entries x n) from which splitting the per-point Hessians
    # over threads pays: measured, the hand-over costs 0.1-0.3 ms. UR5 joints 1-3, all 8
    # exploration starts at once (85 000), ran 5 % slower split (with the -O2 -march=native
    # build); the 6-joint UR5 (430 000 and up) runs faster split.
    PARALLEL_WORK = 200_000
    # Entries of the stacked basis (3 x points x control points) up to which it is kept dense:
    # a dense product is faster than scipy's sparse one at these sizes (the call overhead
    # dominates), and a long motion's basis stays sparse.
    DENSE_BASIS = 100_000
    # Hessian columns (starts x joints^2) from which the band assembly runs in C: measured
    # (8 starts of 60 control points, derivative calls with the point functions), the 7-joint
    # Panda's 15.9 -> 13.2 ms, the 6-joint UR5's 10.6 -> 7.9 ms, the 3-joint UR5's 2.6 -> 2.0
    # ms; below, NumPy's was as fast or faster (one start of the 3-joint UR5: 0.40 against
    # 0.49 ms; the two-link arm's 8 starts level).
    COMPILED_ASSEMBLY = 64

    def __init__(self, system: OptimalControlSystem, control_points: int = 60,
                 quadrature_points: int = 4, max_iterations: int = 100,
                 point_functions: Optional[tuple] = None, threads: int = 1,
                 compiled_steps: bool = True, rule: str = 'gauss', scaled: bool = False,
                 clearance=None):
        n = system.n
        # the clearances' barrier, added to the point functions' (ClearanceBarrier), or None
        self._clearance = clearance
        self.compiled_steps = compiled_steps
        # the Hessians' band assembly in C (banded.band_hessians), else NumPy's (the same sums)
        self.compiled_assembly = compiled_steps
        self.scaled = scaled
        if control_points < 6:
            raise InvalidRequest('the direct method needs at least 6 control points',
                                 'control_points')
        self.system, self.n, self.count = system, n, control_points
        self.max_iterations = max_iterations
        unit = BSpline(control_points, 1.0)
        tq, wq = unit.quadrature(quadrature_points, rule)
        self.t_unit, self.w_unit = tq, wq
        P = len(tq)
        self._P, self._per_interval = P, quadrature_points
        B = [unit.sparse_basis(tq, d).tocoo() for d in range(3)]
        support = unit.degree + 1
        # Quadrature points come interval by interval; knot interval I of the clamped uniform
        # spline has the degree + 1 non-zero basis functions I, ..., I + degree. Only those
        # are evaluated: the basis is local (sparse), never a dense points x control points
        # matrix. (A point on a knot, as Gauss-Lobatto's, sees the neighbour's function only
        # as a rounding-level value: that function vanishes there to order degree.)
        first = np.arange(control_points - unit.degree)
        point_first = np.repeat(first, quadrature_points)
        Bl = np.zeros((P, 3, support))
        for d, b in enumerate(B):
            local = b.col - point_first[b.row]
            inside = (local >= 0) & (local < support)
            assert np.all(np.abs(b.data[~inside]) <= 1e-9 * np.abs(b.data).max()), \
                'a basis function outside its support'
            Bl[b.row[inside], d, local[inside]] = b.data[inside]
        # (3P, K), sparse (dense while small, see DENSE_BASIS): q, q', q'' at the points are
        # one product with the control points of all starts side by side (one call, where
        # per-point products were many).
        self._B_stack = scipy.sparse.vstack(B).tocsr()
        if self._B_stack.shape[0] * control_points <= self.DENSE_BASIS:
            self._B_stack = self._B_stack.toarray()
        ends = np.vstack([unit.basis(0.0, 0), unit.basis(0.0, 1),
                          unit.basis(1.0, 0), unit.basis(1.0, 1)])
        self._fixed = np.array([0, 1, control_points - 2, control_points - 1])
        assert np.allclose(np.delete(ends, self._fixed, axis=1), 0.0)
        self._ends = ends
        self._free = np.arange(2, control_points - 2)
        # The Hessian is sum_i W_i^T H_i W_i over the quadrature points, W_i = Bs_i (x) I_n
        # (Bs_i: point i's 3 x S basis values, scaled). On knot interval I, entry (k, j; m, l)
        # (control points k, m of its support, joints j, l) is
        #     sum_{i in I} sum_ab Bs_i[a, k] Bs_i[b, m] H_i[a j, b l],
        # one matrix product per interval: Phi_I (S^2 x 9Q) times the points' Hessians
        # stacked as (i, a, b) x (j, l), with every start's Hessians side by side in columns.
        Q = quadrature_points
        self._Phi = np.einsum('iak,ibm->ikmab', Bl, Bl).reshape(
            len(first), Q, support ** 2, 9).transpose(0, 2, 1, 3).reshape(
                len(first), support ** 2, 9 * Q)                    # (I, S^2, 9Q), unscaled
        # Where each entry of an interval's product goes in the band storage of the Hessian in
        # the free variables Y (ordered control point-major, joint-minor), upper triangle.
        m = (control_points - 4) * n
        self._bandwidth = bw = min(m - 1, support * n - 1)
        I_, k, mm, j, l = np.meshgrid(np.arange(len(first)), np.arange(support),
                                      np.arange(support), np.arange(n), np.arange(n),
                                      indexing='ij')
        row = (first[I_] + k - 2) * n + j
        col = (first[I_] + mm - 2) * n + l
        keep = (row >= 0) & (col >= 0) & (row < m) & (col < m) & (row <= col)
        self._band_block = ((I_ * support + k) * support + mm)[keep]   # row of the product
        self._band_jl = (j * n + l)[keep]                               # column, per start
        self._band_dst = ((bw + row - col) * m + col)[keep]
        self._band_shape = (bw + 1, m)
        self._intervals = len(first)
        self._functions = point_functions or direct_point_functions(system)
        # the point functions' inputs after (q, q', q''): the barrier parameters beyond them
        # (the workcell, which the clearance barrier alone reads) are not passed to them
        self._arity = _input_count(self._functions[0]) - 3
        self._threads = threads
        self._maps = {}
        self._scaled_cache = {}
        self._splines = {}

    def _diagonal_scale(self, band: np.ndarray) -> np.ndarray:
        """sqrt of the Hessians' diagonals (S, m), floored at 1e-8 of the largest."""
        diag = np.abs(band[:, self._bandwidth, :])
        floor = 1e-16 * np.maximum(diag.max(axis=1, keepdims=True), 1e-300)
        return np.sqrt(np.maximum(diag, floor))

    def _scaled_system(self, band: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """D^-1 H D^-1 in upper band storage (entry (bw + r - c, c) is H[r, c])."""
        bw, m = self._bandwidth, band.shape[2]
        c = np.arange(m)[None, :]
        r = np.clip(c - bw + np.arange(bw + 1)[:, None], 0, m - 1)     # (bw + 1, m)
        return band / (scale[:, r] * scale[:, c])

    def spline(self, duration: float) -> BSpline:
        """The B-spline of this solver on [0, duration], one per duration (its basis matrices
        at the times a plan asks for recur from plan to plan)."""
        T = float(duration)
        spline = self._splines.get(T)
        if spline is None:
            if len(self._splines) > 8:
                self._splines.clear()
            spline = self._splines[T] = BSpline(self.count, T)
        return spline

    def parallel_worthwhile(self, starts: int = 1) -> bool:
        """Whether one evaluation of the per-point Hessians of ``starts`` iterates is work
        enough for two threads."""
        return starts * self._P * (3 * self.n) ** 2 * self.n >= self.PARALLEL_WORK

    def _calls(self, starts: int):
        """For ``starts`` iterates at once (built on first use: a multi-start solve's batch
        shrinks as its starts finish): the per-point Hessians and values mapped over all their
        points, and the index arrays of the band assembly (which entries of the interval
        products go where in the band storage)."""
        calls = self._maps.get(starts)
        if calls is None:
            point, value = self._functions
            count = starts * self._P
            # (With clearances, the second thread evaluates them instead: _derivatives_many.)
            split = self._threads > 1 and self.parallel_worthwhile(starts) and \
                self._clearance is None
            if isinstance(point, VectorFunction):
                hessians = point.map(count, self._threads if split else 1)
                values = value.map(count)
            else:
                hessians = ParallelMap(point, count, self._threads) if split \
                    else BufferedCall(point.map(count))
                values = BufferedCall(value.map(count))
            n2, size = self.n ** 2, self._band_shape[0] * self._band_shape[1]
            st = np.arange(starts)[:, None]
            calls = self._maps[starts] = (
                hessians, values,
                ((self._band_block[None] * starts + st) * n2 + self._band_jl[None]).ravel(),
                (self._band_dst[None] + size * st).ravel())
        return calls

    def _scaled(self, T: float):
        """Phi with the weights and time scales of duration T: w_i T s_a s_b, s_a = T^-a for
        (q, q', q''); and the gradient's (K, 3P) basis, likewise scaled (sparse)."""
        if T not in self._scaled_cache:
            if len(self._scaled_cache) > 8:
                self._scaled_cache.clear()
            Q = self._per_interval
            scale = np.array([1.0, 1.0 / T, 1.0 / T ** 2])
            w = (self.w_unit * T).reshape(self._intervals, Q)
            factor = w[:, :, None, None] * scale[None, None, :, None] * scale[None, None, None, :]
            Phi = self._Phi * factor.reshape(self._intervals, 1, 9 * Q)
            weights = np.repeat(scale, self._P) * np.tile(self.w_unit * T, 3)
            if scipy.sparse.issparse(self._B_stack):                       # (K, 3P)
                Bg = (self._B_stack.T @ scipy.sparse.diags(weights)).tocsr()
            else:
                Bg = np.ascontiguousarray(self._B_stack.T * weights)
            self._scaled_cache[T] = (Phi, Bg)
        return self._scaled_cache[T]

    def _qva(self, C, T):
        """q, q', q'' at the quadrature points of control points C (S, K, n): (S P, n) each,
        iterate after iterate."""
        starts, K, n = C.shape
        P = self._P
        qva = (self._B_stack @ C.transpose(1, 0, 2).reshape(K, starts * n)).reshape(
            3, P, starts, n).transpose(0, 2, 1, 3)                  # (3, S, P, n)
        return (qva[0].reshape(-1, n), qva[1].reshape(-1, n) / T,
                qva[2].reshape(-1, n) / T ** 2)

    def _costs(self, C, T, params) -> np.ndarray:
        """The cost of every iterate of C (S, K, n); ``params`` the point functions' scalar
        inputs after (q, q', q'')."""
        q, v, a = self._qva(C, T)
        values = self._calls(len(C))[1]
        L, clearances = self._beside(
            'value', lambda: values(q.T, v.T, a.T, *params[:self._arity])[0].reshape(-1), q,
            params)
        if clearances is not None:
            L = L + clearances
        return T * (L.reshape(len(C), self._P) @ self.w_unit)

    def _beside(self, kind: str, own: Callable, q: np.ndarray, params):
        """(own(), the clearances' ``kind`` ('value' or 'derivatives') at the rows of q, or
        None without clearances): with two threads, the clearances on the second while this
        one runs own() (the limits' point functions). Splitting the clearances' rows between
        the threads as well gained nothing: their NumPy share holds the GIL (measured on the
        6-joint UR5 among a table and two boxes: 192 of 330 rows took as long as all)."""
        barrier = self._clearance
        if barrier is None:
            return own(), None
        evaluate = getattr(barrier, kind)
        if self._threads <= 1:
            return own(), evaluate(q, *params[2:])
        future = submit(1, [(evaluate, (q, *params[2:]))])[0]
        return own(), future.result()

    def cost(self, C, T, s, mu, barrier: Sequence[float] = ()) -> float:
        return float(self._costs(np.asarray(C, float)[None], T, (s, mu, *barrier))[0])

    def _derivatives_many(self, C, T, params):
        """Costs (S,), gradients in all control points (S, K, n), and the Hessians in the free
        control points in upper band storage (S, bandwidth + 1, free variables), of every
        iterate of C (S, K, n)."""
        starts, (K, n) = len(C), C.shape[1:]
        P, Q, I = self._P, self._per_interval, self._intervals
        q, v, a = self._qva(C, T)
        hessians, _, src, dst = self._calls(starts)
        # Raw buffers: per point L_i, g_i over (derivative, joint), H_i column-major. (The
        # clearances' vector code and C assembly release the GIL: _beside.)
        (L, g, H), clearances = self._beside(
            'derivatives', lambda: hessians.raw(q.T, v.T, a.T, *params[:self._arity]), q,
            params)
        if clearances is not None:
            # (the buffers are this call's: added to in place)
            Lc, gc, Hc = clearances
            L = L + Lc
            g.reshape(-1, 3, n)[:, 0, :] += gc
            H.reshape(-1, 3 * n, 3 * n)[:, :n, :n] += Hc
        Phi, Bg = self._scaled(T)
        band = band_hessians(Phi, H, starts, n, K - 4, self._bandwidth) \
            if self.compiled_assembly and starts * n * n >= self.COMPILED_ASSEMBLY else None
        if band is None:
            # (start, I, i, b, l, a, j) -> (I, (i, a, b), (start, j, l))
            Hr = H.reshape(starts, I, Q, 3, n, 3, n).transpose(1, 2, 5, 3, 0, 6, 4).reshape(
                I, 9 * Q, starts * n * n)
            local = np.matmul(Phi, Hr)                              # (I, S^2, starts n^2)
            band = np.bincount(dst, weights=local.reshape(-1)[src],
                               minlength=starts * self._band_shape[0] * self._band_shape[1])
        # Gradient: (K, 3P) @ (3P, starts n), g ordered (derivative, point).
        gs = g.reshape(starts, P, 3, n).transpose(2, 1, 0, 3).reshape(3 * P, starts * n)
        grad = np.ascontiguousarray((Bg @ gs).reshape(K, starts, n).transpose(1, 0, 2))
        J = T * (L.reshape(starts, P) @ self.w_unit)
        return J, grad, band.reshape((starts,) + self._band_shape)

    # From this many joints on, the iterates' derivatives are evaluated one start at a time
    # with a stop check between them: a 20-joint chain's batch of 8 took up to 3 s, past a
    # request's time limit (below, one call for all: the bench problems' iterations unchanged).
    CHUNK_JOINTS = 10

    #: backtracking of a rejected step (scaled solvers: the barrier problems): its length is
    #: halved while the share last tried is above SHORTEST_STEP (0.5 down to 1/32: 5 more
    #: trials), before the damping is raised. After
    #: a cut of the barrier weight, a full Newton step crosses into the steeper barrier and
    #: is rejected; raising the damping instead took it from 1e-6 to about 300 in 7 trials,
    #: and Nielsen's rule about 20 iterations to bring it down. Measured on the 18 requests of
    #: bench/limits.py's generator (seeds 13 and 99): the same optima to 1e-9, 16900 Newton
    #: iterations before, 11000 after (SHORTEST_STEP 0.2: 12000; 0.005: 11300).
    BACKTRACK = 0.5
    SHORTEST_STEP = 0.05

    def _derivatives_stoppable(self, C, T, params, should_stop):
        """:meth:`_derivatives_many`, or None when ``should_stop`` says so between starts."""
        if self.n < self.CHUNK_JOINTS or len(C) == 1 or should_stop is None:
            return self._derivatives_many(C, T, params)
        parts = []
        for i in range(len(C)):
            if i and should_stop():
                return None
            parts.append(self._derivatives_many(C[i:i + 1], T, params))
        return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))

    def _derivatives(self, C, T, s, mu, barrier: Sequence[float] = ()):
        """Cost, gradient in all control points (K, n), and the Hessian in the free control
        points in upper band storage, of one iterate."""
        J, grad, band = self._derivatives_many(np.asarray(C, float)[None], T,
                                               (s, mu, *barrier))
        return float(J[0]), grad[0], band[0]

    def solve(self, start: np.ndarray, goal: np.ndarray, duration: float,
              guess: Optional[np.ndarray] = None, s: float = 1.0, mu: float = 0.0,
              should_stop: Optional[Callable[[], bool]] = None,
              tol: float = 1e-10, known: Sequence[np.ndarray] = (),
              known_radius: float = 0.0, cost_tol: float = 1e-14,
              barrier: Sequence[float] = ()) -> DirectSolution:
        """Minimise the cost over B-spline trajectories with the boundary states fixed.

        Arguments as :meth:`DirectSolver.solve` (there are no hard position bounds here), and
        ``known``: control points of optima already found; the solve stops with status
        ``'Known_Optimum'`` (and ``duplicate_of`` its index) once an accepted step is shorter
        than ``known_radius`` [rad] and the iterate lies within ``known_radius`` of one of
        them (a multi-start search does not need to converge to the same optimum twice);
        ``cost_tol``: the solve also stops (converged) once an accepted step changes the cost
        by less than this, relative; ``barrier``: the limit barrier's inputs
        ``(weight, delta, shrink)`` for a solver built on
        :func:`barrier_point_functions` (the reported cost leaves the barrier out).
        """
        return self.solve_many(start, goal, duration, [guess], s=s, mu=mu,
                               should_stop=should_stop, tol=tol, known=known,
                               known_radius=known_radius, cost_tol=cost_tol,
                               barrier=barrier)[0]

    def solve_many(self, start: np.ndarray, goal: np.ndarray, duration: float,
                   guesses: Sequence[Optional[np.ndarray]], s: float = 1.0, mu: float = 0.0,
                   should_stop: Optional[Callable[[], bool]] = None,
                   tol: float = 1e-10, known: Sequence[np.ndarray] = (),
                   known_radius: float = 0.0, cost_tol: float = 1e-14,
                   barrier: Sequence[float] = ()) -> list:
        """:meth:`solve` from several initial guesses at once, in lockstep.

        Every iteration evaluates the per-point Hessians of all unfinished iterates in one
        call (split over the solver's threads when that pays), and their trial steps' costs
        in another, so the Python work per iteration is shared by the starts (on the paper's
        UR5 it was more than half of a single start's iteration). Each start follows exactly
        the iterations it would follow alone, except that with ``known_radius`` an iterate
        also stops at the optimum another start of this call has converged to by then
        (``duplicate_of`` is then ``len(known)`` + that start's index).
        """
        n, K, T = self.n, self.count, float(duration)
        params = (s, mu, *barrier)
        spline = self.spline(T)
        R = np.vstack([start[:n], T * start[n:], goal[:n], T * goal[n:]])
        free = self._free
        count = len(guesses)
        C = np.zeros((count, K, n))
        C[:, self._fixed] = np.linalg.solve(self._ends[:, self._fixed], R)
        for i, guess in enumerate(guesses):
            if guess is None:
                tt = np.linspace(0, T, 4 * K)
                guess = spline.fit(tt, cubic_interpolation(start, goal, T, tt)[0])
            C[i, free] = np.asarray(guess, dtype=float)[free]
        known = [np.asarray(k, float) for k in known]
        J, G, band = self._derivatives_many(C, T, params)  # before any stop: needed for all
        lam, grow = np.full(count, 1e-6), np.full(count, 2.0)
        status = ['maximum iterations reached'] * count
        iterations = np.zeros(count, dtype=int)
        duplicate_of = [None] * count
        active = list(range(count))   # unfinished starts; J, G, band hold their iterates
        for it in range(1, self.max_iterations + 1):
            if not active:
                break
            iterations[active] = it
            if should_stop is not None and should_stop():
                for i in active:
                    status[i] = 'User_Requested_Stop'
                break
            # Per active start r: the gradient in the free control points, its largest entry,
            # and the damping's scale (the largest Hessian entry).
            GY = G[:, free].reshape(len(active), -1)
            gnorms = np.abs(GY).max(axis=1)
            if self.scaled:
                # Marquardt's scaling: the system in the variables D x, D = sqrt(diag H), so
                # that the damping acts alike on every variable (a barrier's curvature near
                # its limit is orders of magnitude above the others').
                scale = self._diagonal_scale(band)
                band_s, GY_s = self._scaled_system(band, scale), GY / scale
                shifts = np.ones(len(active))
            else:
                scale, band_s, GY_s = None, band, GY
                shifts = np.maximum(1.0, np.abs(band).max(axis=(1, 2)))
            running = []
            for r, i in enumerate(active):
                if gnorms[r] <= tol * max(1.0, abs(J[r])):
                    status[i] = 'Solve_Succeeded'
                else:
                    running.append(r)
            # Levenberg-Marquardt trials: every start still looking for a step tries one; the
            # trials' costs are evaluated together.
            pending, accepted, failed = list(running), {}, []
            # Backtracking (scaled solvers: the barrier problems): a rejected step is tried
            # again shortened, along the same direction, before the damping is raised.
            shorter = {}   # r -> (direction, fraction)
            while pending:
                fresh = [r for r in pending if r not in shorter]
                trial = []
                if fresh:
                    # (H + lam shift I) d = -g, lam raised tenfold until positive definite.
                    rs = np.array(fresh)
                    starts_p = np.asarray(active)[rs]
                    lam_p = lam[starts_p]
                    D, ok = damped_cholesky_steps(band_s[rs], shifts[rs], lam_p, GY_s[rs],
                                                  compiled=self.compiled_steps)
                    lam[starts_p] = lam_p
                    failed.extend(rs[~ok].tolist())
                    trial = [(r, D[k], 1.0) for k, r in enumerate(fresh) if ok[k]]
                trial += [(r, d, f) for r, (d, f) in shorter.items() if r in pending]
                if not trial:
                    break
                Cn = C[[active[r] for r, _, _ in trial]]
                for k, (r, d, f) in enumerate(trial):
                    step = f * d
                    Cn[k, free] += (step if scale is None else step / scale[r]).reshape(-1, n)
                Jn = self._costs(Cn, T, params)
                pending = []
                for k, (r, d, f) in enumerate(trial):
                    i = active[r]
                    # Decrease predicted by the quadratic model along f d: -f g.d - f^2
                    # d.H.d / 2, where d.H.d = -g.d - lam shift |d|^2.
                    gd = GY_s[r] @ d
                    dHd = -gd - lam[i] * shifts[r] * (d @ d)
                    predicted = -(f * gd + 0.5 * f * f * dHd)
                    rho = (J[r] - Jn[k]) / predicted if predicted > 0 else -1.0
                    if np.isfinite(Jn[k]) and rho > 1e-4:
                        if f == 1.0:
                            lam[i] = max(lam[i] * max(1.0 / 3.0,
                                                      1.0 - (2.0 * rho - 1.0) ** 3), 1e-12)
                            grow[i] = 2.0
                        shorter.pop(r, None)
                        step = f * d
                        accepted[r] = (Cn[k], Jn[k],
                                       step if scale is None else step / scale[r], f)
                    elif self.scaled and f > self.SHORTEST_STEP:
                        shorter[r] = (d, f * self.BACKTRACK)
                        pending.append(r)
                    else:
                        shorter.pop(r, None)
                        lam[i] *= grow[i]
                        grow[i] *= 2.0
                        pending.append(r)
            for r in failed:
                i = active[r]
                status[i] = 'Solve_Succeeded' if gnorms[r] <= 1e-6 * max(1.0, abs(J[r])) \
                    else 'no descent direction'
            following, converged = [], []
            for r in sorted(accepted):
                i = active[r]
                Cn, Jn, d, f = accepted[r]
                C[i] = Cn
                # (A shortened step says nothing of convergence: the tests below take whole
                # steps only.)
                if f == 1.0 and known_radius > 0 and np.abs(d).max() < known_radius:
                    optima = list(enumerate(known)) + [
                        (len(known) + j, C[j]) for j in range(count)
                        if status[j] == 'Solve_Succeeded']
                    near = [k for k, Ck in optima if np.abs(Cn - Ck).max() < known_radius]
                    if near:
                        status[i], duplicate_of[i] = 'Known_Optimum', near[0]
                        continue
                # A step that changes the cost by less than cost_tol ends the solve (marked
                # after this loop: the other starts' look for known optima does not see it).
                (converged if f == 1.0 and abs(J[r] - Jn) <= cost_tol * max(1.0, abs(J[r]))
                 else following).append(i)
            for i in converged:
                status[i] = 'Solve_Succeeded'
            active = following
            if active:
                derivatives = self._derivatives_stoppable(C[active], T, params, should_stop)
                if derivatives is None:
                    for i in active:
                        status[i] = 'User_Requested_Stop'
                    break
                J, G, band = derivatives
        # The effort alone: no penalty, no barrier (its weight zero, its other inputs kept).
        efforts = self._costs(C, T, (s, 0.0) + (_effort_only(barrier) if barrier else ()))
        return [DirectSolution(spline=spline, control_points=C[i], cost=float(efforts[i]),
                               success=status[i] == 'Solve_Succeeded', status=status[i],
                               iterations=int(iterations[i]), duplicate_of=duplicate_of[i])
                for i in range(count)]


def _input_count(function) -> int:
    """How many inputs a point function (a CasADi Function or its vector code) takes."""
    return (function.function if isinstance(function, VectorFunction) else function).n_in()


def direct_point_functions(system: OptimalControlSystem):
    """(point, value): the running cost with its gradient and Hessian in (q, q', q''), and the
    running cost alone."""
    n = system.n
    q, v, a = (ca.SX.sym(x, n) for x in ('q', 'v', 'a'))
    s, mu = ca.SX.sym('s'), ca.SX.sym('mu')
    L = system.motion_cost(q, v, a, s)[0] + mu * system.penalty(q)
    H, g = ca.hessian(L, ca.vertcat(q, v, a))
    # Dense outputs: DirectNewton reads them straight from the evaluation buffers.
    point = ca.Function('direct_point', [q, v, a, s, mu], [L, ca.densify(g), ca.densify(H)])
    value = ca.Function('direct_value', [q, v, a, s, mu], [L])
    return point, value


def _effort_only(barrier: Sequence) -> tuple:
    """The barrier inputs with every weight zero (the barrier's, and the clearances' penalty:
    the scene input's last entry)."""
    out = [0.0, *barrier[1:]]
    if len(out) > 3:
        scene = np.array(out[3], dtype=float)
        scene[-1] = 0.0
        out[3] = scene
    return tuple(out)


#: the clearances' penalty's smoothing (relative: 1e-3 of clearance.SCALE, 0.1 mm)
PENALTY_WIDTH = 1e-3


def barrier_point_functions(system: OptimalControlSystem, limits, constraints,
                            clearances: bool = True):
    r"""(point, value) as :func:`direct_point_functions`, with the limits' barrier added:
    inputs ``(q, q', q'', s, mu, mu_b, delta, shrink)`` (and ``scene``, the clearances'
    workcell, when they hold the clearances' terms: :mod:`riemannian_planner.clearance`),
    running cost
    :math:`L + \mu B(q) + \mu_b \sum_i \beta_\delta(g_i - \text{shrink}_i)` over the
    ``constraints`` of ``limits`` (:mod:`riemannian_planner.limits`), the torque of the effort
    limits the inverse dynamics of the cost's effects (:meth:`OptimalControlSystem.motion_cost`).

    With ``clearances=False`` the clearances' terms are left out, and the workcell input with
    them: :class:`~riemannian_planner.clearance.ClearanceBarrier` adds them, term by term where
    they are near, to a :class:`DirectNewton` built with it (the planner's way; the dense terms
    here are the cross-check). These functions are then the same for every workcell and
    every number of the clearances' obstacle slots: a scene that needs more slots builds no
    code again (the code was 40 s of gcc for the 6-joint UR5, on a cold cache, before the
    next plan).
    """
    n = system.n
    q, v, a = (ca.SX.sym(x, n) for x in ('q', 'v', 'a'))
    s, mu = ca.SX.sym('s'), ca.SX.sym('mu')
    mu_b, delta = ca.SX.sym('mu_b'), ca.SX.sym('delta')
    shrink = ca.SX.sym('shrink', max(1, len(constraints)))  # per constraint
    L, _, tau = system.motion_cost(q, v, a, s)
    joint = [i for i, c in enumerate(constraints) if c[1] != 'clearance']
    clear = [i for i, c in enumerate(constraints) if c[1] == 'clearance']
    g = constraint_margins(limits, [constraints[i] for i in joint], q, v, a, tau,
                           ca.vertcat(*[shrink[i] for i in joint]) if joint else 0.0)
    B = sum(relaxed_log_barrier(g[i], delta) for i in range(g.shape[0])) if g.shape[0] else 0
    L = L + mu * system.penalty(q) + mu_b * B
    H, grad = ca.hessian(L, ca.vertcat(q, v, a))
    if clear and clearances:
        # The clearances term by term (each pair of a sphere and an obstacle shape or another
        # sphere: clearance.Clearance), shifted by its constraint's shrink. Their Hessian is
        # assembled as beta''(g) J^T J + sum_j beta'(g_j) grad^2 g_j: CasADi's Hessian of the
        # whole sum takes 30 s to build on the UR5.
        clearance = limits.clearance
        scene = clearance.scene_symbol
        owner = clearance.owner
        shift = ca.vertcat(*[shrink[clear[j]] for j in range(len(clear))])
        # In the spheres' centres C first (each term depends on one or two spheres: sparse),
        # then through C(q) by the chain rule: grad = Jc^T grad_C, and
        # H = J^T diag(beta'') J + sum_k (grad_C)_k grad^2 C_k(q): the barrier's curvature and
        # the multipliers' curvature through the kinematics (what bends a path sliding along
        # an obstacle); the terms' own curvature in C (the obstacles' and the spheres' surfaces)
        # is left out: 4 times the instructions of the rest, measured on the UR5.
        C = ca.SX.sym('C', clearance.centres.size1_out(0))
        gc = clearance.of_centres(C, scene) - ca.vertcat(*[shift[int(o)] for o in owner])
        Jt = ca.jacobian(gc, C)
        # The relaxed barrier lets a path through an obstacle (or the robot itself) while its
        # weight is large and its delta wide, and such a path does not come back out (inside,
        # the distance's gradient points to the nearest exit): a penalty rho sp(-g)^2 (sp a
        # smooth max(., 0) of width PENALTY_WIDTH; rho the scene input's last entry, fixed
        # through the continuation) keeps the paths out from the first weight on.
        x, xw, xd, xr = (ca.SX.sym(k) for k in ('x', 'mu_b', 'delta', 'rho'))
        soft = 0.5 * (-x + ca.sqrt(x * x + PENALTY_WIDTH ** 2))
        psi = xw * relaxed_log_barrier(x, xd) + xr * soft ** 2
        d0 = ca.Function('psi', [x, xw, xd, xr], [psi])
        d1 = ca.Function('d1', [x, xw, xd, xr], [ca.jacobian(psi, x)])
        d2 = ca.Function('d2', [x, xw, xd, xr], [ca.jacobian(ca.jacobian(psi, x), x)])
        rho = scene[-1]
        count = gc.shape[0]
        w1 = ca.vertcat(*[d1(gc[i], mu_b, delta, rho) for i in range(count)])
        w2 = ca.vertcat(*[d2(gc[i], mu_b, delta, rho) for i in range(count)])
        Lc = sum(d0(gc[i], mu_b, delta, rho) for i in range(count))
        grad_C = Jt.T @ w1
        Cq = clearance.centres(q)
        Jc = ca.jacobian(Cq, q)
        Jq = Jt @ Jc
        held = ca.SX.sym('g_C', C.shape[0])
        curvature = ca.substitute(ca.hessian(ca.dot(held, Cq), q)[0], held, grad_C)
        Hq = Jq.T @ ca.diag(w2) @ Jq + curvature
        Lc, grad_q, Hq = (ca.substitute(e, C, Cq) for e in (Lc, Jc.T @ grad_C, Hq))
        L = L + Lc
        H = H + ca.diagcat(Hq, ca.SX.zeros(2 * n, 2 * n))
        grad = grad + ca.vertcat(grad_q, ca.SX.zeros(2 * n))
    inputs = [q, v, a, s, mu, mu_b, delta, shrink]
    names = ['q', 'v', 'a', 's', 'mu', 'mu_b', 'delta', 'shrink']
    if limits.clearance is not None and clearances:
        # the workcell: an input, so it changes without a build
        inputs.append(limits.clearance.scene_symbol)
        names.append('scene')
    point = ca.Function('barrier_point', inputs, [L, ca.densify(grad), ca.densify(H)], names,
                        ['L', 'g', 'H'])
    value = ca.Function('barrier_value', inputs, [L], names, ['L'])
    return point, value


def cubic_interpolation(start: np.ndarray, goal: np.ndarray, duration: float, t):
    r"""The cubic through the boundary states: the optimum of the Euclidean problem.

    Returns (q, v, a, jerk) at the times t, each shape (len(t), n).
    """
    n = len(start) // 2
    q0, v0, qT, vT = start[:n], start[n:], goal[:n], goal[n:]
    T = float(duration)
    t = np.atleast_1d(np.asarray(t, dtype=float))[:, None]
    c2 = (3 * (qT - q0) / T - 2 * v0 - vT) / T
    c3 = (2 * (q0 - qT) / T + v0 + vT) / T ** 2
    return (q0 + v0 * t + c2 * t ** 2 + c3 * t ** 3, v0 + 2 * c2 * t + 3 * c3 * t ** 2,
            2 * c2 + 6 * c3 * t, 6 * c3 + 0 * t)
