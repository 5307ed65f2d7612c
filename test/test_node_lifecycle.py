"""The managed node: a lifecycle client (lifecycle_msgs' ~/change_state, as `ros2 lifecycle set`
sends it) drives it through its states; in each, requests are refused or served as that state
says, and queued requests are answered at a deactivation, never dropped."""
import glob
import os
import time

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.action import ActionClient
from sensor_msgs.msg import JointState

from riemannian_planner_interfaces.action import PlanTrajectory as PlanAction
from riemannian_planner_interfaces.msg import PlanStatus
from riemannian_planner_interfaces.srv import PlanTrajectory

from ros_helpers import (ros_client_node, description_publisher, NodeProcess, connected_client,
                         no_request, two_link_params, unknown_transition, wait_for)
from test_node import NAMES, QT, call, long_request, request

E = PlanTrajectory.Response
NODE = '/riemannian_planner'


@pytest.fixture(scope='module')
def ros():
    with ros_client_node('test_lifecycle', 201 + os.getpid() % 15) as node:
        yield node


def _wait(future, timeout=120.0):
    assert wait_for(future.done, timeout), 'no answer'
    return future.result()


class Lifecycle:
    """A lifecycle client of the node, as `ros2 lifecycle set/get` is one."""

    def __init__(self, ros, proc):
        # Answered once each before the test's own requests (the first transition sent right
        # after wait_for_service once went unanswered in CI: its response was dropped).
        self.change, _ = connected_client(ros, ChangeState, f'{NODE}/change_state', proc,
                                          warmup=unknown_transition)
        self.get, _ = connected_client(ros, GetState, f'{NODE}/get_state', proc,
                                       warmup=no_request)

    def set(self, label: str) -> bool:
        req = ChangeState.Request(transition=Transition(label=label))
        return _wait(self.change.call_async(req)).success

    def state(self) -> str:
        return _wait(self.get.call_async(GetState.Request())).current_state.label


def _refused(answer, state):
    assert not answer.success
    assert answer.error_code == E.NOT_ACTIVE, (answer.error_code, answer.message)
    assert f'the node is {state}' in answer.message, answer.message
    assert len(answer.trajectory.points) == 0


def _served(answer):
    assert answer.success and answer.error_code == E.SUCCESS, answer.message
    assert len(answer.trajectory.points) > 0
    assert list(answer.trajectory.points[-1].positions) == pytest.approx(QT, abs=1e-8)


def _action(action_client, req):
    goal = PlanAction.Goal(start=req.start, goal=req.goal, duration=req.duration)
    handle = _wait(action_client.send_goal_async(goal))
    assert handle.accepted
    return _wait(handle.get_result_async())


def _set_parameter(ros, name, value: int):
    client, _ = connected_client(ros, SetParameters, f'{NODE}/set_parameters', warmup=no_request)
    p = Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                                  integer_value=value))
    return _wait(client.call_async(SetParameters.Request(parameters=[p]))).results[0]


