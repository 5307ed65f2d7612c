"""``riemannian-replay`` makes each logged request's planner call as the node made it: logs
written here as the node writes them (the two-link arm, no collision geometry), read back and
re-planned in-process, without a node."""
import argparse
import json
import math
import time

import pytest
import yaml
from geometry_msgs.msg import Pose
from sensor_msgs.msg import JointState
from service_msgs.msg import ServiceEventInfo
from shape_msgs.msg import SolidPrimitive
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from riemannian_planner.model import bundled_urdf, load_urdf_text
from riemannian_planner.ros.recording import PlanLog
from riemannian_planner.ros.replay import _print_table, _regressed, _replan, read_log
from riemannian_planner_interfaces.action import PlanTrajectory as PlanAction
from riemannian_planner_interfaces.msg import CollisionObject, PlanStatus
from riemannian_planner_interfaces.srv import PlanTrajectory

E = PlanTrajectory.Response
NAMES = ['joint1', 'joint2']
Q0, QT = [math.pi / 2, -3 * math.pi / 4], [3 * math.pi / 4, -3 * math.pi / 4]
NODE = '/riemannian_planner'
SRV_EVENT = 'riemannian_planner_interfaces/srv/PlanTrajectory_Event'
_ARGS = argparse.Namespace(params_file=None, urdf=None, cost_tol=1e-3, q_tol=1e-3, quiet=True)
NO_GEOMETRY = dict(enabled=False, margin=0.01, objects=[], request_objects=[])


def _request(duration=2.0, search='', time_budget=0.0, obstacles=(), start=Q0):
    r = PlanTrajectory.Request(duration=duration, search=search, time_budget=time_budget,
                               obstacles=list(obstacles))
    r.start = JointState(name=NAMES if start else [], position=list(start or []))
    r.goal = JointState(name=NAMES, position=QT)
    return r


def _box():
    box = CollisionObject(id='box', operation=CollisionObject.ADD)
    box.header.frame_id = 'base_link'
    box.pose.position.x, box.pose.position.z = 0.2, 1.45
    box.pose.orientation.w = 1.0
    box.primitives = [SolidPrimitive(type=SolidPrimitive.BOX, dimensions=[0.3, 0.4, 0.3])]
    box.primitive_poses = [Pose()]
    box.primitive_poses[0].orientation.w = 1.0
    return box


def _answer(code, message='refused'):
    # (a plan's cost unknown here: NaN, which compares with any; its duration the request's)
    ok = code == E.SUCCESS
    return E(success=ok, error_code=code, message=message, cost=float('nan'),
             duration=2.0 if ok else 0.0)


