"""Riemannian tensors on metrics with known answers."""
import casadi as ca
import numpy as np
import pytest

from riemannian_planner import geometry as g


def _sphere():
    q = ca.SX.sym('q', 2)  # (theta, phi): round unit sphere
    M = ca.diag(ca.vertcat(1, ca.sin(q[0]) ** 2))
    return q, M


def _polar():
    q = ca.SX.sym('q', 2)  # (r, theta): the flat plane in curvilinear coordinates
    M = ca.diag(ca.vertcat(1, q[0] ** 2))
    return q, M


def test_sphere_has_constant_curvature_one(rng):
    q, M = _sphere()
    gamma = g.christoffel_symbols(M, q)
    R = g.tensor_function('R', q, g.riemann_curvature(gamma, q))
    Mf = ca.Function('M', [q], [M])
    for _ in range(5):
        x = np.array([rng.uniform(0.3, 2.8), rng.uniform(-3, 3)])
        X, Y = rng.normal(size=2), rng.normal(size=2)
        K = g.sectional_curvature(R(x), np.array(Mf(x)), X, Y)
        assert K == pytest.approx(1.0, abs=1e-10)


def test_sphere_christoffel_symbols_known():
    q, M = _sphere()
    G = g.tensor_function('G', q, g.christoffel_symbols(M, q))(np.array([0.7, 0.2]))
    th = 0.7
    expected = np.zeros((2, 2, 2))
    expected[0, 1, 1] = -np.sin(th) * np.cos(th)
    expected[1, 0, 1] = expected[1, 1, 0] = np.cos(th) / np.sin(th)
    np.testing.assert_allclose(G, expected, atol=1e-12)


def test_flat_metric_in_polar_coordinates_has_zero_curvature(rng):
    q, M = _polar()
    gamma = g.christoffel_symbols(M, q)
    R = g.tensor_function('R', q, g.riemann_curvature(gamma, q))
    for _ in range(3):
        x = np.array([rng.uniform(0.5, 2.0), rng.uniform(-3, 3)])
        np.testing.assert_allclose(R(x), 0.0, atol=1e-12)


def test_riemannian_gradient_and_hessian_of_a_flat_quadratic(rng):
    # V = x^2 + y^2 = r^2 in polar coordinates: grad = (2r, 0); Hess is the Euclidean 2 I,
    # i.e. diag(2, 2 r^2) in (r, theta).
    q, M = _polar()
    V = q[0] ** 2
    gamma = g.christoffel_symbols(M, q)
    grad = ca.Function('gr', [q], [g.riemannian_gradient(V, q, ca.inv(M))])
    hess = ca.Function('h', [q], [g.riemannian_hessian(V, q, gamma)])
    for _ in range(3):
        x = np.array([rng.uniform(0.5, 2.0), rng.uniform(-3, 3)])
        np.testing.assert_allclose(np.array(grad(x)).ravel(), [2 * x[0], 0], atol=1e-12)
        np.testing.assert_allclose(np.array(hess(x)), np.diag([2, 2 * x[0] ** 2]), atol=1e-12)


def test_tau_tensor_vanishes_for_the_metric_itself(rng, two_link):
    # The Levi-Civita connection is metric: nabla M^-1 = 0, so tau with K = M is zero.
    q = ca.SX.sym('q', 2)
    M = two_link.mass_matrix(q)
    gamma = g.christoffel_symbols(M, q)
    tau = g.tensor_function('tau', q, g.tau_tensor(ca.inv(M), q, gamma))
    np.testing.assert_allclose(tau(rng.uniform(-3, 3, 2)), 0.0, atol=1e-10)


def test_christoffel_symbols_give_the_coriolis_forces(two_link, rng):
    # M Gamma(v, v) equals the Coriolis/centrifugal torque of RNEA.
    q = ca.SX.sym('q', 2)
    M = two_link.mass_matrix(q)
    G = g.tensor_function('G', q, g.christoffel_symbols(M, q))
    for _ in range(3):
        x, v = rng.uniform(-3, 3, 2), rng.normal(size=2)
        gvv = np.einsum('ijk,j,k->i', G(x), v, v)
        np.testing.assert_allclose(np.array(two_link.mass_matrix(x)) @ gvv,
                                   np.array(two_link.coriolis(x, v)).ravel(), atol=1e-10)


def test_covariant_derivatives_along_a_geodesic_of_the_sphere():
    # The equator traversed at unit speed is a geodesic: nabla_v v = 0; and a parallel covector.
    q, M = _sphere()
    gamma_num = g.tensor_function('G', q, g.christoffel_symbols(M, q))(np.array([np.pi / 2, 0]))
    acc = g.covariant_derivative_vector(gamma_num, [0, 1], [0, 1], [0, 0])
    np.testing.assert_allclose(np.array(ca.DM(acc)).ravel(), 0, atol=1e-12)
    cov = g.covariant_derivative_covector(gamma_num, [0, 1], [0, 1], [0, 0])
    np.testing.assert_allclose(np.array(ca.DM(cov)).ravel(), 0, atol=1e-12)
