"""Joint limits held at the requested duration: the constrained optimum, checked by independent
dynamics (pinocchio's RNEA at 1 ms spacing), an independent solver with the limits as hard
constraints (IPOPT), and admissible perturbations (no first-order descent)."""
import math
import time

import numpy as np
import pinocchio as pin
import pytest
import scipy.integrate
import yaml

from riemannian_planner.direct import BSpline
from riemannian_planner.exceptions import LimitsInfeasible, ModelError, UnknownJoint
from riemannian_planner.limits import (limits_of, read_joint_limits_yaml,
                                       relaxed_log_barrier)
from riemannian_planner.model import RobotModel, bundled_urdf
from riemannian_planner.reference.ipopt import DirectSolver
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest

from conftest import PAPER_UR5, UR5_ARM, UR5_WRIST_LOCK, example_robot_data_ur5

T_PAPER = 2.0


def _simpson(y, t):
    """Simpson's rule on the (not evenly spaced: the B-spline's knots are points) samples."""
    return float(scipy.integrate.simpson(y, x=t))


def _torque(model, q, v, a, friction=True):
    """Inverse dynamics by pinocchio's RNEA on the reduced model (+ joint viscous friction)."""
    data = model.model.createData()
    model.model.gravity.linear = model.gravity
    tau = np.array([model.from_pinocchio_velocity(pin.rnea(
        model.model, data, model.to_pinocchio(q[k]), model.to_pinocchio_velocity(v[k]),
        model.to_pinocchio_velocity(a[k]))) for k in range(len(q))])
    return tau + v * model.damping if friction else tau


@pytest.fixture(scope='module')
def ur5_erd():
    """example-robot-data's UR5, joints 1-3 (the issue's robot; its damping is zero)."""
    return RobotModel(example_robot_data_ur5(), joints=UR5_ARM, locked=UR5_WRIST_LOCK)


@pytest.fixture(scope='module')
def limited_planner(ur5_erd):
    # Compiled: the barrier problems' per-point Hessians run an order of magnitude faster.
    return Planner(ur5_erd, PlannerSettings(compile='sync', joint_friction=False))


@pytest.fixture(scope='module')
def paper_limited(limited_planner):
    q0, qT = PAPER_UR5
    samples = int(T_PAPER / 1e-3) + 1  # 1 ms spacing
    return limited_planner.plan(PlanRequest(q0, qT, T_PAPER, samples=samples))


# --- the limits and their reading -------------------------------------------------------------

def test_joint_limits_yaml_narrows_and_refuses_by_name(ur5_erd):
    base = limits_of(ur5_erd)
    data = {'joint_limits': {
        'elbow_joint': {'has_velocity_limits': True, 'max_velocity': 2.0,
                        'has_acceleration_limits': True, 'max_acceleration': 5.0,
                        'has_effort_limits': True, 'max_effort': 100.0},
        'wrist_1_joint': {'has_velocity_limits': True, 'max_velocity': 1.0}}}
    lim = read_joint_limits_yaml(data, base, other_joints=['wrist_1_joint'])
    k = ur5_erd.joint_names.index('elbow_joint')
    assert lim.velocity[k] == 2.0 and lim.acceleration[k] == 5.0 and lim.effort[k] == 100.0
    assert np.isinf(lim.acceleration[0]) and lim.velocity[0] == base.velocity[0]
    wider = {'joint_limits': {'elbow_joint': {'has_velocity_limits': True,
                                              'max_velocity': 10.0}}}
    with pytest.raises(ModelError, match="max_velocity of 'elbow_joint'.*wider"):
        read_joint_limits_yaml(wider, base)
    with pytest.raises(UnknownJoint, match='no_such_joint'):
        read_joint_limits_yaml({'joint_limits': {'no_such_joint': {}}}, base)
    for bad in (-1.0, float('nan'), 'fast'):
        with pytest.raises(ModelError, match="elbow_joint"):
            read_joint_limits_yaml({'joint_limits': {'elbow_joint': {
                'has_effort_limits': True, 'max_effort': bad}}}, base)
    with pytest.raises(ModelError, match='wider'):
        read_joint_limits_yaml({'joint_limits': {'elbow_joint': {
            'has_position_limits': True, 'min_position': -4.0, 'max_position': 1.0}}}, base)