def test_a_lifecycle_client_drives_the_node_through_its_states(tmp_path, ros):
    from riemannian_planner.ros.recording import is_finished
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', autostart=False)
    proc = NodeProcess(params, tmp_path / 'node.log')
    statuses = []
    ros.create_subscription(PlanStatus, f'{NODE}/status', statuses.append, 50)
    goal_pub = ros.create_publisher(JointState, f'{NODE}/goal', 10)
    try:
        lc = Lifecycle(ros, proc)
        assert lc.state() == 'unconfigured'
        client, _ = connected_client(ros, PlanTrajectory, f'{NODE}/plan', proc)
        _refused(call(client, request()), 'unconfigured')
        assert 'configure and activate it' in call(client, request()).message
        # A run-time parameter set while unconfigured is validated, and the next configure
        # uses it: max_queue 0 (no request waits) shows below.
        assert not _set_parameter(ros, 'samples', 1).successful
        assert _set_parameter(ros, 'max_queue', 0).successful

        assert lc.set('configure') and lc.state() == 'inactive'
        assert 'configured in' in proc.output()
        _refused(call(client, request()), 'inactive')
        action = ActionClient(ros, PlanAction, f'{NODE}/plan_trajectory')
        assert action.wait_for_server(timeout_sec=30)
        result = _action(action, request())
        assert result.status == 6  # GoalStatus.STATUS_ABORTED
        _refused(result.result, 'inactive')
        # A topic goal's refusal is its ~/status (plan_id 0: not a plan).
        goal_pub.publish(JointState(name=NAMES, position=QT))
        assert wait_for(lambda: any(s.error_code == E.NOT_ACTIVE for s in statuses), 10)
        refusal = [s for s in statuses if s.error_code == E.NOT_ACTIVE][0]
        assert refusal.plan_id == 0 and refusal.source == 'topic' and not refusal.success
        assert 'inactive' in refusal.message

        assert lc.set('activate') and lc.state() == 'active'
        _served(call(client, request()))
        _served(_action(action, request()).result)
        # max_queue 0, set while unconfigured: a request beside a running plan is busy.
        running = client.call_async(long_request())
        time.sleep(1.0)
        busy = call(client, request())
        assert busy.error_code == E.PLANNING_FAILED and 'busy' in busy.message, busy.message
        # Deactivated mid-plan: the plan under way stops and is answered NOT_ACTIVE.
        t0 = time.monotonic()
        assert lc.set('deactivate') and lc.state() == 'inactive'
        answer = _wait(running, 30)
        assert answer.error_code == E.NOT_ACTIVE, answer.message
        assert 'deactivated while this request was planned' in answer.message
        assert time.monotonic() - t0 < 3.0  # stopped at a solver step, not run to its end
        _refused(call(client, request()), 'inactive')

        assert lc.set('activate') and lc.state() == 'active'
        _served(call(client, request()))
        assert lc.set('deactivate') and lc.set('cleanup') and lc.state() == 'unconfigured'
        _refused(call(client, request()), 'unconfigured')
        # cleanup finished the log's file: every file is complete and readable by indexers.
        files = glob.glob(str(tmp_path / 'logs' / '*.mcap'))
        assert files and all(is_finished(f) for f in files), files

        # Configured again: served again (a new log file).
        assert lc.set('configure') and lc.set('activate') and lc.state() == 'active'
        _served(call(client, request()))
        assert len(glob.glob(str(tmp_path / 'logs' / '*.mcap'))) == len(files) + 1
        # Transitions a state does not have are refused; the state stays.
        assert not lc.set('configure') and lc.state() == 'active'
        assert lc.set('shutdown') and lc.state() == 'finalized'
        answer = call(client, request())
        _refused(answer, 'finalized')
        assert 'start the node again' in answer.message
        assert proc.proc.poll() is None  # finalized, alive, refusing
    finally:
        assert proc.kill() == 0, proc.output()


def test_queued_requests_at_deactivate_are_answered_not_active(tmp_path, ros):
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs')
    proc = NodeProcess(params, tmp_path / 'node.log')
    try:
        lc = Lifecycle(ros, proc)
        assert lc.state() == 'active'  # autostart, the default
        client, _ = connected_client(ros, PlanTrajectory, f'{NODE}/plan', proc)
        running = client.call_async(long_request())
        time.sleep(0.5)
        queued = [client.call_async(request()) for _ in range(4)]
        time.sleep(0.5)
        assert not any(f.done() for f in queued)
        assert lc.set('deactivate')
        answers = [_wait(f, 30) for f in [running] + queued]
        assert all(a.error_code == E.NOT_ACTIVE for a in answers), \
            [(a.error_code, a.message) for a in answers]
        for a in answers[1:]:
            assert 'deactivated before this request was planned' in a.message, a.message
        assert '4 waiting request(s) answered NOT_ACTIVE' in proc.output()
        assert lc.set('activate')
        _served(call(client, request()))
    finally:
        assert proc.kill() == 0, proc.output()


@pytest.mark.parametrize('before', [(), ('configure',), ('configure', 'activate')],
                         ids=['unconfigured', 'inactive', 'active'])
def test_shutdown_from_every_state(tmp_path, ros, before):
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', autostart=False)
    proc = NodeProcess(params, tmp_path / 'node.log')
    try:
        lc = Lifecycle(ros, proc)
        for label in before:
            assert lc.set(label)
        assert lc.set('shutdown') and lc.state() == 'finalized'
        client, _ = connected_client(ros, PlanTrajectory, f'{NODE}/plan', proc)
        _refused(call(client, request()), 'finalized')
        assert not lc.set('configure') and lc.state() == 'finalized'
    finally:
        assert proc.kill() == 0, proc.output()


def test_a_failed_configure_leaves_the_node_unconfigured_with_the_reason(tmp_path, ros):
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', autostart=False,
                             urdf_path=str(tmp_path / 'missing.urdf'))
    proc = NodeProcess(params, tmp_path / 'node.log')
    try:
        lc = Lifecycle(ros, proc)
        assert not lc.set('configure') and lc.state() == 'unconfigured'
        assert 'configure failed' in proc.output() and 'missing.urdf' in proc.output()
        client, _ = connected_client(ros, PlanTrajectory, f'{NODE}/plan', proc)
        _refused(call(client, request()), 'unconfigured')
        assert lc.set('shutdown') and lc.state() == 'finalized'
    finally:
        assert proc.kill() == 0, proc.output()


def test_autostart_that_cannot_configure_stops_with_the_reason(tmp_path):
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs',
                             urdf_path=str(tmp_path / 'missing.urdf'))
    proc = NodeProcess(params, tmp_path / 'node.log')
    assert wait_for(lambda: proc.proc.poll() is not None, 60)
    out = proc.output()
    assert proc.proc.returncode == 1 and 'cannot start' in out and 'missing.urdf' in out, out
    proc.kill()


