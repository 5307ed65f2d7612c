"""The solver's answers, proved by independent recomputation, perturbation and other solvers."""
import dataclasses
import math
import os

import casadi as ca
import time

import numpy as np
import pinocchio as pin
import pytest

from riemannian_planner.direct import BSpline, cubic_interpolation
from riemannian_planner.limits import limits_of
from riemannian_planner.reference.ipopt import DirectSolver
from riemannian_planner.exceptions import InvalidRequest, NotWithinLimits, TimedOut
from riemannian_planner.model import FrameDrag, RobotModel, bundled_urdf
from riemannian_planner.search import (PlannerSettings, PlanRequest, Planner,
                                       no_conjugate_point)
from riemannian_planner.pmp import OptimalControlSystem
from riemannian_planner.shooting import BVPSolution

from conftest import PAPER_TWO_LINK, PAPER_UR5


def _simpson(y, t):
    h = t[1] - t[0]
    assert len(t) % 2 == 1
    return h / 3 * (y[0] + y[-1] + 4 * y[1:-1:2].sum() + 2 * y[2:-1:2].sum())


def _pinocchio_torque(model, q, v, a):
    data = model.model.createData()
    model.model.gravity.linear = model.gravity
    tau = np.array([model.from_pinocchio_velocity(pin.rnea(
        model.model, data, model.to_pinocchio(q[k]), model.to_pinocchio_velocity(v[k]),
        model.to_pinocchio_velocity(a[k]))) for k in range(len(q))])
    return tau + v * model.damping  # joint viscous friction


@pytest.fixture(scope='module')
def paper_two_link(two_link_planner):
    q0, qT = PAPER_TWO_LINK
    return two_link_planner.plan(PlanRequest(q0=q0, qT=qT, duration=2.0, samples=2001))


def test_boundary_conditions_and_convergence(paper_two_link):
    r = paper_two_link
    q0, qT = PAPER_TWO_LINK
    assert r.converged and r.residual < 1e-10 and r.certified
    np.testing.assert_allclose(r.trajectory.q[0], q0, atol=1e-8)
    np.testing.assert_allclose(r.trajectory.q[-1], qT, atol=1e-8)
    np.testing.assert_allclose(r.trajectory.v[[0, -1]], 0.0, atol=1e-8)
    assert r.boundary_error < 1e-8
    assert r.search == 'global' and r.strategy


def test_cost_equals_pinocchio_recomputation(paper_two_link, two_link):
    tr = paper_two_link.trajectory
    tau = _pinocchio_torque(two_link, tr.q, tr.v, tr.a)
    np.testing.assert_allclose(tr.tau, tau, atol=1e-8)
    cost = _simpson(np.sum(tau ** 2, axis=1), tr.t)
    assert cost == pytest.approx(paper_two_link.cost, rel=1e-4)
    assert tr.cost[-1] == pytest.approx(paper_two_link.cost, rel=1e-12)


def test_first_order_optimality_by_perturbation(paper_two_link, two_link, rng):
    tr = paper_two_link.trajectory
    t, T = tr.t, tr.t[-1]
    # Smooth perturbations vanishing with their derivative at both ends.
    s = np.sin(np.pi * t / T)
    phi, dphi = s ** 2, 2 * s * np.cos(np.pi * t / T) * np.pi / T
    ddphi = 2 * (np.pi / T) ** 2 * np.cos(2 * np.pi * t / T)
    for _ in range(3):
        d = rng.normal(size=2)

        def J(eps):
            q = tr.q + eps * phi[:, None] * d
            v = tr.v + eps * dphi[:, None] * d
            a = tr.a + eps * ddphi[:, None] * d
            return _simpson(np.sum(_pinocchio_torque(two_link, q, v, a) ** 2, axis=1), t)

        J0 = J(0.0)
        for eps in (1e-2, 2e-2):
            even = 0.5 * (J(eps) + J(-eps)) - J0
            odd = 0.5 * (J(eps) - J(-eps))
            assert even > 0                      # a minimum, not only stationary
            assert abs(odd) < 1e-2 * even        # no first-order term
        ratio = (0.5 * (J(2e-2) + J(-2e-2)) - J0) / (0.5 * (J(1e-2) + J(-1e-2)) - J0)
        assert ratio == pytest.approx(4.0, rel=0.05)  # O(eps^2)


