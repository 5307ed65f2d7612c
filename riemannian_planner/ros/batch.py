"""``riemannian-batch``: plan every request of a JSONL file or of node logs, on every core or a
Dask cluster, and write the results as JSONL and MCAP with a summary.

The requests and results are those of :mod:`riemannian_planner.batch` (its docstring documents
both formats). This module adds what needs ROS: the requests of a node's MCAP plan logs
(:func:`requests_from_log`) and the MCAP output (:func:`write_mcap`).

MCAP output (profile ``ros2``, written by the node's :class:`.recording.PlanLog`, so rosbag2,
rosbags, Foxglove and ``mcap`` read it like a plan log):

* ``/riemannian_batch/result`` (``std_msgs/msg/String``): one message a request, in input
  order, the result record as JSON without its samples (``t``, ``q``, ``v``, ``a``);
* ``/riemannian_batch/trajectory`` (``trajectory_msgs/msg/JointTrajectory``): one message a
  successful request, its samples (positions, velocities, accelerations, ``time_from_start``),
  as the node would answer;
* both messages of request ``index`` have log and publish time ``start + index`` [ns]
  (``start``: when the file was begun), which joins them; the MCAP sequence number counts the
  messages of each channel.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import List, Optional

from ..batch import BatchFileError, make_requests, read_requests, run_batch, summary_table
from ..console import add_quiet, example_epilog, floats, parse_args, progress

__all__ = ['requests_from_log', 'McapResults', 'write_mcap', 'main', 'build_parser']

RESULT_TOPIC = '/riemannian_batch/result'
TRAJECTORY_TOPIC = '/riemannian_batch/trajectory'


def _state(msg):
    """A JointState as ``({joint: position}, {joint: velocity} or None)``."""
    names = list(msg.name)
    pos = dict(zip(names, (float(x) for x in msg.position)))
    vel = dict(zip(names, (float(x) for x in msg.velocity))) if len(msg.velocity) else None
    return pos, vel


def requests_from_log(path: str, urdf: Optional[str] = None,
                      params_file: Optional[str] = None) -> List[dict]:
    """The requests of a node's MCAP plan log (service, action and topic plans), as dicts of the
    batch request format: the logged robot (or ``urdf``) with the logged parameters (or
    ``params_file``; see :func:`.replay.logged_config`; each plan's robot description, the one
    in force when it was planned), each plan's start, goal, duration,
    cost, search, limits switch and obstacles. ``id``: '<file name>:<k>:<source>'.

    Raises:
        BatchFileError when the file holds no plan, or no robot and no ``urdf`` is given.
    """
    from .replay import logged_config, read_log
    contents = read_log(path)
    if not contents.plans:
        raise BatchFileError(f'{path}: no plan in the log'
                             + (f' (reading stopped: {contents.error})' if contents.error
                                else ''))
    cfg = logged_config(contents, params_file)
    robot_text = urdf or contents.robot_description
    if not robot_text:
        raise BatchFileError(f'{path}: the log holds no robot description; give --urdf')
    kw = cfg.model_kwargs()
    robot = dict(urdf=robot_text, joints=kw['joints'], lock=kw['locked'] or None,
                 gravity=list(kw['gravity']), friction=kw['friction'],
                 frame_drag=[kw['frame_drag'].frame, kw['frame_drag'].c_lin,
                             kw['frame_drag'].c_ang] if kw['frame_drag'] else None,
                 limits={k: list(v) for k, v in kw['limits'].items()} or None,
                 joint_limits=cfg.joint_limits_file if os.path.isfile(
                     cfg.joint_limits_file or '') else None)
    if not cfg.joint_friction:
        robot['friction'] = 0.0
    out = []
    name = os.path.basename(path)
    for k, plan in enumerate(contents.plans):
        start, start_vel = _state(plan.start) if plan.start is not None else ({}, None)
        goal, goal_vel = _state(plan.goal)
        # (each plan's robot description: the one in force when it was planned)
        request = dict(robot, urdf=urdf or plan.robot_description or robot_text,
                       id=f'{name}:{k}:{plan.source}', start=start, goal=goal,
                       start_vel=start_vel, goal_vel=goal_vel, duration=float(plan.duration),
                       cost=plan.cost_kind or cfg.cost, search=plan.search or cfg.search,
                       time_limit=cfg.time_limit, time_budget=cfg.time_budget,
                       samples=cfg.samples,
                       duration_tolerance=cfg.duration_tolerance,
                       duration_scale=cfg.duration_scale,
                       exact_angles=not cfg.continuous_short_way,
                       interpolation_tolerance=cfg.interpolation_tolerance,
                       enforce_limits=bool((plan.limits or {}).get('enforced',
                                                                   cfg.enforce_limits)))
        scene = plan.scene or {}
        if cfg.collision_checking and scene.get('enabled'):
            request['clearance'] = float(scene.get('margin', cfg.clearance))
            request['obstacles'] = list(scene.get('objects', [])) + list(
                scene.get('request_objects', []))
        out.append({k2: v for k2, v in request.items() if v is not None})
    return out


def _trajectory(record):
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    from .conversions import duration_msg
    msg = JointTrajectory(joint_names=list(record['joint_names']))
    for t, q, v, a in zip(record['t'], record['q'], record['v'], record['a']):
        msg.points.append(JointTrajectoryPoint(
            positions=[float(x) for x in q], velocities=[float(x) for x in v],
            accelerations=[float(x) for x in a], time_from_start=duration_msg(float(t))))
    return msg


class McapResults:
    """Writes result records to an MCAP file as they come (see the module docstring)."""

    def __init__(self, path: str):
        from .recording import PlanLog
        self.path = os.path.abspath(path)
        if os.path.exists(self.path):   # the output of an earlier run is replaced
            os.unlink(self.path)
        self._log = PlanLog(os.path.dirname(self.path), 'riemannian_batch', 2 ** 62,
                            path=self.path)
        self._start = time.time_ns()

    def write(self, record: dict):
        from std_msgs.msg import String
        stamp = self._start + int(record['index'])
        summary = {k: v for k, v in record.items() if k not in ('t', 'q', 'v', 'a')}
        records = [(RESULT_TOPIC, 'std_msgs/msg/String',
                    String(data=json.dumps(summary, allow_nan=False)), stamp)]
        if record['success'] and record.get('t'):
            records.append((TRAJECTORY_TOPIC, 'trajectory_msgs/msg/JointTrajectory',
                            _trajectory(record), stamp))
        if not self._log.write_plan(records):
            raise OSError(f'cannot write {self.path}')

    def close(self):
        self._log.close()


def write_mcap(records, path: str):
    """Write result records to an MCAP file (see the module docstring)."""
    out = McapResults(path)
    try:
        for record in records:
            out.write(record)
    finally:
        out.close()


EXAMPLES = example_epilog(
    'riemannian-batch requests.jsonl --output results.jsonl --mcap results.mcap',
    'riemannian-batch requests.jsonl --urdf two_link --search local --workers 2',
    'riemannian-batch log/plans/*.mcap --output replanned.jsonl   # a week of node logs',
    'riemannian-batch requests.jsonl --scheduler tcp://scheduler-host:8786   # a Dask cluster')


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='riemannian-batch',
        description='Plan every request of JSONL files (one JSON object a line; the format is '
                    'in riemannian_planner/batch.py and docs/interface.md) or of node plan logs '
                    '(.mcap), on a process pool of every core or on a Dask cluster, and write '
                    'one result a request, in input order: JSONL (--output) and MCAP (--mcap). '
                    'A failed request is a result; the batch goes on. Options below are the '
                    "defaults of the requests that do not set them (riemannian-plan's "
                    'meaning and units). A summary goes to stdout.',
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('inputs', nargs='+', help='JSONL request files and/or MCAP plan logs')
    p.add_argument('--output', default=None, help='write the results as JSONL to this file')
    p.add_argument('--mcap', default=None, help='write the results as MCAP to this file')
    p.add_argument('--workers', type=int, default=None,
                   help='worker processes of the local pool (default: every core); 0: plan '
                        'in this process')
    p.add_argument('--scheduler', default=None,
                   help='address of a Dask scheduler (tcp://host:8786) to plan on instead')
    p.add_argument('--table', action='store_true',
                   help='print a row for every request (default: the failed ones)')
    g = p.add_argument_group('request defaults')
    g.add_argument('--urdf', default=None, help='URDF file or "two_link", "ur5" (default ur5; '
                   'for logs: the logged robot)')
    g.add_argument('--joints', default=None, help='planning joints, comma-separated')
    g.add_argument('--gravity', type=floats, default=None, help='gx,gy,gz [m/s^2]')
    g.add_argument('--friction', type=float, default=None,
                   help='joint viscous friction of every joint [N m s/rad]')
    g.add_argument('--duration', type=float, default=None, help='T [s] (0: shortest feasible)')
    g.add_argument('--cost', default=None, help='torque, acceleration or euclidean')
    g.add_argument('--search', default=None, help='global or local')
    g.add_argument('--time-limit', type=float, default=None, help='per request [s]')
    g.add_argument('--samples', type=int, default=None, help='output samples')
    g.add_argument('--no-enforce-limits', action='store_true',
                   help='the unconstrained optimum (research)')
    g.add_argument('--params-file', default=None,
                   help='for logs: the node parameters to plan with (default: the logged)')
    add_quiet(p)
    return p


def _defaults(args) -> dict:
    d = dict(urdf=args.urdf, joints=args.joints, gravity=args.gravity, friction=args.friction,
             duration=args.duration, cost=args.cost, search=args.search,
             time_limit=args.time_limit, samples=args.samples)
    if args.no_enforce_limits:
        d['enforce_limits'] = False
    return {k: v for k, v in d.items() if v is not None}


def _requests(args) -> list:
    defaults = _defaults(args)
    items = []
    for path in args.inputs:
        if path.endswith('.mcap'):
            logged = requests_from_log(path, args.urdf, args.params_file)
            # The command line's options replace the log's only where given.
            given = {k: v for k, v in defaults.items() if k != 'urdf'}
            items.extend(make_requests([{**r, **given} for r in logged],
                                       where=lambda i, p=path: f'{p}: plan {i}'))
        else:
            items.extend(read_requests(path, defaults))
    for index, request in enumerate(items):   # one numbering over every input
        request.index = index
    return items


def main(argv=None) -> int:
    args = parse_args(build_parser(), argv)
    try:
        requests = _requests(args)
    except (BatchFileError, OSError) as exc:
        print(f'riemannian-batch: {exc}', file=sys.stderr)
        return 2
    if not requests:
        print('riemannian-batch: no requests', file=sys.stderr)
        return 2
    jsonl = open(args.output, 'w', encoding='utf-8') if args.output else None
    mcap = McapResults(args.mcap) if args.mcap else None
    bar = progress(total=len(requests), desc='planning', quiet=args.quiet, unit='plan')

    def emit(record):
        if jsonl is not None:
            jsonl.write(json.dumps(record, allow_nan=False) + '\n')
            jsonl.flush()
        if mcap is not None:
            mcap.write(record)
        bar.update(1)

    t0 = time.perf_counter()
    try:
        records = run_batch(requests, workers=args.workers, scheduler=args.scheduler,
                            on_result=emit)
    except Exception as exc:  # noqa: BLE001 - the pool itself failed: one line, no traceback
        print(f'riemannian-batch: the batch could not run: {type(exc).__name__}: {exc}',
              file=sys.stderr)
        return 2
    finally:
        bar.close()
        if jsonl is not None:
            jsonl.close()
        if mcap is not None:
            mcap.close()
    print(summary_table(records, time.perf_counter() - t0, every_row=args.table))
    for path in (args.output, args.mcap):
        if path:
            print(f'wrote {path}')
    return 0 if all(r['success'] for r in records) else 1


if __name__ == '__main__':
    sys.exit(main())