def test_a_file_that_widens_a_joint_not_planned_is_refused(ur5_erd):
    """A MoveIt file lists every joint; one that widens the URDF of a wrist joint the 3-joint
    arm does not plan was accepted (only its values' form was checked): the file is wrong for
    the robot whichever joints are planned. Narrowing it stays accepted (and changes
    nothing planned)."""
    from riemannian_planner.limits import load_joint_limits
    spec = ur5_erd.joint_specs['wrist_3_joint']
    assert 'wrist_3_joint' not in ur5_erd.joint_names and np.isfinite(spec.velocity)

    def text(**entry):
        return yaml.safe_dump({'joint_limits': {'wrist_3_joint': entry}})
    base = limits_of(ur5_erd)
    narrowed = load_joint_limits(
        ur5_erd, text=text(has_velocity_limits=True, max_velocity=0.5 * spec.velocity))
    assert np.array_equal(narrowed.velocity, base.velocity)
    for entry, what in ((dict(has_velocity_limits=True, max_velocity=2 * spec.velocity),
                         "max_velocity of 'wrist_3_joint'.*wider than the URDF"),
                        (dict(has_effort_limits=True, max_effort=2 * spec.effort),
                         "max_effort of 'wrist_3_joint'.*wider than the URDF"),
                        (dict(has_position_limits=True, min_position=spec.lower - 1.0),
                         "position limits.*'wrist_3_joint' are wider than the URDF"),
                        (dict(has_position_limits=True, min_position=0.5, max_position=-0.5),
                         "'wrist_3_joint': min_position 0.5 is not below max_position")):
        with pytest.raises(ModelError, match=what):
            load_joint_limits(ur5_erd, text=text(**entry))
    # (a flag that is off leaves its value unread, as for the planned joints)
    load_joint_limits(ur5_erd, text=text(has_velocity_limits=False,
                                         max_velocity=2 * spec.velocity))


def test_moveits_scaling_factors_scale_the_velocity_and_acceleration_limits(ur5_erd):
    """MoveIt Setup Assistant writes default_velocity_scaling_factor: 0.1 (and the
    acceleration's): a MoveIt user expects a tenth of the speed (accepted and ignored, they
    gave the full one). They scale every velocity limit, and the acceleration limits the file
    gives, after its own narrowing; effort and position limits stay."""
    base = limits_of(ur5_erd)
    k = ur5_erd.joint_names.index('elbow_joint')
    data = {'default_velocity_scaling_factor': 0.1, 'default_acceleration_scaling_factor': 0.5,
            'joint_limits': {'elbow_joint': {'has_velocity_limits': True, 'max_velocity': 2.0,
                                             'has_acceleration_limits': True,
                                             'max_acceleration': 5.0}}}
    lim = read_joint_limits_yaml(data, base)
    expected = np.array(base.velocity, float) * 0.1
    expected[k] = 0.2
    assert np.allclose(lim.velocity, expected, rtol=1e-15)
    assert lim.acceleration[k] == 2.5 and np.isinf(lim.acceleration[0])
    assert np.array_equal(lim.effort, base.effort) and np.array_equal(lim.upper, base.upper)
    plain = read_joint_limits_yaml({'joint_limits': {}}, base)
    assert np.array_equal(plain.velocity, base.velocity)


