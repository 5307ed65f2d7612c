"""What the node answers when a request's duration or its time limit decides the plan.

Duration 0 is the shortest duration within the URDF's limits, and a shorter one is
LIMITS_INFEASIBLE with the shortest feasible duration; a plan past its time limit is TIMED_OUT
with the time it took, and the node serves the next request.
"""
import os
import time

import numpy as np
import pytest

from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import parameter_setter, ros_client_node, two_link_node
from test_node import call, long_request, request

E = PlanTrajectory.Response


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_answers', 62 + os.getpid() % 13) as node:
        yield node


@pytest.fixture(scope='module')
def node(tmp_path_factory, ros):
    with two_link_node(tmp_path_factory.mktemp('node_answers'), ros) as info:
        yield info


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
    set_param = parameter_setter(ros, 10)

    set_param('time_limit', 0.2)
    try:
        t0 = time.monotonic()
        r = call(node['client'], long_request())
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
