"""The node's action, topic replanning, queueing, MCAP log, replay and crash behaviour."""
import glob
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.action import ActionClient
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from riemannian_planner_interfaces.action import PlanTrajectory as PlanAction
from riemannian_planner_interfaces.msg import PlanStatus
from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import ros_client_node, NodeProcess, connected_client, two_link_params, wait_for
from test_node import NAMES, Q0, QT, call, request

E = PlanTrajectory.Response


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_client_more', 10 + os.getpid() % 80) as node:
        yield node


@pytest.fixture(scope='module')
def node(tmp_path_factory, ros):
    d = tmp_path_factory.mktemp('node_more')
    params = two_link_params(d / 'params.yaml', d / 'logs', publish_effort=False)
    proc = NodeProcess(params, d / 'node.log')
    client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
    statuses, trajectories = [], []
    ros.create_subscription(PlanStatus, '/riemannian_planner/status', statuses.append, 50)
    ros.create_subscription(JointTrajectory, '/riemannian_planner/trajectory',
                            trajectories.append, 50)
    info = dict(proc=proc, client=client, dir=d, log_dir=d / 'logs', statuses=statuses,
                trajectories=trajectories, plans=0, params=params)
    yield info
    proc.kill()


def _slow_request():
    # A long duration needs many shooting segments (600), and global search explores: 0.2-0.4 s
    # on this machine.
    return request(duration=60.0, search='global')


def _long_request():
    # 300 s: 3000 segments, about 4 s of planning; a cancellation or a time limit that were
    # not honoured could not hide in it.
    return request(duration=300.0, search='global')


def test_action_gives_feedback_and_result(node, ros):
    client = ActionClient(ros, PlanAction, '/riemannian_planner/plan_trajectory')
    assert client.wait_for_server(timeout_sec=30)
    feedback = []
    goal = PlanAction.Goal(start=JointState(name=NAMES, position=Q0),
                           goal=JointState(name=NAMES, position=QT), duration=2.0,
                           search='global')
    fut = client.send_goal_async(goal, feedback_callback=lambda f: feedback.append(f.feedback))
    assert wait_for(fut.done, 30)
    handle = fut.result()
    assert handle.accepted
    res_fut = handle.get_result_async()
    assert wait_for(res_fut.done, 60)
    result = res_fut.result().result
    node['plans'] += 1
    assert result.success and result.error_code == E.SUCCESS, result.message
    assert len(result.trajectory.points) > 10
    assert feedback and feedback[-1].strategy
    assert any(f.iteration > 0 for f in feedback)


def test_action_cancel_stops_the_solver_quickly(node, ros):
    client = ActionClient(ros, PlanAction, '/riemannian_planner/plan_trajectory')
    assert client.wait_for_server(timeout_sec=30)
    r = _long_request()
    goal = PlanAction.Goal(start=r.start, goal=r.goal, duration=r.duration, search=r.search)
    feedback = []
    fut = client.send_goal_async(goal, feedback_callback=lambda f: feedback.append(f))
    assert wait_for(fut.done, 30)
    accepted = time.monotonic()
    handle = fut.result()
    assert wait_for(lambda: len(feedback) > 0, 30)  # the solver is running
    t0 = time.monotonic()
    cancel = handle.cancel_goal_async()
    res_fut = handle.get_result_async()
    assert wait_for(res_fut.done, 30)
    elapsed = time.monotonic() - t0
    node['plans'] += 1
    result = res_fut.result().result
    assert cancel.done()
    assert not result.success and result.error_code == E.PREEMPTED, result.message
    # The plan (its solve time: from its start, about when the goal was accepted) stopped
    # within a second of the cancel; the round trip adds the transport and the plan's log (the
    # result waits for its fsync), with a looser bound (see the time-limit test).
    latency = result.solve_time - (t0 - accepted)
    assert latency < 1.0, f'the plan ran {latency:.2f} s past the cancel'
    assert elapsed < 5.0, f'cancellation answered after {elapsed:.2f} s'