def _collocation_cost(model, q0, qT, T, N=120):
    """Independent direct method: trapezoidal collocation on the forward dynamics, IPOPT."""
    n = model.n
    X = ca.MX.sym('X', 2 * n, N + 1)
    U = ca.MX.sym('U', n, N + 1)
    qs, vs, us = ca.SX.sym('q', n), ca.SX.sym('v', n), ca.SX.sym('u', n)
    acc = ca.solve(model.mass_matrix(qs), us - model.bias(qs, vs) - model.damping * vs)
    f = ca.Function('f', [ca.vertcat(qs, vs), us], [ca.vertcat(vs, acc)])
    h = T / N
    F = f.map(N + 1)(X, U)
    g = [ca.vec(X[:, 1:] - X[:, :-1] - h / 2 * (F[:, 1:] + F[:, :-1])),
         X[:, 0] - np.r_[q0, np.zeros(n)], X[:, -1] - np.r_[qT, np.zeros(n)]]
    w = np.full(N + 1, h)
    w[[0, -1]] = h / 2
    J = ca.sum2(ca.sum1(U ** 2) * w[None, :])
    lin = np.linspace(0, 1, N + 1)
    x0 = np.vstack([np.outer(q0, 1 - lin) + np.outer(qT, lin), np.zeros((n, N + 1))])
    solver = ca.nlpsol('col', 'ipopt', {'x': ca.veccat(X, U), 'f': J, 'g': ca.vertcat(*g)},
                       {'ipopt.print_level': 0, 'print_time': False, 'ipopt.sb': 'yes'})
    sol = solver(x0=np.r_[x0.ravel(order='F'), np.zeros(n * (N + 1))], lbg=0, ubg=0)
    assert solver.stats()['success']
    return float(sol['f'])


def test_agrees_with_an_independent_direct_method(paper_two_link, two_link):
    q0, qT = PAPER_TWO_LINK
    direct = _collocation_cost(two_link, q0, qT, 2.0)
    # The indirect optimum is not above the direct one beyond its O(h^2) discretisation error,
    # and the direct one converges to it.
    assert paper_two_link.cost <= direct * (1 + 1e-3)
    assert direct == pytest.approx(paper_two_link.cost, rel=1e-2)


def test_agrees_with_ipopt_on_the_same_bspline_transcription(paper_two_link, two_link):
    q0, qT = PAPER_TWO_LINK
    sysm = OptimalControlSystem(two_link)
    d = DirectSolver(sysm, 40).solve(np.r_[q0, 0, 0], np.r_[qT, 0, 0], 2.0)
    assert d.success
    # The B-spline optimum is an upper bound of the continuous optimum; the indirect cost
    # carries the RK4 error of the shooting (h = 25 ms): within 1e-5, and halving the step
    # brings it down to the direct one.
    assert paper_two_link.cost <= d.cost * (1 + 1e-5)
    fine = Planner(two_link, PlannerSettings(enforce_limits=False, substeps=8)).plan(
        PlanRequest(q0=q0, qT=qT, duration=2.0))
    assert abs(fine.cost - d.cost) < 0.2 * abs(paper_two_link.cost - d.cost)
    assert fine.cost <= d.cost * (1 + 1e-6)


def test_euclidean_cost_gives_the_cubic_exactly(two_link_planner, rng):
    q0, qT = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
    v0, vT = rng.normal(size=2), rng.normal(size=2)
    r = two_link_planner.plan(PlanRequest(q0=q0, qT=qT, v0=v0, vT=vT, duration=1.7,
                                          cost='euclidean', samples=51))
    q, v, a, _ = cubic_interpolation(np.r_[q0, v0], np.r_[qT, vT], 1.7, r.trajectory.t)
    np.testing.assert_allclose(r.trajectory.q, q, atol=1e-10)
    np.testing.assert_allclose(r.trajectory.v, v, atol=1e-10)
    np.testing.assert_allclose(r.trajectory.a, a, atol=1e-9)
    assert r.cost == pytest.approx(_simpson(np.sum(a ** 2, 1), r.trajectory.t), rel=1e-9)


