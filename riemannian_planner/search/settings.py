"""What configures the planner and what a request asks: :class:`PlannerSettings` (the single
source of the planner's defaults) and :class:`PlanRequest`."""
from __future__ import annotations

import dataclasses
import math
import os
from typing import Optional, Sequence

import numpy as np

from ..compiled.codegen import default_compile_mode
from ..exceptions import InvalidRequest
from ..pmp import COSTS
from ..shooting import ShootingSettings

__all__ = ['PlannerSettings', 'PlanRequest', 'ValidatedRequest', 'SEARCH_MODES', 'wrap_angle',
           'MAX_TIME_BUDGET']

SEARCH_MODES = ('global', 'local', 'exhaustive')
#: the longest budget an exhaustive search may be given [s] (the default max_time_budget)
MAX_TIME_BUDGET = 3600.0


@dataclasses.dataclass(frozen=True)
class PlannerSettings:
    """Everything that configures the planner (the node builds one from its parameters).

    Attributes:
        cost: default cost functional ('torque', 'acceleration', 'euclidean').
        search: default search mode: 'global' (the lowest-cost optimum of several explored
            basins), 'local' (the continuation from the cubic interpolation) or 'exhaustive'
            (an anytime search for research and offline use: rounds of exploration from
            ever new initial paths, every distinct basin refined, until ``time_budget``;
            the best solution found is the answer).
        cometric: actuation cometric C for the torque cost (row tuples), default identity.
        gravity, joint_friction, frame_drag: effects switched on.
        segments, substeps, tol, max_iterations: multiple shooting (see ShootingSettings).
        control_points: B-spline control points per joint of the direct method's exploration.
        refine_control_points: control points of the direct solve that refines each distinct
            optimum before the indirect solve (its costates must be accurate).
        starts: initial paths the global search tries with the direct method.
        limit_margin: width of the band inside each position limit where the penalty acts
            [rad or m].
        time_limit: wall-clock limit of one plan [s] (the node counts it from a request's
            arrival).
        time_budget: an exhaustive search's default budget [s] (a request may give its own,
            up to ``max_time_budget``); it replaces the time limit for that search.
        compile: 'sync' (before the first plan, a quick build: large functions at -O0, a few
            seconds; the optimised -O2 -march=native build, then the vector code of
            riemannian_planner.vectorised (-O3; the 6-joint UR5's takes about 35 s), run at
            the lowest CPU priority after the first plan and are installed between plans;
            all cached on disk), 'background' (the
            first plans run interpreted while the quick build compiles: better for small
            models only; the 6-joint UR5's first global plan took 39 s this way, against
            9-10 s with 'sync') or 'off'. Default: $RIEMANNIAN_PLANNER_COMPILE, else 'sync'.
        samples: samples of the returned trajectory.
        max_duration: longest duration accepted [s].
        enforce_limits: hold every joint limit (position, velocity, acceleration, effort) as a
            constraint of the problem (:mod:`riemannian_planner.search.constrained`); False
            gives the unconstrained optimum (position limits held by a penalty), for research.
        interpolation_tolerance: the returned samples are chosen (``samples`` of them or more,
            evenly spaced) so that their quintic interpolation, as joint_trajectory_controller
            makes it, stays within this [rad or m] of the plan, and within every limit held
            (:func:`riemannian_planner.sampling.output_times`).
        threads: threads a plan's large CasADi maps are split over where the work pays
            (see DirectNewton.parallel_worthwhile): the direct method's per-point Hessians
            (of all exploration starts at once), the shooting segments with their
            variational equation. Default: 2, or 1 on a single-core machine.
    """

    cost: str = 'torque'
    search: str = 'global'
    cometric: Optional[tuple] = None
    gravity: bool = True
    joint_friction: bool = True
    frame_drag: bool = True
    segments: int = 20
    substeps: int = 4
    tol: float = 1e-10
    max_iterations: int = 40
    control_points: int = 16
    refine_control_points: int = 60
    starts: int = 8
    limit_margin: float = 0.05
    time_limit: float = 30.0
    time_budget: float = 60.0
    max_time_budget: float = MAX_TIME_BUDGET
    samples: int = 101
    max_duration: float = 600.0
    enforce_limits: bool = True
    interpolation_tolerance: float = 1e-3
    compile: str = dataclasses.field(
        default_factory=default_compile_mode)
    threads: int = dataclasses.field(default_factory=lambda: min(2, os.cpu_count() or 1))

    def __post_init__(self):
        if self.compile not in ('background', 'sync', 'off'):
            raise InvalidRequest(f'compile must be background, sync or off, not {self.compile!r}')
        if self.cost not in COSTS:
            raise InvalidRequest(f'unknown cost {self.cost!r}; expected one of '
                                 f'{", ".join(COSTS)}', 'cost')
        if self.search not in SEARCH_MODES:
            raise InvalidRequest(f'unknown search mode {self.search!r}; expected one of '
                                 f'{", ".join(SEARCH_MODES)}', 'search')
        for name, least in (('samples', 2), ('segments', 1), ('substeps', 1), ('starts', 0),
                            ('threads', 1)):
            if getattr(self, name) < least:
                raise InvalidRequest(f'{name} must be at least {least}, got '
                                     f'{getattr(self, name)!r}', f'settings.{name}')
        if not self.interpolation_tolerance > 0:
            raise InvalidRequest('the interpolation tolerance must be positive',
                                 'interpolation_tolerance')
        if not self.time_limit > 0:
            raise InvalidRequest('the time limit must be positive', 'time_limit')
        if not 0 < self.time_budget <= self.max_time_budget:
            raise InvalidRequest('the time budget must be positive and at most '
                                 f'max_time_budget ({self.max_time_budget} s)', 'time_budget')

    @property
    def shooting(self) -> ShootingSettings:
        return ShootingSettings(segments=self.segments, substeps=self.substeps, tol=self.tol,
                                max_iterations=self.max_iterations)


