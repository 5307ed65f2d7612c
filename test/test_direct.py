"""The direct method's own Newton solver against an SX-expanded transcription and IPOPT."""
import casadi as ca
import numpy as np
import pytest

from riemannian_planner.direct import BSpline, DirectNewton, cubic_interpolation
from riemannian_planner.reference.ipopt import DirectSolver
from riemannian_planner.pmp import OptimalControlSystem

from conftest import PAPER_UR5


def _band_storage(A, upper):
    """Upper LAPACK band storage of a dense symmetric matrix: ab[upper + i - j, j] = A[i, j]."""
    band = np.zeros((upper + 1, A.shape[0]))
    for d in range(upper + 1):
        band[upper - d, d:] = np.diagonal(A, d)
    return band


def _expanded_cost(system, K, T, s, mu, points=4):
    """The transcribed cost as one SX expression of all control points (built independently
    of DirectNewton's per-point assembly: whole basis matrices, no local support)."""
    n = system.n
    spline = BSpline(K, T)
    tq, wq = spline.quadrature(points)
    C = ca.SX.sym('C', K, n)
    Q, V, A = (ca.DM(spline.basis(tq, d)) @ C for d in range(3))
    L = system.motion_cost.map(len(tq))(Q.T, V.T, A.T, s)[0] \
        + mu * system.penalty.map(len(tq))(Q.T)
    J = ca.dot(ca.DM(wq), L.T)
    Y = ca.vec(C.T)  # control point-major, joint-minor: DirectNewton's ordering
    H, g = ca.hessian(J, Y)
    return ca.Function('expanded', [Y], [J, g, H])


@pytest.mark.parametrize('mu, assembly', [(0.0, 'numpy'), (3.0, 'numpy'), (3.0, 'C')])
def test_banded_hessian_and_gradient_equal_the_expanded_transcription(
        ur5_arm, rng, mu, assembly):
    system = OptimalControlSystem(ur5_arm)
    K, T, s = 12, 1.7, 0.8
    newton = DirectNewton(system, K)
    # the band assembly in C even for one start (it runs from DirectNewton.COMPILED_ASSEMBLY
    # Hessian columns on)
    newton.COMPILED_ASSEMBLY = 0 if assembly == 'C' else np.inf
    C = rng.normal(scale=0.7, size=(K, system.n))
    J, G, band = newton._derivatives(C, T, s, mu)
    Je, ge, He = _expanded_cost(system, K, T, s, mu)(C.reshape(-1))
    ge, He = np.array(ge).reshape(K, system.n), np.array(He)
    assert J == pytest.approx(float(Je), rel=1e-12)
    assert np.allclose(G, ge, rtol=1e-10, atol=1e-10 * np.abs(ge).max())
    n = system.n
    free = slice(2 * n, (K - 2) * n)
    HY = He[free, free]
    bw = band.shape[0] - 1
    assert np.allclose(band, _band_storage(HY, bw), rtol=1e-10,
                       atol=1e-10 * np.abs(HY).max())
    # Nothing of the Hessian lies outside the band.
    assert np.allclose(np.triu(HY, bw + 1), 0.0)


@pytest.mark.parametrize('K, rule', [(8, 'gauss'), (14, 'lobatto')])
def test_the_compiled_band_assembly_is_numpys(ur5_arm, rng, K, rule):
    # several starts side by side, and the narrowest spline (K = 8: the band as wide as the
    # matrix); the Hessian of the barrier problems' rule too. The same products and sums:
    # equal to rounding.
    system = OptimalControlSystem(ur5_arm)
    newton = DirectNewton(system, K, rule=rule)
    newton.COMPILED_ASSEMBLY = 0
    C = rng.normal(scale=0.7, size=(3, K, system.n))
    compiled = newton._derivatives_many(C, 1.3, (0.9, 2.0))
    newton.compiled_assembly = False
    J, G, band = newton._derivatives_many(C, 1.3, (0.9, 2.0))
    assert np.array_equal(compiled[0], J) and np.array_equal(compiled[1], G)
    assert band.shape == compiled[2].shape
    assert np.allclose(compiled[2], band, rtol=1e-13, atol=1e-13 * np.abs(band).max())
    assert np.abs(band).max() > 0 and not np.array_equal(band[0], band[1])


def test_newton_and_ipopt_agree_on_the_same_transcription(ur5_arm):
    system = OptimalControlSystem(ur5_arm)
    q0, qT = PAPER_UR5
    start, goal = np.r_[q0, 0, 0, 0], np.r_[qT, 0, 0, 0]
    K = 16
    ipopt = DirectSolver(system, K).solve(start, goal, 2.0, limits=False)
    newton = DirectNewton(system, K).solve(start, goal, 2.0)
    assert ipopt.success and newton.success
    assert newton.cost == pytest.approx(ipopt.cost, rel=1e-7)
    assert np.allclose(newton.control_points, ipopt.control_points, atol=1e-5)


def test_bspline_basis_is_a_partition_of_unity_with_consistent_derivatives():
    sp = BSpline(11, 2.5)
    t = np.linspace(0.0, 2.5, 301)
    assert np.allclose(sp.basis(t).sum(axis=1), 1.0)
    h = 1e-6
    inner = t[1:-1]
    for d in range(3):
        fd = (sp.basis(inner + h, d) - sp.basis(inner - h, d)) / (2 * h)
        assert np.allclose(fd, sp.basis(inner, d + 1), atol=1e-4 * np.abs(fd).max())
    # Clamped: the ends are the first and last control points.
    assert np.allclose(sp.basis(0.0)[0], np.eye(11)[0])
    assert np.allclose(sp.basis(2.5)[0], np.eye(11)[-1])


