r"""Riemannian geometry of the mass metric, in coordinates, named as in the paper.

Every function takes symbolic CasADi expressions (SX) and returns expressions; tensors are numpy
object arrays of SX scalars with the paper's index order:

* Christoffel symbols ``Gamma[i, j, k]`` :math:`= \Gamma^i_{jk}
  = \tfrac12 M^{il}(\partial_j M_{lk} + \partial_k M_{lj} - \partial_l M_{jk})`;
* Riemann curvature ``R[l, i, j, k]`` :math:`= R^l_{ijk} = \partial_i\Gamma^l_{jk}
  - \partial_j\Gamma^l_{ik} + \Gamma^n_{jk}\Gamma^l_{in} - \Gamma^n_{ik}\Gamma^l_{jn}`,
  so that :math:`R(\partial_i, \partial_j)\partial_k = R^l_{ijk}\partial_l` with
  :math:`R(X, Y) = \nabla_X\nabla_Y - \nabla_Y\nabla_X - \nabla_{[X,Y]}` (the paper's formula with
  its index typo corrected: its second term repeats :math:`\partial_j\Gamma^l_{jk}`);
* the Riemannian gradient :math:`(\mathrm{grad}\,V)^i = M^{ij}\partial_j V`, Hessian
  :math:`(\mathrm{Hess}\,V)_{ij} = \partial_i\partial_j V - \Gamma^k_{ij}\partial_k V`;
* the tensor :math:`\tau_i^{jk} = \partial_i K^{jk} + \Gamma^j_{il}K^{lk} + \Gamma^k_{il}K^{jl}`
  (the covariant derivative of the dual cost metric :math:`K^*`);
* covariant derivatives along a curve, :math:`(\nabla_v w)^i = \dot w^i + \Gamma^i_{jk}v^j w^k`
  and :math:`(\nabla^*_v\alpha)_i = \dot\alpha_i - \Gamma^k_{ij}\alpha_k v^j`.

These are for analysis, the covariant form of Proposition 1 and the tests: they scale as
:math:`n^4` and the solver does not use them (see :mod:`riemannian_planner.pmp`).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = [
    'christoffel_symbols',
    'riemann_curvature',
    'riemannian_gradient',
    'riemannian_hessian',
    'tau_tensor',
    'covariant_derivative_vector',
    'covariant_derivative_covector',
    'sectional_curvature',
    'tensor_function',
]


def _sx_array(shape):
    return np.empty(shape, dtype=object)


def christoffel_symbols(M: ca.SX, q: ca.SX, M_inv: ca.SX | None = None) -> np.ndarray:
    """Christoffel symbols of the second kind of the metric ``M(q)``. Shape (n, n, n)."""
    n = q.shape[0]
    if M_inv is None:
        M_inv = ca.inv(M)
    dM = [ca.jacobian(M[:, l], q) for l in range(n)]  # dM[l][k, j] = d_j M_kl
    first = _sx_array((n, n, n))  # Gamma_{ljk} = 1/2 (d_j M_lk + d_k M_lj - d_l M_jk)
    for l in range(n):
        for j in range(n):
            for k in range(n):
                first[l, j, k] = 0.5 * (dM[k][l, j] + dM[j][l, k] - dM[k][j, l])
    gamma = _sx_array((n, n, n))
    for i in range(n):
        for j in range(n):
            for k in range(n):
                gamma[i, j, k] = sum(M_inv[i, l] * first[l, j, k] for l in range(n))
    return gamma


def riemann_curvature(gamma: np.ndarray, q: ca.SX) -> np.ndarray:
    """Riemann curvature ``R[l, i, j, k]`` from the Christoffel symbols. Shape (n, n, n, n)."""
    n = q.shape[0]
    d_gamma = _sx_array((n, n, n, n))  # d_gamma[l, j, k, i] = d_i Gamma^l_jk
    for l in range(n):
        for j in range(n):
            for k in range(n):
                g = ca.gradient(gamma[l, j, k], q)
                for i in range(n):
                    d_gamma[l, j, k, i] = g[i]
    R = _sx_array((n, n, n, n))
    for l in range(n):
        for i in range(n):
            for j in range(n):
                for k in range(n):
                    R[l, i, j, k] = (d_gamma[l, j, k, i] - d_gamma[l, i, k, j]
                                     + sum(gamma[m, j, k] * gamma[l, i, m]
                                           - gamma[m, i, k] * gamma[l, j, m] for m in range(n)))
    return R


def riemannian_gradient(V: ca.SX, q: ca.SX, M_inv: ca.SX) -> ca.SX:
    """(grad V)^i = M^{ij} d_j V. Shape (n,)."""
    return M_inv @ ca.gradient(V, q)


def riemannian_hessian(V: ca.SX, q: ca.SX, gamma: np.ndarray) -> ca.SX:
    """(Hess V)_ij = d_i d_j V - Gamma^k_ij d_k V. Shape (n, n)."""
    n = q.shape[0]
    dV = ca.gradient(V, q)
    H = ca.hessian(V, q)[0]
    out = ca.SX.zeros(n, n)
    for i in range(n):
        for j in range(n):
            out[i, j] = H[i, j] - sum(gamma[k, i, j] * dV[k] for k in range(n))
    return out


def tau_tensor(K_inv: ca.SX, q: ca.SX, gamma: np.ndarray) -> np.ndarray:
    """tau_i^{jk} = d_i K^{jk} + Gamma^j_il K^{lk} + Gamma^k_il K^{jl}. Array [i, j, k]."""
    n = q.shape[0]
    out = _sx_array((n, n, n))
    for j in range(n):
        for k in range(n):
            g = ca.gradient(K_inv[j, k], q)
            for i in range(n):
                out[i, j, k] = g[i] + sum(gamma[j, i, l] * K_inv[l, k]
                                          + gamma[k, i, l] * K_inv[j, l] for l in range(n))
    return out


def covariant_derivative_vector(gamma: np.ndarray, v, w, w_dot) -> ca.SX:
    """(nabla_v w)^i = dw^i/dt + Gamma^i_jk v^j w^k along a curve with velocity v."""
    n = len(gamma)
    return ca.vertcat(*[w_dot[i] + sum(gamma[i, j, k] * v[j] * w[k]
                                       for j in range(n) for k in range(n)) for i in range(n)])


def covariant_derivative_covector(gamma: np.ndarray, v, alpha, alpha_dot) -> ca.SX:
    """(nabla*_v alpha)_i = d alpha_i/dt - Gamma^k_ij alpha_k v^j along a curve."""
    n = len(gamma)
    return ca.vertcat(*[alpha_dot[i] - sum(gamma[k, i, j] * alpha[k] * v[j]
                                           for j in range(n) for k in range(n))
                        for i in range(n)])


def sectional_curvature(R: np.ndarray, M, X, Y):
    """K(X, Y) = <R(X, Y)Y, X> / (|X|^2 |Y|^2 - <X, Y>^2) for numeric R, M, X, Y."""
    R = np.asarray(R, dtype=float)
    RXYY = np.einsum('lijk,i,j,k->l', R, X, Y, Y)
    num = RXYY @ M @ X
    den = (X @ M @ X) * (Y @ M @ Y) - (X @ M @ Y) ** 2
    return num / den


def tensor_function(name: str, q: ca.SX, tensor: np.ndarray):
    """Numeric evaluator q -> ndarray of the tensor's shape, for object arrays of SX."""
    shape = tensor.shape
    f = ca.Function(name, [q], [ca.vertcat(*[ca.SX(x) for x in tensor.ravel()])])

    def evaluate(qv):
        return np.array(f(qv)).reshape(shape)
    return evaluate