@dataclasses.dataclass(frozen=True)
class PlanRequest:
    r"""One planning request, in the planning joints' order.

    Attributes:
        q0, qT: start and goal positions, shape (n,).
        duration: T [s] (> 0).
        v0, vT: start and goal velocities (default zero).
        cost, search: override the planner's defaults.
        samples: override the number of samples.
        enforce_limits: override the planner's ``enforce_limits`` setting.
        obstacles: :class:`~riemannian_planner.collision.Obstacle` s that apply to this
            request alone, with the planner's workcell (held with the limits).
        time_budget: an exhaustive search's budget [s] (None or 0: the planner's).
        shortest_rotation: continuous joints (no position limits, the angle wraps) turn the
            short way round: the goal angle is taken modulo :math:`2\pi` to within
            :math:`\pi` of the start. False plans to the goal angle as given.
    """

    q0: Sequence[float]
    qT: Sequence[float]
    duration: float
    v0: Optional[Sequence[float]] = None
    vT: Optional[Sequence[float]] = None
    cost: Optional[str] = None
    search: Optional[str] = None
    samples: Optional[int] = None
    shortest_rotation: bool = True
    enforce_limits: Optional[bool] = None
    obstacles: tuple = ()
    time_budget: Optional[float] = None


def wrap_angle(x):
    r"""Angle(s) in :math:`[-\pi, \pi)` [rad]."""
    return (np.asarray(x, dtype=float) + math.pi) % (2 * math.pi) - math.pi


@dataclasses.dataclass(frozen=True)
class ValidatedRequest:
    """A request the planner has checked, with its defaults filled in.

    Attributes:
        start, goal: boundary states (q, v), shape (2n,); a continuous joint's goal angle taken
            the short way round when the request asks for it.
        duration: T [s].
        cost, search: the cost functional and the search mode.
        samples: samples of the returned trajectory.
        enforce_limits: every joint limit is a constraint of the problem.
        time_limit: the plan's wall-clock limit [s]: the settings' time limit, or for an
            exhaustive search its budget.
    """

    start: np.ndarray
    goal: np.ndarray
    duration: float
    cost: str
    search: str
    samples: int
    enforce_limits: bool = True
    #: the limits (and clearances, in this request's workcell) held
    limits: Optional[object] = None
    time_limit: float = math.inf