@pytest.mark.parametrize('data, match', [
    # a flag that is a string (it used to hold the limit), on a planned joint and another
    ({'joint_limits': {'elbow_joint': {'has_velocity_limits': 'false', 'max_velocity': 0.01}}},
     "has_velocity_limits of 'elbow_joint' must be true or false"),
    ({'joint_limits': {'wrist_1_joint': {'has_position_limits': 'yes'}}},
     "has_position_limits of 'wrist_1_joint'"),
    # a non-finite value on a joint not planned, and on a key the planner ignores
    ({'joint_limits': {'wrist_1_joint': {'has_position_limits': True,
                                         'min_position': float('nan'), 'max_position': 2.0}}},
     "min_position of 'wrist_1_joint' is not finite"),
    ({'joint_limits': {'elbow_joint': {'has_jerk_limits': True, 'max_jerk': float('nan')}}},
     "max_jerk of 'elbow_joint' is not finite"),
    # MoveIt's scaling factors: in (0, 1]
    ({'default_velocity_scaling_factor': float('nan'), 'joint_limits': {}},
     'default_velocity_scaling_factor'),
    ({'default_acceleration_scaling_factor': -5, 'joint_limits': {}},
     r'default_acceleration_scaling_factor must be in \(0, 1\]'),
])
def test_joint_limits_yaml_refuses_malformed_flags_and_values(ur5_erd, data, match):
    """Found by a hostile-user pass: each of these started the node."""
    with pytest.raises(ModelError, match=match):
        read_joint_limits_yaml(data, limits_of(ur5_erd), other_joints=['wrist_1_joint'])


def test_joint_limits_yaml_refuses_a_locked_joint_outside_its_position_limits(ur5_erd):
    data = {'joint_limits': {'wrist_1_joint': {'has_position_limits': True,
                                               'min_position': 1.0, 'max_position': 2.0}}}
    with pytest.raises(ModelError, match="'wrist_1_joint' is locked at 0.1, outside"):
        read_joint_limits_yaml(data, limits_of(ur5_erd), other_joints=['wrist_1_joint'],
                               locked={'wrist_1_joint': 0.1})
    read_joint_limits_yaml(data, limits_of(ur5_erd), other_joints=['wrist_1_joint'],
                           locked={'wrist_1_joint': 1.5})


def test_relaxed_barrier_is_twice_continuously_differentiable():
    import casadi as ca
    g, delta = ca.SX.sym('g'), 0.1
    b = relaxed_log_barrier(g, delta)
    f = ca.Function('b', [g], [b, ca.gradient(b, g), ca.hessian(b, g)[0]])
    below = [float(x) for x in f(delta - 1e-9)]
    above = [float(x) for x in f(delta + 1e-9)]
    np.testing.assert_allclose(below, above, rtol=1e-6)
    np.testing.assert_allclose(above, [-math.log(delta), -1 / delta, 1 / delta ** 2], rtol=1e-6)
    # Finite outside (an infeasible path has a cost); numpy and CasADi agree.
    xs = np.array([-1.0, 0.0, 0.05, 0.5, 2.0])
    np.testing.assert_allclose(relaxed_log_barrier(xs, delta),
                               [float(f(x)[0]) for x in xs], rtol=1e-12)
    assert np.all(np.isfinite(relaxed_log_barrier(xs, delta)))


# --- the constrained optimum ------------------------------------------------------------------

def test_every_sample_holds_every_limit_by_independent_dynamics(paper_limited, ur5_erd):
    r, m = paper_limited, ur5_erd
    tr = r.trajectory
    assert r.converged and r.limits_enforced and r.certified
    assert np.max(np.diff(tr.t)) <= 1e-3 + 1e-12
    q0, qT = PAPER_UR5
    np.testing.assert_allclose(tr.q[[0, -1]], [q0, qT], atol=1e-9)
    np.testing.assert_allclose(tr.v[[0, -1]], 0.0, atol=1e-9)
    tau = _torque(m, tr.q, tr.v, tr.a, friction=False)
    np.testing.assert_allclose(tau, tr.tau, atol=1e-8 * 150)
    tol = 1e-9
    assert np.all(tr.q >= m.lower - tol * (m.upper - m.lower))
    assert np.all(tr.q <= m.upper + tol * (m.upper - m.lower))
    assert np.all(np.abs(tr.v) <= m.velocity_limit * (1 + tol))
    assert np.all(np.abs(tau) <= m.effort_limit * (1 + tol))
    # The unconstrained optimum broke the velocity limit 4.4 times: this one rides on it.
    assert np.max(np.abs(tr.v) / m.velocity_limit) > 0.999
    # The reported cost, recomputed.
    effort = _simpson(np.sum(tau ** 2, axis=1), tr.t)
    assert abs(effort - r.cost) <= 1e-6 * r.cost
    assert abs(tr.cost[-1] - r.cost) <= 1e-6 * r.cost