def test_moving_start_and_goal_velocities(two_link_planner):
    q0, qT = PAPER_TWO_LINK
    v0, vT = np.array([0.8, -0.3]), np.array([-0.2, 0.5])
    r = two_link_planner.plan(PlanRequest(q0=q0, qT=qT, v0=v0, vT=vT, duration=1.5,
                                          search='local'))
    np.testing.assert_allclose(r.trajectory.v[0], v0, atol=1e-8)
    np.testing.assert_allclose(r.trajectory.v[-1], vT, atol=1e-8)
    np.testing.assert_allclose(r.trajectory.q[-1], qT, atol=1e-8)


def _tip_path_deviation(model, traj):
    tip = model.frame_position('tip')
    p = np.array([np.array(tip(q)).ravel() for q in traj.q])
    a, b = p[0], p[-1]
    d = (b - a) / np.linalg.norm(b - a)
    rel = p - a
    return np.max(np.linalg.norm(rel - np.outer(rel @ d, d), axis=1))


def _drag_geodesic(model, q0, qT, K=30):
    """Geodesic of the metric D^T C D (C = I), by direct energy minimisation (IPOPT)."""
    from riemannian_planner.direct import BSpline
    sp = BSpline(K, 1.0)
    tq, wq = sp.quadrature(4)
    C = ca.SX.sym('C', K, 2)
    qs, vs = ca.SX.sym('q', 2), ca.SX.sym('v', 2)
    D = model.drag_tensor(qs)
    e = ca.Function('e', [qs, vs], [vs.T @ D.T @ D @ vs]).map(len(tq))
    J = ca.dot(ca.DM(wq), e((sp.basis(tq) @ C).T, (sp.basis(tq, 1) @ C).T).T)
    g = ca.vertcat((ca.DM(sp.basis(0.0)) @ C).T, (ca.DM(sp.basis(1.0)) @ C).T)
    x0 = np.array([q0 + (qT - q0) * s for s in np.linspace(0, 1, K)])
    solver = ca.nlpsol('geo', 'ipopt', {'x': ca.vec(C), 'f': J, 'g': g},
                       {'ipopt.print_level': 0, 'print_time': False, 'ipopt.sb': 'yes'})
    out = solver(x0=ca.vec(ca.DM(x0)), lbg=np.r_[q0, qT], ubg=np.r_[q0, qT])
    return sp.basis(np.linspace(0, 1, 400)) @ np.array(out['x']).reshape(K, 2, order='F')


def _hausdorff(a, b):
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    return max(d.min(1).max(), d.min(0).max())


def test_end_effector_drag_straightens_the_path_towards_the_drag_geodesic():
    # Paper, section IV-C: drag at the tip makes the task-space path straighter. As the drag
    # coefficient grows, the drag term dominates the torque cost, |D v|^2 = v^T D^T D v, so the
    # path tends to the geodesic of D^T D (the straight line of the task space's drag metric
    # D = c J^T J, reweighted by the torque norm); both are checked.
    q0, qT = PAPER_TWO_LINK
    devs, dists = [], []
    geo = None
    for c in (0.0, 5.0, 20.0, 50.0):
        m = RobotModel(bundled_urdf('two_link'), gravity=(0, 0, 0), friction=0.0,
                       frame_drag=FrameDrag('tip', c) if c else None)
        r = Planner(m, PlannerSettings(enforce_limits=False, search='local')).plan(
            PlanRequest(q0=q0, qT=qT, duration=2.0, samples=400))
        devs.append(_tip_path_deviation(m, r.trajectory))
        if c == 5.0:
            geo = _drag_geodesic(m, q0, qT)
        if c:
            dists.append(_hausdorff(r.trajectory.q, geo))
    assert devs[1] < 0.5 * devs[0]           # straighter with drag than without
    assert dists[0] > dists[1] > dists[2]   # converging to the drag geodesic
    assert dists[2] < 0.005


def test_narrowed_limits_hold_at_every_sample(two_link):
    q0, qT = PAPER_TWO_LINK
    free = Planner(two_link).plan(PlanRequest(q0=q0, qT=qT, duration=2.0))
    assert free.trajectory.q[:, 1].min() < -3.2  # the free optimum folds the elbow past -3.2
    m = RobotModel(bundled_urdf('two_link'), limits={'joint2': (-3.0, 3.0)})
    r = Planner(m).plan(PlanRequest(q0=q0, qT=qT, duration=2.0, samples=1001))
    assert r.converged and r.within_limits
    assert r.trajectory.q[:, 1].min() >= -3.0
    assert r.cost >= free.cost
    # Near the constrained optimum: the IPOPT direct method with hard bounds.
    d = DirectSolver(OptimalControlSystem(m), 40).solve(np.r_[q0, 0, 0], np.r_[qT, 0, 0], 2.0)
    assert d.success
    assert r.cost == pytest.approx(d.cost, rel=0.05)


