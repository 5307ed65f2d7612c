"""``riemannian-replay``: turn plan logs into regression tests, or replay their inputs.

``riemannian-replay LOG.mcap [...]`` re-plans every logged request (service, action and topic
plans) with the current code and the parameters the log recorded (or ``--params-file``; logs
without recorded parameters use the package's ``config/planner.yaml``; the robot is the one
logged in the file unless ``--urdf`` says otherwise) and compares with the logged answer:

* success must be the same, and a failure's error code (a refusal replays as the same
  refusal: each request makes the node's planner call, with its time budget and obstacles,
  and the node's checks of the trajectory);
* cost within ``--cost-tol`` (relative, default 1e-3);
* duration within 1e-6 s;
* largest joint deviation between the two trajectories, on the logged time samples, within
  ``--q-tol`` [rad] (default 1e-3).

It prints a table and exits 1 when any plan regressed, 2 when a file could not be read whole:
not at all, or truncated or corrupted (an unfinished log, a copy of one being written). Such a
file is read up to the damage, its plans replayed and reported as any others (the message says
where reading stopped), and the exit status is 2 all the same, so that a regression test over
logs does not pass on a damaged one.

An unfinished log and its recovered copy (``X.mcap`` and ``X.recovered.mcap``, which the node
writes at start) hold the same plans: of the two given together (``riemannian-replay dir/*.mcap``)
one is replayed, the other named as skipped. That is the copy, the finished file, unless the log
reads whole (it was finished after all: the copy was made while it was being written) or holds
more messages (the copy is stale: made before the log had grown).

``riemannian-replay --play LOG.mcap`` publishes the file's ``/joint_states`` and goal messages
into a running node with their original timing (there is no ``ros2 bag play`` in these wheels),
so that topic-triggered replanning can be tested offline.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import struct
import sys
import time
from typing import List, Optional

import numpy as np
import yaml

from ..console import add_quiet, example_epilog, progress
from ..search.duration import DURATION_CUT_SHORT
from ..search.planner import CUT_SHORT

__all__ = ['read_log', 'logged_config', 'LoggedPlan', 'one_of_each_log', 'main']

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@dataclasses.dataclass
class LoggedPlan:
    """One logged plan: what was asked and what was answered."""

    source: str
    stamp_ns: int
    start: object          # sensor_msgs/JointState
    goal: object
    duration: float
    cost_kind: str
    search: str
    answer: object         # a PlanTrajectory Response / action Result / PlanStatus
    trajectory: object = None
    limits: Optional[dict] = None   # the limits in force: {'enforced': bool, 'joints': {...}}
    scene: Optional[dict] = None    # the workcell: {enabled, margin, objects, request_objects}
    time_budget: float = 0.0        # the request's (0: the node's)
    obstacles: tuple = ()           # the request's own (CollisionObject messages)
    measured: object = None         # the /joint_states start an empty start planned from
    robot_description: Optional[str] = None   # the URDF in force when it was planned


@dataclasses.dataclass
class LogContents:
    plans: List[LoggedPlan]
    robot_description: Optional[str]   # the first one recorded (each plan has its own)
    parameters: Optional[dict]
    messages: list           # (topic, type_name, log_time_ns, msg) in file order
    error: Optional[str]     # why reading stopped early, if it did


def _message_class(type_name: str):
    """The rclpy class of 'pkg/msg/Name', 'pkg/srv/Name_Part' or 'pkg/action/Name_Part'."""
    import importlib
    pkg, kind, name = type_name.split('/')
    module = importlib.import_module(f'{pkg}.{kind}')
    if kind == 'msg':
        return getattr(module, name)
    base, _, part = name.rpartition('_')
    return getattr(getattr(module, base), part)


def read_log(path: str) -> LogContents:
    """Read a plan log with the MCAP stream reader (which also reads unfinished files)."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from rclpy.serialization import deserialize_message

    schemas, channels, messages = {}, {}, []
    error = None
    try:
        with open(path, 'rb') as f:
            for record in StreamReader(f, skip_magic=False, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    ch = channels[record.channel_id]
                    type_name = schemas[ch.schema_id].name
                    msg = deserialize_message(record.data, _message_class(type_name))
                    messages.append((ch.topic, type_name, record.log_time, msg))
    except Exception as exc:  # noqa: BLE001 - any damage ends the reading where it is
        # (McapError, a truncated record's EOFError, a bad schema's KeyError or ValueError, ...)
        error = f'{type(exc).__name__}: {exc}' if str(exc) else type(exc).__name__
        if isinstance(exc, struct.error):   # (a file shorter than a record's header)
            error = f'not an MCAP log, or cut short: {exc}'
    return _assemble(messages, error)


def one_of_each_log(paths) -> tuple:
    """The logs to replay, in their order, without the one of each log and recovered copy
    pair that holds the same plans (the module's docstring says which); (the logs, {path:
    LogContents} of those read to choose, {skipped path: the one replayed instead})."""
    from .recording import RECOVERED
    given = {os.path.abspath(p): p for p in paths}
    contents, skipped = {}, {}
    for path in paths:
        source = path[:-len(RECOVERED)] + '.mcap' if path.endswith(RECOVERED) else ''
        if not source or os.path.abspath(source) not in given:
            continue
        source = given[os.path.abspath(source)]
        if not (os.path.isfile(path) and os.path.isfile(source)):
            continue   # (main reports the missing one)
        for p in (path, source):
            if p not in contents:
                contents[p] = read_log(p)
        log, copy = contents[source], contents[path]
        if log.error is None or len(log.messages) > len(copy.messages):
            skipped[path] = source
        else:
            skipped[source] = path
    return [p for p in paths if p not in skipped], contents, skipped


def _assemble(messages, error) -> LogContents:
    from service_msgs.msg import ServiceEventInfo
    plans, requests = [], {}
    urdf, params, first_urdf = None, None, None
    last_js, pending_goal, pending_action = None, None, None
    limits, scene = None, None
    count = 0
    for topic, type_name, stamp, msg in messages:
        if len(plans) > count:   # a plan just completed: the limits recorded before it
            for plan in plans[count:]:
                plan.limits, plan.scene, plan.robot_description = limits, scene, urdf
            count = len(plans)
            # (a state is recorded with the plan that started from it, not for later ones)
            last_js = None
        if topic.endswith('/limits') and type_name == 'std_msgs/msg/String':
            try:
                limits = json.loads(msg.data)
            except ValueError:
                limits = None
        elif topic.endswith('/scene') and type_name == 'std_msgs/msg/String':
            try:
                scene = json.loads(msg.data)
            except ValueError:
                scene = None
        elif topic.endswith('/robot_description'):
            # (each log file starts with the one in force; the node records every new one
            # it installs, and the plans after it used that one)
            urdf = msg.data
            first_urdf = first_urdf or urdf
        elif topic.endswith('/parameters'):
            params = params or yaml.safe_load(msg.data)
        elif topic == '/joint_states' or topic.endswith('/joint_states'):
            last_js = msg
        elif topic.endswith('/goal') and type_name == 'sensor_msgs/msg/JointState':
            pending_goal = (stamp, msg, last_js, None)
        elif topic.endswith('/plan/_service_event'):
            seq = msg.info.sequence_number
            if msg.info.event_type == ServiceEventInfo.REQUEST_RECEIVED and msg.request:
                requests[seq] = (stamp, msg.request[0])
            elif msg.info.event_type == ServiceEventInfo.RESPONSE_SENT and msg.response \
                    and seq in requests:
                t, req = requests.pop(seq)
                plans.append(LoggedPlan('service', t, req.start, req.goal, req.duration,
                                        req.cost, req.search, msg.response[0],
                                        msg.response[0].trajectory,
                                        time_budget=req.time_budget,
                                        obstacles=tuple(req.obstacles), measured=last_js))
        elif topic.endswith('/plan_trajectory/goal'):
            pending_action = (stamp, msg, last_js)
        elif topic.endswith('/plan_trajectory/result') and pending_action is not None:
            t, g, js = pending_action
            # (older logs recorded a goal without its obstacles and time budget: 0, none)
            plans.append(LoggedPlan('action', t, g.start, g.goal, g.duration, g.cost, g.search,
                                    msg, msg.trajectory, time_budget=g.time_budget,
                                    obstacles=tuple(g.obstacles), measured=js))
            pending_action = None
        elif topic.endswith('/status') and msg.source == 'topic' and pending_goal is not None:
            t, goal, js, traj = pending_goal
            plans.append(LoggedPlan('topic', t, js, goal, 0.0, '', '', msg, traj))
            pending_goal = None
        elif topic.endswith('/trajectory') and pending_goal is not None:
            # (recorded before the plan's status: the trajectory of the goal pending, not of
            # the topic plan before it)
            pending_goal = pending_goal[:3] + (msg,)
    for plan in plans[count:]:
        plan.limits, plan.scene, plan.robot_description = limits, scene, urdf
    return LogContents(plans, first_urdf, params, messages, error)


def _positions(traj):
    t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9
                  for p in traj.points])
    q = np.array([list(p.positions) for p in traj.points])
    return t, q


