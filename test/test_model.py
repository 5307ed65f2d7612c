"""Symbolic dynamics against pinocchio's, on the project's URDFs and a third-party one."""
import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from riemannian_planner.exceptions import ModelError, UnknownJoint, UnsupportedJoint
from riemannian_planner.model import FrameDrag, RobotModel, bundled_urdf

from conftest import UR5_ARM, UR5_WRIST_LOCK, example_robot_data_ur5


def _models():
    return [
        ('two_link', lambda: RobotModel(bundled_urdf('two_link'))),
        ('ur5', lambda: RobotModel(bundled_urdf('ur5'))),
        ('ur5_arm_locked', lambda: RobotModel(bundled_urdf('ur5'), joints=UR5_ARM,
                                              locked=UR5_WRIST_LOCK)),
        ('ur5_reordered', lambda: RobotModel(bundled_urdf('ur5'),
                                             joints=['elbow_joint', 'shoulder_pan_joint',
                                                     'wrist_2_joint'],
                                             locked={'shoulder_lift_joint': -0.4})),
        ('erd_ur5', lambda: RobotModel(example_robot_data_ur5())),
    ]


@pytest.mark.parametrize('name,make', _models(), ids=[m[0] for m in _models()])
def test_dynamics_match_pinocchio(name, make, rng):
    m = make()
    data = m.model.createData()
    m.model.gravity.linear = m.gravity
    perm = [m.model.idx_vs[i] for i in m._order]
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, m.n)
        v, a = rng.normal(size=m.n), rng.normal(size=m.n)
        qp, vp, ap = m.to_pinocchio(q), m.to_pinocchio_velocity(v), m.to_pinocchio_velocity(a)
        tau = m.from_pinocchio_velocity(pin.rnea(m.model, data, qp, vp, ap))
        np.testing.assert_allclose(np.array(m.inverse_dynamics(q, v, a)).ravel(), tau,
                                   atol=1e-9, rtol=0)
        M = pin.crba(m.model, data, qp)
        M = np.triu(M) + np.triu(M, 1).T
        np.testing.assert_allclose(np.array(m.mass_matrix(q)), M[np.ix_(perm, perm)], atol=1e-9)
        g = m.from_pinocchio_velocity(pin.computeGeneralizedGravity(m.model, data, qp))
        np.testing.assert_allclose(np.array(m.gravity_torque(q)).ravel(), g, atol=1e-9)
        # grad V (by AD of the potential energy) is the gravity torque.
        qs = ca.SX.sym('q', m.n)
        grad_V = ca.Function('g', [qs], [ca.gradient(m.potential(qs), qs)])
        np.testing.assert_allclose(np.array(grad_V(q)).ravel(), g, atol=1e-9)
        # Coriolis + gravity = bias.
        b = np.array(m.bias(q, v)).ravel()
        np.testing.assert_allclose(np.array(m.coriolis(q, v)).ravel() + g, b, atol=1e-9)


def test_two_link_mass_matrix_closed_form(two_link, rng):
    # Uniform rods, m = l = 1: M11 = 5/3 + cos q2, M12 = 1/3 + cos(q2)/2, M22 = 1/3.
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 2)
        c = np.cos(q[1])
        expected = np.array([[5 / 3 + c, 1 / 3 + c / 2], [1 / 3 + c / 2, 1 / 3]])
        np.testing.assert_allclose(np.array(two_link.mass_matrix(q)), expected, atol=1e-5)
    # (atol 1e-5: the URDF gives the rods a tiny 1e-6 axial inertia.)


def test_frame_drag_is_pulled_back_euclidean_metric(rng):
    m = RobotModel(bundled_urdf('ur5'), frame_drag=FrameDrag('tool0', 3.0, 0.5))
    data = m.model.createData()
    fid = m.model.getFrameId('tool0')
    for _ in range(3):
        q = rng.uniform(-np.pi, np.pi, m.n)
        J = pin.computeFrameJacobian(m.model, data, m.to_pinocchio(q), fid, pin.LOCAL)
        expected = 3.0 * J[:3].T @ J[:3] + 0.5 * J[3:].T @ J[3:] + np.diag(m.damping)
        np.testing.assert_allclose(np.array(m.drag_tensor(q)), expected, atol=1e-9)


def test_friction_and_limit_overrides():
    m = RobotModel(bundled_urdf('ur5'), joints=UR5_ARM, locked=UR5_WRIST_LOCK,
                   friction={'elbow_joint': 0.25}, limits={'shoulder_lift_joint': (-3.0, 0.0)})
    assert m.damping.tolist() == [2.0, 2.0, 0.25]  # URDF damping, one override
    assert m.lower[1] == -3.0 and m.upper[1] == 0.0
    assert m.locked == UR5_WRIST_LOCK


def test_errors_name_the_problem(tmp_path):
    with pytest.raises(UnknownJoint, match='no_such_joint'):
        RobotModel(bundled_urdf('ur5'), joints=['no_such_joint'])
    with pytest.raises(ModelError, match='not found'):
        RobotModel(str(tmp_path / 'missing.urdf'))
    with pytest.raises(ModelError, match='both planned and locked'):
        RobotModel(bundled_urdf('ur5'), joints=UR5_ARM, locked={'elbow_joint': 0.0})
    with pytest.raises(ModelError, match='limits'):
        RobotModel(bundled_urdf('ur5'), limits={'elbow_joint': (1.0, -1.0)})
    planar = open(bundled_urdf('two_link')).read().replace('type="revolute"', 'type="planar"', 1)
    with pytest.raises(UnsupportedJoint, match="'joint1' is a planar joint: it is held"):
        RobotModel(planar, joints=['joint1', 'joint2'])
    spherical = planar.replace('type="planar"', 'type="spherical"', 1)
    with pytest.raises(UnsupportedJoint, match="'joint1' has unsupported type spherical"):
        RobotModel(spherical)
    with pytest.raises(ModelError, match='no child link'):
        RobotModel('<robot name="x"><link name="a"/><joint name="j" type="revolute">'
                   '</joint></robot>')
    with pytest.raises(ModelError, match='pinocchio cannot parse'):
        RobotModel('<robot name="x"><link name="a"/><joint name="j" type="revolute">'
                   '<parent link="a"/><child link="missing"/></joint></robot>')
