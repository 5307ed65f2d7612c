"""The node holds every joint limit: its answers, its infeasible code, its joint_limits.yaml."""
import math
import os
import time

import numpy as np
import pytest
import yaml
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState

from riemannian_planner_interfaces.srv import PlanTrajectory

from conftest import UR5_ARM, example_robot_data_ur5
from ros_helpers import NodeProcess, connected_client, no_request, ros_client_node, write_params

E = PlanTrajectory.Response
Q0, QT = [0.1, 0.1, math.pi / 2], [math.pi / 2, -1.0, 1.0]
VELOCITY_LIMIT = 3.15   # example-robot-data's UR5, joints 1-3
EFFORT_LIMIT = 150.0


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_limits_client', 90 + os.getpid() % 50) as node:
        yield node


@pytest.fixture(scope='module')
def limited_node(tmp_path_factory, ros):
    d = tmp_path_factory.mktemp('limits')
    # The limits alone (the collision geometry's node tests: test_node_collision.py).
    params = write_params(d / 'params.yaml', urdf_path=example_robot_data_ur5(),
                          joint_friction=False, log_dir=str(d / 'logs'),
                          robot_description_timeout=0.0, collision_checking=False)
    proc = NodeProcess(params, d / 'node.log', env={'RIEMANNIAN_PLANNER_COMPILE': 'sync'})
    client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
    params_client, _ = connected_client(ros, SetParameters, '/riemannian_planner/set_parameters',
                                        proc, warmup=no_request)
    yield dict(proc=proc, client=client, params=params_client, dir=d)
    proc.kill()


def call(client, req, timeout=120.0):
    fut = client.call_async(req)
    end = time.monotonic() + timeout
    while not fut.done() and time.monotonic() < end:
        time.sleep(0.01)
    assert fut.done(), 'no answer'
    return fut.result()


def plan_request(duration):
    r = PlanTrajectory.Request(duration=duration)
    r.start = JointState(name=UR5_ARM, position=Q0)
    r.goal = JointState(name=UR5_ARM, position=QT)
    return r


def set_parameter(node, name, value: str):
    req = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(
        type=ParameterType.PARAMETER_STRING, string_value=value))])
    return call(node['params'], req).results[0]


def test_answer_holds_every_limit_and_names_its_active_ones(limited_node):
    r = call(limited_node['client'], plan_request(2.0))
    assert r.success, r.message
    assert r.limits_enforced and not r.limits_exceeded and r.certified
    assert r.active_constraints and any('velocity' in a for a in r.active_constraints)
    v = np.array([p.velocities for p in r.trajectory.points])
    tau = np.array([p.effort for p in r.trajectory.points])
    assert np.all(np.abs(v) <= VELOCITY_LIMIT * (1 + 1e-9))
    assert np.all(np.abs(tau) <= EFFORT_LIMIT * (1 + 1e-9))
    # Without limits this request's optimum costs 159 and breaks the velocity limit 4.4 times.
    assert r.cost > 500


def test_infeasible_duration_gets_its_own_code_and_the_shortest_feasible(limited_node):
    r = call(limited_node['client'], plan_request(0.3))
    assert not r.success and r.error_code == E.LIMITS_INFEASIBLE, r.message
    assert 'binds' in r.message and any(j in r.message for j in UR5_ARM)
    assert r.shortest_feasible_duration > 0.3
    retry = call(limited_node['client'], plan_request(r.shortest_feasible_duration))
    assert retry.success, retry.message


def test_duration_zero_is_the_shortest_feasible(limited_node):
    r = call(limited_node['client'], plan_request(0.0))
    assert r.success, r.message
    # toppra retimes the straight path under the same limits in 0.528 s (issue #13).
    assert r.duration <= 0.56 and r.solve_time <= 31.0
    assert r.limits_enforced and not r.limits_exceeded


def test_joint_limits_file_narrows_and_a_bad_one_is_refused_by_name(limited_node):
    d = limited_node['dir']
    good = d / 'joint_limits.yaml'
    good.write_text(yaml.safe_dump({'joint_limits': {
        name: {'has_velocity_limits': True, 'max_velocity': 2.0} for name in UR5_ARM}}))
    wide = d / 'wide.yaml'
    wide.write_text(yaml.safe_dump({'joint_limits': {
        'elbow_joint': {'has_velocity_limits': True, 'max_velocity': 9.0}}}))
    res = set_parameter(limited_node, 'joint_limits_file', str(wide))
    assert not res.successful and 'elbow_joint' in res.reason and 'wider' in res.reason
    unknown = d / 'unknown.yaml'
    unknown.write_text(yaml.safe_dump({'joint_limits': {'no_such_joint': {}}}))
    res = set_parameter(limited_node, 'joint_limits_file', str(unknown))
    assert not res.successful and 'no_such_joint' in res.reason
    res = set_parameter(limited_node, 'joint_limits_file', str(good))
    assert res.successful, res.reason
    r = call(limited_node['client'], plan_request(2.0))
    assert r.success, r.message
    v = np.array([p.velocities for p in r.trajectory.points])
    assert np.all(np.abs(v) <= 2.0 * (1 + 1e-9)) and np.max(np.abs(v)) > 1.99
    assert set_parameter(limited_node, 'joint_limits_file', '').successful
    # The log recorded the limits of each plan; replay holds them again (the narrowed plan
    # is re-planned at 2 rad/s, not at the URDF's 3.15, and costs what it cost).
    import argparse
    import glob
    from riemannian_planner.ros.replay import _replan, read_log
    time.sleep(0.5)
    path = sorted(glob.glob(str(d / 'logs' / '*.mcap')))[-1]
    contents = read_log(path)
    narrowed = [p for p in contents.plans if p.limits and p.limits['joints'][
        'elbow_joint'].get('max_velocity') == 2.0]
    assert narrowed and abs(narrowed[-1].answer.cost - r.cost) < 1e-9
    contents.plans = narrowed[-1:]
    rows = _replan(contents, argparse.Namespace(params_file=None, urdf=None, cost_tol=1e-3,
                                                q_tol=1e-3, quiet=True))
    assert rows[0]['success'] and rows[0]['regression'] == '', rows


def test_a_bad_joint_limits_file_stops_the_start_with_its_name(tmp_path):
    bad = tmp_path / 'joint_limits.yaml'
    bad.write_text(yaml.safe_dump({'joint_limits': {
        'shoulder_pan_joint': {'has_effort_limits': True, 'max_effort': float('nan')}}}))
    params = write_params(tmp_path / 'params.yaml', urdf_path=example_robot_data_ur5(),
                          log_dir=str(tmp_path / 'logs'), robot_description_timeout=0.0,
                          joint_limits_file=str(bad), collision_checking=False)
    proc = NodeProcess(params, tmp_path / 'node.log')
    try:
        code = proc.proc.wait(60)
    finally:
        proc.kill()
    assert code == 1
    text = proc.output() if not proc._out.closed else (tmp_path / 'node.log').read_text()
    assert 'shoulder_pan_joint' in text and 'max_effort' in text
