"""Hostile input: arbitrary request contents and malformed or hostile robot descriptions."""
import os
import re
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from sensor_msgs.msg import JointState

from riemannian_planner.ros.conversions import joint_state_to_vectors
from riemannian_planner.exceptions import InvalidRequest, ModelError
from riemannian_planner.model import RobotModel, bundled_urdf
from riemannian_planner.search import PlanRequest

NAMES = ['joint1', 'joint2']
floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e300, 1e300))
names = st.lists(st.one_of(st.sampled_from(NAMES + ['tip_joint', 'x', '']), st.text(max_size=5)),
                 max_size=4)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(names=names, pos=st.lists(floats, max_size=5), vel=st.lists(floats, max_size=5))
def test_joint_state_conversion_never_raises_anything_else(two_link, names, pos, vel):
    msg = JointState(name=names, position=pos, velocity=vel)
    try:
        q, v = joint_state_to_vectors(msg, two_link, 'start')
    except InvalidRequest as exc:
        assert exc.field == 'start' and str(exc)
        return
    assert q.shape == (2,) and v.shape == (2,)
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(v))
    assert sorted(set(names)) == sorted(names) and set(NAMES) <= set(names)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(q0=st.lists(floats, max_size=3), qT=st.lists(floats, max_size=3),
       T=st.one_of(floats, st.integers(-5, 5)),
       cost=st.one_of(st.sampled_from(['', 'torque', 'euclidean', 'jerk']), st.text(max_size=4)),
       search=st.one_of(st.sampled_from(['', 'global', 'local']), st.text(max_size=4)))
def test_request_validation_never_raises_anything_else(two_link_planner, q0, qT, T, cost,
                                                       search):
    req = PlanRequest(q0=q0, qT=qT, duration=T, cost=cost or None, search=search or None)
    try:
        checked = two_link_planner.validate(req)
        start, goal, T2 = checked.start, checked.goal, checked.duration
    except InvalidRequest as exc:
        assert str(exc)
        return
    assert np.all(np.isfinite(start)) and np.all(np.isfinite(goal)) and 1e-3 <= T2 <= 600


TWO_LINK = open(bundled_urdf('two_link')).read()
BAD_URDFS = [
    ('xml bomb', '<?xml version="1.0"?><!DOCTYPE lolz [<!ENTITY lol "lol">'
     '<!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">]>'
     '<robot name="x"><link name="&lol2;"/></robot>', 'DOCTYPE'),
    ('external entity', '<?xml version="1.0"?><!DOCTYPE r [<!ENTITY e SYSTEM '
     '"file:///etc/passwd">]><robot name="&e;"><link name="a"/></robot>', 'ENTITY'),
    ('not xml', 'this is not a robot', 'not found'),
    ('broken xml', '<robot name="x"><link name="a">', 'well-formed'),
    ('wrong root', '<sdf><model/></sdf>', 'root element'),
    ('negative mass', TWO_LINK.replace('<mass value="1.0"/>', '<mass value="-1.0"/>', 1),
     'mass'),
    ('nan mass', TWO_LINK.replace('<mass value="1.0"/>', '<mass value="nan"/>', 1), 'mass'),
    ('non-PD inertia', TWO_LINK.replace('iyy="0.08333333333333333"', 'iyy="-5.0"', 1),
     'positive semi-definite'),
    ('missing inertias', re.sub(r'<inertial>.*?</inertial>', '', TWO_LINK, flags=re.S),
     'singular'),
    ('unsupported joint', TWO_LINK.replace('type="revolute"', 'type="spherical"', 1),
     'unsupported'),
    ('kinematic loop', TWO_LINK.replace('</robot>', '<joint name="loop" type="fixed">'
                                        '<parent link="link2"/><child link="link1"/></joint>'
                                        '</robot>'), 'loop'),
]


@pytest.mark.parametrize('name,urdf,words', BAD_URDFS, ids=[b[0] for b in BAD_URDFS])
def test_bad_urdfs_are_refused_with_a_reason(name, urdf, words):
    t0 = time.monotonic()
    with pytest.raises(ModelError) as info:
        RobotModel(urdf)
    assert words.lower() in str(info.value).lower(), str(info.value)
    assert time.monotonic() - t0 < 5.0


