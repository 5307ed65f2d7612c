"""What the node answers: a request's job as the scheduler carries it, the answer it gets, and
the one table from library errors to the answer's error code (MoveIt's values where one fits)."""
from __future__ import annotations

import dataclasses

from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from riemannian_planner_interfaces.srv import PlanTrajectory

from ..exceptions import (Cancelled, CollisionFound, GoalInCollision, InvalidRequest,
                          LimitsInfeasible, PlannerError, SolverFailed, StartInCollision,
                          TimedOut)

__all__ = ['E', 'Job', 'Answer', 'ERROR_CODES', 'error_code', 'SRV_EVENT', 'GOAL_TYPE',
           'RESULT_TYPE', 'describe_active']

E = PlanTrajectory.Response
SRV_EVENT = 'riemannian_planner_interfaces/srv/PlanTrajectory_Event'
GOAL_TYPE = 'riemannian_planner_interfaces/action/PlanTrajectory_Goal'
RESULT_TYPE = 'riemannian_planner_interfaces/action/PlanTrajectory_Result'


@dataclasses.dataclass
class Job:
    source: str                 # 'service', 'action' or 'topic'
    start: JointState
    goal: JointState
    duration: float
    cost: str
    search: str
    obstacles: tuple = ()   # the request's own obstacles (collision.Obstacle)
    time_budget: float = 0.0   # an exhaustive search's budget [s] (0: the node's)
    future: object = None   # an rclpy Future, answered once
    goal_handle: object = None
    received_ns: int = 0
    request_msg: object = None
    started_ns: int = 0
    received: float = 0.0            # time.monotonic() when it arrived
    deadline: float = float('inf')   # time.monotonic() by which it must be answered
    answered: bool = False
    held: object = None   # what the plan held, for its log record (Node._held)
    replans: int = 0      # a topic goal's plans again after a scene change (Node._execute)
    checked_scene: object = None   # the scene its plan was checked in (Node._finish)
    recheck: object = None   # scene -> why the plan is not clear of it, or None


@dataclasses.dataclass
class Answer:
    success: bool
    error_code: int
    message: str
    trajectory: JointTrajectory
    cost: float = float('nan')
    interpolation_cost: float = float('nan')
    duration: float = 0.0
    solve_time: float = 0.0
    iterations: int = 0
    search: str = ''
    strategy: str = ''
    certified: bool = False
    residual: float = float('nan')
    limits_exceeded: bool = False
    limits_enforced: bool = False
    active_constraints: list = dataclasses.field(default_factory=list)
    shortest_feasible_duration: float = 0.0
    basins: int = 0
    basin_costs: list = dataclasses.field(default_factory=list)

    def fill(self, msg):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            setattr(msg, f.name, list(value) if isinstance(value, list) else value)
        return msg


# The one table from library errors to the answer's error code: the first row whose exception
# class matches (and whose field, for invalid requests, starts with the given prefix) wins.
ERROR_CODES = (
    (LimitsInfeasible, None, E.LIMITS_INFEASIBLE),
    (TimedOut, None, E.TIMED_OUT),
    (Cancelled, None, E.PREEMPTED),
    (StartInCollision, None, E.START_STATE_IN_COLLISION),
    (GoalInCollision, None, E.GOAL_IN_COLLISION),
    (CollisionFound, None, E.INVALID_MOTION_PLAN),
    (InvalidRequest, 'start', E.START_STATE_INVALID),   # NotWithinLimits: field = which
    (InvalidRequest, 'goal', E.GOAL_STATE_INVALID),
    (InvalidRequest, 'joint_states', E.ROBOT_STATE_STALE),
    (InvalidRequest, '', E.INVALID_REQUEST),
    (SolverFailed, None, E.PLANNING_FAILED),
    (PlannerError, None, E.FAILURE),
)


def error_code(exc: Exception) -> int:
    for cls, field, code in ERROR_CODES:
        if isinstance(exc, cls) and (field is None or
                                     getattr(exc, 'field', '').startswith(field)):
            return code
    return E.FAILURE


def describe_active(active: list) -> list:
    """The active constraints of a result as the answer's strings."""
    out = []
    for a in active:
        spans = ', '.join(f'{t0:.3f}-{t1:.3f} s' for t0, t1 in a['intervals'])
        out.append(f"{a['joint']} {a['kind']} {a['side']}: {spans}")
    return out
