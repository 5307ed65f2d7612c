"""The node's parameters changed at run time (riemannian_planner.ros.parameters): validated."""
import os

import pytest

from ros_helpers import connected_client, no_request, ros_client_node, two_link_node, wait_for
from test_node import call, request


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_parameters', 49 + os.getpid() % 13) as node:
        yield node


@pytest.fixture(scope='module')
def node(tmp_path_factory, ros):
    with two_link_node(tmp_path_factory.mktemp('node_parameters'), ros) as info:
        yield info


def test_runtime_parameter_change_is_validated(node, ros):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    cli, _ = connected_client(ros, SetParameters, '/riemannian_planner/set_parameters',
                              warmup=no_request)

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