def test_active_constraints_are_reported_with_their_intervals(paper_limited, ur5_erd):
    r = paper_limited
    assert r.active_constraints, 'the unconstrained optimum exceeds the velocity limit'
    tr = r.trajectory
    for a in r.active_constraints:
        assert a['joint'] in ur5_erd.joint_names and a['kind'] in (
            'position', 'velocity', 'acceleration', 'effort')
        k = ur5_erd.joint_names.index(a['joint'])
        for t0, t1 in a['intervals']:
            assert 0.0 <= t0 <= t1 <= T_PAPER
            inside = (tr.t >= t0) & (tr.t <= t1)
            if a['kind'] == 'velocity':
                assert np.all(np.abs(tr.v[inside, k]) >= ur5_erd.velocity_limit[k] * (1 - 2e-3))


def test_cost_agrees_with_an_independent_solver_with_hard_limits(paper_limited, limited_planner,
                                                                 ur5_erd):
    """IPOPT on another transcription (50 control points, the limits as hard constraints at
    500 times), started from the answer: within 0.5 %, and not lower by more than that."""
    r = paper_limited
    system = limited_planner.problem('torque').system
    K = 50
    ref = DirectSolver(system, control_points=K, limits=limits_of(ur5_erd),
                       constraint_points=10 * K, tol=1e-10)
    q0, qT = PAPER_UR5
    start, goal = np.concatenate([q0, np.zeros(3)]), np.concatenate([qT, np.zeros(3)])
    guess = BSpline(K, T_PAPER).fit(r.trajectory.t, r.trajectory.q)
    d = ref.solve(start, goal, T_PAPER, guess=guess, limits=False)
    assert d.success, d.status
    assert abs(d.cost - r.cost) <= 5e-3 * d.cost
    assert r.cost <= d.cost * (1 + 5e-3)


def test_no_admissible_smooth_perturbation_lowers_the_cost(paper_limited, ur5_erd):
    """Perturbations q + eps b(t) e_j with b vanishing with its slope at both ends; those that
    keep every 1 ms sample inside every limit lower the cost by less than 1e-5 relative."""
    r, m = paper_limited, ur5_erd
    tr = r.trajectory
    t, T = tr.t, T_PAPER

    def effort(q, v, a):
        tau = _torque(m, q, v, a, friction=False)
        inside = (np.all(np.abs(v) <= m.velocity_limit * (1 + 1e-9))
                  and np.all(np.abs(tau) <= m.effort_limit * (1 + 1e-9))
                  and np.all(q >= m.lower) and np.all(q <= m.upper))
        return _simpson(np.sum(tau ** 2, axis=1), t), inside

    J0, inside0 = effort(tr.q, tr.v, tr.a)
    assert inside0
    admissible = 0
    for (k, j, eps), (q, v, a) in smooth_perturbations(tr, T, (1, 2, 3, 5)):
        J, inside = effort(q, v, a)
        if inside:
            admissible += 1
            assert J >= J0 * (1 - 1e-5), (k, j, eps, (J - J0) / J0)
    assert admissible > 0


