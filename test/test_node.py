"""The node end to end: started from its entry point, called from rclpy clients."""
import math
import os
import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import ros_client_node, NodeProcess, connected_client, two_link_params

E = PlanTrajectory.Response
Q0, QT = [math.pi / 2, -3 * math.pi / 4], [3 * math.pi / 4, -3 * math.pi / 4]
NAMES = ['joint1', 'joint2']


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_client', 150 + os.getpid() % 80) as node:
        yield node


@pytest.fixture(scope='module')
def planner_node(tmp_path_factory, ros):
    d = tmp_path_factory.mktemp('node')
    params = two_link_params(d / 'params.yaml', d / 'logs')
    # The production path: compiled functions, the optimised build swapped in between plans,
    # gcc's lifecycle (the other tests' default is interpreted functions, see conftest.py).
    proc = NodeProcess(params, d / 'node.log', env={'RIEMANNIAN_PLANNER_COMPILE': 'sync'})
    client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
    yield dict(proc=proc, client=client, log_dir=d / 'logs')
    proc.kill()


def call(client, request, timeout=60.0):
    fut = client.call_async(request)
    end = time.monotonic() + timeout
    while not fut.done() and time.monotonic() < end:
        time.sleep(0.01)
    assert fut.done(), 'no answer'
    return fut.result()


def request(start=None, goal=None, duration=2.0, cost='', search=''):
    r = PlanTrajectory.Request(duration=duration, cost=cost, search=search)
    r.start = start if start is not None else JointState(name=NAMES, position=Q0)
    r.goal = goal if goal is not None else JointState(name=NAMES, position=QT)
    return r


def long_request():
    # 300 s: 3000 segments, about 4 s of planning; a cancellation or a time limit that were
    # not honoured could not hide in it.
    return request(duration=300.0, search='global')


def _t(d):
    return d.sec + d.nanosec * 1e-9


def test_service_answers_with_an_executable_trajectory(planner_node):
    r = call(planner_node['client'], request())
    assert r.success, r.message
    assert r.error_code == E.SUCCESS
    traj = r.trajectory
    assert traj.header.stamp.sec == 0 and traj.header.stamp.nanosec == 0
    assert list(traj.joint_names) == NAMES
    times = [_t(p.time_from_start) for p in traj.points]
    assert times[0] == 0.0 and np.all(np.diff(times) > 0)
    assert times[-1] == pytest.approx(2.0, abs=1e-9)
    for p in traj.points:
        assert len(p.positions) == len(p.velocities) == len(p.accelerations) == 2
        assert len(p.effort) == 2  # the service response carries effort
    np.testing.assert_allclose(traj.points[0].positions, Q0, atol=1e-8)
    np.testing.assert_allclose(traj.points[-1].positions, QT, atol=1e-8)
    np.testing.assert_allclose(traj.points[-1].velocities, 0.0, atol=1e-8)
    assert r.cost > 0 and r.cost < r.interpolation_cost
    assert r.duration == 2.0 and r.solve_time > 0 and r.iterations >= 0
    assert r.residual < 1e-9 and r.strategy


def test_joint_order_is_free(planner_node):
    start = JointState(name=NAMES[::-1], position=Q0[::-1])
    r = call(planner_node['client'], request(start=start))
    assert r.success, r.message
    np.testing.assert_allclose(r.trajectory.points[0].positions, Q0, atol=1e-8)


BAD = [
    ('unknown joint', dict(goal=JointState(name=['joint1', 'jointX'], position=QT)),
     E.GOAL_STATE_INVALID, 'jointX'),
    ('duplicate', dict(start=JointState(name=['joint1', 'joint1'], position=Q0)),
     E.START_STATE_INVALID, 'more than once'),
    ('missing', dict(goal=JointState(name=['joint1'], position=[0.0])),
     E.GOAL_STATE_INVALID, 'lacks'),
    ('length mismatch', dict(start=JointState(name=NAMES, position=[0.0])),
     E.START_STATE_INVALID, 'positions'),
    ('velocity length', dict(start=JointState(name=NAMES, position=Q0, velocity=[0.0])),
     E.START_STATE_INVALID, 'velocities'),
    ('nan', dict(goal=JointState(name=NAMES, position=[float('nan'), 0.0])),
     E.GOAL_STATE_INVALID, 'non-finite'),
    ('inf velocity', dict(start=JointState(name=NAMES, position=Q0,
                                           velocity=[float('inf'), 0.0])),
     E.START_STATE_INVALID, 'non-finite'),
    ('outside limits', dict(goal=JointState(name=NAMES, position=[0.0, 7.0])),
     E.GOAL_STATE_INVALID, 'outside its limits'),
    ('negative duration', dict(duration=-1.0), E.INVALID_REQUEST, 'duration'),
    ('absurd duration', dict(duration=1e9), E.INVALID_REQUEST, 'duration'),
    ('nan duration', dict(duration=float('nan')), E.INVALID_REQUEST, 'duration'),
    ('unknown cost', dict(cost='jerk'), E.INVALID_REQUEST, 'cost'),
    ('unknown search', dict(search='everywhere'), E.INVALID_REQUEST, 'search'),
]


@pytest.mark.parametrize('name,kw,code,words', BAD, ids=[b[0] for b in BAD])
def test_bad_requests_get_a_clear_error(planner_node, name, kw, code, words):
    r = call(planner_node['client'], request(**kw))
    assert not r.success
    assert r.error_code == code, r.message
    assert words in r.message
    assert len(r.trajectory.points) == 0


def test_empty_start_without_joint_states_is_stale(planner_node):
    r = call(planner_node['client'], request(start=JointState()))
    assert not r.success and r.error_code == E.ROBOT_STATE_STALE
    assert 'joint_states' in r.message


def test_node_keeps_serving_after_errors(planner_node):
    r = call(planner_node['client'], request())
    assert r.success
    assert planner_node['proc'].proc.poll() is None