def _peak_rss_mb_of(code: str) -> float:
    """Run ``code`` in a fresh interpreter; its own peak resident memory [MB] (a process's
    ru_maxrss never falls, so after earlier tests it says nothing about this one)."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, '-c', code + '\nimport resource\n'
                          'print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)'],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return int(out.stdout.split()[-1]) / 1024


def test_hundreds_of_links_in_bounded_time_and_memory():
    links = ['<link name="l0"/>']
    joints = []
    for i in range(1, 400):
        links.append(f'<link name="l{i}"><inertial><mass value="0.1"/><inertia ixx="1e-3" '
                     f'ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial></link>')
        joints.append(f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/><child '
                      f'link="l{i}"/><origin xyz="0.01 0 0"/><axis xyz="0 0 1"/><limit '
                      f'lower="-1" upper="1" effort="1" velocity="1"/></joint>')
    urdf = '<robot name="long">' + ''.join(links + joints) + '</robot>'
    t0 = time.monotonic()
    with pytest.raises(ModelError, match='at most'):
        RobotModel(urdf)  # 399 planning joints by default: refused, names the limit
    m = RobotModel(urdf, joints=['j1', 'j2'])  # planning two of them works
    assert m.n == 2
    assert time.monotonic() - t0 < 30.0  # generous: guards against a hang, not a speed
    setup = ('import os\nos.environ["RIEMANNIAN_PLANNER_COMPILE"] = "off"\n'
             'from riemannian_planner.model import RobotModel, bundled_urdf\n')
    baseline = _peak_rss_mb_of(setup + 'RobotModel(bundled_urdf("two_link"))')
    long = _peak_rss_mb_of(setup + f'urdf = {urdf!r}\n'
                           'try:\n    RobotModel(urdf)\nexcept Exception:\n    pass\n'
                           'RobotModel(urdf, joints=["j1", "j2"])')
    assert long - baseline < 500, (long, baseline)
    huge = '<robot name="h">' + '<link name="x"/>' * 1001 + '</robot>'
    with pytest.raises(ModelError, match='links'):
        RobotModel(huge)


def test_a_urdf_cannot_make_the_model_read_files(tmp_path):
    """The mesh is a named pipe: whoever opens it to read (Python, or pinocchio's and
    yourdfpy's C code) blocks until a writer comes, and a non-blocking writer's open succeeds
    only while a reader has it open. So a read, by anything, is observed (tests run as root,
    which ignores file modes: an unreadable file would prove nothing)."""
    import threading
    secret = tmp_path / 'secret.stl'
    os.mkfifo(secret)
    urdf = TWO_LINK.replace('<link name="base_link"/>',
                            f'<link name="base_link"><visual><geometry><mesh filename="file://'
                            f'{secret}"/></geometry></visual><collision><geometry><mesh '
                            f'filename="{secret}"/></geometry></collision></link>')
    built, opened = [], []
    t = threading.Thread(target=lambda: built.append(RobotModel(urdf)), daemon=True)
    t.start()
    while t.is_alive():
        try:
            fd = os.open(secret, os.O_WRONLY | os.O_NONBLOCK)  # ENXIO while nobody reads
        except OSError:
            t.join(0.01)
            continue
        opened.append(True)
        os.close(fd)  # the reader sees end of file and goes on
        break
    t.join(60)
    assert not opened, 'building the model opened the mesh file'
    assert built and built[0].n == 2


def test_joint_messages_name_the_joint_as_the_robot_has_it():
    # (a hostile user's findings: a prismatic joint's position was said in rad; a fixed joint
    # was called unknown, and the list of the joints a state may name left out mimic joints)
    import sys
    sys.path.insert(0, os.path.dirname(__file__))
    from urdfs import gripper_arm
    from riemannian_planner.exceptions import NotWithinLimits
    from riemannian_planner.search import Planner, PlannerSettings
    model = RobotModel(gripper_arm(), joints=['j1', 'j2', 'finger_a_joint'])
    assert model.units == ('rad', 'rad', 'm')
    planner = Planner(model, PlannerSettings(search='local'))
    with pytest.raises(NotWithinLimits, match=r"'finger_a_joint' is 0\.5 m, outside"):
        planner.validate(PlanRequest([0.0, 0.0, 0.02], [0.1, 0.1, 0.5], 2.0))
    with pytest.raises(NotWithinLimits, match=r"'j2' is 3\.5 rad, outside"):
        planner.validate(PlanRequest([0.0, 0.0, 0.02], [0.1, 3.5, 0.02], 2.0))
    names = ['j1', 'j2', 'finger_a_joint']
    state = JointState(name=NAMES + ['tip_joint'], position=[0.0, 0.0, 0.0])
    with pytest.raises(InvalidRequest, match="fixed joint 'tip_joint', which does not move"):
        joint_state_to_vectors(state, RobotModel(TWO_LINK), 'start')
    state = JointState(name=names + ['nope'], position=[0.0, 0.0, 0.02, 0.0])
    with pytest.raises(InvalidRequest, match='j1, j2, finger_a_joint, finger_b_joint'):
        joint_state_to_vectors(state, model, 'start')
