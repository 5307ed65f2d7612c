"""The one exception hierarchy of riemannian_planner.

Every error the library raises derives from :class:`PlannerError`; the subclasses carry the data
a caller needs (the node maps them to error codes and messages).
"""

import math
from typing import Optional

__all__ = [
    'PlannerError',
    'ModelError',
    'UnsupportedJoint',
    'UnknownJoint',
    'InvalidRequest',
    'NotWithinLimits',
    'SolverFailed',
    'Cancelled',
    'TimedOut',
    'SingularDynamics',
    'DurationSearchTimedOut',
    'LimitsInfeasible',
    'StartInCollision',
    'GoalInCollision',
    'CollisionFound',
]


def _rebuilt(cls, args, state):
    """An error as it was pickled: its message and attributes, without calling __init__."""
    error = cls.__new__(cls)
    error.args = args
    error.__dict__.update(state)
    return error


class PlannerError(Exception):
    """Base class of every error raised by riemannian_planner.

    Errors pickle with their attributes (a plan run in another process, as by a process pool,
    raises the same error in the caller): the default pickling calls ``cls(*args)``, which the
    subclasses' own arguments refuse.
    """

    def __reduce__(self):
        return _rebuilt, (type(self), self.args, dict(self.__dict__))


class ModelError(PlannerError):
    """The robot description cannot be turned into a planning model."""


class UnsupportedJoint(ModelError):
    """A joint of a type the symbolic dynamics does not implement."""

    def __init__(self, joint: str, kind: str, held: bool = False):
        self.joint = joint
        self.kind = kind
        self.held = held
        if held:
            super().__init__(f'joint {joint!r} is a {kind} joint: it is held at its zero pose '
                             '(the arm is planned in the frame it carries) and can be neither '
                             'planned nor locked elsewhere; planned joints are revolute, '
                             'continuous and prismatic')
        else:
            super().__init__(f'joint {joint!r} has unsupported type {kind}: supported are '
                             'revolute, continuous and prismatic joints (fixed joints are '
                             'merged, floating and planar ones held at their zero pose)')


class UnknownJoint(ModelError):
    """A joint name that the model does not have."""

    def __init__(self, joint: str, known):
        self.joint = joint
        self.known = list(known)
        super().__init__(f'unknown joint {joint!r}; the model has {", ".join(self.known)}')


class InvalidRequest(PlannerError, ValueError):
    """A planning request or setting that is malformed (shapes, non-finite numbers, durations,
    names, costs). Also a ``ValueError``, for callers that catch that."""

    def __init__(self, message: str, field: str = ''):
        self.field = field
        super().__init__(message)


class NotWithinLimits(InvalidRequest):
    """A boundary state outside the joint position limits."""

    def __init__(self, which: str, joint: str, value: float, lower: float, upper: float,
                 unit: str = 'rad'):
        self.which = which
        self.joint = joint
        self.value = value
        self.lower = lower
        self.upper = upper
        self.unit = unit
        super().__init__(f'{which} position of {joint!r} is {value:.6g} {unit}, outside its '
                         f'limits [{lower:.6g}, {upper:.6g}]', field=which)


class SolverFailed(PlannerError):
    """The boundary-value problem was not solved to tolerance.

    Attributes:
        reason: what went wrong, in words.
        residual: the best residual reached (inf when none).
        iterations: Newton iterations spent in all attempts.
    """

    def __init__(self, reason: str, residual: float = float('inf'), iterations: int = 0):
        self.reason = reason
        self.residual = residual
        self.iterations = iterations
        # (no residual to report when no shooting solve was reached: the barrier search's
        # direct solves have none, and 'best residual inf' told a user nothing)
        super().__init__(f'{reason} (best residual {residual:.3g}, {iterations} iterations)'
                         if math.isfinite(residual) else f'{reason} ({iterations} iterations)')


class Cancelled(PlannerError):
    """The caller asked the solver to stop."""


class TimedOut(SolverFailed):
    """The solver's time limit ran out before a certified solution was found."""

    def __init__(self, limit: float, residual: float = float('inf'), iterations: int = 0,
                 message: str = '', requested: Optional[float] = None):
        self.limit = limit
        text = f'no converged solution within the time limit of {limit:.3g} s'
        if requested is not None and math.isfinite(requested) and \
                f'{requested:.3g}' != f'{limit:.3g}':
            # the caller's deadline counted what came first (building the robot's functions,
            # or a queue): the limit it asked for, and what the search had of it
            text = (f'no converged solution within the time limit of {requested:.3g} s '
                    f'({limit:.3g} s of it left when the search began)')
        super().__init__(text, residual, iterations)
        if message:
            self.args = (message,)
        else:
            self.args = (f'{self.args[0]}; a longer time limit (time_limit; an exhaustive '
                         'search\'s: time_budget) may find one',)


class SingularDynamics(SolverFailed):
    """The search met a configuration where the mass matrix is singular or the dynamics are not
    finite (a numerical routine failed there)."""

    def __init__(self, detail: str):
        self.detail = detail
        super().__init__('the search met a configuration where the mass matrix is singular or '
                         f'the dynamics are not finite ({detail}); check the robot\'s inertias')


