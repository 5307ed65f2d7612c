"""Every joint type a URDF may hold, and the robot descriptions that must be refused.

The dynamics of each accepted model are checked against pinocchio's (RNEA, CRBA) on the same
URDF; mimic joints against the full model (followers as independent joints) projected through
the coupling; each type is also planned.
"""
import numpy as np
import pinocchio as pin
import pytest

from riemannian_planner.exceptions import ModelError, SingularDynamics, UnsupportedJoint
from riemannian_planner.model import RobotModel
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest
from riemannian_planner.urdf import read_joints

import urdfs

AXES = {'z': '0 0 1', '-y': '0 -1 0', 'unaligned': '0.6 0.8 0', '-2z': '0 0 -2'}
TYPES = ['revolute', 'continuous', 'prismatic']


def _check_against_pinocchio(m, rng):
    data = m.model.createData()
    m.model.gravity.linear = m.gravity
    for _ in range(3):
        q = rng.uniform(-1.0, 1.0, m.n)
        v, a = rng.normal(size=m.n), rng.normal(size=m.n)
        qp, vp, ap = m.to_pinocchio(q), m.to_pinocchio_velocity(v), m.to_pinocchio_velocity(a)
        tau = m.from_pinocchio_velocity(pin.rnea(m.model, data, qp, vp, ap))
        np.testing.assert_allclose(np.array(m.inverse_dynamics(q, v, a)).ravel(), tau,
                                   atol=1e-9)


@pytest.mark.parametrize('jtype', TYPES)
@pytest.mark.parametrize('axis', list(AXES), ids=list(AXES))
def test_joint_types_and_axes_match_pinocchio(jtype, axis, rng):
    m = RobotModel(urdfs.two_joint_arm(jtype, AXES[axis], 'revolute', AXES[axis]))
    assert m.joint_names == ('j1', 'j2')  # the fixed tool joint is folded into l2
    assert m.continuous.tolist() == [jtype == 'continuous', False]
    if jtype == 'continuous':
        assert m.lower[0] == -np.inf and m.upper[0] == np.inf
    _check_against_pinocchio(m, rng)


@pytest.mark.parametrize('jtype', TYPES)
def test_each_joint_type_is_planned(jtype):
    m = RobotModel(urdfs.two_joint_arm(jtype, AXES['unaligned'], 'revolute', '0 -1 0'))
    planner = Planner(m, PlannerSettings(enforce_limits=False, time_limit=60.0))
    r = planner.plan(PlanRequest(q0=[0.0, 0.2], qT=[0.3, -0.4], duration=1.0, search='local'))
    assert r.converged and r.residual < 1e-8
    np.testing.assert_allclose(r.trajectory.q[-1], [0.3, -0.4], atol=1e-6)


def test_continuous_joint_takes_the_short_way_round():
    m = RobotModel(urdfs.two_joint_arm('continuous', '0 0 1'))
    planner = Planner(m, PlannerSettings(enforce_limits=False, time_limit=60.0))
    req = PlanRequest(q0=[3.0, 0.0], qT=[-3.0, 0.0], duration=1.0, search='local')
    r = planner.plan(req)
    # -3 is 2 pi - 6 = 0.283 rad ahead of 3 the short way: the plan ends at 2 pi - 3.
    np.testing.assert_allclose(r.trajectory.q[-1, 0], 2 * np.pi - 3.0, atol=1e-6)
    assert np.ptp(r.trajectory.q[:, 0]) < 0.5
    import dataclasses
    long_way = planner.plan(dataclasses.replace(req, shortest_rotation=False))
    np.testing.assert_allclose(long_way.trajectory.q[-1, 0], -3.0, atol=1e-6)
    assert long_way.cost > 10 * r.cost


def test_mimic_joint_moves_with_its_leader(rng):
    text = urdfs.gripper_arm()
    m = RobotModel(text)
    assert m.joint_names == ('j1', 'j2', 'finger_a_joint')
    assert m.mimic['finger_b_joint'].leader == 'finger_a_joint'
    # The full model with the follower as an independent joint, projected through
    # q_b = -q_a: M = A^T M_full A, tau = A^T tau_full.
    full = pin.buildModelFromXML(text)
    data = full.createData()
    full.gravity.linear = m.gravity
    idx = {full.names[i]: full.idx_vs[i] for i in range(1, full.njoints)}
    A = np.zeros((full.nv, 3))
    for k, name in enumerate(m.joint_names):
        A[idx[name], k] = 1.0
    A[idx['finger_b_joint'], 2] = -1.0
    for _ in range(3):
        q = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0, 0.04)])
        v, a = rng.normal(size=3), rng.normal(size=3)
        qf, vf, af = A @ q, A @ v, A @ a
        np.testing.assert_allclose(np.array(m.inverse_dynamics(q, v, a)).ravel(),
                                   A.T @ pin.rnea(full, data, qf, vf, af), atol=1e-9)
        M = pin.crba(full, data, qf)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(np.array(m.mass_matrix(q)), A.T @ M @ A, atol=1e-9)
    # the follower's range [-0.04, 0] under q_b = -q_a leaves the leader [0, 0.04]
    assert m.lower[2] == pytest.approx(0.0) and m.upper[2] == pytest.approx(0.04)
    with pytest.raises(ModelError, match='mimic joint'):
        RobotModel(text, joints=['j1', 'finger_b_joint'])