def test_a_start_near_a_known_optimum_stops_there(ur5_arm):
    system = OptimalControlSystem(ur5_arm)
    q0, qT = PAPER_UR5
    start, goal = np.r_[q0, 0, 0, 0], np.r_[qT, 0, 0, 0]
    newton = DirectNewton(system, 16)
    first = newton.solve(start, goal, 2.0)
    assert first.success
    nudged = first.control_points + 0.05 * np.sin(np.arange(first.control_points.size)).reshape(
        first.control_points.shape)
    far = first.control_points + 1.0
    again = newton.solve(start, goal, 2.0, guess=nudged, known=[far, first.control_points],
                         known_radius=1e-2)
    assert again.status == 'Known_Optimum' and again.duplicate_of == 1 and not again.success
    assert np.abs(again.control_points - first.control_points).max() < 1e-2
    full = newton.solve(start, goal, 2.0, guess=nudged)
    assert full.success and full.iterations > again.iterations
    assert full.cost == pytest.approx(first.cost, rel=1e-9)


def test_lockstep_starts_follow_their_own_solves(ur5_arm):
    """solve_many runs each start through the iterations it would follow alone (the batched
    Hessians, trial costs and band assembly must not mix the starts), and a start that
    reaches an optimum another start converged to stops there."""
    system = OptimalControlSystem(ur5_arm)
    q0, qT = PAPER_UR5
    start, goal = np.r_[q0, 0, 0, 0], np.r_[qT, 0, 0, 0]
    K, T = 16, 2.0
    newton = DirectNewton(system, K)
    spline = BSpline(K, T)
    tt = np.linspace(0, T, 4 * K)
    cubic = cubic_interpolation(start, goal, T, tt)[0]
    bump = np.sin(np.pi * tt / T)[:, None] ** 2
    guesses = [spline.fit(tt, cubic + bump * np.pi / 2 * np.array(d))
               for d in ([0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0])]
    alone = [newton.solve(start, goal, T, guess=g, mu=2.0) for g in guesses]
    together = newton.solve_many(start, goal, T, guesses, mu=2.0)
    for a, b in zip(alone, together):
        assert (a.status, a.iterations) == (b.status, b.iterations)
        # Not bit for bit (the batched products round differently), and a solve stops once
        # the cost changes by 1e-14 relative: the control points agree to about its root.
        np.testing.assert_allclose(b.control_points, a.control_points, atol=1e-6)
        assert b.cost == pytest.approx(a.cost, rel=1e-12)
    assert len({round(a.cost, 6) for a in alone}) >= 2  # the starts reach different optima
    # Starts 0 and 2 reach the same optimum, start 2 in about half the iterations: with a
    # radius, start 0 stops there once start 2 has converged; the others are unchanged.
    assert alone[0].cost == pytest.approx(alone[2].cost, rel=1e-9)
    assert alone[2].iterations < alone[0].iterations
    found = newton.solve_many(start, goal, T, guesses, mu=2.0, known_radius=1e-2)
    first = found[0]
    assert first.status == 'Known_Optimum' and first.duplicate_of == 2 and not first.success
    assert alone[2].iterations < first.iterations < alone[0].iterations
    assert np.abs(first.control_points - alone[2].control_points).max() < 1e-2
    assert [(f.status, f.iterations) for f in found[1:]] == [
        (a.status, a.iterations) for a in alone[1:]]


@pytest.mark.parametrize('K, T', [(16, 2.0), (200, 50.0)])
def test_bspline_fit_is_the_least_squares_fit(K, T, rng):
    """The banded fit gives the dense least-squares control points (and reproduces a spline
    of its own space exactly)."""
    spline = BSpline(K, T)
    tt = np.linspace(0, T, 4 * K)
    q = np.column_stack([np.sin(tt), tt ** 2 / T]) + 0.01 * rng.normal(size=(tt.size, 2))
    dense = np.linalg.lstsq(spline.basis(tt), q, rcond=None)[0]
    np.testing.assert_allclose(spline.fit(tt, q), dense, atol=1e-10 * np.abs(dense).max())
    C = rng.normal(size=(K, 3))
    np.testing.assert_allclose(spline.fit(tt, spline.basis(tt) @ C), C, atol=1e-9)


def test_a_long_motion_s_direct_method_stays_small(two_link):
    """1200 control points (a 600 s motion's exploration): the local basis keeps the solver's
    memory linear in the control points. The dense basis alone was 3 x 4780 x 1200 doubles
    (138 MB), and a 600 s plan peaked at 4.8 GB RSS."""
    import tracemalloc
    system = OptimalControlSystem(two_link)
    C = np.random.default_rng(0).normal(size=(1200, 2))
    tracemalloc.start()
    try:
        newton = DirectNewton(system, 1200)
        J, G, band = newton._derivatives(C, 600.0, 1.0, 0.0)
        BSpline(1200, 600.0).sparse_basis(np.linspace(0, 600, 4800), 2) @ C
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 80e6, peak
    assert np.isfinite(J) and G.shape == (1200, 2) and band.shape == (12, 2392)
