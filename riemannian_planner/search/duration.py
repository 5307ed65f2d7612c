"""The duration search (a request with duration 0): the shortest duration at which the planned
motion holds every joint limit, under one deadline for the whole search."""
from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING, Callable, Optional

import numpy as np

from ..exceptions import (CollisionFound, DurationSearchTimedOut, InvalidRequest,
                          LimitsInfeasible, SolverFailed, TimedOut)
from ..model import RobotModel
from ..result import PlanResult
from .settings import PlanRequest
from .strategies import CUT_SHORT

if TYPE_CHECKING:
    from .planner import Planner

__all__ = ['DURATION_CUT_SHORT', 'plan_shortest', 'exceeded_limits', 'lower_duration_bound',
           'joint_duration_bounds', 'proven_infeasible']

#: what a duration search's answer says when the time limit ended the search after a feasible
#: plan (the shortest duration found so far, not refined)
DURATION_CUT_SHORT = 'cut the duration search short'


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


def joint_duration_bounds(limits, start, goal):
    """Per joint, durations no feasible motion beats, (by velocity, by acceleration): the
    joint travels |dq| with |v| <= v_max, and, with an acceleration limit, from rest to rest
    under |a| <= a_max in at least 2 sqrt(|dq| / a_max) (that part only for a rest-to-rest
    request; 0 where a joint has no such limit)."""
    n = len(limits.joint_names)
    dq = np.abs(np.asarray(goal[:n], float) - np.asarray(start[:n], float))
    rest_to_rest = not (np.any(start[n:]) or np.any(goal[n:]))
    with np.errstate(divide='ignore', invalid='ignore'):
        t_v = np.where(np.isfinite(limits.velocity) & (dq > 0), dq / limits.velocity, 0.0)
        t_a = np.where(np.isfinite(limits.acceleration) & rest_to_rest & (dq > 0),
                       2 * np.sqrt(dq / limits.acceleration), 0.0)
    return t_v, t_a


def lower_duration_bound(planner: 'Planner', start, goal) -> float:
    """A duration no feasible motion beats (:func:`joint_duration_bounds`, the largest)."""
    t_v, t_a = joint_duration_bounds(planner.limits, start, goal)
    return float(max(np.max(t_v, initial=0.0), np.max(t_a, initial=0.0)))


def proven_infeasible(limits, start, goal, duration: float) -> Optional[LimitsInfeasible]:
    """A request no motion of ``duration`` can hold the limits of, proved by a joint's
    :func:`joint_duration_bounds` (the largest; None when none exceeds the duration)."""
    t_v, t_a = joint_duration_bounds(limits, start, goal)
    both = np.vstack([t_v, t_a])
    kind, k = np.unravel_index(int(np.argmax(both)), both.shape)
    bound = float(both[kind, k])
    if not bound > duration * (1 + 1e-9):
        return None
    dq = abs(float(goal[k]) - float(start[k]))
    if kind == 0:
        excess = bound / duration - 1.0   # the mean speed over the limit
        why = (f'{dq:.4g} rad (or m) at most {limits.velocity[k]:.4g} rad/s (or m/s) take '
               f'at least {bound:.4g} s')
    else:
        excess = (bound / duration) ** 2 - 1.0   # the peak acceleration needed over the limit
        why = (f'{dq:.4g} rad (or m) from rest to rest at most '
               f'{limits.acceleration[k]:.4g} rad/s^2 (or m/s^2) take at least {bound:.4g} s')
    return LimitsInfeasible(limits.joint_names[k], ('velocity', 'acceleration')[kind], excess,
                            duration, proof=why)


def _feasible(result: PlanResult, model: RobotModel) -> bool:
    return result.limits_enforced or not exceeded_limits(result, model)


