r"""A direct method for the same optimal control problem: warm starts and an independent check.

The trajectory is a clamped B-spline of degree 5, :math:`q(t) = \sum_i c_i B_i(t)`; the cost
:math:`\int_0^T K(u, u)\,dt` with :math:`u = \ddot q - a_{free}(q, \dot q)` (for the torque cost,
:math:`\tau^T C \tau` with :math:`\tau` the inverse-dynamics torque) is integrated by Gauss-Legendre
quadrature on every knot interval; the boundary states are linear equality constraints; the joint
position limits bound the control points, so by the convex-hull property of B-splines the whole
trajectory stays inside them. IPOPT solves the NLP with exact second derivatives (CasADi SX).

Its solutions seed the indirect solver's costates (:meth:`OptimalControlSystem.costate`), explore
the homotopy classes of the global search, and, in the tests, give the independent cost the
indirect optimum must not exceed.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Optional, Sequence

import casadi as ca
import numpy as np
import scipy.interpolate

from .banded import cholesky_banded_solve
from .codegen import BufferedCall, ParallelMap
from .pmp import OptimalControlSystem

__all__ = ['BSpline', 'DirectSolution', 'DirectSolver', 'DirectNewton',
           'cubic_interpolation', 'direct_point_functions']


class BSpline:
    """Clamped uniform B-spline basis of degree ``degree`` with ``count`` control points on [0, T].

    ``basis(t, d)`` is the matrix of the d-th time derivatives of the basis functions at the times
    ``t``, shape (len(t), count), so that ``q^(d)(t) = basis(t, d) @ C`` for control points C
    shape (count, n).
    """

    def __init__(self, count: int, duration: float, degree: int = 5):
        if count < degree + 1:
            raise ValueError('a B-spline needs at least degree + 1 control points')
        self.count, self.degree, self.duration = count, degree, float(duration)
        inner = np.linspace(0.0, self.duration, count - degree + 1)
        self.knots = np.concatenate([[0.0] * degree, inner, [self.duration] * degree])
        self._cache = {}

    def basis(self, t, d: int = 0) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        key = (d, t.tobytes())
        B = self._cache.get(key)
        if B is None:
            # scipy's de Boor evaluation of all basis functions at once (each column is the
            # spline of one unit control point); at t = T it gives the left limit.
            spline = scipy.interpolate.BSpline(self.knots, np.eye(self.count), self.degree)
            B = (spline.derivative(d) if d else spline)(t)
            if len(self._cache) < 64:
                self._cache[key] = B
        return B.copy()

    def quadrature(self, points: int = 4):
        """Gauss-Legendre nodes and weights on every non-empty knot interval."""
        x, w = np.polynomial.legendre.leggauss(points)
        breaks = np.unique(self.knots)
        t, wt = [], []
        for a, b in zip(breaks[:-1], breaks[1:]):
            t.append(0.5 * (b - a) * x + 0.5 * (a + b))
            wt.append(0.5 * (b - a) * w)
        return np.concatenate(t), np.concatenate(wt)

    def fit(self, t: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Least-squares control points of samples q(t), shape (len(t), n)."""
        return np.linalg.lstsq(self.basis(t), q, rcond=None)[0]


@dataclasses.dataclass
class DirectSolution:
    """A direct-method solution: control points, cost, IPOPT's status."""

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
        return tuple(self.spline.basis(t, d) @ C for d in range(4))