def _load_params(path: Optional[str]) -> dict:
    path = path or os.path.join(ROOT, 'config', 'planner.yaml')
    with open(path) as f:
        data = yaml.safe_load(f)
    return next(iter(data.values()))['ros__parameters']


def logged_config(contents: LogContents, params_file: Optional[str] = None):
    """The node configuration a log was planned with: the parameters it recorded (the node's,
    defaults included), unless ``params_file`` is given; logs without recorded parameters use
    the package's ``config/planner.yaml``. Returns a :class:`.parameters.NodeConfig`."""
    from .parameters import PARAMETERS, NodeConfig
    values = {k: v[0] for k, v in PARAMETERS.items()}
    if params_file is None and contents.parameters:
        logged = next(iter(contents.parameters.values())).get('ros__parameters', {})
        values.update({k: v for k, v in logged.items()
                       if k in PARAMETERS or k.startswith('workcell.')})
    else:
        values.update(_load_params(params_file))
    return NodeConfig.from_parameters(values)


def _replan(contents: LogContents, args):
    """Re-plan each logged request in-process; returns rows of the comparison table."""
    from .answers import E, error_code
    from .conversions import PlanCall
    from .scene import root_link
    from ..exceptions import InvalidRequest, PlannerError
    from ..model import RobotModel, load_urdf_text
    from ..exceptions import ModelError
    from ..limits import JointLimits, load_joint_limits
    from ..search import Planner
    from ..clearance import Clearance
    from ..collision import Obstacle, Scene, robot_geometry

    cfg = logged_config(contents, args.params_file)
    given = load_urdf_text(args.urdf) if args.urdf else None
    if given is None and contents.robot_description is None:
        raise PlannerError('the log holds no robot description; give --urdf')
    robots = {}   # robot description -> its model, planner and geometry, or why it fails

    def robot(urdf: str) -> argparse.Namespace:
        """The model, planner and geometry of one robot description, built once per replay:
        a log holds every description the node installed, and each plan is re-planned with
        the one in force when it was planned."""
        if urdf not in robots:
            try:
                robots[urdf] = build(urdf)
            except (PlannerError, ModelError) as exc:
                robots[urdf] = exc
        if isinstance(robots[urdf], Exception):
            raise robots[urdf]
        return robots[urdf]

    def build(urdf: str) -> argparse.Namespace:
        model = RobotModel(urdf, **cfg.model_kwargs())
        settings = cfg.planner_settings(model.n)
        try:   # the limits the parameters name (a joint_limits.yaml, where it is found)
            configured = load_joint_limits(model, cfg.joint_limits_file)
        except ModelError as exc:
            # (the URDF's; a log's plans record the limits they held, and replay takes those)
            print(f'riemannian-replay: the joint limits file is not used: {exc}',
                  file=sys.stderr)
            configured = None
        planner = Planner(model, settings, configured)
        geometry, geometry_error = None, ''
        if cfg.collision_checking:
            try:   # meshes through package:// (the logged mesh_directories, the ament index)
                from ament_index_python.packages import get_package_share_directory
                urdf_dir = os.path.dirname(os.path.abspath(args.urdf)) if args.urdf and \
                    not args.urdf.lstrip().startswith('<') else ''
                from ..model import default_srdf
                srdf = cfg.robot_description_semantic or cfg.srdf_path or default_srdf(urdf)
                geometry = robot_geometry(model, srdf, cfg.mesh_directories, urdf_dir,
                                          get_package_share_directory)
            except PlannerError as exc:
                geometry_error = f'the robot geometry cannot be read: {exc}'
        return argparse.Namespace(
            model=model, settings=settings, planner=planner, configured=planner.limits,
            geometry=geometry, geometry_error=geometry_error, base_frame=root_link(urdf))

    robot(given or contents.robot_description)   # (the first: a description that fails
    #                                               to build is an error of the whole log)
    rows = []
    for plan in progress(contents.plans, desc='re-planning', quiet=args.quiet):
        row = dict(source=plan.source, logged_success=bool(plan.answer.success),
                   logged_error_code=int(plan.answer.error_code),
                   logged_cost=float(plan.answer.cost), logged_duration=float(
                       plan.answer.duration), success=False, error_code=E.FAILURE,
                   cost=float('nan'), duration=float('nan'))
        skipped = not_reproducible(plan)
        if skipped:
            row.update(regression='', skipped=skipped)
            rows.append(row)
            continue
        try:
            # (a plan logged before any description: the first one the log holds)
            arm = robot(given or plan.robot_description or contents.robot_description)
            model, settings, planner, configured, geometry, geometry_error, base_frame = (
                arm.model, arm.settings, arm.planner, arm.configured, arm.geometry,
                arm.geometry_error, arm.base_frame)
            # The limits the log recorded with this plan (older logs: the URDF's).
            if plan.limits is not None and not args.params_file:
                # (and the settings a request's empty fields took, where recorded: a cost
                # changed at run time)
                logged = {k: v for k, v in plan.limits.get('settings', {}).items()
                          if k in REPLAYED_SETTINGS}
                planner.settings = dataclasses.replace(
                    settings, enforce_limits=bool(plan.limits.get('enforced', True)),
                    **logged)
                planner.set_limits(JointLimits.from_dict(model.joint_names,
                                                         plan.limits.get('joints', {})))
            else:
                planner.settings = settings
                planner.set_limits(configured)
            # The workcell the log recorded with this plan.
            recorded = plan.scene or {}
            if recorded.get('enabled', geometry is not None and not plan.scene):
                if geometry is None:
                    raise PlannerError(geometry_error or 'the log plans among obstacles but '
                                       'the robot has no collision geometry here')
                scene = Scene.from_list(recorded.get('objects', []), cfg.max_scene_objects)
                clearance = Clearance(geometry, scene, float(recorded.get('margin',
                                                                          cfg.clearance)))
                planner.set_limits(planner.limits.with_clearance(clearance))
            # The node's call, with its checks: the request's obstacles (whether or not the
            # node held geometry: it refused them without), time budget, duration 0.
            start = plan.start
            if plan.source != 'topic' and not start.name:
                start = plan.measured   # an empty start: the measured state
            call = PlanCall.of(model, start, plan.goal, plan.duration, plan.cost_kind,
                               plan.search, plan.time_budget, plan.obstacles, base_frame)
            if not plan.obstacles and recorded.get('request_objects_refused'):
                # (a log whose action goals were recorded without their obstacles)
                raise InvalidRequest(recorded['request_objects_refused'], 'obstacles')
            if not plan.obstacles:
                call.obstacles = [Obstacle.from_dict(o)
                                  for o in recorded.get('request_objects', [])]
            r = call.solve(planner, cfg)
            problem = call.check(planner, r)
            if problem is not None:
                raise CheckFailed(f'the solver returned a trajectory that fails a check: '
                                  f'{problem}')
            row.update(success=True, error_code=E.SUCCESS, cost=r.cost, duration=r.duration)
            if plan.trajectory is not None and len(plan.trajectory.points):
                t_old, q_old = _positions(plan.trajectory)
                q_new = np.column_stack([np.interp(t_old, r.trajectory.t, r.trajectory.q[:, k])
                                         for k in range(model.n)])
                row['dq'] = float(np.max(np.abs(q_new - q_old)))
        except Exception as exc:  # noqa: BLE001 - one plan that cannot be replayed is a row
            # (the node's code of each error: its answers' table, or a crash's)
            known = isinstance(exc, (PlannerError, ModelError))
            row.update(success=False, cost=float('nan'), duration=float('nan'),
                       error_code=E.INVALID_MOTION_PLAN if isinstance(exc, CheckFailed) else
                       error_code(exc) if known else E.CRASH,
                       message=str(exc) if known else
                       f'cannot re-plan: {type(exc).__name__}: {exc}')
        row['regression'] = _regressed(row, args)
        rows.append(row)
    return rows


