"""The node's action ``~/plan_trajectory``: feedback while it plans, its result, and
cancellation."""
import os
import time

import numpy as np
import pytest
from rclpy.action import ActionClient
from sensor_msgs.msg import JointState

from riemannian_planner_interfaces.action import PlanTrajectory as PlanAction
from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import ros_client_node, two_link_node, wait_for
from test_node import NAMES, Q0, QT, long_request

E = PlanTrajectory.Response


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_action', 10 + os.getpid() % 13) as node:
        yield node


@pytest.fixture(scope='module')
def node(tmp_path_factory, ros):
    with two_link_node(tmp_path_factory.mktemp('node_action'), ros) as info:
        yield info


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
    r = long_request()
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


def test_exhaustive_search_reports_its_basins_and_answers_a_cancel_with_its_best(node, ros):
    """An exhaustive search through the action: its feedback reports the best cost so far and
    the basins found, and a cancel ends it with the best solution found, as a success."""
    from action_msgs.msg import GoalStatus
    client = ActionClient(ros, PlanAction, '/riemannian_planner/plan_trajectory')
    assert client.wait_for_server(timeout_sec=30)
    goal = PlanAction.Goal(start=JointState(name=NAMES, position=Q0),
                           goal=JointState(name=NAMES, position=QT), duration=2.0,
                           search='exhaustive', time_budget=120.0)
    feedback = []
    fut = client.send_goal_async(goal, feedback_callback=lambda f: feedback.append(f.feedback))
    assert wait_for(fut.done, 30)
    handle = fut.result()
    assert handle.accepted
    # watch it improve, then cancel once it has found two basins (or after 20 s)
    wait_for(lambda: feedback and feedback[-1].basins >= 2, 20)
    t0 = time.monotonic()
    handle.cancel_goal_async()
    res_fut = handle.get_result_async()
    assert wait_for(res_fut.done, 30)
    node['plans'] += 1
    assert time.monotonic() - t0 < 10.0
    wrapped = res_fut.result()
    result = wrapped.result
    assert result.success and result.error_code == E.SUCCESS, result.message
    assert wrapped.status == GoalStatus.STATUS_SUCCEEDED
    assert 'stopped by a cancel' in result.message
    assert result.basins >= 1 and len(result.basin_costs) >= 1
    assert list(result.basin_costs) == sorted(result.basin_costs)
    assert result.cost == pytest.approx(result.basin_costs[0], rel=1e-9)
    assert len(result.trajectory.points) > 10
    assert feedback and max(f.basins for f in feedback) >= 1
    best = [f.best_cost for f in feedback if np.isfinite(f.best_cost)]
    assert best and all(b <= a for a, b in zip(best, best[1:]))


def test_a_goal_cancelled_while_it_waits_ends_canceled_at_once(node, ros):
    """A goal queued behind a long plan and cancelled: it waited for that plan (up to its
    whole time limit, then TIMED_OUT); now it leaves the queue and ends CANCELED at once, and
    the plan before it is not disturbed."""
    from action_msgs.msg import GoalStatus
    client = ActionClient(ros, PlanAction, '/riemannian_planner/plan_trajectory')
    assert client.wait_for_server(timeout_sec=30)
    r = long_request()
    first = client.send_goal_async(PlanAction.Goal(start=r.start, goal=r.goal,
                                                   duration=r.duration, search=r.search))
    assert wait_for(first.done, 30)
    first_result = first.result().get_result_async()
    time.sleep(0.3)   # the long plan is running
    queued = client.send_goal_async(PlanAction.Goal(start=JointState(name=NAMES, position=Q0),
                                                    goal=JointState(name=NAMES, position=QT),
                                                    duration=2.0))
    assert wait_for(queued.done, 30)
    t0 = time.monotonic()
    cancel = queued.result().cancel_goal_async()
    result = queued.result().get_result_async()
    assert wait_for(result.done, 30)
    elapsed = time.monotonic() - t0
    assert not first_result.done(), 'the long plan ahead of it ended first'
    assert wait_for(cancel.done, 10) and len(cancel.result().goals_canceling) == 1
    assert result.result().status == GoalStatus.STATUS_CANCELED, result.result()
    answer = result.result().result
    assert not answer.success and answer.error_code == E.PREEMPTED, answer.message
    assert 'waited in the queue' in answer.message
    assert elapsed < 3.0, f'the cancelled goal ended {elapsed:.2f} s after its cancel'
    assert wait_for(first_result.done, 120)
    assert first_result.result().result.success, first_result.result().result.message
    node['plans'] += 1
