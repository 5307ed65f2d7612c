r"""The optimal control system and its Pontryagin Hamiltonian system (the paper's section III).

The system is :math:`\nabla_v v = u + Y(q, v)`, :math:`Y^i = -M^{ij}(\partial_j V + D_{jk}v^k)`,
with cost :math:`\int_0^T K_{ij}u^iu^j\,dt` and fixed end states. Three costs:

* ``torque``: :math:`K = M C M` (actuation cometric ``C``), so that :math:`K(u, u) = \tau^T C \tau`
  with :math:`\tau = M u` the actuator torque (inverse dynamics with gravity and friction);
* ``acceleration``: :math:`K = M`;
* ``euclidean``: the flat metric :math:`M = I` and no forces: the optimum is the cubic
  interpolation (the paper's baseline).

**Which equations the solver integrates, and why.** The PMP system is written twice here:

1. :meth:`OptimalControlSystem.covariant_field` is Proposition 1, the optimal spline equation in
   the covariant variables :math:`(q, v, \lambda, \xi)`, built from the tensors of
   :mod:`riemannian_planner.geometry` (Christoffel symbols, curvature, :math:`\tau`, covariant
   derivatives of :math:`Y`);
2. :attr:`OptimalControlSystem.vector_field` is the same PMP in canonical coordinates
   :math:`z = (q, v, p_q, p_v)`, with the Hamiltonian

   .. math:: H = p_q^T v + p_v^T a_{free}(q, v) + \tfrac14 p_v^T K^{-1} p_v - \mu B(q),
      \qquad \dot z = J\nabla H,

   all derivatives by CasADi's reverse-mode AD. They are related by :math:`\lambda = p_v`,
   :math:`\xi_i = (p_q)_i - \Gamma^k_{ij}v^j\lambda_k` (:meth:`OptimalControlSystem.xi_from_pq`),
   and a test integrates both and requires the same :math:`q(t)`.

The solver integrates the canonical form: it needs only :math:`M` (one Cholesky solve), the bias
forces (RNEA) and :math:`D`, never the :math:`n^4` curvature tensor, so it costs
:math:`O(n^2)`-ish per evaluation instead of :math:`O(n^4)`, and AD makes it correct by
construction; the covariant form is the paper's statement and the cross-check.

**Homotopy and joint limits.** ``s`` in :math:`[0, 1]` blends the Euclidean problem into the
robot's: :math:`M_s = (1-s)I + sM`, forces scaled by ``s``; at ``s = 0`` the solution is the cubic.
:math:`\mu B(q)` is a penalty on the joint position limits added to the running cost (:math:`B`
is zero farther than ``margin`` from a limit and grows as the fourth power of the penetration into
that band, so it is :math:`C^3` and leaves trajectories away from the limits untouched); the
solver raises :math:`\mu` until the trajectory stays inside the limits.
"""
from __future__ import annotations

from typing import Optional

import casadi as ca
import numpy as np

from . import geometry
from .exceptions import InvalidRequest
from .model import RobotModel

__all__ = ['COSTS', 'OptimalControlSystem', 'cholesky_solve']

COSTS = ('torque', 'acceleration', 'euclidean')