#: the planner settings a plan's log records that replay takes (the defaults of a request's
#: empty fields, and its output)
REPLAYED_SETTINGS = ('cost', 'search', 'time_limit', 'time_budget', 'samples',
                     'interpolation_tolerance')


def not_reproducible(plan: LoggedPlan) -> str:
    """Why a logged plan is not one a re-plan must reproduce ('' if it is): cancelled or
    stopped by the lifecycle, timed out, invalidated by a scene change while it was planned
    (the log holds the scene it was planned in), an exhaustive search (what it finds depends on its
    time budget and the machine's speed), an answer the node's time limit cut short (the best
    found by then), or planned from a measured state the log does not hold (a topic goal's or
    an empty start's: the node had none, or an older log did not record it)."""
    from riemannian_planner_interfaces.srv import PlanTrajectory
    answer = plan.answer
    if answer.error_code == PlanTrajectory.Response.PREEMPTED:
        return 'skipped (cancelled)'
    if answer.error_code == PlanTrajectory.Response.NOT_ACTIVE:
        return 'skipped (stopped by the lifecycle)'
    if answer.error_code == PlanTrajectory.Response.TIMED_OUT:
        return 'skipped (timed out)'
    if answer.error_code == \
            PlanTrajectory.Response.MOTION_PLAN_INVALIDATED_BY_ENVIRONMENT_CHANGE:
        return 'skipped (invalidated by a scene change during the plan)'
    if 'exhaustive' in (plan.search, getattr(answer, 'search', '')):
        return 'skipped (exhaustive search)'
    message = getattr(answer, 'message', '')
    if CUT_SHORT in message or DURATION_CUT_SHORT in message:
        return 'skipped (cut short by the time limit)'
    start = plan.start if plan.source == 'topic' or plan.start is None or plan.start.name \
        else getattr(plan, 'measured', None)
    if start is None or not start.name:
        return 'skipped (no measured start state in the log)'
    return ''