def test_mimic_chain_and_cycle():
    text = urdfs.gripper_arm().replace(
        '</robot>', urdfs.link('finger_c', m=0.1) + urdfs.joint(
            'finger_c_joint', 'l2', 'finger_c', 'prismatic', '0 1 0', lower=-0.08, upper=0.08,
            extra='<mimic joint="finger_b_joint" multiplier="2" offset="0.01"/>') + '</robot>')
    mim = read_joints(text)['finger_c_joint'].mimic
    assert (mim.leader, mim.multiplier, mim.offset) == ('finger_a_joint', -2.0, 0.01)
    cycle = text.replace('<mimic joint="finger_a_joint"', '<mimic joint="finger_c_joint"')
    with pytest.raises(ModelError, match='cycle'):
        RobotModel(cycle)


@pytest.mark.parametrize('jtype', ['floating', 'planar'])
def test_floating_and_planar_joints_are_held_at_their_zero_pose(jtype):
    """A mobile base's or a free object's joint (several degrees of freedom) is held at its
    zero pose, as a fixed joint there would be: the same dynamics, the same optimum. (It
    used to refuse the whole robot description, whatever joints were planned.) Naming it as a
    planning or locked joint is refused by name."""
    held, fixed = RobotModel(urdfs.two_joint_arm(jtype)), RobotModel(urdfs.two_joint_arm('fixed'))
    assert held.joint_names == fixed.joint_names == ('j2',)
    assert held.held_at_zero == ('j1',) and fixed.held_at_zero == ()
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, v, a = rng.uniform(-2, 2, (3, 1))
        for m in (held, fixed):
            m.model.gravity.linear = m.gravity
        tau = [pin.rnea(m.model, m.model.createData(), m.to_pinocchio(q),
                        m.to_pinocchio_velocity(v), m.to_pinocchio_velocity(a))
               for m in (held, fixed)]
        np.testing.assert_allclose(tau[0], tau[1], rtol=1e-12, atol=1e-12)
    costs = [Planner(m, PlannerSettings(search='global')).plan(
        PlanRequest([0.1], [0.6], 2.0)).cost for m in (held, fixed)]
    assert costs[0] == pytest.approx(costs[1], rel=1e-9)
    for kw in (dict(joints=['j1', 'j2']), dict(joints=['j2'], locked={'j1': 0.0})):
        with pytest.raises(UnsupportedJoint, match=f"'j1' is a {jtype} joint: it is held at"):
            RobotModel(urdfs.two_joint_arm(jtype), **kw)


BAD = [
    ('nan inertia', dict(l2=dict(iyy='nan')), "inertia of link 'l2' is not finite"),
    ('negative inertia', dict(l2=dict(iyy=-0.5)), "link 'l2'.*not positive semi-definite"),
    ('inf mass', dict(l1=dict(m='inf')), "link 'l1' has mass"),
    ('inverted limits', dict(j2=dict(lower=1.0, upper=-1.0)), "'j2'.*inverted"),
    ('nan limit', dict(j1=dict(lower='nan')), "'j1'.*non-finite position limits"),
    ('negative velocity', dict(j1=dict(velocity=-1.0)), "'j1' has velocity limit"),
    ('nan damping', dict(j2=dict(damping='nan')), "'j2' has damping"),
]


@pytest.mark.parametrize('what,kw,match', BAD, ids=[b[0] for b in BAD])
def test_descriptions_urdfdom_would_twist_are_refused(what, kw, match):
    with pytest.raises(ModelError, match=match):
        RobotModel(urdfs.two_joint_arm(**kw))


def test_nan_inertia_is_what_urdfdom_drops():
    """The defect the XML check exists for: urdfdom drops the link's inertial silently."""
    text = urdfs.two_joint_arm(l2=dict(iyy='nan'))
    full = pin.buildModelFromXML(text)  # urdfdom prints an error and builds a model anyway
    assert np.all(np.isfinite(full.inertias[2].inertia))


def test_zero_masses_beyond_a_joint_are_refused():
    text = urdfs.two_joint_arm(l2=dict(m=0, ixx=0, iyy=0, izz=0)).replace(
        '<mass value="0.2"/>', '<mass value="0"/>').replace(
        'ixx="0.0001" iyy="0.0001" izz="0.0001"', 'ixx="0" iyy="0" izz="0"')
    with pytest.raises(ModelError, match="'j2' moves no mass"):
        RobotModel(text)


def test_mass_matrix_singular_away_from_the_neutral_pose_is_refused():
    text = urdfs.singular_off_neutral()
    full = pin.buildModelFromXML(text)
    M0 = pin.crba(full, full.createData(), pin.neutral(full))
    assert np.linalg.eigvalsh(M0).min() > 1e-3  # the neutral pose alone would pass
    with pytest.raises(ModelError, match=r'singular .* at the configuration .*j2=-?1.57'):
        RobotModel(text)


def test_a_numerical_failure_in_a_plan_is_reported_as_singular_dynamics(monkeypatch):
    m = RobotModel(urdfs.two_joint_arm())
    planner = Planner(m, PlannerSettings(enforce_limits=False))

    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError('SVD did not converge')
    monkeypatch.setattr(planner, '_plan', broken)
    with pytest.raises(SingularDynamics, match='mass matrix is singular.*SVD did not converge'):
        planner.plan(PlanRequest(q0=[0, 0], qT=[0.1, 0.1], duration=1.0))


@pytest.mark.parametrize('n', [7, 12, 20])
def test_serial_chains_up_to_the_joint_budget_are_built(n):
    m = RobotModel(urdfs.serial_chain(n))
    assert m.n == n


@pytest.mark.parametrize('n', [21, 30, 50])
def test_serial_chains_beyond_the_joint_budget_are_refused_at_once(n):
    import time
    t0 = time.monotonic()
    with pytest.raises(ModelError, match=f'{n} planning joints; at most 20'):
        RobotModel(urdfs.serial_chain(n))
    assert time.monotonic() - t0 < 30  # generous: guards against building first