class _StopCallback(ca.Callback):
    """IPOPT iteration callback: returning 1 stops the solver (deadline or cancellation)."""

    def __init__(self, nx: int, ng: int):
        ca.Callback.__init__(self)
        self.nx, self.ng = nx, ng
        self.should_stop = None
        self.construct('direct_stop', {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return 'ret'

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == 'f':
            return ca.Sparsity.scalar()
        if name in ('x', 'lam_x'):
            return ca.Sparsity.dense(self.nx)
        if name in ('g', 'lam_g'):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        stop = self.should_stop is not None and self.should_stop()
        return [1 if stop else 0]


class DirectSolver:
    r"""The direct transcription of one system, built once and solved for any boundary data.

    The B-spline lives on normalised time :math:`\sigma = t/T`, so the NLP (and its exact
    Hessian, the expensive part to build) does not depend on the duration: :math:`T` and the
    homotopy parameter ``s`` are NLP parameters and the boundary states enter as constraint
    bounds.

    Args:
        system: the optimal control system (its cost and effects).
        control_points: number of B-spline control points per joint.
        quadrature_points: Gauss-Legendre points per knot interval.
        tol: IPOPT's tolerance.
    """

    def __init__(self, system: OptimalControlSystem, control_points: int = 14,
                 quadrature_points: int = 4, tol: float = 1e-9, max_iterations: int = 500):
        n = system.n
        self.system, self.n, self.count = system, n, control_points
        unit = BSpline(control_points, 1.0)
        tq, wq = unit.quadrature(quadrature_points)
        B0, B1, B2 = (unit.basis(tq, d) for d in range(3))
        C = ca.SX.sym('C', control_points, n)
        T, s, mu = ca.SX.sym('T'), ca.SX.sym('s'), ca.SX.sym('mu')
        Q, V, A = B0 @ C, (B1 @ C) / T, (B2 @ C) / T ** 2
        L = system.motion_cost.map(len(tq))(Q.T, V.T, A.T, s)[0] \
            + mu * system.penalty.map(len(tq))(Q.T)
        J = T * ca.dot(ca.DM(wq), L.T)
        # Boundary rows: q(0), T q'(0), q(T), T q'(T) (linear in C, independent of T).
        ends = np.vstack([unit.basis(0.0, 0), unit.basis(0.0, 1),
                          unit.basis(1.0, 0), unit.basis(1.0, 1)])
        g = ca.vec(ca.DM(ends) @ C)
        self._stop = _StopCallback(control_points * n, g.shape[0])
        opts = {'ipopt.print_level': 0, 'print_time': False, 'ipopt.sb': 'yes',
                'ipopt.tol': tol, 'ipopt.max_iter': max_iterations,
                'iteration_callback': self._stop}
        self._solver = ca.nlpsol('direct', 'ipopt',
                                 {'x': ca.vec(C), 'f': J, 'g': g, 'p': ca.vertcat(T, s, mu)}, opts)

    def solve(self, start: np.ndarray, goal: np.ndarray, duration: float,
              guess: Optional[np.ndarray] = None, s: float = 1.0, limits: bool = True,
              mu: float = 0.0,
              should_stop: Optional[Callable[[], bool]] = None) -> DirectSolution:
        """Minimise the cost over B-spline trajectories with the boundary states fixed.

        Args:
            start, goal: (q, v) at t = 0 and t = T, shape (2n,).
            duration: T [s].
            guess: initial control points, shape (control_points, n); default: fit of the cubic.
            s: homotopy parameter (1: the robot; 0: Euclidean).
            limits: bound the control points by the model's position limits.
            mu: weight of the limit penalty mu B(q) added to the running cost (the same
                penalty as the indirect problem's, so that its costates match).
            should_stop: polled every IPOPT iteration; True stops the solve.
        """
        n, K, T = self.n, self.count, float(duration)
        spline = BSpline(K, T)
        rhs = np.vstack([start[:n], T * start[n:], goal[:n], T * goal[n:]]).reshape(
            -1, order='F')
        lbx = np.full((K, n), -np.inf)
        ubx = np.full((K, n), np.inf)
        if limits:
            lbx[:] = self.system.model.lower
            ubx[:] = self.system.model.upper
        if guess is None:
            tt = np.linspace(0, T, 4 * K)
            guess = spline.fit(tt, cubic_interpolation(start, goal, T, tt)[0])
        guess = np.clip(guess, lbx, ubx)
        self._stop.should_stop = should_stop
        out = self._solver(x0=ca.vec(ca.DM(guess)), p=[T, s, mu], lbg=rhs, ubg=rhs,
                           lbx=lbx.reshape(-1, order='F'), ubx=ubx.reshape(-1, order='F'))
        self._stop.should_stop = None
        stats = self._solver.stats()
        Cx = np.array(out['x']).reshape(K, n, order='F')
        effort = float(out['f'])
        if mu > 0:  # report the effort alone, as the indirect solver does
            tq, wq = spline.quadrature(4)
            Bq = np.array(self.system.penalty.map(len(tq))((spline.basis(tq) @ Cx).T)).ravel()
            effort -= mu * float(Bq @ wq)
        return DirectSolution(spline=spline, control_points=Cx, cost=effort,
                              success=bool(stats['success']), status=str(stats['return_status']),
                              iterations=int(stats['iter_count']))


class DirectNewton:
    r"""The same B-spline transcription, solved by a damped Newton method of its own.

    The boundary states are linear constraints on the control points: a clamped B-spline's end
    position and velocity involve only its two first (last) control points, so those four are
    fixed by the boundary states and the others, :math:`Y`, are free. The joint limits enter
    through the penalty :math:`\mu B(q)` only (no bounds). Gradient and exact Hessian are
    assembled from one small SX function per quadrature point (value, gradient and Hessian of
    the running cost in :math:`(q, \dot q, \ddot q)`), using the B-spline basis' local support:
    on each knot interval the same degree + 1 basis functions are non-zero, so every interval
    adds one dense block to a banded Hessian, which is assembled directly in LAPACK's band
    storage. Building costs milliseconds where an SX-expanded IPOPT problem with 60 control
    points takes seconds.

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
    """

    # Work (points x (3n)^2 Hessian entries x n) from which splitting the per-point Hessians
    # over threads pays: measured, the hand-over costs 0.1-0.3 ms; UR5 joints 1-3 at 60
    # control points (53 000) ran slower split, the 6-joint UR5 at 16 (85 000) faster.
    PARALLEL_WORK = 80_000

    def __init__(self, system: OptimalControlSystem, control_points: int = 60,
                 quadrature_points: int = 4, max_iterations: int = 100,
                 point_functions: Optional[tuple] = None, threads: int = 1):
        n = system.n
        if control_points < 6:
            raise ValueError('the direct method needs at least 6 control points')
        self.system, self.n, self.count = system, n, control_points
        self.max_iterations = max_iterations
        unit = BSpline(control_points, 1.0)
        tq, wq = unit.quadrature(quadrature_points)
        self.t_unit, self.w_unit = tq, wq
        P = len(tq)
        self._P, self._per_interval = P, quadrature_points
        B = [unit.basis(tq, d) for d in range(3)]
        self._B_stack = np.concatenate(B, axis=0)                  # (3P, K): q, q', q''
        support = unit.degree + 1
        # Quadrature points come interval by interval; each interval's support starts at
        # `first` (its degree + 1 non-zero basis functions).
        first = np.array([np.flatnonzero(np.abs(B[0][i]) + np.abs(B[2][i]) > 0)[0]
                          for i in range(0, P, quadrature_points)])
        first = np.minimum(first, control_points - support)
        Bl = np.stack([np.stack([B[d][i, f:f + support] for d in range(3)])
                       for i, f in zip(range(P), np.repeat(first, quadrature_points))])
        self._Bl = Bl                                               # (P, 3, S)
        ends = np.vstack([unit.basis(0.0, 0), unit.basis(0.0, 1),
                          unit.basis(1.0, 0), unit.basis(1.0, 1)])
        self._fixed = np.array([0, 1, control_points - 2, control_points - 1])
        assert np.allclose(np.delete(ends, self._fixed, axis=1), 0.0)
        self._ends = ends
        self._free = np.arange(2, control_points - 2)
        # Where each interval block's upper-triangle entries go in the band storage of the
        # Hessian in the free variables Y (ordered control point-major, joint-minor).
        m = (control_points - 4) * n
        self._bandwidth = bw = min(m - 1, support * n - 1)
        local = np.arange(support * n)
        src, dst = [], []
        for I, f in enumerate(first):
            point = f + local // n - 2
            var = point * n + local % n
            ok = (point >= 0) & (point < control_points - 4)
            R, Cc = np.meshgrid(var, var, indexing='ij')
            keep = ok[:, None] & ok[None, :] & (R <= Cc)
            src.append(np.flatnonzero(keep.ravel()) + I * (support * n) ** 2)
            dst.append((bw + R - Cc)[keep] * m + Cc[keep])
        # _derivatives leaves each interval's block in (k, j, l, m) order (control point k,
        # joint j) x (joint l, control point m): renumber the (k, j) x (m, l) indices.
        src = np.concatenate(src)
        block, o = np.divmod(src, (support * n) ** 2)
        (k, j), (mm, ll) = np.divmod(o // (support * n), n), np.divmod(o % (support * n), n)
        self._band_src = block * (support * n) ** 2 + ((k * n + j) * n + ll) * support + mm
        self._band_dst = np.concatenate(dst)
        self._band_shape = (bw + 1, m)
        point, value = point_functions or direct_point_functions(system)
        if threads > 1 and self.parallel_worthwhile(control_points, n, quadrature_points):
            self._point = ParallelMap(point, P, threads)
        else:
            self._point = BufferedCall(point.map(P))
        self._value = BufferedCall(value.map(P))

    @classmethod
    def parallel_worthwhile(cls, control_points: int, n: int, quadrature_points: int = 4
                            ) -> bool:
        """Whether one evaluation of the per-point Hessians of a solver with these sizes is
        work enough for two threads."""
        points = len(BSpline(control_points, 1.0).quadrature(quadrature_points)[0])
        return points * (3 * n) ** 2 * n >= cls.PARALLEL_WORK

    def _qva(self, C, T):
        P = self._P
        qva = self._B_stack @ C
        return qva[:P], qva[P:2 * P] / T, qva[2 * P:] / T ** 2

    def cost(self, C, T, s, mu):
        q, v, a = self._qva(C, T)
        L = self._value(q.T, v.T, a.T, s, mu)[0].ravel()
        return T * float(L @ self.w_unit)

    def _derivatives(self, C, T, s, mu):
        """Cost, gradient in all control points (K, n), and the Hessian in the free control
        points in upper band storage."""
        n, P = self.n, self._P
        S = self._Bl.shape[2]
        q, v, a = self._qva(C, T)
        # Raw buffers: per point, g_i over (derivative, joint) and the symmetric H_i.
        L, g, H = self._point.raw(q.T, v.T, a.T, s, mu)
        wT = self.w_unit * T
        scale = np.array([1.0, 1.0 / T, 1.0 / T ** 2])            # d/dC of (q, q', q'')
        g = g.reshape(P, 3, n) * (wT[:, None, None] * scale[None, :, None])
        grad = self._B_stack.T @ g.transpose(1, 0, 2).reshape(3 * P, n)
        # Weights and derivative scales go into the basis: Bs[i, a, k] = sqrt(w_i T) s_a
        # Bl[i, a, k], so that each point adds Bs^T H_i Bs, as two batched products:
        # local[k, j, l, m] = sum_ab Bs[a, k] H[a, j, b, l] Bs[b, m].
        Bs = self._Bl * (np.sqrt(wT)[:, None, None] * scale[None, :, None])
        left = (Bs.transpose(0, 2, 1) @ H.reshape(P, 3, 3 * n * n)).reshape(P, S * n, 3, n)
        right = np.matmul(left.transpose(0, 1, 3, 2), Bs[:, None])   # (P, S n, n, S)
        local = right.reshape(P // self._per_interval, self._per_interval, -1).sum(axis=1)
        band = np.bincount(self._band_dst, weights=local.reshape(-1)[self._band_src],
                           minlength=self._band_shape[0] * self._band_shape[1])
        return T * float(L.ravel() @ self.w_unit), grad, band.reshape(self._band_shape)

    def solve(self, start: np.ndarray, goal: np.ndarray, duration: float,
              guess: Optional[np.ndarray] = None, s: float = 1.0, mu: float = 0.0,
              should_stop: Optional[Callable[[], bool]] = None,
              tol: float = 1e-10, known: Sequence[np.ndarray] = (),
              known_radius: float = 0.0) -> DirectSolution:
        """Minimise the cost over B-spline trajectories with the boundary states fixed.

        Arguments as :meth:`DirectSolver.solve` (there are no hard position bounds here), and
        ``known``: control points of optima already found; the solve stops with status
        ``'Known_Optimum'`` (and ``duplicate_of`` its index) once an accepted step is shorter
        than ``known_radius`` [rad] and the iterate lies within ``known_radius`` of one of
        them (a multi-start search does not need to converge to the same optimum twice).
        """
        n, K, T = self.n, self.count, float(duration)
        spline = BSpline(K, T)
        R = np.vstack([start[:n], T * start[n:], goal[:n], T * goal[n:]])
        free = self._free
        C = np.zeros((K, n))
        C[self._fixed] = np.linalg.solve(self._ends[:, self._fixed], R)
        if guess is None:
            tt = np.linspace(0, T, 4 * K)
            guess = spline.fit(tt, cubic_interpolation(start, goal, T, tt)[0])
        C[free] = np.asarray(guess, dtype=float)[free]
        J, G, band = self._derivatives(C, T, s, mu)
        bw = self._bandwidth
        lam, grow, status, it = 1e-6, 2.0, 'maximum iterations reached', 0
        duplicate_of = None
        for it in range(1, self.max_iterations + 1):
            if should_stop is not None and should_stop():
                status = 'User_Requested_Stop'
                break
            gY = G[free].reshape(-1)
            gnorm = np.linalg.norm(gY, np.inf)
            if gnorm <= tol * max(1.0, abs(J)):
                status = 'Solve_Succeeded'
                break
            shift = max(1.0, np.abs(band).max())
            accepted = False
            while lam < 1e12:
                shifted = band.copy()
                shifted[bw] += lam * shift
                try:
                    d = -cholesky_banded_solve(shifted, gY)
                except np.linalg.LinAlgError:
                    lam *= 10.0
                    continue
                Cn = C.copy()
                Cn[free] += d.reshape(-1, n)
                Jn = self.cost(Cn, T, s, mu)
                # Decrease predicted by the quadratic model: -g.d - d.H.d / 2, where
                # d.H.d = -g.d - lam shift |d|^2.
                predicted = 0.5 * (lam * shift * (d @ d) - gY @ d)
                rho = (J - Jn) / predicted if predicted > 0 else -1.0
                if np.isfinite(Jn) and rho > 1e-4:
                    accepted = True
                    lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-12)
                    grow = 2.0
                    break
                lam *= grow
                grow *= 2.0
            if not accepted:
                status = 'Solve_Succeeded' if gnorm <= 1e-6 * max(1.0, abs(J)) \
                    else 'no descent direction'
                break
            converged_step = abs(J - Jn) <= 1e-14 * max(1.0, abs(J))
            C = Cn
            if known_radius > 0 and np.abs(d).max() < known_radius:
                near = [i for i, Ck in enumerate(known)
                        if np.abs(C - Ck).max() < known_radius]
                if near:
                    status, duplicate_of = 'Known_Optimum', near[0]
                    break
            J, G, band = self._derivatives(C, T, s, mu)
            if converged_step:
                status = 'Solve_Succeeded'
                break
        effort = self.cost(C, T, s, 0.0)
        return DirectSolution(spline=spline, control_points=C, cost=effort,
                              success=status == 'Solve_Succeeded', status=status,
                              iterations=it, duplicate_of=duplicate_of)


def direct_point_functions(system: OptimalControlSystem):
    """(point, value): the running cost with its gradient and Hessian in (q, q', q'')."""
    n = system.n
    q, v, a = (ca.SX.sym(x, n) for x in ('q', 'v', 'a'))
    s, mu = ca.SX.sym('s'), ca.SX.sym('mu')
    L = system.motion_cost(q, v, a, s)[0] + mu * system.penalty(q)
    H, g = ca.hessian(L, ca.vertcat(q, v, a))
    # Dense outputs: DirectNewton reads them straight from the evaluation buffers.
    point = ca.Function('direct_point', [q, v, a, s, mu], [L, ca.densify(g), ca.densify(H)])
    value = ca.Function('direct_value', [q, v, a, s, mu], [L])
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