class CheckFailed(Exception):
    """A re-plan's trajectory failed the node's checks (the node answers
    INVALID_MOTION_PLAN)."""


def _regressed(row, args) -> str:
    if row['success'] != row['logged_success']:
        return 'success changed'
    if not row['success']:
        # a refusal replays as the same refusal (INVALID_REQUEST is not PLANNING_FAILED)
        logged = row.get('logged_error_code', row['error_code'])
        return 'error code changed' if row['error_code'] != logged else ''
    if abs(row['cost'] - row['logged_cost']) > args.cost_tol * max(abs(row['logged_cost']),
                                                                   1e-12):
        return 'cost'
    if abs(row['duration'] - row['logged_duration']) > 1e-6:
        return 'duration'
    if row.get('dq', 0.0) > args.q_tol:
        return 'trajectory'
    return ''


def _print_table(rows, out=sys.stdout):
    out.write(f'{"#":>3} {"source":8} {"ok(log/now)":12} {"cost log":>12} {"cost now":>12} '
              f'{"T log":>7} {"T now":>7} {"max dq":>9}  verdict\n')
    for i, r in enumerate(rows):
        ok = f'{int(r["logged_success"])}/{int(r["success"])}'
        out.write(f'{i:>3} {r["source"]:8} {ok:12} {r["logged_cost"]:12.6g} {r["cost"]:12.6g} '
                  f'{r["logged_duration"]:7.3f} {r["duration"]:7.3f} '
                  f'{r.get("dq", float("nan")):9.2e}  '
                  f'{_verdict(r)}\n')