def test_position_limits_alone_are_held_by_the_barrier_where_the_penalty_acts(monkeypatch):
    """enforce_limits off, an optimum that rides on a narrowed position limit: the penalty's
    answer stops inside its band, so the position limits are held by the barrier continuation
    instead. The answer is inside them at every sample and touches them, costs less than the
    penalty's answer, and IPOPT with the position limits as hard constraints (at 400 times),
    started from it, agrees within 0.5 %. The penalty's answer, not returned, is never
    sampled at output points (for a Panda request they were 3201, 3.4 s)."""
    import riemannian_planner.search.planner as planner_module
    pmp_outputs = []
    output_times = planner_module.output_times
    monkeypatch.setattr(planner_module, 'output_times', lambda *a, **k: pmp_outputs.append(
        1) or output_times(*a, **k))
    m = RobotModel(bundled_urdf('two_link'), limits={'joint2': (0.0, 1.5)})
    planner = Planner(m, PlannerSettings(enforce_limits=False))
    # ... and the barrier's search leaves a share of the time to that answer's output points
    # (chosen only if it is returned: it would come after the limit otherwise)
    deadlines = []
    plan_constrained = Planner._plan_constrained
    monkeypatch.setattr(Planner, '_plan_constrained', lambda self, ctx, checked, limits, checker,
                        state, *a, **k: deadlines.append(state.deadline) or plan_constrained(
                            self, ctx, checked, limits, checker, state, *a, **k))
    q0, qT = np.array([-1.0, 0.5]), np.array([1.0, 0.5])
    t0 = time.monotonic()
    r = planner.plan(PlanRequest(q0=q0, qT=qT, duration=2.0))
    assert len(deadlines) == 1
    assert deadlines[0] < t0 + planner.settings.time_limit * (1 - 0.8 * Planner.FALLBACK_SHARE)
    assert not pmp_outputs
    assert r.converged and r.within_limits and not r.limits_enforced
    assert 'barrier' in r.strategy
    q = r.trajectory.q
    assert q[:, 1].min() >= -1e-9 and q[:, 1].max() <= 1.5 + 1e-9
    assert {(c['joint'], c['kind']) for c in r.active_constraints} == {('joint2', 'position')}
    penalty = [c['cost'] for c in r.candidates if c['strategy'].endswith('+newton')
               and c['converged'] and c['within_limits'] and c['certified']]
    assert penalty and r.cost < min(penalty)
    free = np.full(2, np.inf)
    positions = dataclasses.replace(limits_of(m), velocity=free, acceleration=free,
                                    effort=free)
    K = 40
    ref = DirectSolver(planner.problem('torque').system, control_points=K, limits=positions,
                       constraint_points=10 * K, tol=1e-10)
    d = ref.solve(np.r_[q0, 0, 0], np.r_[qT, 0, 0], 2.0,
                  guess=BSpline(K, 2.0).fit(r.trajectory.t, q), limits=False)
    assert d.success
    assert abs(d.cost - r.cost) <= 5e-3 * d.cost


def test_the_cheapest_failed_refinements_are_the_outside_seeds():
    """Planner._outside_seeds: the direct optima of refinements that failed (Newton did not
    converge, or the motion left the position limits) and are cheaper than OUTSIDE_RATIO
    times the answer, cheapest first, at most OUTSIDE_SEEDS."""
    from types import SimpleNamespace as NS
    from riemannian_planner.search.strategies import _Candidate

    def cand(name, converged, within, direct_cost):
        direct = None if direct_cost is None else \
            NS(success=True, cost=direct_cost, positions=lambda t, c=direct_cost: c)
        return _Candidate(name, NS(converged=converged), 0.0, converged, within, direct)
    answer = cand('answer', True, True, 110.0)
    answer.cost = 100.0
    cands = [answer, cand('diverged', False, False, 60.0), cand('outside', True, False, 40.0),
             cand('no direct', False, False, None), cand('dearer', False, False, 95.0),
             cand('good', True, True, 20.0), cand('third', False, False, 70.0)]
    seeds = Planner._outside_seeds(Planner, (answer, cands, 0.0))
    assert [name for name, _ in seeds] == ['outside, outside+positions',
                                           'diverged, outside+positions']
    assert [path(0.0) for _, path in seeds] == [40.0, 60.0]
    assert Planner._outside_seeds(Planner, None) == []


