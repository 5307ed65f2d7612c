"""The reference direct solver: the B-spline transcription of :mod:`riemannian_planner.direct`
solved by IPOPT with exact second derivatives (CasADi SX), the joint position limits as hard
bounds on the control points. An independent solver for the tests' cross-checks (the planner
uses :class:`~riemannian_planner.direct.DirectNewton`)."""
from __future__ import annotations

from typing import Callable, Optional

import casadi as ca
import numpy as np

from ..clearance import SCALE
from ..direct import BSpline, DirectSolution, cubic_interpolation
from ..limits import JointLimits, constraint_margins
from ..pmp import OptimalControlSystem

__all__ = ['DirectSolver']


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
        limits: hold these limits (position, velocity, acceleration, effort) as hard
            constraints at ``constraint_points`` evenly spaced times (default 8 per control
            point), each limit's relative margin >= 0: the reference for the constrained
            planner.
        clearance: hold these clearances (a :class:`~riemannian_planner.clearance.Clearance`,
            in its scene) as hard constraints at ``clearance_points`` evenly spaced times
            (default 2 per control point): every term, a sphere of a link against an
            obstacle shape or a sphere of another link, its relative margin >= 0 (no soft
            minimum). The spheres cover the links, so what this holds the exact shapes hold
            at those times, with the spheres' room to spare (a few centimetres on the UR5's
            meshes, where the planner corrects its spheres to the exact distances). A term
            already below its margin at the start or the goal (the spheres of a link seated
            on a table reach into it where the link does not) is held at no less than its
            lower end value, less a millimetre.
    """

    def __init__(self, system: OptimalControlSystem, control_points: int = 14,
                 quadrature_points: int = 4, tol: float = 1e-9, max_iterations: int = 500,
                 limits: Optional[JointLimits] = None, constraint_points: int = 0,
                 clearance=None, clearance_points: int = 0):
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
        self._boundary_rows = g.shape[0]
        self.limits = limits
        if limits is not None:
            # Every limit as a hard constraint g_i(q, v, a, tau) >= 0 at constraint_points
            # evenly spaced times (t = 0 and T included).
            constraints = limits.constraints(effort=system.cost != 'euclidean')
            tc = np.linspace(0.0, 1.0, constraint_points or 8 * control_points)
            Qc, Vc, Ac = ((unit.basis(tc, d) @ C) / T ** d for d in range(3))
            qs, vs, as_ = (ca.SX.sym(x, n) for x in ('q', 'v', 'a'))
            tau = system.motion_cost(qs, vs, as_, 1.0)[2]
            margin = ca.Function('margins', [qs, vs, as_], [
                constraint_margins(limits, constraints, qs, vs, as_, tau)])
            G = margin.map(len(tc))(Qc.T, Vc.T, Ac.T)
            g = ca.vertcat(g, ca.vec(G))
            self._limit_rows = G.numel()
        else:
            self._limit_rows = 0
        p = ca.vertcat(T, s, mu)
        self.clearance = clearance
        if clearance is not None and clearance.names:
            tc = np.linspace(0.0, 1.0, clearance_points or 2 * control_points)
            Qc = ca.DM(unit.basis(tc, 0)) @ C
            G = ca.vertcat(*[clearance.symbolic_terms(Qc[k, :].T) for k in range(len(tc))])
            g = ca.vertcat(g, G)
            p = ca.vertcat(p, clearance.scene_symbol)
            qs = ca.SX.sym('q', n)
            self._terms = ca.Function('terms', [qs, clearance.scene_symbol],
                                      [clearance.symbolic_terms(qs)])
            self._clearance_points = len(tc)
            self._limit_rows += G.numel()
        self._stop = _StopCallback(control_points * n, g.shape[0])
        opts = {'ipopt.print_level': 0, 'print_time': False, 'ipopt.sb': 'yes',
                'ipopt.tol': tol, 'ipopt.max_iter': max_iterations,
                'iteration_callback': self._stop}
        self._solver = ca.nlpsol('direct', 'ipopt',
                                 {'x': ca.vec(C), 'f': J, 'g': g, 'p': p}, opts)

    def solve(self, start: np.ndarray, goal: np.ndarray, duration: float,
              guess: Optional[np.ndarray] = None, s: float = 1.0, limits: bool = True,
              mu: float = 0.0,
              should_stop: Optional[Callable[[], bool]] = None) -> DirectSolution:
        """Minimise the cost over B-spline trajectories with the boundary states fixed.

        Args:
            start: (q, v) at t = 0, shape (2n,).
            goal: (q, v) at t = T, shape (2n,).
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
        lbg = np.concatenate([rhs, np.zeros(self._limit_rows)])
        if self.clearance is not None and self.clearance.names:
            scene = self.clearance.parameters()
            ends = [np.array(self._terms(x[:n], scene)).ravel() for x in (start, goal)]
            low = np.minimum(*ends)
            # (less a millimetre: such a term is often constant, the shoulder's spheres
            # against the table turning about a vertical axis, and a constraint active
            # everywhere with no gradient stalls IPOPT)
            low = np.where(low < 0.0, low - 1e-3 / SCALE, 0.0)
            lbg[len(lbg) - low.size * self._clearance_points:] = np.tile(
                low, self._clearance_points)
        ubg = np.concatenate([rhs, np.full(self._limit_rows, np.inf)])
        p = [T, s, mu] + (list(scene)
                          if self.clearance is not None and self.clearance.names else [])
        out = self._solver(x0=ca.vec(ca.DM(guess)), p=p, lbg=lbg, ubg=ubg,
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