class DurationSearchTimedOut(TimedOut):
    """The duration search's time limit ran out.

    Attributes:
        best_duration: the shortest duration found feasible so far [s], or None.
        infeasible_below: the longest duration found infeasible so far [s], or None.
    """

    def __init__(self, limit: float, best_duration=None, infeasible_below=None,
                 iterations: int = 0):
        self.best_duration = best_duration
        self.infeasible_below = infeasible_below
        super().__init__(limit, iterations=iterations)
        found = (f'the shortest feasible duration found so far is {best_duration:.4g} s'
                 if best_duration is not None else 'no feasible duration was found yet')
        if infeasible_below is not None:
            found += f' ({infeasible_below:.4g} s was not)'
        self.args = (f'the duration search did not finish within the time limit of '
                     f'{limit:.3g} s: {found}',)


class LimitsInfeasible(SolverFailed):
    """No trajectory of the requested duration holds every joint limit.

    Attributes:
        joint, kind: the binding limit (the one the least-violating optimum found still
            exceeds, or the one ``proof`` is of): a planning joint and 'position',
            'velocity', 'acceleration' or 'effort'.
        excess: by how much, as a fraction of the limit (with a proof: the mean speed, or
            the peak acceleration, the duration needs over the limit).
        proof: why no motion of the duration can hold that limit (a joint's travel takes
            longer: :func:`~riemannian_planner.search.duration.proven_infeasible`), or ''
            when the search found none.
        duration: the requested duration [s].
        shortest_feasible: the shortest duration found feasible [s] (a client may retry with
            it), or None when the search found none in its time.
    """

    def __init__(self, joint: str, kind: str, excess: float, duration: float,
                 shortest_feasible=None, iterations: int = 0, searched: bool = False,
                 proof: str = '', never: Optional[float] = None):
        self.joint, self.kind, self.excess = joint, kind, excess
        self.duration = duration
        #: no duration up to this [s] (the planner's longest) can hold the limits (proved)
        self.never = never
        #: why no motion can hold the limit, when that is proved (else the search found none)
        self.proof = proof
        self.shortest_feasible = shortest_feasible
        self.searched = searched or shortest_feasible is not None
        super().__init__('', iterations=iterations)
        self.args = (self.describe(),)

    def describe(self) -> str:
        if self.proof and self.never is not None and self.duration >= self.never:
            # the duration search's proof (a request of duration 0): no duration to name
            return (f'no duration up to the longest planned, {self.never:.4g} s, can hold the '
                    f'joint limits: the {self.kind} limit of {self.joint!r} binds '
                    f'({self.proof})')
        if self.proof:
            text = (f'no trajectory of {self.duration:.4g} s can hold the joint limits: the '
                    f'{self.kind} limit of {self.joint!r} binds ({self.proof})')
        else:
            text = (f'found no trajectory of {self.duration:.4g} s that holds the joint '
                    f'limits: the {self.kind} limit of {self.joint!r} binds (the optimum found '
                    f'closest to feasible exceeds it by {self.excess:.3g} of the limit)')
        if self.shortest_feasible is not None:
            text += f'; the shortest duration found feasible is {self.shortest_feasible:.4g} s'
        elif self.never is not None:
            text += (f'; no duration up to the longest planned, {self.never:.4g} s, can hold '
                     'them')
        elif self.searched:
            text += '; no feasible duration was found in the time limit'
        return text

    def with_shortest(self, duration) -> 'LimitsInfeasible':
        """The same error with the shortest feasible duration found."""
        return LimitsInfeasible(self.joint, self.kind, self.excess, self.duration, duration,
                                self.iterations, searched=True, proof=self.proof,
                                never=self.never)

    def never_feasible(self, longest: float) -> 'LimitsInfeasible':
        """The same error, with the proof that no duration up to ``longest`` can hold the
        limits."""
        return LimitsInfeasible(self.joint, self.kind, self.excess, self.duration, None,
                                self.iterations, searched=True, proof=self.proof,
                                never=longest)


class _InCollision(InvalidRequest):
    def __init__(self, which: str, contact, margin: float):
        self.which, self.contact, self.margin = which, contact, margin
        depth = -contact.distance
        what = (f'penetrate by {depth * 1e3:.1f} mm' if depth > 0 else
                f'are {contact.distance * 1e3:.1f} mm apart, within the clearance margin of '
                f'{margin * 1e3:.1f} mm')
        super().__init__(f'the {which} state is in collision: {contact.body_a} and '
                         f'{contact.body_b} {what}', field=which)


class StartInCollision(_InCollision):
    """The start state is in collision (or nearer than the clearance margin): ``contact``
    names the pair and their signed distance (MoveIt's START_STATE_IN_COLLISION)."""

    def __init__(self, contact, margin: float):
        super().__init__('start', contact, margin)


class GoalInCollision(_InCollision):
    """The goal state is in collision (MoveIt's GOAL_IN_COLLISION)."""

    def __init__(self, contact, margin: float):
        super().__init__('goal', contact, margin)


class CollisionFound(SolverFailed):
    """The exact check found the planned motion nearer than the clearance margin (``contact``:
    the pair, signed distance and time); the plan is not returned."""

    def __init__(self, contact, margin: float, iterations: int = 0):
        self.contact, self.margin = contact, margin
        super().__init__('', iterations=iterations)
        self.args = (f'the exact collision check failed: {contact.describe(margin)}',)
