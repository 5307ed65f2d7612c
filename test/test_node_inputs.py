"""Robot description from the topic, log rotation, and replaying a bag into a running node."""
import glob
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory

from riemannian_planner.mcap_log import PlanLog, is_finished
from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import ros_client_node, ROOT, NodeProcess, connected_client, two_link_params, wait_for
from test_node import NAMES, Q0, QT, call, request

TWO_LINK = os.path.join(ROOT, 'config', 'urdf', 'two_link.urdf')


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_inputs', 90 + os.getpid() % 9) as node:
        yield node


def test_robot_description_topic_and_runtime_change(tmp_path, ros):
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    pub = ros.create_publisher(String, '/robot_description', latched)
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
    client, _ = connected_client(ros, PlanTrajectory, '/riemannian_planner/plan', proc)
    for _ in range(4):
        assert call(client, request()).success
    proc.kill(signal.SIGINT)
    from riemannian_planner.replay import read_log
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