def smooth_perturbations(tr, T, hums, steps=(1e-3, -1e-3, 1e-4, -1e-4)):
    """((k, j, eps), (q, v, a)) of q + eps b(t) e_j for each number of humps k in ``hums``,
    joint j and step eps, with b = sin(k w t)^2 sin(w t)^2, w = pi / T: zero with its slope at
    t = 0 and T (the boundary states stay as they are)."""
    t, w = tr.t, np.pi / T
    for k in hums:
        s1, c1 = np.sin(k * w * t), np.cos(k * w * t)
        s2, c2 = np.sin(w * t), np.cos(w * t)
        b = s1 ** 2 * s2 ** 2
        db = 2 * k * w * s1 * c1 * s2 ** 2 + 2 * w * s1 ** 2 * s2 * c2
        d2b = (2 * (k * w) ** 2 * (c1 ** 2 - s1 ** 2) * s2 ** 2
               + 8 * k * w ** 2 * s1 * c1 * s2 * c2
               + 2 * w ** 2 * s1 ** 2 * (c2 ** 2 - s2 ** 2))
        for j in range(tr.q.shape[1]):
            for eps in steps:
                dq = np.zeros_like(tr.q)
                dq[:, j] = 1.0
                yield (k, j, eps), (tr.q + eps * b[:, None] * dq, tr.v + eps * db[:, None] * dq,
                                    tr.a + eps * d2b[:, None] * dq)


def test_infeasible_duration_names_the_binding_limit(limited_planner, ur5_erd):
    """Just above the velocity bound (0.467 s: no proof of infeasibility), the search finds
    none and names the limit that binds."""
    q0, qT = PAPER_UR5
    bound = np.max(np.abs(qT - q0) / ur5_erd.velocity_limit)
    with pytest.raises(LimitsInfeasible) as info:
        limited_planner.plan(PlanRequest(q0, qT, 1.01 * bound))
    e = info.value
    assert e.kind in ('velocity', 'effort') and e.joint in UR5_ARM and e.excess > 0
    assert e.joint in str(e) and e.kind in str(e)
    assert not e.proof and e.iterations > 0 and 'the optimum found closest' in str(e)


def test_a_duration_below_a_joints_travel_time_is_refused_at_once_with_its_proof(
        limited_planner, ur5_erd):
    """No motion of the shoulder pan's 1.47 rad in less than 1.47 / 3.15 s holds its velocity
    limit: refused before any search, the proof in the message; the request's shortest
    feasible duration is searched from there (riemannian_planner.search.request.solve)."""
    from riemannian_planner.search.request import solve
    q0, qT = PAPER_UR5
    travel = np.abs(qT - q0) / ur5_erd.velocity_limit
    bound, k = float(travel.max()), int(np.argmax(travel))
    t0 = time.monotonic()
    with pytest.raises(LimitsInfeasible) as info:
        limited_planner.plan(PlanRequest(q0, qT, 0.9 * bound))
    e = info.value
    assert time.monotonic() - t0 < 1.0 and e.iterations == 0
    assert (e.joint, e.kind) == (UR5_ARM[k], 'velocity')
    assert e.excess == pytest.approx(1 / 0.9 - 1)
    assert f'take at least {bound:.4g} s' in str(e) and 'can hold' in str(e)
    zero = np.zeros(3)
    with pytest.raises(LimitsInfeasible) as info:
        solve(limited_planner, q0, zero, qT, zero, 0.9 * bound, default_duration=2.0,
              duration_tolerance=0.05)
    e = info.value
    assert e.proof and bound < e.shortest_feasible <= 0.56, str(e)


def test_opting_out_gives_the_unconstrained_optimum(limited_planner, ur5_erd):
    q0, qT = PAPER_UR5
    r = limited_planner.plan(PlanRequest(q0, qT, T_PAPER, enforce_limits=False))
    assert not r.limits_enforced and r.certified
    assert np.max(np.abs(r.trajectory.v) / ur5_erd.velocity_limit) > 2.0


def test_inactive_limits_give_the_pmp_solution(ur5_erd):
    """Without gravity a short, slow motion rides on no limit: the answer is the PMP solution
    by multiple shooting, as without limits. (Under gravity even short motions are cheapest
    swinging the arm, on its velocity limits.)"""
    planner = Planner(ur5_erd, PlannerSettings(gravity=False, joint_friction=False))
    q0 = np.array(PAPER_UR5[0])
    qT = q0 + np.array([0.2, -0.1, 0.1])
    r = planner.plan(PlanRequest(q0, qT, 1.5))
    assert r.limits_enforced and not r.active_constraints
    assert r.residual < 1e-9 and r.certified and 'newton' in r.strategy
    unconstrained = planner.plan(PlanRequest(q0, qT, 1.5, enforce_limits=False))
    assert abs(r.cost - unconstrained.cost) <= 1e-6 * unconstrained.cost