def test_a_second_request_during_a_plan_waits_and_is_answered(node):
    client = node['client']
    order = []
    slow = client.call_async(_long_request())  # about 4 s: still planning when the others come
    slow.add_done_callback(lambda f: order.append('slow'))
    time.sleep(0.3)
    other_goal = [2.0, -2.0]
    fast = client.call_async(request(goal=JointState(name=NAMES, position=other_goal)))
    fast.add_done_callback(lambda f: order.append('fast'))
    # The node keeps serving meanwhile: a third, invalid request is queued, not lost.
    bad = client.call_async(request(duration=-1.0))
    # (The done callbacks run on the client's executor, after done() turns true.)
    assert wait_for(lambda: slow.done() and fast.done() and bad.done() and len(order) == 2,
                    120)
    node['plans'] += 3
    assert order == ['slow', 'fast']  # the second waited for the first
    assert slow.result().success, slow.result().message
    assert fast.result().success
    np.testing.assert_allclose(fast.result().trajectory.points[-1].positions, other_goal,
                               atol=1e-8)
    np.testing.assert_allclose(slow.result().trajectory.points[-1].positions, QT, atol=1e-8)
    assert abs(slow.result().duration - 300.0) < 1e-9 and fast.result().duration == 2.0
    assert bad.result().error_code == E.INVALID_REQUEST


def test_topic_goal_replans_from_the_measured_state(node, ros):
    js_pub = ros.create_publisher(JointState, '/joint_states', 10)
    goal_pub = ros.create_publisher(JointState, '/riemannian_planner/goal', 10)
    state = JointState(name=NAMES, position=[1.0, -1.5], velocity=[0.3, -0.2])
    stop = threading.Event()

    def publish_states():
        while not stop.is_set():
            js_pub.publish(state)
            time.sleep(0.02)

    th = threading.Thread(target=publish_states, daemon=True)
    th.start()
    try:
        time.sleep(1.0)
        before = len(node['trajectories'])
        goal_pub.publish(JointState(name=NAMES, position=[0.5, -1.0]))
        assert wait_for(lambda: len(node['trajectories']) > before, 60)
        node['plans'] += 1
    finally:
        stop.set()
        th.join()
    traj = node['trajectories'][-1]
    first, last = traj.points[0], traj.points[-1]
    np.testing.assert_allclose(first.positions, [1.0, -1.5], atol=1e-8)
    np.testing.assert_allclose(first.velocities, [0.3, -0.2], atol=1e-8)  # moving start
    np.testing.assert_allclose(last.positions, [0.5, -1.0], atol=1e-8)
    assert all(len(p.effort) == 0 for p in traj.points)  # publish_effort: false
    assert wait_for(lambda: any(s.source == 'topic' for s in node['statuses']), 10)


def test_runtime_parameter_change_is_validated(node, ros):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    cli = ros.create_client(SetParameters, '/riemannian_planner/set_parameters')
    assert cli.wait_for_service(timeout_sec=10)

    def set_param(name, value):
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        fut = cli.call_async(req)
        assert wait_for(fut.done, 10)
        return fut.result().results[0]

    bad = set_param('cost', 'jerk')
    assert not bad.successful and 'cost' in bad.reason
    ro = set_param('gravity', [0.0, 0.0, 0.0])
    assert not ro.successful
    ok = set_param('samples', 31)
    assert ok.successful
    r = call(node['client'], request())
    node['plans'] += 1
    assert r.success and len(r.trajectory.points) == 31
    assert set_param('samples', 101).successful


