"""The node's health as ``diagnostic_msgs/DiagnosticArray``, for ``/diagnostics``
(rqt_robot_monitor, Foxglove, diagnostic_aggregator).

The node gathers a :class:`Health` (plain values, no ROS types) and this module turns it into
five statuses, each named ``<node>: <part>`` with the robot's name as ``hardware_id``:

* ``lifecycle``: the lifecycle state, the robot and its planning joints;
* ``compiled functions``: the build the plans use now (interpreted, quick build, optimised
  build, vector code) and whether a later one is being built;
* ``planning``: queue length, plans, the last plan's time and result, the last error;
* ``worker``: whether the planning worker runs, and its restarts;
* ``plan log``: writing, stopped (the reason, the plans not logged) or resumed.

Levels follow ROS conventions: OK; WARN when plan logging stopped or the compiler failed;
ERROR when no worker runs in a configured node or the last configure failed. An inactive or
unconfigured node is OK and says its state.
"""
from __future__ import annotations

import dataclasses
from typing import List, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

__all__ = ['Health', 'statuses', 'diagnostic_array', 'signature', 'OK', 'WARN', 'ERROR']

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


@dataclasses.dataclass(frozen=True)
class Health:
    """What the node reports, as plain values."""

    node: str                       # the node's name: the statuses' prefix
    state: str                      # lifecycle state label: unconfigured, inactive, active, ...
    configured: bool                # a model is loaded (inactive or active)
    robot: str = ''                 # the URDF's robot name ('' when none is loaded)
    joints: Tuple[str, ...] = ()    # planning joints, in the trajectory's order
    configure_error: str = ''       # why the last configure failed ('' when it did not)
    stage: str = ''                 # search.problem.Problem.STAGES, '' when unconfigured
    building: bool = False          # a later stage is being built (or waits for a plan)
    compile_error: str = ''         # the compiler's failure (the functions stay interpreted)
    worker_alive: bool = False
    stopping: bool = False          # a cleanup or shutdown is stopping the worker
    restarts: int = 0
    queued: int = 0
    busy: bool = False
    plans: int = 0
    succeeded: int = 0
    failed: int = 0
    refused_busy: int = 0
    refused_inactive: int = 0
    last_plan_stamp: str = ''       # ISO 8601 (UTC) end of the last plan; '' when none
    last_plan_result: str = ''      # "SUCCESS (1)" or the error code's name
    last_solve_time: float = 0.0    # [s]
    last_error: str = ''            # "<CODE (n)>: <message>" of the last failed plan
    log_failed: bool = False
    log_error: str = ''
    log_missed: int = 0
    log_resumptions: int = 0
    log_path: str = ''


def _kv(**values) -> List[KeyValue]:
    return [KeyValue(key=k, value=str(v)) for k, v in values.items()]


def _status(h: Health, part: str, level: int, message: str, **values) -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=f'{h.node}: {part}', message=message,
                            hardware_id=h.robot, values=_kv(**values))


def _lifecycle(h: Health) -> DiagnosticStatus:
    if h.state == 'active':
        level, message = OK, f'active: planning for {h.robot}'
    elif h.configured:
        level, message = OK, f'{h.state}: {h.robot} loaded, requests are refused (NOT_ACTIVE)'
    elif h.configure_error:
        level, message = ERROR, f'{h.state}: configure failed: {h.configure_error}'
    else:
        level, message = OK, f'{h.state}: no robot model, requests are refused (NOT_ACTIVE)'
    return _status(h, 'lifecycle', level, message, state=h.state, robot=h.robot,
                   joints=','.join(h.joints), planning_joints=len(h.joints),
                   configure_error=h.configure_error)


def _compiled(h: Health) -> DiagnosticStatus:
    if not h.configured:
        level, message = OK, 'no functions (unconfigured)'
    elif h.compile_error:
        level, message = WARN, f'{h.stage}: the compiler failed ({h.compile_error})'
    else:
        level = OK
        message = h.stage + (' (a later build is under way)' if h.building else '')
    return _status(h, 'compiled functions', level, message, stage=h.stage,
                   building=str(h.building).lower(), compile_error=h.compile_error)


def _planning(h: Health) -> DiagnosticStatus:
    if not h.configured:
        message = 'not planning (unconfigured)'
    elif h.plans == 0:
        message = 'no plan yet'
    else:
        message = f'{h.plans} plans, the last one {h.last_plan_result}'
    return _status(h, 'planning', OK, message, queue_length=h.queued,
                   planning=str(h.busy).lower(), plans=h.plans, succeeded=h.succeeded,
                   failed=h.failed, refused_busy=h.refused_busy,
                   refused_not_active=h.refused_inactive, last_plan_time=h.last_plan_stamp,
                   last_plan_result=h.last_plan_result,
                   last_solve_time=f'{h.last_solve_time:.3f}', last_error=h.last_error)


def _worker(h: Health) -> DiagnosticStatus:
    if not h.configured:
        level, message = OK, 'no worker (unconfigured)'
    elif h.stopping:
        level, message = OK, 'stopping'
    elif not h.worker_alive:
        level, message = ERROR, 'no planning worker: it died and was not restarted'
    elif h.restarts:
        level, message = OK, f'running (restarted {h.restarts} times)'
    else:
        level, message = OK, 'running'
    return _status(h, 'worker', level, message, alive=str(h.worker_alive).lower(),
                   restarts=h.restarts)


def _log(h: Health) -> DiagnosticStatus:
    if h.log_failed:
        level = WARN
        message = (f'plan logging stopped: {h.log_error}; {h.log_missed} plan(s) not logged; '
                   'planning continues')
        state = 'stopped'
    elif h.log_resumptions:
        level, message, state = OK, f'plan logging resumed: writing {h.log_path}', 'resumed'
    elif h.log_path:
        level, message, state = OK, f'writing {h.log_path}', 'writing'
    else:
        level, message, state = OK, 'no plan logged yet', 'idle'
    return _status(h, 'plan log', level, message, state=state, error=h.log_error,
                   plans_not_logged=h.log_missed, resumptions=h.log_resumptions,
                   file=h.log_path)


def statuses(h: Health) -> List[DiagnosticStatus]:
    """The five statuses of ``h`` (see the module docstring)."""
    return [_lifecycle(h), _compiled(h), _planning(h), _worker(h), _log(h)]


def diagnostic_array(h: Health, stamp) -> DiagnosticArray:
    """``h`` as a DiagnosticArray stamped ``stamp`` (builtin_interfaces/Time)."""
    array = DiagnosticArray(status=statuses(h))
    array.header.stamp = stamp
    return array


def signature(array: DiagnosticArray) -> tuple:
    """What a change is published for: each status's name, level and message (the values,
    such as the queue length, change too often; they go out with the periodic array)."""
    return tuple((s.name, s.level, s.message) for s in array.status)