class _Log:
    """A plan log with the records the node writes for each plan (node.py
    _publish_and_log)."""

    def __init__(self, path, urdf=None):
        self.log = PlanLog(str(path), 'riemannian_planner', 10 ** 8)
        self.seq = 0
        params = {'riemannian_planner': {'ros__parameters': dict(
            planning_joints=NAMES, locked_joint_names=[''], locked_joint_positions=[0.0],
            search='local')}}
        now = time.time_ns()
        self.log.write_plan([
            (f'{NODE}/robot_description', 'std_msgs/msg/String',
             String(data=urdf or load_urdf_text(bundled_urdf('two_link'))), now),
            (f'{NODE}/parameters', 'std_msgs/msg/String',
             String(data=yaml.safe_dump(params)), now)])

    def _head(self, scene, measured):
        now = time.time_ns()
        records = [(f'{NODE}/scene', 'std_msgs/msg/String', String(data=json.dumps(scene)),
                    now)]
        if measured is not None:
            records.append(('/joint_states', 'sensor_msgs/msg/JointState', measured, now))
        return records

    def _status(self, source, answer):
        return (f'{NODE}/status', 'riemannian_planner_interfaces/msg/PlanStatus',
                PlanStatus(source=source, success=answer.success,
                           error_code=answer.error_code, message=answer.message),
                time.time_ns())

    def service(self, request, answer, scene=NO_GEOMETRY, measured=None):
        self.seq += 1
        records = self._head(scene, measured)
        for kind, field, msg in ((ServiceEventInfo.REQUEST_RECEIVED, 'request', request),
                                 (ServiceEventInfo.RESPONSE_SENT, 'response', answer)):
            event = PlanTrajectory.Event()
            event.info = ServiceEventInfo(event_type=kind, sequence_number=self.seq)
            getattr(event, field).append(msg)
            records.append((f'{NODE}/plan/_service_event', SRV_EVENT, event, time.time_ns()))
        self.log.write_plan(records + [self._status('service', answer)])

    def action(self, goal, answer, scene=NO_GEOMETRY):
        result = PlanAction.Result(success=answer.success, error_code=answer.error_code,
                                   message=answer.message, cost=answer.cost)
        self.log.write_plan(self._head(scene, None) + [
            (f'{NODE}/plan_trajectory/goal',
             'riemannian_planner_interfaces/action/PlanTrajectory_Goal', goal, time.time_ns()),
            (f'{NODE}/plan_trajectory/result',
             'riemannian_planner_interfaces/action/PlanTrajectory_Result', result,
             time.time_ns()), self._status('action', answer)])

    def topic(self, measured, goal, trajectory):
        answer = _answer(E.SUCCESS, 'converged')
        self.log.write_plan(self._head(NO_GEOMETRY, measured) + [
            (f'{NODE}/goal', 'sensor_msgs/msg/JointState', goal, time.time_ns()),
            (f'{NODE}/trajectory', 'trajectory_msgs/msg/JointTrajectory', trajectory,
             time.time_ns()), self._status('topic', answer)])

    def replay(self):
        self.log.close()
        contents = read_log(self.log.path)
        assert contents.error is None
        return contents, _replan(contents, _ARGS)


@pytest.fixture
def log(tmp_path):
    return _Log(tmp_path)


def _verdicts(rows):
    return [(r.get('error_code'), r['regression']) for r in rows]


def test_a_request_refused_for_its_time_budget_replays_as_refused(log):
    """The node refuses a bad time budget whatever the search (INVALID_REQUEST); replay left
    the budget out, planned the request and reported 'success changed' (the hostile pass's
    repro A)."""
    refused = _answer(E.INVALID_REQUEST, 'the time budget must be ...')
    log.service(_request(search='global', time_budget=-5.0), refused)
    log.service(_request(search='local', time_budget=math.nan), refused)
    log.service(_request(search='local', time_budget=5.0), _answer(E.SUCCESS, 'converged'))
    contents, rows = log.replay()
    assert [r['regression'] for r in rows[:2]] == ['', ''], rows
    assert all(r['error_code'] == E.INVALID_REQUEST and 'time budget' in r['message']
               for r in rows[:2]), rows
    assert rows[2]['success'], rows[2]   # a good budget plans (a local search ignores it)


def test_an_action_goal_keeps_its_time_budget(log):
    """The same through an action goal: the goal's time budget is read from the log."""
    goal = PlanAction.Goal(start=_request().start, goal=_request().goal, duration=2.0,
                           search='global', time_budget=-5.0)
    log.action(goal, _answer(E.INVALID_REQUEST))
    contents, rows = log.replay()
    assert _verdicts(rows) == [(E.INVALID_REQUEST, '')], rows
    assert contents.plans[0].time_budget == -5.0


def test_request_obstacles_the_node_could_not_check_replay_as_refused(log):
    """A request's own obstacles, while the node held no collision geometry: the node refused
    them ('the request carries obstacles, but the planner holds no clearances'); replay
    dropped them (the scene record says enabled false), planned it and reported 'success
    changed' (repro B). Through a service request and an action goal."""
    refused = _answer(E.INVALID_REQUEST, 'the request carries obstacles, but ...')
    log.service(_request(obstacles=[_box()]), refused)
    log.action(PlanAction.Goal(start=_request().start, goal=_request().goal, duration=2.0,
                               obstacles=[_box()]), refused)
    _, rows = log.replay()
    assert _verdicts(rows) == [(E.INVALID_REQUEST, '')] * 2, rows
    assert all('holds no clearances' in r['message'] for r in rows), rows


