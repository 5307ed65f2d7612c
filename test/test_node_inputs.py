"""Robot description from the topic, log rotation, and replaying a bag into a running node."""
import glob
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from riemannian_planner.ros.recording import PlanLog, is_finished
from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import (ros_client_node, description_publisher, ROOT, NodeProcess,
                         connected_client, two_link_params, wait_for)
from test_node import NAMES, call, request

sys.path.insert(0, os.path.join(ROOT, 'bench'))

TWO_LINK = os.path.join(ROOT, 'config', 'urdf', 'two_link.urdf')


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_inputs', 90 + os.getpid() % 9) as node:
        yield node


def test_robot_description_topic_and_runtime_change(tmp_path, ros):
    pub = description_publisher(ros)
    urdf = open(TWO_LINK).read()
    pub.publish(String(data=urdf))
    params = two_link_params(tmp_path / 'p.yaml', tmp_path / 'logs', urdf_path='',
                             robot_description_timeout=10.0)
    proc = NodeProcess(params, tmp_path / 'node.log')
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        assert 'robot model from the robot_description topic' in proc.output(), proc.output()
        first = call(client, request())
        assert first.success
        # A heavier second link: later plans use the new model.
        heavier = urdf.replace('<mass value="1.0"/>', '<mass value="3.0"/>')
        pub.publish(String(data=heavier))
        assert wait_for(lambda: 'new robot_description' in proc.output(), 60), proc.output()
        second = call(client, request())
        assert second.success and second.cost > 2 * first.cost
        # A broken one is refused with a reason, and the node keeps the model it has.
        pub.publish(String(data='<robot name="broken"><link name="a"/>'))
        assert wait_for(lambda: 'refused' in proc.output(), 60), proc.output()
        third = call(client, request())
        assert third.success and third.cost == pytest.approx(second.cost, rel=1e-9)
    finally:
        proc.kill()
        ros.destroy_publisher(pub)  # its latched (broken) URDF must not reach later nodes


def test_log_rotation_keeps_every_file_readable(tmp_path, ros):
    params = two_link_params(tmp_path / 'p.yaml', tmp_path / 'logs', log_max_bytes=10_000)
    proc = NodeProcess(params, tmp_path / 'node.log')
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        for _ in range(4):
            assert call(client, request()).success
    finally:
        proc.kill(signal.SIGINT)
    from riemannian_planner.ros.replay import read_log
    files = sorted(glob.glob(str(tmp_path / 'logs' / '*.mcap')))
    assert len(files) >= 3
    plans = 0
    for f in files:
        assert is_finished(f)
        contents = read_log(f)
        assert contents.error is None and contents.robot_description  # each replays alone
        plans += len([p for p in contents.plans if '__warmup__' not in p.answer.message])
    assert plans == 4


