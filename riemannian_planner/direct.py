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
from typing import Callable, Optional

import casadi as ca
import numpy as np
import scipy.linalg

from .banded import band_storage
from .codegen import BufferedCall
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

    def _basis(self, t: np.ndarray, p: int) -> np.ndarray:
        u = self.knots
        nb = len(u) - 1
        B = np.zeros((len(t), nb))
        for i in range(nb):
            if u[i] < u[i + 1]:
                B[:, i] = (t >= u[i]) & (t < u[i + 1])
        last = np.flatnonzero(u[:-1] < u[1:])[-1]
        B[t >= u[-1], last] = 1.0
        for k in range(1, p + 1):
            Bn = np.zeros((len(t), nb - k))
            for i in range(nb - k):
                d1, d2 = u[i + k] - u[i], u[i + k + 1] - u[i + 1]
                if d1 > 0:
                    Bn[:, i] += (t - u[i]) / d1 * B[:, i]
                if d2 > 0:
                    Bn[:, i] += (u[i + k + 1] - t) / d2 * B[:, i + 1]
            B = Bn
        return B

    def basis(self, t, d: int = 0) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        p, u = self.degree, self.knots
        if d == 0:
            return self._basis(t, p)
        # Derivative of a spline of degree p = spline of degree p-1 on the difference coefficients.
        D = np.eye(self.count)
        for k in range(d):
            deg = p - k
            m = D.shape[0]
            Dk = np.zeros((m - 1, m))
            for i in range(m - 1):
                span = u[i + k + 1 + deg] - u[i + k + 1]
                if span > 0:
                    Dk[i, i + 1], Dk[i, i] = deg / span, -deg / span
            D = Dk @ D
        sub = BSpline.__new__(BSpline)
        sub.degree, sub.knots = p - d, u[d:len(u) - d]
        return sub._basis(t, p - d) @ D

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

    The boundary states are linear constraints on the control points; they are eliminated
    (:math:`C = C_p + Z Y`, :math:`Z` a basis of their null space), leaving an unconstrained
    problem in :math:`Y`. The joint limits enter through the penalty :math:`\mu B(q)` only (no
    bounds). Gradient and exact Hessian are assembled from one small SX function per quadrature
    point (value, gradient and Hessian of the running cost in :math:`(q, \dot q, \ddot q)`),
    using the B-spline basis' local support, so building costs milliseconds where an
    SX-expanded IPOPT problem with 60 control points takes seconds; each step solves
    :math:`(H + \lambda I)\delta = -g` with a Levenberg-Marquardt :math:`\lambda` that keeps the
    matrix positive definite and the cost decreasing.

    Args:
        system: the optimal control system.
        control_points: control points per joint.
        quadrature_points: Gauss-Legendre points per knot interval.
    """

    def __init__(self, system: OptimalControlSystem, control_points: int = 60,
                 quadrature_points: int = 4, max_iterations: int = 100,
                 point_functions: Optional[tuple] = None):
        n = system.n
        self.system, self.n, self.count = system, n, control_points
        self.max_iterations = max_iterations
        unit = BSpline(control_points, 1.0)
        tq, wq = unit.quadrature(quadrature_points)
        self.t_unit, self.w_unit = tq, wq
        B = np.stack([unit.basis(tq, d) for d in range(3)], axis=1)  # (P, 3, K)
        P = len(tq)
        support = unit.degree + 1
        self.spline_degree = unit.degree
        # Quadrature points come interval by interval; on each knot interval the same
        # degree + 1 basis functions are non-zero (local support).
        self._per_interval = quadrature_points
        first = np.array([np.flatnonzero(np.abs(B[i]).sum(0) > 0)[0] for i in range(P)])
        first = np.minimum(first, control_points - support)
        self._interval_first = first[::quadrature_points]
        self._B = B
        self._Bl = np.stack([B[i][:, first[i]:first[i] + support] for i in range(P)])
        ends = np.vstack([unit.basis(0.0, 0), unit.basis(0.0, 1),
                          unit.basis(1.0, 0), unit.basis(1.0, 1)])
        # A clamped B-spline's end position and velocity involve only its two first (last)
        # control points: those four are fixed by the boundary states, the others are free.
        self._fixed = np.array([0, 1, control_points - 2, control_points - 1])
        assert np.allclose(np.delete(ends, self._fixed, axis=1), 0.0)
        self._ends = ends
        self._free = np.arange(2, control_points - 2)
        point, value = point_functions or direct_point_functions(system)
        self._point = BufferedCall(point.map(P))
        self._value = BufferedCall(value.map(P))
        shape_H = (P, 3, n, 3, n)
        self._path_local = np.einsum_path('i,iak,iajbl,ibm->ikjml', np.empty(P), self._Bl,
                                          np.empty(shape_H), self._Bl, optimize='optimal')[0]

    def _qva(self, C, T):
        B = self._B
        return B[:, 0] @ C, (B[:, 1] @ C) / T, (B[:, 2] @ C) / T ** 2

    def cost(self, C, T, s, mu):
        q, v, a = self._qva(C, T)
        L = self._value(q.T, v.T, a.T, s, mu)[0].ravel()
        return T * float(L @ self.w_unit)

    def _derivatives(self, C, T, s, mu):
        n, K = self.n, self.count
        q, v, a = self._qva(C, T)
        L, g, H = self._point(q.T, v.T, a.T, s, mu)
        L = L.ravel()
        P = len(L)
        g = g.T.reshape(P, 3, n)
        H = H.reshape(3 * n, P, 3 * n).transpose(1, 0, 2).reshape(P, 3, n, 3, n)
        scale = np.array([1.0, 1.0 / T, 1.0 / T ** 2])
        wT = self.w_unit * T
        grad = sum((self._B[:, d].T * (wT * scale[d])) @ g[:, d] for d in range(3))  # (K, n)
        Bl = self._Bl * scale[None, :, None]                      # (P, 3, 6)
        local = np.einsum('i,iak,iajbl,ibm->ikjml', wT, Bl, H, Bl, optimize=self._path_local)
        qp = self._per_interval
        by_interval = local.reshape((-1, qp) + local.shape[1:]).sum(axis=1)
        hess = np.zeros((K, n, K, n))
        sup = Bl.shape[2]
        for f, block in zip(self._interval_first, by_interval):
            hess[f:f + sup, :, f:f + sup, :] += block
        return T * float(L @ self.w_unit), grad, hess

    def solve(self, start: np.ndarray, goal: np.ndarray, duration: float,
              guess: Optional[np.ndarray] = None, s: float = 1.0, mu: float = 0.0,
              should_stop: Optional[Callable[[], bool]] = None,
              tol: float = 1e-10) -> DirectSolution:
        """Minimise the cost over B-spline trajectories with the boundary states fixed.

        Arguments as :meth:`DirectSolver.solve` (there are no hard position bounds here).
        """
        n, K, T = self.n, self.count, float(duration)
        spline = BSpline(K, T)
        R = np.vstack([start[:n], T * start[n:], goal[:n], T * goal[n:]])
        fixed, free = self._fixed, self._free
        Cp = np.zeros((K, n))
        Cp[fixed] = np.linalg.solve(self._ends[:, fixed], R)
        if guess is None:
            tt = np.linspace(0, T, 4 * K)
            guess = spline.fit(tt, cubic_interpolation(start, goal, T, tt)[0])

        def full(Y):
            C = Cp.copy()
            C[free] = Y
            return C

        Y = np.array(guess, dtype=float)[free]
        J, G, H = self._derivatives(full(Y), T, s, mu)
        lam, status, it = 1e-6, 'maximum iterations reached', 0
        m = Y.size
        bw = min(m - 1, self.spline_degree * n + n - 1)
        for it in range(1, self.max_iterations + 1):
            if should_stop is not None and should_stop():
                status = 'User_Requested_Stop'
                break
            gY = G[free].reshape(-1)
            HY = H[free][:, :, free].reshape(m, m)
            if np.linalg.norm(gY, np.inf) <= tol * max(1.0, abs(J)):
                status = 'Solve_Succeeded'
                break
            accepted = False
            # HY is banded (a control point couples with its 5 neighbours on each side):
            # factor it in LAPACK's banded storage.
            band = band_storage(HY, 0, bw)
            shift = max(1.0, np.abs(HY).max())
            while lam < 1e12:
                shifted = band.copy()
                shifted[bw] += lam * shift
                try:
                    factor = scipy.linalg.cholesky_banded(shifted, lower=False)
                except np.linalg.LinAlgError:
                    lam *= 10.0
                    continue
                d = -scipy.linalg.cho_solve_banded((factor, False), gY)
                Yn = Y + d.reshape(Y.shape)
                Jn = self.cost(full(Yn), T, s, mu)
                if np.isfinite(Jn) and Jn <= J + 1e-4 * (gY @ d):
                    accepted = True
                    lam = max(lam / 10.0, 1e-12)
                    break
                lam *= 10.0
            if not accepted:
                status = 'Solve_Succeeded' if np.linalg.norm(gY, np.inf) <= 1e-6 * max(
                    1.0, abs(J)) else 'no descent direction'
                break
            converged_step = abs(J - Jn) <= 1e-14 * max(1.0, abs(J))
            Y = Yn
            J, G, H = self._derivatives(full(Y), T, s, mu)
            if converged_step:
                status = 'Solve_Succeeded'
                break
        C = full(Y)
        effort = self.cost(C, T, s, 0.0)
        return DirectSolution(spline=spline, control_points=C, cost=effort,
                              success=status == 'Solve_Succeeded', status=status,
                              iterations=it)


def direct_point_functions(system: OptimalControlSystem):
    """(point, value): the running cost with its gradient and Hessian in (q, q', q'')."""
    n = system.n
    q, v, a = (ca.SX.sym(x, n) for x in ('q', 'v', 'a'))
    s, mu = ca.SX.sym('s'), ca.SX.sym('mu')
    L = system.motion_cost(q, v, a, s)[0] + mu * system.penalty(q)
    H, g = ca.hessian(L, ca.vertcat(q, v, a))
    point = ca.Function('direct_point', [q, v, a, s, mu], [L, g, H])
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