def _rosbags_read(path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    out = []
    with AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for c in r.connections:
            # rosbags names service and action parts pkg/srv/msg/Name: alias the ROS name.
            if c.msgtype not in r.typestore.fielddefs:
                pkg, kind, name = c.msgtype.split('/')
                r.typestore.register(
                    {c.msgtype: r.typestore.fielddefs[f'{pkg}/{kind}/msg/{name}']})
        for c, t, raw in r.messages():
            out.append((c.topic, c.msgtype, r.deserialize(raw, c.msgtype)))
    return out


def test_duration_zero_picks_the_shortest_duration_within_the_urdf_limits(node):
    r = call(node['client'], request(duration=0.0), timeout=120)
    node['plans'] += 1
    assert r.success, r.message
    assert 0.05 < r.duration < 2.0 and 'shortest duration' in r.message
    assert not r.limits_exceeded
    v = np.array([p.velocities for p in r.trajectory.points])
    tau = np.array([p.effort for p in r.trajectory.points])
    assert np.abs(v).max() <= 10.0 and np.abs(tau).max() <= 100.0  # two_link.urdf limits
    shorter = call(node['client'], request(duration=r.duration * 0.88))
    node['plans'] += 1
    # The duration is (nearly) the shortest: 12 % shorter, no trajectory holds the limits.
    assert not shorter.success and shorter.error_code == E.LIMITS_INFEASIBLE, shorter.message
    assert shorter.shortest_feasible_duration > r.duration * 0.88


def test_time_limit_answers_timed_out_and_the_node_stays_free(node, ros):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    cli = ros.create_client(SetParameters, '/riemannian_planner/set_parameters')
    assert cli.wait_for_service(timeout_sec=10)

    def set_param(name, value):
        fut = cli.call_async(SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()]))
        assert wait_for(fut.done, 10)
        assert fut.result().results[0].successful

    set_param('time_limit', 0.2)
    try:
        t0 = time.monotonic()
        r = call(node['client'], _long_request())
        elapsed = time.monotonic() - t0
        node['plans'] += 1
        assert not r.success and r.error_code == E.TIMED_OUT, r.message
        # The planner stops within one uninterruptible step (measured up to 0.14 s) of its
        # limit: the node's solve time says so. The round trip adds the transport and the
        # plan's fsync'ed log (the answer waits for it); in one CI run it took 2.0 s, cause not
        # found (not reproduced with two CPU hogs or a cold cache), so it has a looser bound.
        assert 0.2 <= r.solve_time < 0.2 + 1.0, (r.solve_time, elapsed)
        assert elapsed < 0.2 + 5.0, (r.solve_time, elapsed)
    finally:
        set_param('time_limit', 30.0)
    r = call(node['client'], request())
    node['plans'] += 1
    assert r.success


def test_mcap_log_is_readable_by_rosbags_and_replays(node):
    plans = node['plans']
    # A clean shutdown closes the file with its summary and rosbag2 metadata.
    node['proc'].kill(signal.SIGINT)
    files = sorted(glob.glob(str(node['log_dir'] / '*.mcap')))
    assert len(files) == 1
    msgs = _rosbags_read(files[0])
    statuses = [m for topic, _, m in msgs if topic == '/riemannian_planner/status']
    # Exactly one status record per plan: ids 1..N, none missing, none twice; N counts the
    # test's plans plus the connection warm-up requests (answered errors, logged too).
    ids = [s.plan_id for s in statuses]
    assert ids == list(range(1, len(ids) + 1))
    assert len([s for s in statuses if '__warmup__' not in s.message]) == plans, \
        [(s.source, s.message[:50]) for s in statuses]
    events = [m for topic, _, m in msgs if topic.endswith('/plan/_service_event')]
    assert len(events) == 2 * sum(1 for s in statuses if s.source == 'service')
    assert any(t == '/joint_states' for t, _, _ in msgs)
    assert any(t == '/riemannian_planner/goal' for t, _, _ in msgs)
    assert any(t == '/riemannian_planner/trajectory' for t, _, _ in msgs)
    from mcap.reader import make_reader
    with open(files[0], 'rb') as f:
        reader = make_reader(f)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert all('offered_qos_profiles' in c.metadata for c in summary.channels.values())
        meta = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        assert meta and 'rosbag2_bagfile_information' in meta[0].metadata[
            'serialized_metadata']
    # Replay with the same code and parameters: no regression.
    out = subprocess.run([os.path.join(sys.prefix, 'bin', 'riemannian-replay'), files[0],
                          '--params-file', str(node['params'])], capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert ' 0 failed' in out.stdout
    # Replay with different parameters (acceleration cost): regressions are reported.
    import yaml
    p = yaml.safe_load(open(node['params']))
    p['riemannian_planner']['ros__parameters']['cost'] = 'acceleration'
    other = node['dir'] / 'other.yaml'
    yaml.safe_dump(p, open(other, 'w'))
    out = subprocess.run([os.path.join(sys.prefix, 'bin', 'riemannian-replay'), files[0],
                          '--params-file', str(other)], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 1 and 'cost' in out.stdout