def test_duration_zero_is_the_shortest_feasible_and_can_be_stretched(limited_planner):
    """The paper's request with duration 0: at most toppra's 0.528 s for the straight path plus
    5 % (issue #13), every limit held; a duration scale stretches it."""
    from riemannian_planner.search.request import solve
    q0, qT = PAPER_UR5
    zero = np.zeros(3)
    t0 = time.monotonic()
    r = solve(limited_planner, q0, zero, qT, zero, 0.0, default_duration=2.0,
              duration_tolerance=0.05)
    assert time.monotonic() - t0 < limited_planner.settings.time_limit + 1.0
    assert r.limits_enforced and 0.467 < r.duration <= 0.56, r.duration
    assert 'shortest duration holding every limit' in r.message
    s = solve(limited_planner, q0, zero, qT, zero, 0.0, default_duration=2.0,
              duration_tolerance=0.05, duration_scale=1.5)
    assert abs(s.duration - 1.5 * r.duration) < 1e-9 and 'stretched 1.5 times' in s.message
    assert s.limits_enforced


def test_the_acceleration_bound_proves_a_rest_to_rest_request_infeasible(ur5_erd):
    """From rest to rest under |a| <= a_max a joint needs 2 sqrt(|dq| / a_max); with a start
    velocity that bound does not hold, and nothing is proved."""
    import dataclasses
    from riemannian_planner.search.duration import proven_infeasible
    q0, qT = PAPER_UR5
    limits = dataclasses.replace(limits_of(ur5_erd), acceleration=np.full(3, 1.0))
    rest = np.zeros(3)
    need = 2 * np.sqrt(np.abs(qT - q0).max() / 1.0)
    e = proven_infeasible(limits, np.r_[q0, rest], np.r_[qT, rest], 0.95 * need)
    assert e is not None and (e.joint, e.kind) == ('shoulder_pan_joint', 'acceleration')
    assert e.excess == pytest.approx(1 / 0.95 ** 2 - 1)
    assert proven_infeasible(limits, np.r_[q0, rest], np.r_[qT, rest], 1.01 * need) is None
    moving = np.r_[q0, 0.1, 0.0, 0.0]
    assert proven_infeasible(limits, moving, np.r_[qT, rest], 0.95 * need) is None
    # A joint that does not move proves nothing, whatever its limits (0 / 0 is no bound).
    still = dataclasses.replace(limits, velocity=np.array([3.15, 3.15, 0.0]),
                                acceleration=np.array([1.0, 1.0, 0.0]))
    goal = np.r_[qT[:2], q0[2], rest]
    e = proven_infeasible(still, np.r_[q0, rest], goal, 0.95 * need)
    assert e is not None and e.joint == 'shoulder_pan_joint'


def test_a_joint_limits_file_that_is_no_regular_file_or_too_large_is_refused(ur5_erd, tmp_path):
    """A FIFO held the node's parameter service until someone wrote to it (a hostile-user
    run); /dev/zero would never end: refused, naming the file."""
    import os
    from riemannian_planner.limits import MAX_LIMITS_BYTES, load_joint_limits
    fifo = tmp_path / 'fifo.yaml'
    os.mkfifo(fifo)
    t0 = time.monotonic()
    with pytest.raises(ModelError, match='not a regular file'):
        load_joint_limits(ur5_erd, str(fifo))
    with pytest.raises(ModelError, match='not a regular file'):
        load_joint_limits(ur5_erd, '/dev/zero')
    assert time.monotonic() - t0 < 1.0
    big = tmp_path / 'big.yaml'
    big.write_text(' ' * (MAX_LIMITS_BYTES + 1))
    with pytest.raises(ModelError, match='more than'):
        load_joint_limits(ur5_erd, str(big))
    binary = tmp_path / 'binary.yaml'
    binary.write_bytes(b'\xff\xfe joint_limits')
    with pytest.raises(ModelError, match='not UTF-8'):
        load_joint_limits(ur5_erd, str(binary))
    good = tmp_path / 'good.yaml'
    good.write_text('joint_limits:\n  elbow_joint:\n    has_velocity_limits: true\n'
                    '    max_velocity: 1.0\n')
    assert load_joint_limits(ur5_erd, str(good)).velocity[2] == 1.0


