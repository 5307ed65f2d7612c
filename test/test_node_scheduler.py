"""The node's queue (riemannian_planner.ros.scheduler): a request during a plan waits its turn."""
import os
import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import ros_client_node, two_link_node, wait_for
from test_node import NAMES, QT, request

E = PlanTrajectory.Response


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_scheduler', 23 + os.getpid() % 13) as node:
        yield node


@pytest.fixture(scope='module')
def node(tmp_path_factory, ros):
    with two_link_node(tmp_path_factory.mktemp('node_scheduler'), ros) as info:
        yield info


def test_a_second_request_during_a_plan_waits_and_is_answered(node):
    client = node['client']
    order = []
    # 60 s of motion (600 segments): still planning when the others come (the 300 s one of
    # long_request took over 30 s in the node on a slow 2-core machine, past the others'
    # time limit, which counts their wait)
    slow = client.call_async(request(duration=60.0, search='global'))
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
    assert fast.result().success, fast.result().message
    np.testing.assert_allclose(fast.result().trajectory.points[-1].positions, other_goal,
                               atol=1e-8)
    np.testing.assert_allclose(slow.result().trajectory.points[-1].positions, QT, atol=1e-8)
    assert abs(slow.result().duration - 60.0) < 1e-9 and fast.result().duration == 2.0
    assert bad.result().error_code == E.INVALID_REQUEST
