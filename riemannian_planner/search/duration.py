"""The duration search (a request with duration 0): the shortest duration whose plan respects the
URDF's velocity and effort limits, under one deadline for the whole search."""
from __future__ import annotations

import dataclasses
import time
from typing import TYPE_CHECKING, Callable, Optional

import numpy as np

from ..exceptions import DurationSearchTimedOut, InvalidRequest, SolverFailed, TimedOut
from ..model import RobotModel
from ..result import PlanResult
from .settings import PlanRequest

if TYPE_CHECKING:
    from .planner import Planner

__all__ = ['plan_shortest', 'exceeded_limits']


def exceeded_limits(result: PlanResult, model: RobotModel) -> list:
    """Names of the URDF velocity and effort limits the trajectory exceeds."""
    traj = result.trajectory
    out = []
    for k, name in enumerate(model.joint_names):
        if np.max(np.abs(traj.v[:, k])) > model.velocity_limit[k] * (1 + 1e-9):
            out.append(f'{name} velocity')
        if np.max(np.abs(traj.tau[:, k])) > model.effort_limit[k] * (1 + 1e-9):
            out.append(f'{name} effort')
    return out


def plan_shortest(planner: 'Planner', request: PlanRequest, default_duration: float,
                  tolerance: float = 0.05,
                  should_stop: Optional[Callable[[], bool]] = None,
                  feedback: Optional[Callable[[dict], None]] = None,
                  deadline: Optional[float] = None) -> PlanResult:
    """The shortest duration (to ``tolerance``, relative) whose plan respects the URDF limits.

    Feasible means: the plan converges and no sample exceeds a velocity or effort limit. The
    search brackets from ``default_duration`` (halving or doubling) and bisects. Without any
    finite velocity or effort limit the default duration is planned.

    The whole search ends by ``deadline`` (``time.monotonic()``; default: the planner's time
    limit from now): every attempt gets what is left of it.

    Raises:
        DurationSearchTimedOut: the deadline passed first; it carries the shortest feasible
            duration found so far (and the longest infeasible one).
        SolverFailed: no duration up to the planner's maximum is feasible.
    """
    t0 = time.monotonic()
    if deadline is None:
        deadline = t0 + planner.settings.time_limit
    limit = max(0.0, deadline - t0)
    m = planner.model
    if not (np.any(np.isfinite(m.velocity_limit)) or np.any(np.isfinite(m.effort_limit))):
        return planner.plan(dataclasses.replace(request, duration=default_duration),
                            should_stop, feedback, deadline=deadline)
    iterations = 0
    infeasible = None  # the longest duration tried and found infeasible

    def attempt(T):
        """The plan at T when it is feasible, else None; TimedOut once the deadline passed."""
        nonlocal iterations, infeasible
        if time.monotonic() >= deadline:
            raise TimedOut(limit, iterations=iterations)
        r = None
        try:
            r = planner.plan(dataclasses.replace(request, duration=T), should_stop, feedback,
                             deadline=deadline)
            iterations += r.total_iterations
            if exceeded_limits(r, m):
                r = None
        except TimedOut as exc:
            iterations += exc.iterations
            raise TimedOut(limit, iterations=iterations) from None
        except InvalidRequest as exc:
            if exc.field != 'duration':
                raise
        except SolverFailed as exc:
            iterations += exc.iterations
        if r is None:
            infeasible = T if infeasible is None else max(infeasible, T)
        return r

    best = None  # the feasible plan of the shortest duration so far
    try:
        T = float(default_duration)
        best = attempt(T)
        lo, hi = (None, T) if best is not None else (T, None)
        while best is not None and lo is None:
            T /= 2
            if T < 1e-2:
                lo = T
                break
            r = attempt(T)
            if r is None:
                lo = T
            else:
                best, hi = r, T
        while best is None:
            T *= 2
            if T > planner.settings.max_duration:
                raise SolverFailed(f'no duration up to {planner.settings.max_duration} s '
                                   'respects the velocity and effort limits')
            best = attempt(T)
            if best is None:
                lo = T
            else:
                hi = T
        while (hi - lo) > tolerance * hi:
            mid = 0.5 * (lo + hi)
            r = attempt(mid)
            if r is None:
                lo = mid
            else:
                best, hi = r, mid
    except TimedOut as exc:
        raise DurationSearchTimedOut(limit, None if best is None else best.duration, infeasible,
                                     exc.iterations) from None
    best.message += f'; shortest duration within the URDF limits: {best.duration:.4g} s ' \
                    f'(tolerance {tolerance:.0%})'
    return best