class _CutAfter:
    """A planner whose ``plan`` runs out of time at its ``attempts``-th call (a time limit
    that cuts a duration search short, without timing anything)."""

    def __init__(self, planner, attempts):
        self.planner, self.attempts, self.calls = planner, attempts, []

    def __getattr__(self, name):
        return getattr(self.planner, name)

    def plan(self, request, *args, **kw):
        from riemannian_planner.exceptions import TimedOut
        self.calls.append(request.duration)
        if len(self.calls) >= self.attempts:
            raise TimedOut(1.0)
        return self.planner.plan(request, *args, **kw)


def test_a_duration_search_cut_short_after_a_feasible_plan_returns_it(limited_planner):
    """The paper's request: the first attempt (1.25 times the velocity bound) is feasible;
    the time runs out in the bisection. The answer is that plan, which holds every limit, its
    message says so (a topic goal got no trajectory at all: a hostile-user run); with a
    duration scale, whose stretched plan is not known, it is still a time-out."""
    from riemannian_planner.exceptions import DurationSearchTimedOut
    from riemannian_planner.search.duration import plan_shortest
    q0, qT = PAPER_UR5
    request = PlanRequest(q0, qT, 2.0)
    cut = _CutAfter(limited_planner, attempts=3)
    t0 = time.monotonic()
    r = plan_shortest(cut, request, 2.0)
    took = time.monotonic() - t0
    assert len(cut.calls) == 3 and r.duration == min(cut.calls[:2])
    # its solve time is the whole search's, its two plans' (it used to be the last one's)
    assert 0.9 * took <= r.solve_time <= took
    assert r.limits_enforced and 'cut the duration search short' in r.message
    with pytest.raises(DurationSearchTimedOut) as info:
        plan_shortest(_CutAfter(limited_planner, attempts=3), request, 2.0, scale=1.5)
    assert info.value.best_duration == r.duration
    with pytest.raises(DurationSearchTimedOut) as info:
        plan_shortest(_CutAfter(limited_planner, attempts=1), request, 2.0)
    assert info.value.best_duration is None


def test_duration_zero_from_a_state_to_itself_plans_the_default_duration(limited_planner):
    """Nothing to move: the default duration at once (it bisected down to 2 ms before)."""
    from riemannian_planner.search.request import solve
    q0 = PAPER_UR5[0]
    zero = np.zeros(3)
    counted = _CutAfter(limited_planner, attempts=100)
    r = solve(counted, q0, zero, q0, zero, 0.0, default_duration=1.5, duration_tolerance=0.05)
    assert r.duration == 1.5 and r.limits_enforced and 'same state' in r.message
    assert counted.calls == [1.5]   # one plan
    # (Under gravity the cheapest way back to the start is a swing, not standing still.)
    assert np.abs(r.trajectory.q[[0, -1]] - q0).max() < 1e-9


