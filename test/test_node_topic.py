"""Topic replanning: a goal on ``~/goal`` is planned from the state measured on /joint_states."""
import os

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from ros_helpers import plan_topic_goal, ros_client_node, two_link_node, wait_for
from test_node import NAMES


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_topic', 36 + os.getpid() % 13) as node:
        yield node


@pytest.fixture(scope='module')
def node(tmp_path_factory, ros):
    with two_link_node(tmp_path_factory.mktemp('node_topic'), ros) as info:
        yield info


def test_topic_goal_replans_from_the_measured_state(node, ros):
    plan_topic_goal(ros, node, NAMES, JointState(name=NAMES, position=[1.0, -1.5],
                                                 velocity=[0.3, -0.2]), [0.5, -1.0])
    traj = node['trajectories'][-1]
    first, last = traj.points[0], traj.points[-1]
    np.testing.assert_allclose(first.positions, [1.0, -1.5], atol=1e-8)
    np.testing.assert_allclose(first.velocities, [0.3, -0.2], atol=1e-8)  # moving start
    np.testing.assert_allclose(last.positions, [0.5, -1.0], atol=1e-8)
    assert all(len(p.effort) == 0 for p in traj.points)  # publish_effort: false
    assert wait_for(lambda: any(s.source == 'topic' for s in node['statuses']), 10)