def test_an_answer_clear_of_the_band_follows_only_the_outside_seeds(two_link, monkeypatch):
    """Where the penalty's answer is clear of the position band but a cheaper refinement
    failed, the barrier search follows that one's path with the position limits held, without
    its own exploration, and the cheaper of the two answers is returned. Here the seed is the
    answer's own path, and the penalty's answer is said to cost twice its cost: the barrier's
    answer, the same optimum, is returned."""
    import riemannian_planner.search.planner as planner_module
    q0, qT = PAPER_TWO_LINK
    planner = Planner(two_link, PlannerSettings(enforce_limits=False))
    plain = planner.plan(PlanRequest(q0=q0, qT=qT, duration=2.0))
    assert 'outside' not in plain.strategy
    calls = []
    plan_constrained = Planner._plan_constrained

    def recorded(self, *a, **k):
        calls.append(k)
        return plan_constrained(self, *a, **k)
    pmp_candidates = Planner._pmp_candidates

    def with_a_failed_one(self, ctx, *a, **k):
        best, cands, direct_cost = pmp_candidates(self, ctx, *a, **k)
        failed = dataclasses.replace(best, strategy='failed', within_limits=False,
                                     solution=dataclasses.replace(best.solution,
                                                                  converged=False))
        path = (lambda t: ctx.motion_at(best.solution, t)[0])
        failed.direct = type('D', (), dict(success=True, cost=0.5 * best.cost,
                                           positions=staticmethod(path)))()
        dearer = dataclasses.replace(best, cost=2.0 * best.cost)
        return dearer, cands + [failed], direct_cost
    monkeypatch.setattr(planner_module.Planner, '_plan_constrained', recorded)
    monkeypatch.setattr(planner_module.Planner, '_pmp_candidates', with_a_failed_one)
    r = planner.plan(PlanRequest(q0=q0, qT=qT, duration=2.0))
    assert len(calls) == 1 and calls[0]['explore'] is False
    assert [name for name, _ in calls[0]['seeds']] == ['failed, outside+positions']
    assert r.converged and r.within_limits and not r.limits_enforced
    assert 'failed, outside+positions' in r.strategy
    assert 'the position limits held by the barrier' in r.message
    assert r.cost == pytest.approx(plain.cost, rel=1e-3)


def test_global_search_beats_the_local_optimum_on_the_paper_ur5(ur5_planner):
    q0, qT = PAPER_UR5
    local = ur5_planner.plan(PlanRequest(q0=q0, qT=qT, duration=2.0, search='local'))
    glob = ur5_planner.plan(PlanRequest(q0=q0, qT=qT, duration=2.0, search='global'))
    assert local.converged and glob.converged
    assert glob.cost <= local.cost
    assert glob.cost < 0.25 * glob.interpolation_cost
    # The figures docs/design.md states (this machine's results; a change of the search that
    # moves them must update the table).
    assert glob.interpolation_cost == pytest.approx(4529.8, rel=1e-4)
    assert local.cost == pytest.approx(1498.6, rel=1e-4)
    assert glob.cost == pytest.approx(681.8, rel=1e-4)
    for r in (local, glob):
        assert r.within_limits
        assert np.all(r.trajectory.q >= ur5_planner.model.lower - 1e-9)
        assert np.all(r.trajectory.q <= ur5_planner.model.upper + 1e-9)


def test_running_minimum_of_the_direct_cost_ignores_failed_solves():
    from riemannian_planner.search.strategies import _lowest
    nan = float('nan')
    assert _lowest(nan, 3.0) == 3.0 and _lowest(3.0, 2.0) == 2.0 and _lowest(2.0, 3.0) == 2.0
    assert _lowest(3.0, nan) == 3.0  # a failed refinement no longer erases a coarse optimum
    assert math.isnan(_lowest(nan, nan))