def test_unconfigured_keeps_the_newest_robot_description_and_refuses_the_workcell(tmp_path,
                                                                                  ros):
    from std_msgs.msg import String

    from riemannian_planner.collision_figures import two_link_with_collisions
    from riemannian_planner_interfaces.srv import ClearScene
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', autostart=False)
    proc = NodeProcess(params, tmp_path / 'node.log')
    pub = description_publisher(ros)
    try:
        lc = Lifecycle(ros, proc)
        clear = ros.create_client(ClearScene, f'{NODE}/clear_scene')
        assert clear.wait_for_service(timeout_sec=30)
        r = _wait(clear.call_async(ClearScene.Request()))
        assert not r.success and 'unconfigured' in r.message and 'configure it first' in r.message
        # The plain two-link URDF (urdf_path) has no collision geometry; the description sent
        # while unconfigured has: the configure takes it, and the workcell can change.
        pub.publish(String(data=two_link_with_collisions()))
        time.sleep(1.0)
        assert lc.set('configure') and lc.state() == 'inactive'
        assert 'robot model from the robot_description topic' in proc.output()
        r = _wait(clear.call_async(ClearScene.Request()))
        assert r.success, r.message   # inactive: the workcell changes
        # cleanup releases it; the same description configures again (kept, not consumed).
        assert lc.set('cleanup')
        r = _wait(clear.call_async(ClearScene.Request()))
        assert not r.success and 'configure it first' in r.message
        assert lc.set('configure')
        assert proc.output().count('robot model from the robot_description topic') == 2
    finally:
        ros.destroy_publisher(pub)
        assert proc.kill() == 0, proc.output()


def test_a_configure_waits_for_the_robot_description_topic(tmp_path, ros):
    """The description arrives while the configure transition waits for it: the executor's
    other threads deliver it (the transition does not block them)."""
    import threading

    from std_msgs.msg import String

    from riemannian_planner.model import bundled_urdf
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', autostart=False,
                             urdf_path='', robot_description_timeout=20.0)
    proc = NodeProcess(params, tmp_path / 'node.log')
    pub = description_publisher(ros)
    try:
        lc = Lifecycle(ros, proc)
        later = threading.Timer(2.0, lambda: pub.publish(
            String(data=open(bundled_urdf('two_link')).read())))
        t0 = time.monotonic()
        later.start()
        assert lc.set('configure'), proc.output()
        assert 2.0 <= time.monotonic() - t0 < 15.0   # it waited, and not the whole timeout
        assert 'robot model from the robot_description topic' in proc.output()
        assert lc.set('activate')
        client, _ = connected_client(ros, PlanTrajectory, f'{NODE}/plan', proc)
        _served(call(client, request()))
    finally:
        ros.destroy_publisher(pub)
        assert proc.kill() == 0, proc.output()


def test_a_scene_change_refused_while_unconfigured_counts_no_object(tmp_path, ros):
    """While unconfigured the node holds no model, and the next configure reads the workcell
    afresh from the parameters: a refused ApplyCollisionObjects said object_count 2 (the
    run-time objects of before the cleanup, which that configure drops)."""
    from riemannian_planner_interfaces.srv import ApplyCollisionObjects
    from test_node_collision import _disc_msg, two_link_with_collisions
    urdf = two_link_with_collisions(tmp_path / 'two_link.urdf')
    params = two_link_params(tmp_path / 'params.yaml', tmp_path / 'logs', urdf_path=urdf,
                             autostart=False)
    proc = NodeProcess(params, tmp_path / 'node.log')
    try:
        lc = Lifecycle(ros, proc)
        apply = ros.create_client(ApplyCollisionObjects, f'{NODE}/apply_collision_objects')
        assert apply.wait_for_service(timeout_sec=30)
        assert lc.set('configure') and lc.state() == 'inactive'
        boxes = [_disc_msg(oid=f'box{k}', pose=(0.0, 1.0 + k, 0.0)) for k in range(2)]
        added = call(apply, ApplyCollisionObjects.Request(objects=boxes))
        assert added.success and added.object_count == 2, added.message
        assert lc.set('cleanup') and lc.state() == 'unconfigured'
        refused = call(apply, ApplyCollisionObjects.Request(objects=[_disc_msg(oid='late')]))
        assert not refused.success and 'unconfigured' in refused.message, refused.message
        assert refused.object_count == 0
        # configured again: the parameters' workcell (none), then the node's own count
        assert lc.set('configure')
        again = call(apply, ApplyCollisionObjects.Request(objects=[_disc_msg(oid='box0')]))
        assert again.success and again.object_count == 1, again.message
    finally:
        proc.kill()
