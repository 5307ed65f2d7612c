"""The PMP system: Proposition 1 (covariant) against the canonical Hamiltonian system."""
import numpy as np
import pytest

from riemannian_planner.direct import cubic_interpolation
from riemannian_planner.model import FrameDrag, RobotModel, bundled_urdf
from riemannian_planner.pmp import OptimalControlSystem

from conftest import UR5_ARM, UR5_WRIST_LOCK


def _rk4(f, x, h, steps):
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


CASES = [
    ('two_link', 'torque', {}),
    ('two_link', 'acceleration', {}),
    ('two_link_tip_drag', 'torque', {}),
    ('ur5_arm', 'torque', {}),
    ('ur5_arm', 'acceleration', {'gravity': False}),
]


def _model(name):
    if name == 'two_link':
        return RobotModel(bundled_urdf('two_link'))
    if name == 'two_link_tip_drag':
        return RobotModel(bundled_urdf('two_link'), frame_drag=FrameDrag('tip', 2.0))
    return RobotModel(bundled_urdf('ur5'), joints=UR5_ARM, locked=UR5_WRIST_LOCK)


@pytest.mark.parametrize('name,cost,effects', CASES)
def test_proposition_1_matches_the_canonical_system(name, cost, effects, rng):
    sysm = OptimalControlSystem(_model(name), cost=cost, **effects)
    n = sysm.n
    cov = sysm.covariant_field()
    xi_of = sysm.xi_from_pq()
    z0 = np.concatenate([rng.uniform(-1, 1, n), rng.normal(size=n), rng.normal(size=n),
                         rng.normal(size=n)])

    def canonical(z):
        return np.array(sysm.vector_field(z, 1.0, 0.0)[0]).ravel()

    def covariant(y):
        return np.concatenate([np.array(x).ravel()
                               for x in cov(y[:n], y[n:2 * n], y[2 * n:3 * n], y[3 * n:])])

    xi0 = np.array(xi_of(z0[:n], z0[n:2 * n], z0[2 * n:3 * n], z0[3 * n:])).ravel()
    y0 = np.concatenate([z0[:2 * n], z0[3 * n:], xi0])
    T, steps = 0.5, 800
    a = _rk4(canonical, z0, T / steps, steps)
    b = _rk4(covariant, y0, T / steps, steps)
    assert np.abs(a[:n] - b[:n]).max() < 1e-8          # the same q(t)
    assert np.abs(a[3 * n:] - b[2 * n:3 * n]).max() < 1e-6  # lambda = p_v
    # ... and not by accident: flipped costates give another motion, and so does Proposition 1
    # with the sign of its curvature term flipped (the paper's conventions differ on it).
    assert np.abs(a[:n] - _rk4(canonical, z0 * np.r_[np.ones(2 * n), -np.ones(2 * n)],
                               T / steps, steps)[:n]).max() > 1e-4
    flipped = sysm.covariant_field(curvature_sign=-1.0)

    def covariant_flipped(y):
        return np.concatenate([np.array(x).ravel()
                               for x in flipped(y[:n], y[n:2 * n], y[2 * n:3 * n], y[3 * n:])])
    c = _rk4(covariant_flipped, y0, T / steps, steps)
    print(name, cost, 'curvature flip changes q by', np.abs(c[:n] - b[:n]).max())
    assert np.abs(c[:n] - b[:n]).max() > 1e2 * np.abs(a[:n] - b[:n]).max() + 1e-7


def test_euclidean_costates_of_the_cubic_are_exact(two_link, rng):
    # At s = 0 (flat metric, no forces) the cubic with its costates solves the Hamiltonian ODE.
    sysm = OptimalControlSystem(two_link, cost='torque')
    start = np.concatenate([rng.uniform(-1, 1, 2), rng.normal(size=2)])
    goal = np.concatenate([rng.uniform(-1, 1, 2), rng.normal(size=2)])
    T = 1.5
    t = np.linspace(0, T, 7)
    q, v, a, j = cubic_interpolation(start, goal, T, t)
    pq0, pv0 = sysm.costate(q[0], v[0], a[0], j[0], 0.0)
    z0 = np.concatenate([q[0], v[0], np.array(pq0).ravel(), np.array(pv0).ravel()])

    def f(z):
        return np.array(sysm.vector_field(z, 0.0, 0.0)[0]).ravel()

    z = _rk4(f, z0, T / 300, 300)
    np.testing.assert_allclose(z[:4], goal, atol=1e-10)


def test_torque_cost_rate_is_tau_C_tau(ur5_arm, rng):
    C = np.diag([1.0, 2.0, 0.5])
    sysm = OptimalControlSystem(ur5_arm, cost='torque', cometric=C)
    z = rng.normal(size=12)
    u, tau = (np.array(x).ravel() for x in sysm.control(z, 1.0))
    L = float(sysm.vector_field(z, 1.0, 0.0)[1])
    assert L == pytest.approx(tau @ C @ tau, rel=1e-12)
    M = np.array(ur5_arm.mass_matrix(z[:3]))
    np.testing.assert_allclose(tau, M @ u, atol=1e-10)


@pytest.mark.parametrize('name,effects', [('two_link_tip_drag', {}), ('ur5_arm', {}),
                                          ('ur5_arm', {'gravity': False})])
def test_motion_torque_is_the_metric_times_the_control(name, effects, rng):
    # motion_cost computes tau = (1 - s) a + s (RNEA(q, v, a) + D v) in one Newton-Euler pass;
    # by definition it is M_s u with u = a - a_free, a_free = -M_s^-1 (s forces).
    model = _model(name)
    sysm = OptimalControlSystem(model, cost='torque',
                                cometric=np.diag(np.arange(1.0, model.n + 1)), **effects)
    n = model.n
    for s in (1.0, 0.37):
        q, v, a = (rng.normal(size=n) for _ in range(3))
        L, u, tau = (np.array(x).ravel() for x in sysm.motion_cost(q, v, a, s))
        Ms = (1 - s) * np.eye(n) + s * np.array(model.mass_matrix(q))
        forces = np.array(model.coriolis(q, v)).ravel() \
            + np.array(model.drag_tensor(q)).reshape(n, n) @ v
        if effects.get('gravity', True):
            forces = forces + np.array(model.gravity_torque(q)).ravel()
        forces = s * forces
        np.testing.assert_allclose(u, a + np.linalg.solve(Ms, forces), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(tau, Ms @ u, rtol=1e-9, atol=1e-9)
        assert L[0] == pytest.approx(tau @ sysm.cometric @ tau, rel=1e-12)


def test_bad_settings_are_refused(two_link):
    with pytest.raises(ValueError, match='unknown cost'):
        OptimalControlSystem(two_link, cost='jerk')
    with pytest.raises(ValueError, match='positive definite'):
        OptimalControlSystem(two_link, cometric=-np.eye(2))