def test_a_request_no_duration_can_make_feasible_is_proved_so_at_any_duration():
    """A velocity limit of 1e-300 rad/s (positive, so accepted): at 2 s, LIMITS_INFEASIBLE
    with its proof and 'no duration up to the longest planned' (it used to add 'no feasible
    duration was found in the time limit', where none was searched); at duration 0 the same
    error (it used to be a FAILURE, 'no duration up to 600 s holds the joint limits')."""
    import dataclasses
    from riemannian_planner.model import bundled_urdf
    from riemannian_planner.search.request import solve
    model = RobotModel(bundled_urdf('two_link'))
    base = limits_of(model)
    tiny = dataclasses.replace(base, velocity=np.array([1e-300, base.velocity[1]]))
    planner = Planner(model, PlannerSettings(), tiny)
    for duration in (2.0, 0.0):
        t0 = time.monotonic()
        with pytest.raises(LimitsInfeasible, match='no duration up to the longest planned, '
                                                   '600 s, can hold') as info:
            solve(planner, [0.0, 0.0], [0.0, 0.0], [1.0, 0.5], [0.0, 0.0], duration,
                  default_duration=2.0, duration_tolerance=0.05)
        assert info.value.joint == 'joint1' and info.value.kind == 'velocity'
        assert info.value.proof and 'in the time limit' not in str(info.value)
        # (at duration 0, no 'trajectory of 600 s': the request named no duration)
        assert ('trajectory of 2 s' in str(info.value)) == (duration == 2.0)
        assert str(info.value).count('600 s') == 1
        assert time.monotonic() - t0 < 5.0   # proved, not searched


def test_a_duration_search_without_limits_answers_a_collision_at_once(limited_planner):
    """Without the limits the optimisation knows no obstacle: a collision is the answer, not
    an infeasible duration (a duration search doubled its duration to 600 s). With them, a
    duration the final check refuses is one more infeasible duration."""
    import dataclasses
    from riemannian_planner.collision import Contact
    from riemannian_planner.exceptions import CollisionFound, SolverFailed
    from riemannian_planner.search.duration import plan_shortest

    class Colliding(_CutAfter):
        def plan(self, request, *args, **kw):
            self.calls.append(request.duration)
            raise CollisionFound(Contact('link', 'box', -0.01, 0.5), 0.01)
    q0, qT = PAPER_UR5
    off = Colliding(limited_planner, attempts=0)
    off.settings = dataclasses.replace(limited_planner.settings, enforce_limits=False)
    with pytest.raises(CollisionFound):
        plan_shortest(off, PlanRequest(q0, qT, 2.0), 2.0)
    assert len(off.calls) == 1
    on = Colliding(limited_planner, attempts=0)
    with pytest.raises(SolverFailed) as info:
        plan_shortest(on, PlanRequest(q0, qT, 2.0), 2.0)
    assert not isinstance(info.value, CollisionFound) and len(on.calls) > 1


def test_a_zero_urdf_velocity_or_effort_is_no_limit_and_the_answer_says_so(tmp_path):
    # A URDF's velocity="0" effort="0" is no limit (as MoveIt reads it); an answer that said
    # 'every limit held' while joint2 reached 252 rad/s hid that (a hostile user's finding).
    text = open(bundled_urdf('two_link')).read()
    first = text.index('effort="100.0" velocity="10.0"')
    second = text.index('effort="100.0" velocity="10.0"', first + 1)
    text = text[:second] + 'effort="0" velocity="0"' + text[second + 30:]
    path = tmp_path / 'zero.urdf'
    path.write_text(text)
    model = RobotModel(str(path))
    limits = limits_of(model)
    assert np.isinf(limits.velocity[1]) and np.isinf(limits.effort[1])
    assert np.isfinite(limits.velocity[0]) and np.isfinite(limits.effort[0])
    assert limits.unlimited() == 'no velocity limit on joint2 and no effort limit on joint2'
    assert limits_of(RobotModel(bundled_urdf('two_link'))).unlimited() == ''
    r = Planner(model, PlannerSettings(search='local')).plan(
        PlanRequest([1.0, -1.5], [0.5, -1.0], 2.0))
    assert 'no velocity limit on joint2 and no effort limit on joint2' in r.message, r.message
    assert 'the URDF gives none or 0' in r.message
    # The unconstrained mode holds no velocity or effort limit: nothing to say there.
    r = Planner(model, PlannerSettings(search='local', enforce_limits=False)).plan(
        PlanRequest([1.0, -1.5], [0.5, -1.0], 2.0))
    assert 'no velocity limit' not in r.message