def cholesky_solve(A: ca.SX, b: ca.SX) -> ca.SX:
    """Solve A x = b for symmetric positive definite A by an explicit Cholesky factorisation.

    Kept as a factorisation (n^3/6 operations) rather than a symbolic inverse, which grows the
    expression graph by orders of magnitude.
    """
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[j, j] - sum(L[j][k] * L[j][k] for k in range(j))
        L[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return ca.vertcat(*x)


class OptimalControlSystem:
    r"""The data :math:`(Q, G, K, V, D)` of the paper and the PMP functions built from it.

    Args:
        model: the robot model.
        cost: ``'torque'``, ``'acceleration'`` or ``'euclidean'``.
        cometric: actuation cometric ``C`` for the torque cost, shape (n, n) SPD; default I.
        gravity, joint_friction, frame_drag: switch the effects on or off.
        limit_margin: width [rad or m] of the band inside each position limit where the
            limit penalty acts.

    Functions (CasADi, SX; ``z = (q, v, p_q, p_v)`` shape (4n,), ``s`` homotopy, ``mu`` penalty):
        vector_field(z, s, mu) -> (dz, L): canonical Hamiltonian flow and the effort rate
            K(u, u) (the limit penalty's share of the running cost is not in L).
        hamiltonian(z, s, mu) -> H.
        control(z, s) -> (u, tau_act): optimal control and actuator torque M_s u.
        costate(q, v, a, j, s) -> (p_q, p_v): the costates of a motion with jerk j, from
            u = q'' - a_free and p_v = 2 K u (the PMP stationarity condition).
    """

    def __init__(self, model: RobotModel, cost: str = 'torque',
                 cometric: Optional[np.ndarray] = None, gravity: bool = True,
                 joint_friction: bool = True, frame_drag: bool = True,
                 limit_margin: float = 0.05):
        if cost not in COSTS:
            raise InvalidRequest(f'unknown cost {cost!r}; expected one of {", ".join(COSTS)}',
                                 'cost')
        n = model.n
        self.model = model
        self.cost = cost
        self.n = n
        C = np.eye(n) if cometric is None else np.asarray(cometric, dtype=float)
        if C.shape != (n, n) or not np.allclose(C, C.T) or np.linalg.eigvalsh(C).min() <= 0:
            raise InvalidRequest(f'the actuation cometric must be a symmetric positive '
                                 f'definite {n}x{n} matrix', 'cometric')
        self.cometric = C
        self.effects = dict(gravity=bool(gravity), joint_friction=bool(joint_friction),
                            frame_drag=bool(frame_drag) and model.frame_drag is not None)
        if cost == 'euclidean':
            self.effects = dict(gravity=False, joint_friction=False, frame_drag=False)
        self.limit_margin = float(limit_margin)
        self._build()

    # --- the data of the system ------------------------------------------------------------

    def _forces(self, q, v):
        """Generalised forces of the metric's motion: Coriolis + grad V + D v (shape (n,))."""
        m = self.model
        f = m.coriolis(q, v)
        if self.effects['gravity']:
            f = f + m.gravity_torque(q)
        D = ca.SX.zeros(self.n, self.n)
        if self.effects['joint_friction']:
            D = D + np.diag(m.damping)
        if self.effects['frame_drag']:
            D = D + m.frame_drag_tensor(q)
        return f + D @ v, D

    def drag(self, q):
        """The drag tensor D(q) of the switched-on effects (SX, (n, n))."""
        return self._forces(q, ca.SX.zeros(self.n))[1]

    def potential(self, q):
        """The potential energy V(q) of the switched-on effects."""
        return self.model.potential(q) if self.effects['gravity'] else ca.SX(0)

    def metric(self, q, s=1.0):
        """The mass metric M_s(q) = (1 - s) I + s M(q); M = I for the Euclidean cost."""
        if self.cost == 'euclidean':
            return ca.SX.eye(self.n)
        return (1 - s) * ca.SX.eye(self.n) + s * self.model.mass_matrix(q)

    def limit_penalty(self, q):
        """B(q) = sum_j rho(q_j - lower_j) + rho(upper_j - q_j), rho(d) = ((m - d)_+ / m)^4."""
        m = self.limit_margin
        B = 0
        for j in range(self.n):
            for bound, d in ((self.model.lower[j], q[j] - self.model.lower[j]),
                             (self.model.upper[j], self.model.upper[j] - q[j])):
                if np.isfinite(bound):
                    B = B + ca.if_else(d < m, ((m - d) / m) ** 4, 0)
        return B

    def _build(self):
        n = self.n
        q, v = ca.SX.sym('q', n), ca.SX.sym('v', n)
        pq, pv = ca.SX.sym('p_q', n), ca.SX.sym('p_v', n)
        s, mu = ca.SX.sym('s'), ca.SX.sym('mu')
        z = ca.vertcat(q, v, pq, pv)
        Ms = self.metric(q, s)
        if self.cost == 'euclidean':
            forces = ca.SX.zeros(n)
        else:
            forces = s * self._forces(q, v)[0]
        w = cholesky_solve(Ms, pv)            # w = M_s^-1 p_v
        a_free = -cholesky_solve(Ms, forces)  # acceleration with u = 0: -Gamma(v,v) + Y
        if self.cost == 'torque':
            C_inv = np.linalg.inv(self.cometric)
            quad = 0.25 * (w.T @ C_inv @ w)  # 1/4 p_v K^-1 p_v, K = M C M
            tau_act = 0.5 * (C_inv @ w)       # tau = M u, u = 1/2 K^-1 p_v
            u = cholesky_solve(Ms, tau_act)
        else:  # acceleration / euclidean: K = M_s
            quad = 0.25 * ca.dot(pv, w)
            u = 0.5 * w
            tau_act = Ms @ u
        B = self.limit_penalty(q)
        H = ca.dot(pq, v) + ca.dot(pv, a_free) + quad - mu * B
        L = quad  # the effort rate K(u, u) = 1/4 p_v K^-1 p_v at the optimum (penalty excluded)
        dH = ca.gradient(H, z)
        dz = ca.vertcat(dH[2 * n:3 * n], dH[3 * n:], -dH[:n], -dH[n:2 * n])
        self.hamiltonian = ca.Function('hamiltonian', [z, s, mu], [H], ['z', 's', 'mu'], ['H'])
        self.vector_field = ca.Function('vector_field', [z, s, mu], [dz, L],
                                        ['z', 's', 'mu'], ['dz', 'L'])
        self.control = ca.Function('control', [z, s], [u, tau_act], ['z', 's'], ['u', 'tau'])
        # Costates of a given motion (q, v, a, jerk): u = a - a_free, p_v = 2 K u,
        # p_q = -dp_v/dt - d/dv (p_v . a_free)   (from dp_v/dt = -dH/dv).
        a, jerk = ca.SX.sym('a', n), ca.SX.sym('j', n)
        u_m = a - a_free
        if self.cost == 'torque':
            pv_m = 2 * (Ms @ (self.cometric @ (Ms @ u_m)))
        else:
            pv_m = 2 * (Ms @ u_m)
        pv_dot = ca.jtimes(pv_m, ca.vertcat(q, v, a), ca.vertcat(v, a, jerk))
        pq_m = -pv_dot - ca.substitute(ca.gradient(ca.dot(pv, a_free), v), pv, pv_m)
        self.costate = ca.Function('costate', [q, v, a, jerk, s], [pq_m, pv_m],
                                   ['q', 'v', 'a', 'j', 's'], ['p_q', 'p_v'])
        # The running cost of a given motion, K_s(u, u) with u = q'' - a_free (direct methods).
        if self.cost == 'torque':
            # tau = M_s u = M_s a + forces = (1 - s) a + s (RNEA(q, v, a) + D v): one
            # Newton-Euler pass, without factorising M_s (the direct method's per-point
            # Hessians take 1.8 (UR5 joints 1-3) to 2.5 (6-joint UR5) times fewer
            # instructions than through M_s (a - a_free)).
            m = self.model
            rnea = m.inverse_dynamics(q, v, a)
            if not self.effects['gravity']:
                rnea = rnea - m.gravity_torque(q)
            tau_m = (1 - s) * a + s * (rnea + self.drag(q) @ v)
            L_m = tau_m.T @ self.cometric @ tau_m
        else:
            tau_m = Ms @ u_m
            L_m = u_m.T @ Ms @ u_m
        self.motion_cost = ca.Function('motion_cost', [q, v, a, s], [L_m, u_m, tau_m],
                                       ['q', 'v', 'a', 's'], ['L', 'u', 'tau'])
        self.penalty = ca.Function('penalty', [q], [B], ['q'], ['B'])
        for f in (self.hamiltonian, self.vector_field, self.control, self.costate,
                  self.motion_cost, self.penalty):
            assert not f.has_free(), f

    # --- Proposition 1: the covariant form -------------------------------------------------

    def covariant_field(self, curvature_sign: float = 1.0) -> ca.Function:
        r"""Proposition 1 (the optimal spline equation) as an ODE in :math:`(q, v, \lambda, \xi)`.

        .. math::
            (\nabla_v v)^i &= \tfrac12 K^{ij}\lambda_j + Y^i \\
            (\nabla^*_v\lambda)_i &= -\xi_i - \lambda_j\,\partial_{v^i}Y^j \\
            (\nabla^*_v\xi)_i &= -\tfrac14\tau_i^{jk}\lambda_j\lambda_k
                + R^l_{ijk}v^jv^k\lambda_l
                - \big[\lambda_k(\nabla_{\partial_i}Y)^k
                - \Gamma^k_{ij}v^j(\partial_{v^k}Y^l)\lambda_l\big]

        at full strength (``s = 1``, no limit penalty). Returns a Function
        ``(q, v, lam, xi) -> (dq, dv, dlam, dxi)``. Costs :math:`O(n^4)`: for analysis and tests
        (``curvature_sign = -1`` flips the curvature term: the tests show that the agreement
        with the canonical system depends on its sign).
        """
        n = self.n
        q, v = ca.SX.sym('q', n), ca.SX.sym('v', n)
        lam, xi = ca.SX.sym('lam', n), ca.SX.sym('xi', n)
        M = self.metric(q, 1.0)
        M_inv = ca.inv(M)
        gamma = geometry.christoffel_symbols(M, q, M_inv)
        R = geometry.riemann_curvature(gamma, q)
        if self.cost == 'torque':
            K_inv = M_inv @ np.linalg.inv(self.cometric) @ M_inv
        else:
            K_inv = M_inv
        tau = geometry.tau_tensor(K_inv, q, gamma)
        if self.cost == 'euclidean':
            Y = ca.SX.zeros(n)
        else:
            D = self.drag(q)
            Y = -M_inv @ (ca.gradient(self.potential(q), q) + D @ v)
        dY_dv = ca.jacobian(Y, v)   # [j, i] = d Y^j / d v^i
        dY_dq = ca.jacobian(Y, q)   # [k, i] = d_i Y^k
        gvv = ca.vertcat(*[sum(gamma[i, j, k] * v[j] * v[k] for j in range(n) for k in range(n))
                           for i in range(n)])
        dq = v
        dv = -gvv + 0.5 * (K_inv @ lam) + Y
        dlam, dxi = [], []
        for i in range(n):
            conn_lam = sum(gamma[k, i, j] * lam[k] * v[j] for j in range(n) for k in range(n))
            dlam.append(conn_lam - xi[i] - sum(lam[j] * dY_dv[j, i] for j in range(n)))
            conn_xi = sum(gamma[k, i, j] * xi[k] * v[j] for j in range(n) for k in range(n))
            tau_term = -0.25 * sum(tau[i, j, k] * lam[j] * lam[k]
                                   for j in range(n) for k in range(n))
            curv = curvature_sign * sum(R[l, i, j, k] * v[j] * v[k] * lam[l]
                                        for l in range(n) for j in range(n) for k in range(n))
            nabla_Y = sum(lam[k] * (dY_dq[k, i] + sum(gamma[k, i, l] * Y[l] for l in range(n)))
                          for k in range(n))
            coupling = sum(gamma[k, i, j] * v[j] * dY_dv[l, k] * lam[l]
                           for j in range(n) for k in range(n) for l in range(n))
            dxi.append(conn_xi + tau_term + curv - (nabla_Y - coupling))
        return ca.Function('covariant_field', [q, v, lam, xi],
                           [dq, dv, ca.vertcat(*dlam), ca.vertcat(*dxi)],
                           ['q', 'v', 'lam', 'xi'], ['dq', 'dv', 'dlam', 'dxi'])

    def xi_from_pq(self) -> ca.Function:
        r"""Map canonical to covariant costates.

        :math:`\xi_i = (p_q)_i - \Gamma^k_{ij}v^j\lambda_k`.
        """
        n = self.n
        q, v, pq, lam = (ca.SX.sym(x, n) for x in ('q', 'v', 'p_q', 'lam'))
        M = self.metric(q, 1.0)
        gamma = geometry.christoffel_symbols(M, q)
        xi = ca.vertcat(*[pq[i] - sum(gamma[k, i, j] * v[j] * lam[k]
                                      for j in range(n) for k in range(n)) for i in range(n)])
        return ca.Function('xi_from_pq', [q, v, pq, lam], [xi], ['q', 'v', 'p_q', 'lam'], ['xi'])