def _verdict(row) -> str:
    if row['regression'] == 'error code changed':
        return f'error code changed ({row["logged_error_code"]} -> {row["error_code"]})'
    return row['regression'] or row.get('skipped') or 'ok'


def play(contents: LogContents, node_name: str, rate: float = 1.0) -> int:
    """Publish the logged /joint_states and goal messages with their original timing."""
    import rclpy
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('riemannian_replay_player')
    pubs = {}
    try:
        inputs = [(t, topic, msg) for topic, type_name, t, msg in contents.messages
                  if type_name == 'sensor_msgs/msg/JointState' and (
                      topic.endswith('/joint_states') or topic.endswith('/goal'))]
        if not inputs:
            print('riemannian-replay: the log holds no /joint_states or goal messages',
                  file=sys.stderr)
            return 2
        for _, topic, _ in inputs:
            target = topic if topic.endswith('/joint_states') else f'/{node_name}/goal'
            if target not in pubs:
                pubs[target] = node.create_publisher(JointState, target, 10)
        # Start only when the node listens on every topic (messages before that are lost).
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and any(p.get_subscription_count() == 0
                                                  for p in pubs.values()):
            time.sleep(0.05)
        missing = [t for t, p in pubs.items() if p.get_subscription_count() == 0]
        if missing:
            print(f'riemannian-replay: nobody subscribes to {", ".join(missing)}',
                  file=sys.stderr)
            return 2
        time.sleep(0.5)  # let the subscriptions match the publishers both ways
        t0, wall0 = inputs[0][0], time.monotonic()
        for t, topic, msg in inputs:
            target = topic if topic.endswith('/joint_states') else f'/{node_name}/goal'
            delay = (t - t0) * 1e-9 / rate - (time.monotonic() - wall0)
            if delay > 0:
                time.sleep(delay)
            pubs[target].publish(msg)
        time.sleep(0.5)
        print(f'published {len(inputs)} messages')
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog='riemannian-replay', description=__doc__,
        epilog=example_epilog('riemannian-replay log/plans/plans_20261216T101500.mcap '
                              '--output replay.json',
                              'riemannian-replay --play log/plans/plans_20261216T101500.mcap '
                              '--rate 2'),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('logs', nargs='+', help='MCAP plan logs')
    p.add_argument('--play', action='store_true',
                   help='publish the logged /joint_states and goals into a running node')
    p.add_argument('--node', default='riemannian_planner', help='node name for --play')
    p.add_argument('--rate', type=float, default=1.0, help='playback speed factor for --play')
    p.add_argument('--params-file', default=None, help='parameters to re-plan with')
    p.add_argument('--urdf', default=None, help='robot to re-plan with (default: the logged)')
    p.add_argument('--cost-tol', type=float, default=1e-3, help='relative cost tolerance')
    p.add_argument('--q-tol', type=float, default=1e-3, help='joint deviation tolerance [rad]')
    p.add_argument('--output', default=None,
                   help='also write the comparison as JSON (one object per log) to this file')
    add_quiet(p)
    args = p.parse_args(argv)
    status, report = 0, []
    for path in args.logs:
        if not os.path.isfile(path):
            why = 'a directory, not a log file' if os.path.isdir(path) else 'no such file'
            print(f'riemannian-replay: {path}: {why}', file=sys.stderr)
            return 2
    logs, read, skipped = one_of_each_log(args.logs)
    for path, instead in skipped.items():
        print(f'{path}: skipped, the same plans as {instead}')
    for path in logs:
        contents = read.pop(path, None) or read_log(path)
        print(f'{path}: {len(contents.messages)} messages, {len(contents.plans)} plans'
              + (f'; reading stopped early: {contents.error}' if contents.error else ''))
        if not contents.messages:
            print(f'riemannian-replay: {path}: nothing readable', file=sys.stderr)
            return 2
        if args.play:
            status = max(status, play(contents, args.node, args.rate))
            continue
        try:
            rows = _replan(contents, args)
        except Exception as exc:  # noqa: BLE001 - report, never a traceback
            print(f'riemannian-replay: {path}: cannot re-plan: {exc}', file=sys.stderr)
            return 2
        _print_table(rows)
        report.append(dict(log=path, error=contents.error, rows=[
            {k: None if isinstance(v, float) and not np.isfinite(v) else v for k, v in r.items()}
            for r in rows]))
        bad = [r for r in rows if r['regression']]
        skipped = sum(1 for r in rows if r.get('skipped'))
        print(f'{len(rows) - len(bad) - skipped} passed, {len(bad)} failed, {skipped} skipped')
        if bad:
            status = max(status, 1)
        if contents.error:
            status = max(status, 2)
    if args.output:
        with open(args.output, 'w', encoding='utf-8') as f:
            json.dump(report, f, indent=1, allow_nan=False)
    return status


if __name__ == '__main__':
    sys.exit(main())
