"""The node's MCAP plan log (riemannian_planner.ros.recording): rosbags reads it and
``riemannian-replay`` (riemannian_planner.ros.replay) replays it."""
import glob
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from rclpy.action import ActionClient
from sensor_msgs.msg import JointState

from riemannian_planner_interfaces.action import PlanTrajectory as PlanAction
from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import (parameter_setter, plan_topic_goal, ros_client_node, rosbags_read,
                         two_link_node, wait_for)
from test_node import NAMES, call, long_request, request

E = PlanTrajectory.Response


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_log', 75 + os.getpid() % 13) as node:
        yield node


@pytest.fixture(scope='module')
def node(tmp_path_factory, ros):
    with two_link_node(tmp_path_factory.mktemp('node_log'), ros) as info:
        _plan_one_of_each_kind(info, ros)
        yield info


def _plan_one_of_each_kind(node, ros):
    """The log the test reads: one plan of each kind the node logs, each counted in ``plans``.

    A service plan and an invalid request; an action goal, one cancelled while it plans and
    one refused for its time budget; one stopped by its time limit (replay skips the cancelled
    and the stopped); a topic goal, and a service request with an empty start, planned from the
    state measured on /joint_states (replay plans each from the state its plan logged).
    """
    client = node['client']
    # An empty start before any /joint_states: refused (and no empty state logged for it)
    early = call(client, request(start=JointState()))
    node['plans'] += 1
    assert early.error_code == E.ROBOT_STATE_STALE and "joint_states" in early.message, \
        early.message
    ok = call(client, request())
    bad = call(client, request(duration=-1.0))
    node['plans'] += 2
    assert ok.success and bad.error_code == E.INVALID_REQUEST, (ok.message, bad.message)

    action = ActionClient(ros, PlanAction, '/riemannian_planner/plan_trajectory')
    assert action.wait_for_server(timeout_sec=30)

    def send_goal(r, cancel, time_budget=0.0):
        feedback = []
        fut = action.send_goal_async(
            PlanAction.Goal(start=r.start, goal=r.goal, duration=r.duration, search=r.search,
                            time_budget=time_budget),
            feedback_callback=feedback.append)
        assert wait_for(fut.done, 30)
        handle = fut.result()
        if cancel:
            assert wait_for(lambda: len(feedback) > 0, 30)  # the solver is running
            handle.cancel_goal_async()
        res_fut = handle.get_result_async()
        assert wait_for(res_fut.done, 60)
        node['plans'] += 1
        return res_fut.result().result

    result = send_goal(request(), cancel=False)
    assert result.success, result.message
    result = send_goal(long_request(), cancel=True)
    assert result.error_code == E.PREEMPTED, result.message
    # (logged without its time budget, the goal was replayed as a plan: 'success changed')
    result = send_goal(request(search='global'), cancel=False, time_budget=-5.0)
    assert result.error_code == E.INVALID_REQUEST and 'time budget' in result.message, \
        result.message

    set_param = parameter_setter(ros, 10)

    set_param('time_limit', 0.2)
    try:
        r = call(client, long_request())
        node['plans'] += 1
        assert r.error_code == E.TIMED_OUT, r.message
    finally:
        set_param('time_limit', 30.0)

    plan_topic_goal(ros, node, NAMES, JointState(name=NAMES, position=[1.0, -1.5],
                                                 velocity=[0.3, -0.2]), [0.5, -1.0])
    # An empty start: the measured state (logged with the plan; replay planned from nothing
    # before, START_STATE_INVALID against the node's success)
    publisher = ros.create_publisher(JointState, '/joint_states', 10)
    stop = threading.Event()

    def publish_states():
        while not stop.is_set():
            publisher.publish(JointState(name=NAMES, position=[1.2, -1.0]))
            time.sleep(0.02)
    th = threading.Thread(target=publish_states, daemon=True)
    th.start()
    try:
        time.sleep(1.0)
        r = call(client, request(start=JointState()))
        node['plans'] += 1
    finally:
        stop.set()
        th.join()
        ros.destroy_publisher(publisher)
    assert r.success, r.message


def test_mcap_log_is_readable_by_rosbags_and_replays(node):
    plans = node['plans']
    # A clean shutdown closes the file with its summary and rosbag2 metadata.
    node['proc'].kill(signal.SIGINT)
    files = sorted(glob.glob(str(node['log_dir'] / '*.mcap')))
    assert len(files) == 1
    msgs = rosbags_read(files[0])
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
    assert all(len(m.name) for t, _, m in msgs if t == '/joint_states')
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