def plan_shortest(planner: 'Planner', request: PlanRequest, default_duration: float,
                  tolerance: float = 0.05,
                  should_stop: Optional[Callable[[], bool]] = None,
                  feedback: Optional[Callable[[dict], None]] = None,
                  deadline: Optional[float] = None,
                  infeasible: Optional[float] = None, scale: float = 1.0) -> PlanResult:
    """The shortest duration (to ``tolerance``, relative) at which every limit holds.

    Feasible means: the plan succeeds with the limits held (or, without enforced limits, no
    sample exceeds a velocity or effort limit). The search brackets from a lower bound
    (:func:`lower_duration_bound`; or ``infeasible``, a duration known infeasible) by doubling,
    then bisects. Without any finite velocity, acceleration or effort limit the default
    duration is planned. ``scale`` >= 1 stretches the shortest feasible duration (planned
    again there).

    The whole search ends by ``deadline`` (``time.monotonic()``; default: the planner's time
    limit from now): every attempt gets what is left of it.

    A deadline that cuts the search short after a feasible plan returns that plan (the
    shortest duration found so far, said in its message); before one, or with ``scale`` > 1,
    it raises. A request whose start and goal are the same state at rest is planned at
    ``default_duration``.

    Raises:
        DurationSearchTimedOut: the deadline passed before any feasible plan (or with a scale);
            it carries the shortest feasible duration found so far (and the longest infeasible
            one).
        SolverFailed: no duration up to the planner's maximum is feasible.
    """
    t0 = time.monotonic()
    if deadline is None:
        deadline = t0 + planner.settings.time_limit
    limit = max(0.0, deadline - t0)
    m = planner.model
    lim = planner.limits
    if not (np.any(np.isfinite(lim.velocity)) or np.any(np.isfinite(lim.effort))
            or np.any(np.isfinite(lim.acceleration))):
        return planner.plan(dataclasses.replace(request, duration=default_duration),
                            should_stop, feedback, deadline=deadline)
    if not scale >= 1.0 or not math.isfinite(scale):
        raise InvalidRequest(f'the duration scale must be at least 1, got {scale}',
                             'duration_scale')
    iterations = 0
    longest_infeasible = infeasible
    cut = False   # a time share cut an attempt short: the duration found depends on the machine

    def attempt(T):
        """The plan at T when it is feasible, else None; TimedOut once the deadline passed."""
        nonlocal iterations, longest_infeasible, cut
        if time.monotonic() >= deadline:
            raise TimedOut(limit, iterations=iterations)
        r = None
        try:
            r = planner.plan(dataclasses.replace(request, duration=T), should_stop, feedback,
                             deadline=deadline)
            iterations += r.total_iterations
            cut = cut or CUT_SHORT in r.message
            if not _feasible(r, m):
                r = None
        except TimedOut as exc:
            iterations += exc.iterations
            raise TimedOut(limit, iterations=iterations) from None
        except InvalidRequest as exc:
            if exc.field != 'duration':
                raise
        except SolverFailed as exc:   # LimitsInfeasible among them
            # With the limits held, a motion the final collision check refuses may clear at
            # another duration; without them the optimisation knows no obstacle, and the
            # optimum collides at any duration (a duration search doubled to 600 s): that
            # collision is the answer.
            enforce = planner.settings.enforce_limits if request.enforce_limits is None \
                else request.enforce_limits
            if isinstance(exc, CollisionFound) and not enforce:
                raise
            iterations += exc.iterations
            cut = cut or getattr(exc, 'cut_short', False)
        if r is None:
            longest_infeasible = T if longest_infeasible is None else max(longest_infeasible, T)
        return r

    best = None  # the feasible plan of the shortest duration so far
    try:
        planner.make_room(request.obstacles)
        validated = planner.validate(dataclasses.replace(request, duration=default_duration))
        if np.array_equal(validated.start, validated.goal) and not np.any(validated.start[m.n:]):
            # Nothing to move: any duration holds the limits that the state itself holds; the
            # default one, not a bisection down to the 1 ms floor.
            r = planner.plan(dataclasses.replace(request, duration=default_duration),
                             should_stop, feedback, deadline=deadline)
            r.message += (f'; start and goal are the same state at rest: planned at the '
                          f'default duration, {default_duration:g} s')
            return r
        bound = lower_duration_bound(planner, validated.start, validated.goal)
        lo = max(bound, infeasible or 0.0, 1e-3)
        T = max(lo * 1.25, 0.05) if bound > 0 or infeasible else float(default_duration)
        hi = None
        while best is None:
            if T > planner.settings.max_duration:
                longest = planner.settings.max_duration
                # Proved where a joint's travel takes longer than the longest duration planned
                # (a velocity limit of 1e-300 was answered FAILURE, and at a duration with
                # "no feasible duration was found in the time limit", where none can be)
                proof = proven_infeasible(lim, validated.start, validated.goal, longest)
                if proof is not None:
                    raise proof.never_feasible(longest)
                raise SolverFailed(f'no duration up to {longest} s holds the joint limits')
            best = attempt(T)
            if best is None:
                lo, T = T, T * 2.0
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
        if best is None or scale > 1.0:
            # (a stretched plan is slower than the shortest by the scale; the shortest is
            # not known, so neither is it)
            raise DurationSearchTimedOut(limit, None if best is None else best.duration,
                                         longest_infeasible, exc.iterations) from None
        # Cut short after a feasible plan: that plan, the shortest duration found so far (a
        # motion a controller may execute, where a topic goal got nothing).
        shown = '' if longest_infeasible is None else f' ({longest_infeasible:.4g} s was not)'
        best.message += (f'; the time limit of {limit:.3g} s {DURATION_CUT_SHORT}: '
                         f'the shortest duration found holding every limit, {best.duration:.4g} '
                         f's{shown}, not refined to {tolerance:.0%}')
        return _whole_search(best, t0, iterations)
    shortest = best.duration
    stretched = None
    if scale > 1.0:
        try:
            stretched = attempt(shortest * scale)
        except TimedOut:
            stretched = None
    note = f'; shortest duration holding every limit: {shortest:.4g} s ' \
           f'(tolerance {tolerance:.0%})'
    if stretched is not None:
        best = stretched
        note += f', stretched {scale:g} times'
    elif scale > 1.0:
        note += f' (stretched {scale:g} times it was not planned in time or not feasible)'
    if cut and CUT_SHORT not in best.message:
        note += f'; a time share of an attempt {DURATION_CUT_SHORT}'
    best.message += note
    return _whole_search(best, t0, iterations)


def _whole_search(result, t0: float, iterations: int):
    """The duration search's answer, its solve time and iterations those of the whole search
    (not of its last attempt: a 20 s search reported 2.6 s)."""
    result.solve_time = time.monotonic() - t0
    result.total_iterations = max(int(result.total_iterations), int(iterations))
    return result