def test_a_refusal_replayed_as_another_failure_is_a_regression(log):
    """A failure must replay as the same failure: a logged PLANNING_FAILED that replays as
    INVALID_REQUEST (duration -1) used to pass (both 'failed')."""
    log.service(_request(duration=-1.0), _answer(E.PLANNING_FAILED))
    log.service(_request(duration=-1.0), _answer(E.INVALID_REQUEST))
    _, rows = log.replay()
    assert _verdicts(rows) == [(E.INVALID_REQUEST, 'error code changed'),
                               (E.INVALID_REQUEST, '')], rows
    import io
    table = io.StringIO()
    _print_table(rows, table)
    assert f'error code changed ({E.PLANNING_FAILED} -> {E.INVALID_REQUEST})' in \
        table.getvalue()


def test_an_empty_start_replays_from_the_measured_state_the_log_holds(log):
    """A request with an empty start plans from /joint_states: the log records that state with
    the plan, and replay plans from it; without it (older logs) the plan is skipped, not
    re-planned from nothing (START_STATE_INVALID against the node's success)."""
    measured = JointState(name=NAMES, position=Q0, velocity=[0.0, 0.0])
    ok = _answer(E.SUCCESS, 'converged')
    log.service(_request(start=None), ok, measured=measured)
    log.service(_request(start=None), ok)   # (the state recorded above is not this one's)
    contents, rows = log.replay()
    assert rows[0]['success'] and rows[0]['regression'] == '', rows[0]
    assert 'no measured start' in rows[1].get('skipped', ''), rows[1]
    assert contents.plans[0].measured is not None and contents.plans[1].measured is None


def test_each_topic_plan_is_compared_with_its_own_trajectory(log):
    """A topic plan's trajectory is recorded before its status: it was attached to the topic
    plan before (a false 'trajectory' regression, or none compared)."""
    measured = JointState(name=NAMES, position=Q0)
    trajectories = []
    for k in range(2):
        traj = JointTrajectory(joint_names=NAMES, points=[JointTrajectoryPoint(
            positions=[float(k), 0.0])])
        trajectories.append(traj)
        log.topic(measured, JointState(name=NAMES, position=QT), traj)
    log.log.close()
    plans = read_log(log.log.path).plans
    assert [p.trajectory.points[0].positions[0] if p.trajectory else None
            for p in plans] == [0.0, 1.0]


def test_each_plan_replays_with_the_robot_description_it_was_planned_with(tmp_path):
    """The node records every robot description it installs; replay took the log's first for
    every plan, so the plans after a new description (here: heavier links) replayed with the
    old model and reported a false 'cost changed'."""
    light = load_urdf_text(bundled_urdf('two_link'))
    heavy = light.replace('<mass value="1.0"/>', '<mass value="2.5"/>')
    assert heavy != light
    alone = _Log(tmp_path / 'heavy', heavy)   # a log of the heavy arm alone: its cost
    alone.service(_request(search='local'), _answer(E.SUCCESS, 'converged'))
    _, (only,) = alone.replay()
    mixed = _Log(tmp_path / 'mixed')
    for urdf in (light, heavy, light):
        if urdf is not light or mixed.seq:
            mixed.log.write_plan([(f'{NODE}/robot_description', 'std_msgs/msg/String',
                                   String(data=urdf), time.time_ns())])
        mixed.service(_request(search='local'), _answer(E.SUCCESS, 'converged'))
    contents, rows = mixed.replay()
    assert [p.robot_description for p in contents.plans] == [light, heavy, light]
    assert all(r['success'] for r in rows), rows
    assert rows[1]['cost'] == pytest.approx(only['cost'], rel=1e-9)
    assert rows[0]['cost'] == pytest.approx(rows[2]['cost'], rel=1e-9)
    assert rows[1]['cost'] > 1.5 * rows[0]['cost']   # the two models answer apart
    # and the heavy plan's logged cost replays without a regression
    assert _regressed(dict(rows[1], logged_cost=only['cost'], logged_success=True,
                           logged_error_code=E.SUCCESS), _ARGS) == ''
    # riemannian-batch's requests from a log take each plan's description too
    from riemannian_planner.ros.batch import requests_from_log
    assert [r['urdf'] for r in requests_from_log(mixed.log.path)] == [light, heavy, light]
