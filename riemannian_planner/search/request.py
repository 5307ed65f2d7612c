"""One planning request as the node and replay receive it, solved the same way by both (no ROS
here: joint states are already vectors in the model's joint order).

A duration of 0 means "the planner chooses": the duration search of :mod:`.duration`. Anything
else is planned at that duration.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, Optional, Sequence

from ..exceptions import DurationSearchTimedOut, InvalidRequest, LimitsInfeasible, SolverFailed
from ..result import PlanResult
from .duration import plan_shortest
from .planner import Planner
from .settings import PlanRequest

__all__ = ['solve']


def solve(planner: Planner, q0: Sequence[float], v0: Sequence[float], qT: Sequence[float],
          vT: Sequence[float], duration: float, cost: str = '', search: str = '', *,
          default_duration: float, duration_tolerance: float, duration_scale: float = 1.0,
          shortest_rotation: bool = True,
          should_stop: Optional[Callable[[], bool]] = None,
          feedback: Optional[Callable[[dict], None]] = None,
          deadline: Optional[float] = None, obstacles: Sequence = (),
          time_budget: Optional[float] = None) -> PlanResult:
    """Plan a request: at ``duration`` [s], or with ``duration = 0`` the shortest duration at
    which every limit holds (to ``duration_tolerance``, stretched by ``duration_scale``).
    A request infeasible at its duration raises LimitsInfeasible with the shortest duration
    found feasible in the time left.

    ``cost`` and ``search`` '' mean the planner's defaults; ``obstacles`` apply to this request
    alone, with the planner's workcell; ``time_budget`` is an exhaustive search's (which
    replaces the time limit; None: the planner's). Raises what
    :meth:`Planner.plan` and :func:`plan_shortest` raise.
    """
    duration = float(duration)
    exhaustive = (search or planner.settings.search) == 'exhaustive'
    if deadline is None:   # one limit for the whole request, fallback search included
        deadline = time.monotonic() + (
            (time_budget or planner.settings.time_budget) if exhaustive
            else planner.settings.time_limit)
    if not math.isfinite(duration) or duration < 0:
        raise InvalidRequest(f'duration must be positive or 0 (planner chooses), got {duration}',
                             'duration')
    # A duration search's attempts replace the placeholder duration.
    request = PlanRequest(q0=q0, qT=qT, duration=duration or default_duration, v0=v0, vT=vT,
                          cost=cost or None, search=search or None,
                          shortest_rotation=shortest_rotation, obstacles=tuple(obstacles),
                          time_budget=time_budget)
    # A duration search (duration 0, and the shortest feasible duration after an infeasible
    # one) plans its attempts by the global search: an exhaustive one would spend the whole
    # budget on its first attempt.
    searching = dataclasses.replace(request, search='global') if exhaustive else request
    if duration == 0:
        result = plan_shortest(planner, searching, default_duration, duration_tolerance,
                               should_stop, feedback, deadline=deadline, scale=duration_scale)
        if exhaustive:
            result.message += ('; duration 0: the duration search planned by the global '
                               'search, not the exhaustive one')
        return result
    try:
        return planner.plan(request, should_stop, feedback, deadline=deadline)
    except LimitsInfeasible as exc:
        # Infeasible at this duration: the shortest feasible one, in what is left of the time,
        # so that the client can retry with it.
        try:
            found = plan_shortest(planner, searching, default_duration, duration_tolerance,
                                  should_stop, feedback, deadline=deadline,
                                  infeasible=duration)
            shortest = found.duration
        except DurationSearchTimedOut as timed_out:
            shortest = timed_out.best_duration
        except LimitsInfeasible as never:
            if never.never is None:
                raise exc.with_shortest(None) from None
            raise exc.never_feasible(never.never) from None
        except SolverFailed:
            shortest = None
        raise exc.with_shortest(shortest) from None   # (Cancelled propagates as it is)