def test_play_a_recorded_bag_into_a_running_node(tmp_path, ros):
    # A bag of /joint_states at 50 Hz with a goal after 0.5 s, written as the node logs.
    log = PlanLog(str(tmp_path / 'bag'), 'recorded', 10 ** 8)
    t0 = time.time_ns()
    state = JointState(name=NAMES, position=[1.2, -1.4], velocity=[0.1, 0.0])
    recs = [('/joint_states', 'sensor_msgs/msg/JointState', state, t0 + k * 20_000_000)
            for k in range(50)]
    recs.insert(25, ('/riemannian_planner/goal', 'sensor_msgs/msg/JointState',
                     JointState(name=NAMES, position=[0.4, -0.9]), t0 + 500_000_000))
    log.write_plan(recs)
    log.close()
    bag = log.path
    params = two_link_params(tmp_path / 'p.yaml', tmp_path / 'logs')
    proc = NodeProcess(params, tmp_path / 'node.log')
    got = []
    ros.create_subscription(JointTrajectory, '/riemannian_planner/trajectory', got.append, 10)
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        t = time.monotonic()
        out = subprocess.run([os.path.join(sys.prefix, 'bin', 'riemannian-replay'), '--play',
                              bag], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stdout + out.stderr
        assert time.monotonic() - t >= 0.9  # the original timing (1 s of messages)
        assert wait_for(lambda: len(got) == 1, 30), proc.output()
    finally:
        proc.kill()
    traj = got[0]
    np.testing.assert_allclose(traj.points[0].positions, [1.2, -1.4], atol=1e-8)
    np.testing.assert_allclose(traj.points[0].velocities, [0.1, 0.0], atol=1e-8)
    np.testing.assert_allclose(traj.points[-1].positions, [0.4, -0.9], atol=1e-8)


def test_topic_storm_keeps_the_node_responsive(tmp_path, ros):
    from riemannian_planner_interfaces.msg import PlanStatus
    from soak import _rss_mb
    params = two_link_params(tmp_path / 'p.yaml', tmp_path / 'logs')
    proc = NodeProcess(params, tmp_path / 'node.log')
    client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
    js_pub = ros.create_publisher(JointState, '/joint_states', 100)
    goal_pub = ros.create_publisher(JointState, '/riemannian_planner/goal', 10)
    statuses = []
    ros.create_subscription(PlanStatus, '/riemannian_planner/status', statuses.append, 100)
    stop = threading.Event()
    sent = {'js': 0, 'goals': 0}

    def joint_states():  # 1 kHz
        msg = JointState(name=NAMES, position=[1.0, -1.5], velocity=[0.0, 0.0])
        nxt = time.monotonic()
        while not stop.is_set():
            js_pub.publish(msg)
            sent['js'] += 1
            nxt += 1e-3
            time.sleep(max(0.0, nxt - time.monotonic()))

    def goals():  # 50 Hz
        k = 0
        while not stop.is_set():
            k += 1
            goal_pub.publish(JointState(name=NAMES, position=[0.5 + 0.001 * (k % 100), -1.0]))
            sent['goals'] += 1
            time.sleep(0.02)

    threads = [threading.Thread(target=f, daemon=True) for f in (joint_states, goals)]
    rss0 = _rss_mb(proc.proc.pid)
    try:
        for th in threads:
            th.start()
        time.sleep(2.0)
        t0 = time.monotonic()
        r = call(client, request(), timeout=60)  # the service is still served, in turn
        latency = time.monotonic() - t0
        time.sleep(3.0)
        rss1 = _rss_mb(proc.proc.pid)
    finally:
        stop.set()
        for th in threads:
            th.join()
        proc.kill()
    # (A topic plan still under way when the node is killed is answered NOT_ACTIVE, "the node
    # was shutting down": the end of the test, not a failed plan.)
    topic_plans = [s for s in statuses if s.source == 'topic'
                   and s.error_code != PlanTrajectory.Response.NOT_ACTIVE]
    # A bound that guards a hang, generous: the service request waits for the topic plan in
    # progress (a duration search under the limits, interpreted functions here: seconds).
    assert r.success and latency < 30.0, latency
    assert sent['goals'] > 150 and sent['js'] > 2000
    # Stale goals are dropped: far fewer plans than goals, and every plan succeeded.
    assert 0 < len(topic_plans) < sent['goals'] / 2
    assert all(s.success for s in topic_plans)
    assert rss1 - rss0 < 100.0  # nothing queues without bound


def test_measured_state_leaves_out_other_devices_and_ages_joint_by_joint(tmp_path, ros):
    """/joint_states as several drivers publish it: a gripper's joints beside the arm's (once
    they made every plan from the measured state fail, for good), and two publishers, one of
    which stops (its joints were still used, as fresh, while the other published)."""
    params = two_link_params(tmp_path / 'p.yaml', tmp_path / 'logs', joint_states_timeout=1.0)
    proc = NodeProcess(params, tmp_path / 'node.log')
    arm = ros.create_publisher(JointState, '/joint_states', 10)
    gripper = ros.create_publisher(JointState, '/joint_states', 10)
    streams = {'arm': JointState(name=['joint1', 'gripper_finger_joint'], position=[1.0, 0.01]),
               'gripper': JointState(name=['gripper_finger_joint', 'joint2', 'conveyor'],
                                     position=[0.01, -1.5, 3.0]),
               # a driver of velocities only (no positions to merge: they were made NaN)
               'velocities': JointState(name=['joint1', 'joint2'], velocity=[0.0, 0.0])}
    stop = threading.Event()

    def publish():   # 50 Hz each
        while not stop.is_set():
            if 'arm' in streams:
                arm.publish(streams['arm'])
            gripper.publish(streams['gripper'])
            gripper.publish(streams['velocities'])
            time.sleep(0.02)

    thread = threading.Thread(target=publish, daemon=True)
    try:
        client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
        thread.start()
        time.sleep(1.0)
        r = call(client, request(start=JointState()))
        assert r.success, r.message
        np.testing.assert_allclose(r.trajectory.points[0].positions, [1.0, -1.5], atol=1e-9)
        # The arm's publisher stops; the other goes on: joint1's value goes stale alone.
        del streams['arm']
        time.sleep(1.6)
        r = call(client, request(start=JointState()))
        assert not r.success
        assert r.error_code == PlanTrajectory.Response.ROBOT_STATE_STALE, r.message
        assert 'joint1' in r.message and 'joint2' not in r.message, r.message
        # ... and fresh again once it publishes again.
        streams['arm'] = JointState(name=['joint1'], position=[0.9])
        time.sleep(0.5)
        r = call(client, request(start=JointState()))
        assert r.success, r.message
        np.testing.assert_allclose(r.trajectory.points[0].positions, [0.9, -1.5], atol=1e-9)
    finally:
        stop.set()
        thread.join(timeout=5)
        proc.kill()
        ros.destroy_publisher(arm)
        ros.destroy_publisher(gripper)


def test_the_measured_state_is_made_of_the_planned_joints():
    # A locked joint's measured value is not held to its lock: a gripper locked in the model
    # opens and closes while the arm plans (its value made every plan from the measured state
    # fail, 'locked at 0'), and a mimic joint follows its leader.
    from riemannian_planner.model import RobotModel
    from riemannian_planner.ros.node import PlannerNode
    from urdfs import gripper_arm
    model = RobotModel(gripper_arm(), joints=['j1', 'j2'])
    assert model.locked and model.mimic
    assert PlannerNode._measurable(model) == frozenset({'j1', 'j2'})
