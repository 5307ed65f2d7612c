"""The multiple-shooting Newton system: its Jacobian against finite differences, and long
durations without dense matrices."""
import tracemalloc

import numpy as np
import pytest
import scipy.sparse

from riemannian_planner.pmp import OptimalControlSystem
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest
from riemannian_planner.shooting import (ShootingKernels, ShootingSettings, _evaluate,
                                         _residual, shooting_jacobian)


def test_jacobian_equals_finite_differences_of_the_residual(two_link, rng):
    kernels = ShootingKernels(OptimalControlSystem(two_link))
    settings = ShootingSettings(substeps=2)
    n, N, m, T = 2, 4, 8, 1.2
    goal = rng.normal(size=2 * n)
    Z = rng.normal(scale=0.3, size=(N, m))
    h = T / N

    def residual(x):
        Zx = Z.copy()
        Zx[0, 2 * n:] = x[:2 * n]
        Zx[1:] = x[2 * n:].reshape(N - 1, m)
        z_end, _, _ = _evaluate(kernels, settings, Zx, h, 1.0, 0.0, False)
        return _residual(Zx, z_end, goal, n)

    x = np.concatenate([Z[0, 2 * n:], Z[1:].ravel()])
    _, Phi, _ = _evaluate(kernels, settings, Z, h, 1.0, 0.0, True)
    rows, cols, vals = shooting_jacobian(Phi, n)
    nu = x.size
    J = scipy.sparse.coo_matrix((vals, (rows, cols)), shape=(nu, nu)).toarray()
    eps = 1e-6
    fd = np.column_stack([(residual(x + eps * e) - residual(x - eps * e)) / (2 * eps)
                          for e in np.eye(nu)])
    np.testing.assert_allclose(J, fd, atol=1e-6 * np.abs(fd).max())
    assert len(set(zip(rows, cols))) == len(rows)  # no entry given twice


def test_many_segments_are_solved_without_dense_jacobians(two_link):
    # 600 segments: 4796 unknowns, a 184 MB dense Jacobian per Newton iteration.
    planner = Planner(two_link, PlannerSettings(enforce_limits=False, segments=600, substeps=1))
    tracemalloc.start()
    try:
        r = planner.plan(PlanRequest(q0=[0.3, -0.5], qT=[0.9, -0.2], duration=10.0))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert r.converged and r.boundary_error < 1e-8
    assert peak < 60e6, f'peak {peak / 1e6:.0f} MB'


def test_a_long_motion_is_planned(two_link):
    # 30 s: the direct method's 16 and 60 control points (for motions of seconds) found no
    # solution; they now grow with the duration.
    r = Planner(two_link, PlannerSettings(enforce_limits=False)).plan(
        PlanRequest(q0=[0.3, -0.5], qT=[0.9, -0.2], duration=30.0))
    assert r.converged and r.certified and r.boundary_error < 1e-8
    tr = r.trajectory
    # For a stretch of 5 s at least the arm moves nearly torque-free (swinging or hanging
    # under gravity): the effort of a long motion goes into few parts of it. (The cheapest
    # found since session 24, 111.45 against 197.86, swings the first link round, passively
    # for seconds, before it hangs: the middle 10 s are no longer all at rest.)
    quiet = np.abs(tr.tau).max(axis=1) < 1e-2 * np.abs(tr.tau).max()
    edges = np.flatnonzero(np.diff(np.r_[0, quiet.astype(int), 0]))
    begin, end = max(zip(edges[::2], edges[1::2]), key=lambda e: tr.t[e[1] - 1] - tr.t[e[0]])
    assert tr.t[end - 1] - tr.t[begin] >= 5.0


def test_a_folding_homotopy_is_reported_by_local_search(two_link):
    # Local search's continuation from the interpolation folds on this 10 s motion (at
    # s = 0.42) and the finish from the fold does not converge: the failure says so, and
    # global search solves the same request.
    from riemannian_planner.exceptions import SolverFailed
    request = dict(q0=[0.3, -0.5], qT=[0.9, -0.2], duration=10.0)
    planner = Planner(two_link, PlannerSettings(enforce_limits=False))
    with pytest.raises(SolverFailed, match=r'homotopy from the interpolation folds at s = 0\.4'):
        planner.plan(PlanRequest(**request, search='local'))
    assert planner.plan(PlanRequest(**request, search='global')).converged


def test_fit_costates_recovers_the_costates_of_a_flow(two_link, rng):
    """Node states cut from one integrated trajectory, its costates perturbed: the segment-wise
    fit (states held) gives back the trajectory's costates, converging quadratically."""
    from riemannian_planner.shooting import fit_costates
    kernels = ShootingKernels(OptimalControlSystem(two_link))
    settings = ShootingSettings(substeps=4)
    n, N, T = 2, 10, 1.0
    h = T / N
    Z = np.empty((N, 4 * n))
    Z[0] = np.r_[0.3, -0.8, 0.1, 0.2, 1.0, -0.5, 0.3, 0.2]
    for k in range(N - 1):  # chain the segments: one trajectory of the Hamiltonian flow
        z_end, _, _ = _evaluate(kernels, settings, Z[k:k + 1], h, 1.0, 0.0, False)
        Z[k + 1] = z_end[0]
    z_end, _, _ = _evaluate(kernels, settings, Z[N - 1:], h, 1.0, 0.0, False)
    goal = z_end[0, :2 * n]
    assert np.all(np.isfinite(Z)) and np.all(np.isfinite(goal))
    guess = Z.copy()
    guess[:, 2 * n:] *= 1 + 0.02 * rng.normal(size=(N, 2 * n))
    targets = np.vstack([Z[1:, :2 * n], goal[None]])

    def fitted(iterations):
        F = fit_costates(kernels, guess, goal, T, 1.0, 0.0, settings, iterations=iterations)
        ends, _, _ = _evaluate(kernels, settings, F, h, 1.0, 0.0, False)
        return F, np.abs(ends[:, :2 * n] - targets).max()

    # Newton on each segment: the defect at the next node falls quadratically (seen: 0.22,
    # 2e-3, 1.4e-7, 2e-15). The costates are ill-determined by the states over 0.1 s (the
    # segment's d(state)/d(costate) has condition number ~6e5), so they settle only with
    # the defect.
    defects = [fitted(i)[1] for i in range(4)]
    assert defects[0] > 0.05
    for a, b in zip(defects[:-1], defects[1:]):
        assert b < max(10 * a ** 2, 1e-13)
    F, _ = fitted(4)
    np.testing.assert_allclose(F[:, 2 * n:], Z[:, 2 * n:], atol=1e-8 * np.abs(Z).max())
    np.testing.assert_array_equal(F[:, :2 * n], Z[:, :2 * n])  # the states are held