def test_plans_from_several_threads_equal_the_same_plans_in_turn(two_link):
    import threading
    planner = Planner(two_link, PlannerSettings(enforce_limits=False, threads=2))
    requests = [PlanRequest(q0=[0.2 * k, -0.5], qT=[1.0, -0.2 * k], duration=1.5)
                for k in range(4)]
    alone = [planner.plan(r).cost for r in requests]
    together = [None] * len(requests)

    def plan(k):
        together[k] = planner.plan(requests[k]).cost

    threads = [threading.Thread(target=plan, args=(k,)) for k in range(len(requests))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert together == alone


def test_time_limit_and_invalid_requests(two_link):
    q0, qT = PAPER_TWO_LINK
    p = Planner(two_link, PlannerSettings(enforce_limits=False, time_limit=1e-3))
    with pytest.raises(TimedOut):
        p.plan(PlanRequest(q0=q0, qT=qT, duration=2.0))
    # A caller's deadline that leaves the search less than the limit (the command line's,
    # counted from before the robot's functions were built): the message names the limit
    # asked for and what the search had of it, not a 'time limit of 0 s'.
    p = Planner(two_link, PlannerSettings(enforce_limits=False, time_limit=0.3))
    with pytest.raises(TimedOut, match=r'time limit of 0\.3 s \(0 s of it left when the '
                                       r'search began\)'):
        p.plan(PlanRequest(q0=q0, qT=qT, duration=2.0), deadline=time.monotonic() - 1.0)
    # (a deadline a few milliseconds short of the limit, as the node's always is: no aside)
    assert str(TimedOut(29.995, requested=30.0)) == (
        'no converged solution within the time limit of 30 s (0 iterations); a longer time '
        "limit (time_limit; an exhaustive search's: time_budget) may find one")
    # (a residual is said only when a shooting solve reached one)
    assert '(best residual 0.01, 7 iterations)' in str(TimedOut(30.0, 1e-2, 7))
    p = Planner(two_link)
    with pytest.raises(InvalidRequest, match='duration'):
        p.plan(PlanRequest(q0=q0, qT=qT, duration=-1.0))
    with pytest.raises(InvalidRequest, match='not finite'):
        p.plan(PlanRequest(q0=[np.nan, 0], qT=qT, duration=1.0))
    with pytest.raises(InvalidRequest, match='entries'):
        p.plan(PlanRequest(q0=[0.0], qT=qT, duration=1.0))
    with pytest.raises(NotWithinLimits, match='joint2'):
        p.plan(PlanRequest(q0=[0.0, 7.0], qT=qT, duration=1.0))
    with pytest.raises(InvalidRequest, match='unknown cost'):
        p.plan(PlanRequest(q0=q0, qT=qT, duration=1.0, cost='jerk'))


def _linear_solution(blocks, T, N=40, mixing=0.7):
    """A BVPSolution whose segment Jacobians are those of a linear Hamiltonian system: for
    each of (q, v) a 1-D block x' = p, p' = -k x (k = omega^2 > 0: oscillator, W = sin(omega
    t)/omega, conjugate point at pi/omega; k < 0: W = sinh(lambda t)/lambda, none), seen in
    coordinates rotated by ``mixing`` rad so that no diagonal scaling separates the blocks."""
    import scipy.linalg
    A = np.zeros((4, 4))
    for i, k in enumerate(blocks):
        A[i, 2 + i] = 1.0
        A[2 + i, i] = -k
    c, s = np.cos(mixing), np.sin(mixing)
    R = np.array([[c, -s], [s, c]])
    S = scipy.linalg.block_diag(R, R)
    h = T / N
    Phi = np.tile(S @ scipy.linalg.expm(h * A) @ S.T, (N, 1, 1))
    return BVPSolution(True, np.zeros((N + 1, 4)), np.linspace(0, T, N + 1), 0.0, 1,
                       np.zeros(N), Phi, 'converged')


def test_conjugate_point_test_finds_the_known_conjugate_points():
    # Oscillators of frequencies 1 and 3: det W = sin(t) sin(3t) / 3 changes sign at pi/3.
    assert no_conjugate_point(_linear_solution([1.0, 9.0], T=0.9), 1)
    assert not no_conjugate_point(_linear_solution([1.0, 9.0], T=1.5), 1)
    # Past pi for the slow one too (both factors negative again after 3 sign changes).
    assert not no_conjugate_point(_linear_solution([1.0, 9.0], T=3.3), 1)


def test_conjugate_point_test_is_not_fooled_by_stiffness():
    """A rate-30 hyperbolic block beside a slow oscillator (what friction does to a UR5
    wrist): W(t) spans 25 decades, yet it is regular until the oscillator's pi/omega."""
    sol = _linear_solution([-900.0, 0.25], T=2.0)  # omega = 0.5: first zero at 2 pi
    W = np.eye(4)
    for P in sol.segment_stm:
        W = P @ W
    sv = np.linalg.svd(W[:2, 2:], compute_uv=False)
    # The raw map is numerically singular: its true smallest singular value, sin(1)/0.5 =
    # 1.7, is lost below rounding (the computed one is off by orders of magnitude).
    assert sv[-1] / sv[0] < 1e-13 and abs(sv[-1] - 2 * np.sin(1.0)) > 1.0
    assert no_conjugate_point(sol, 1)
    assert not no_conjugate_point(_linear_solution([-900.0, 4.0], T=2.0), 1)  # pi/2 < 2


def test_six_joint_ur5_converges_and_costs_less_than_crocoddyl(tmp_path, monkeypatch):
    """The full UR5 (its wrist's small inertia makes this the ill-conditioned case): global
    search converges, certified, inside the limits; its effort matches pinocchio's RNEA and is
    not above crocoddyl FDDP's on the same problem (no friction: crocoddyl has none)."""
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), 'bench'))
    from bench_solvers import crocoddyl_solve, effort
    monkeypatch.setenv('RIEMANNIAN_PLANNER_CACHE', str(tmp_path))
    m = RobotModel(bundled_urdf('ur5'), friction=0.0)
    q0 = [0.1, 0.1, np.pi / 2, 0.1, 0.1, 0.1]
    qT = [np.pi / 2, -1.0, 1.0, -0.5, 0.8, 0.3]
    planner = Planner(m, PlannerSettings(enforce_limits=False, compile='sync', samples=2001))
    r = planner.plan(PlanRequest(q0=q0, qT=qT, duration=2.0, search='global'))
    assert r.converged and r.certified and r.within_limits, r.message
    assert r.residual < 1e-10 and r.boundary_error < 1e-8
    tr = r.trajectory
    assert effort(m, tr.q, tr.v, tr.a, tr.t) == pytest.approx(r.cost, rel=1e-3)
    croc = crocoddyl_solve(m, q0, qT, 2.0)
    assert croc['terminal_error'] < 1e-2
    assert r.cost <= croc['cost']
    # Certified means a local minimum: smooth perturbations that vanish with their velocity
    # and acceleration at both ends raise the effort (same quadrature for both).
    t = tr.t
    base = effort(m, tr.q, tr.v, tr.a, t)
    w = np.sin(np.pi * t / 2.0) ** 3
    dw = np.gradient(w, t)
    ddw = np.gradient(dw, t)
    rng = np.random.default_rng(0)
    for _ in range(4):
        d = 0.05 * rng.normal(size=6)
        assert effort(m, tr.q + np.outer(w, d), tr.v + np.outer(dw, d),
                      tr.a + np.outer(ddw, d), t) > base


def test_a_refinement_that_meets_an_earlier_ones_fine_optimum_stops_there(two_link, monkeypatch):
    # The global search refines several coarse optima; a refinement whose fine direct solve
    # arrives where an earlier refinement's did would end at the same candidate, so it stops
    # (and gives none) instead of solving it all again.
    from riemannian_planner.search import strategies
    seen = []
    refine = strategies._Context.refine

    def twice(self, path, strategy, mu, fallback=None):
        first = refine(self, path, strategy, mu, fallback)
        if not seen:
            seen.append((first, refine(self, path, strategy + ' again', mu, fallback)))
        return first
    monkeypatch.setattr(strategies._Context, 'refine', twice)
    planner = Planner(two_link, PlannerSettings(enforce_limits=False))
    result = planner.plan(PlanRequest(q0=[np.pi / 2, -3 * np.pi / 4],
                                      qT=[3 * np.pi / 4, -3 * np.pi / 4], duration=2.0))
    [((cand, _), (again, _))] = seen
    assert cand is not None and cand.solution.converged
    assert again is None
    assert result.converged and result.cost == pytest.approx(29.048, rel=1e-4)
