r"""The constrained search: the optimum with every joint limit held, by barrier continuation.

The formulation is that of :mod:`riemannian_planner.limits`: the interior barrier problem
:math:`\min \int K(u, u) + \mu\sum_i\beta_\delta(g_i)\,dt`, followed for a decreasing barrier
weight :math:`\mu` until its duality-gap bound :math:`\mu T m` is below ``GAP`` of the cost. Each
barrier problem is solved by the direct transcription (:class:`~riemannian_planner.direct.
DirectNewton` on :func:`~riemannian_planner.direct.barrier_point_functions`), warm-started from
the previous one; the barrier is evaluated at the transcription's quadrature points, and a limit
exceeded between them (checked every 0.25 ms and at the output samples) is narrowed by that
excess and the last problem solved again, until no sample exceeds any limit.

Why the direct transcription carries the constrained solve: on an arc where a limit is active,
the barrier problem's Hamiltonian flow has a boundary layer of width :math:`O(\mu)`, which shooting
resolves only with segments that short; the direct method's Newton steps on the barrier are the
interior-point method's. Where no limit is active at the optimum (every margin well away from
zero), the barrier does nothing there, and the answer is the PMP solution by multiple shooting
from it, as without limits (:meth:`ConstrainedSearch.pmp_polish`).

Global search: the exploration's initial paths (:meth:`~riemannian_planner.search.strategies.
_Context.initial_paths`) are solved on the coarse transcription at the first barrier weight, so
an infeasible unconstrained basin is never preferred; the distinct optima, lowest barrier
objective first, are followed to the end, and candidates are compared by their effort with
every limit held.

Size: one algorithm, the continuation with its checks (the request's check grid, limits and
narrowing) and the answer assembled from them; split, each part would reach into the others'
state.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import time
from typing import Optional

import numpy as np

from ..direct import DirectSolution, cubic_interpolation
from ..exceptions import Cancelled, LimitsInfeasible, SolverFailed, TimedOut
from ..limits import (JointLimits, Violation, active_from_margins, constraint_margins,
                      violations_from_margins)
from ..result import PlanResult, Trajectory
from ..sampling import output_times

__all__ = ['ConstrainedSearch', 'ConstrainedCandidate']


@dataclasses.dataclass
class ConstrainedCandidate:
    """One followed optimum: its direct solution, effort, what stopped it, its violations at the
    check samples (empty when every limit holds) and the barrier weight it ended at."""

    strategy: str
    solution: DirectSolution
    cost: float
    violations: list
    mu: float
    gap: float
    shrink: float
    converged: bool
    #: stopped early: no limit was near (every margin above INACTIVE) at this weight, so the
    #: PMP solution from it is the answer (followed to the end only if that fails)
    inactive: bool = False
    name: str = ''
    path_points: int = 0
    #: the clearances' exact correction it ended with (ConstrainedSearch.correct)
    correction: object = None
    #: the continuation's stage it ended at (an early one is resumed from there)
    stage: int = 0

    @property
    def feasible(self) -> bool:
        return self.converged and not self.violations


def hull_clearance(checker, names, d: DirectSolution, T: float, samples: int) -> float:
    """The smallest signed distance [m] of a direct solution's motion, between the links'
    convex hulls and the workcell or each other (the clearance constraints ``names``), at
    ``samples`` times: a penetration's depth, negative (coal gives it for hulls, where a
    mesh's is zero)."""
    t = np.linspace(0.0, T, samples)
    return float(checker.convex.constraint_distances(d.positions(t), names).min())


@dataclasses.dataclass
class _Follow:
    """A follow of the global search's best-first driver (:meth:`ConstrainedSearch.
    _follow_best_first`): it is advanced when its key is the lowest."""

    priority: float           # its coarse objective, then its last lower bound
    order: int                # (ties: the order given)
    name: str
    path: object
    effort: Optional[float]   # the coarse optimum's effort (None: not explored)
    steps: object = None      # its generator (:meth:`ConstrainedSearch._follow`), once started
    correction: object = None   # its clearances' correction between its steps
    waiting: bool = False     # for a follow under way that it met
    waits: int = 0            # times resumed while waiting
    crawls: int = 0           # its last steps in a row whose last solve hit its iteration limit
    put_off: bool = False     # a hopeless follow run after the others (HOPELESS_LATER)

    def key(self):
        """Those waiting last, in turn among themselves; the others by priority."""
        return (self.waiting, self.waits if self.waiting else 0, self.priority, self.order)


class Abandoned(Exception):
    """The search's ``abandon`` test said its explored optima are not worth following."""


class ConstrainedSearch:
    """The barrier continuation of one request (shares the request's :class:`_Context`)."""

    #: first barrier weight, in units of the interpolation's effort per constraint and second
    MU_START = 1e-2
    #: the weight's factor from one barrier problem to the next. A tenfold cut left each
    #: barrier problem's start far from its minimiser (in units of the weight: the damped
    #: phase of Newton's method, where a full step is rejected and a quarter of it gains
    #: about a fraction of the weight): on a two-link motion whose velocity limit binds for
    #: most of its duration every solve from the third weight stopped at its 100 iterations
    #: and the follow ended out of the limit (test_constrained_search.py). At 0.3 each solve
    #: takes 6 to 30 iterations there, and bench/global_search.py gave 37 of 40 (36 at 0.1),
    #: the 6-joint UR5's constrained plans 10 % faster (median).
    DECREASE = 0.3
    #: the relaxed barrier's quadratic continuation starts at this margin, and shrinks as
    #: DECREASE**2 per stage (an infeasible start is pulled inside ever more steeply)
    DELTA_START = 0.25
    DELTA_MIN = 1e-14
    #: the continuation ends once the duality-gap bound mu T m is below this share of the cost
    GAP = 1e-6
    MAX_STAGES = 24     # (from MU_START the gap bound needs about 10 at DECREASE 0.3)
    #: narrowing rounds (each solves the same barrier problem again; not counted as stages)
    MAX_NARROWINGS = 6
    #: narrowing rounds after the last weight for a follow still slightly outside its limits
    REPAIRS = 3
    #: ... and more, up to MORE_REPAIRS, while each cuts the largest excess by REPAIRING: a
    #: 6-joint follow among obstacles, its wrists' velocities out by 1.9e-4 after its last
    #: weight, went from one wrist to another down to 3e-6 in three, then was followed again
    #: on twice the control points (mesh refinement, then from its start), 12 s of its 18
    MORE_REPAIRS = 8
    REPAIRING = 0.5
    #: the final verification's samples per check interval
    FINE = 4
    #: a constraint whose relative margin is below this somewhere is reported active
    ACTIVE = 1e-3
    #: a limit exceeded between the barrier's points is narrowed by this many times its excess
    NARROWING = 1.5
    #: ... and by at least this (relative; its cost is of that order): a 6-joint UR5 follow
    #: among obstacles (test_planner_collision.py's flange), a wrist's velocity out by
    #: 1.2e-7, then 7.8e-8, then 4.6e-8 after three repairs of 1.5 times each, was followed
    #: again on 120 control points (21.0 s the plan, 2118.05); with this, inside after the
    #: second repair (15.7 s, 2118.98)
    MIN_NARROWING = 1e-6
    #: narrowing starts once the barrier's own points are inside (to within NEAR delta) and
    #: the excess between them is below SMALL_EXCESS: early, where the barrier weight is still
    #: large enough for the solve to move the path inside in a few steps
    NEAR = 2.0
    SMALL_EXCESS = 5e-2
    #: excess tolerated at the check samples (relative to the limit)
    TOLERANCE = 1e-9
    #: the check samples' spacing [s], at most T / CHECK_PER_DURATION: between two of them a
    #: margin's curvature (at most about 50 /s^2 on the UR5's active arcs at T = 2 s,
    #: measured; it scales as 1 / T^2 with the speed of a motion) bends it by
    #: h^2/8 * 50 = 4e-7 ...
    CHECK_SPACING = 2.5e-4
    CHECK_PER_DURATION = 8000
    #: ... which this narrowing of every limit everywhere covers: the plan holds every
    #: limit at every instant, not only at the check samples (its cost: about 1e-6 relative)
    SAFETY = 1e-6
    CHECK_POINTS = 40_000
    #: once the weight is STALL_WEIGHT of the first, an excess above SMALL_EXCESS that shrank
    #: by less than STALL from the stage whose barrier was STEEPER times less steep (delta
    #: that many times wider) ends the follow: infeasible
    STALL_WEIGHT = 1e-3
    STALL = 0.8
    STEEPER = 100.0
    #: a follow inside every limit with room (INACTIVE) stops early, for the PMP solution from
    #: it, once its weight is at most this share of the first (nearer, and the PMP solve from it
    #: converges more often: at 0.3 a two-link plan among obstacles had to follow it again)
    INACTIVE_WEIGHT = 0.1
    #: a follow whose control points come this close [rad] to an earlier (feasible) follow's
    #: at the same barrier weight stops: it is converging to the same optimum
    SAME_PATH = 1e-2
    #: distinct exploration optima followed to the end, of ROUNDS rounds of initial paths
    #: (:meth:`_Context.initial_paths`), and the interpolation's. Measured on the 15
    #: constrained problems of bench/global_search.py (two-link, UR5 with 3 and 6 joints):
    #: 1 round and 3 followed, 13 within 1 % of the reference (6-joint median 2.4 s); 1 and 4,
    #: 14 (2.5 s); 3 and 3, 14; 2 and 4, all 15 (5.6 s). With clearances, whose follows cost
    #: 5 to 10 times as much (6-joint plans among obstacles reach the time limit), 1 and 3.
    #: Session 26: every distinct optimum of the 2 rounds (None), best first, the bound
    #: stopping the dearer ones (at two weights in a row: see _stages). On 35 problems
    #: (bench/global_search.py's limits classes of seeds 2026, 2027 and a new one, 2031; no
    #: Panda), 35 within 1 % against 34 with 4 (2031 ur5-6/limits/2: 580.76 against 612.20,
    #: its reference 576.61; the 580.76 basin's coarse objective, 849.1, was the sixth of 12,
    #: the winner's 277.0 led to 612.20), the plans 1.46 times as long in all (64.3 s against
    #: 44.0 s; worst 5.07 s against 3.26 s).
    REFINEMENTS = None
    #: ... when the search holds the position limits alone (the unconstrained mode's fallback,
    #: Planner._plan_unconstrained): there every coarse optimum followed took 3 of the 5
    #: Panda problems of bench/global_search.py without limits past the 30 s time limit
    #: (SolverFailed; 4 lowest: 4 of 5 answered)
    POSITIONS_REFINEMENTS = 4
    ROUNDS = 2
    CLEARANCE_REFINEMENTS = 3
    CLEARANCE_ROUNDS = 1
    #: a follow stops once its effort's lower bound is this much (relative) above the best
    #: optimum found (:meth:`follow`)
    BOUND_SLACK = 1e-3
    #: a coarse optimum whose effort is more than HOPELESS times the best feasible optimum
    #: found is not followed (global search): on the bench problems (52 follows that ended
    #: inside the limits) the follows' efforts ended at 0.24 to 1.1 times their coarse
    #: optimum's, so one ten times dearer cannot win. Among obstacles the coarse optima stuck
    #: in an obstacle are 200 times dearer (the two-link arm past a disc and a box: two such
    #: follows took 5.5 s of the plan's 10.5 s, then the bound stopped them)
    HOPELESS = 10.0
    #: ... among obstacles such a follow is not dropped but put off: it is followed (best
    #: first, the bound stopping it) after all the others have ended, while at least this
    #: share of the time limit is left. A coarse optimum stuck in an obstacle may still lead
    #: to the cheapest basin: on a random scene (bench/collision.py --random-scenes --seed 3,
    #: request 7) the cubic's coarse optimum cost 16878, 10.2 times the only follow's answer
    #: of 1658.31, and IPOPT from the cubic found 1466.82; the plan had ended at 8.5 s of 30.
    HOPELESS_LATER = 0.5
    #: a follow that ends out of a limit by less than this (relative), between its barrier
    #: points, is followed again on twice its control points, up to REFINED_POINTS
    REFINE_EXCESS = 0.5
    REFINED_POINTS = 256
    #: ... with clearances, from its end path at this stage's weight (see follow)
    REFINE_STAGE = 2
    #: each barrier problem from the central path extrapolated from the last two (see
    #: :meth:`_extrapolated`)
    EXTRAPOLATE = True
    #: an exhaustive search explores for this share of its budget
    EXPLORE_SHARE = 0.85
    explore_until = math.inf
    #: a clearance's margin at the start and the goal is at least this (relative)
    BOUNDARY_ROOM = 1e-2
    #: the clearances' exact penalty: its weight, of the interpolation cost per second, per
    #: squared relative margin (1 mm inside a clearance costs 1e-2 of the cost)
    PENALTY = 1e5

    def __init__(self, ctx, limits: JointLimits, sample_times: np.ndarray, checker=None,
                 abandon=None):
        self.ctx, self.prob, self.limits = ctx, ctx.prob, limits
        #: a test of the global search's explored optima (their DirectSolutions, before any
        #: is followed): True raises :class:`Abandoned` (the lazy clearances' pass)
        self.abandon = abandon
        #: the exact (coal) checker of the clearances, or None
        self.checker = checker if limits.clearance is not None else None
        # (times, widening per clearance constraint name, updates in this follow)
        self._correction = None
        self._room = self._strict = None   # (room(), strict())
        self.T, self.n = ctx.T, ctx.n
        self.constraints = self.prob.constraints
        #: per constraint, how much its margin is widened (the barrier's ``shrink`` is
        #: lowered by as much): the spheres that cover the links are larger than the links,
        #: and a clearance that they find short at the start or the goal (which the exact
        #: check passed) is widened to BOUNDARY_ROOM there. The exact check has the last word.
        self.relax = np.zeros(max(1, len(self.constraints)))
        clear = [i for i, c in enumerate(self.constraints) if c[1] == 'clearance']
        if clear:
            n = ctx.n
            ends = np.vstack([ctx.start[:n], ctx.goal[:n]])
            g = limits.clearance.margins(ends)
            for i in clear:
                k = self.constraints[i][0]
                self.relax[i] = max(0.0, self.BOUNDARY_ROOM - float(g[:, k].min()))
        self.m = max(1, len(self.constraints))
        self.scale = max(ctx.interpolation_cost(), 1e-9)
        #: the barrier functions' workcell input (when the limits hold clearances)
        self.scene = limits.scene_arguments(self.PENALTY * self.scale / self.T)
        self.mu0 = self.MU_START * self.scale / (self.T * self.m)
        self._trails = []  # per follow: its control points after each barrier weight
        self._live = []    # the same, of the follows under way
        #: the lowest effort of a follow that ended inside every limit, and how many follows
        #: stopped because they could not beat it; not an exhaustive search's, which follows
        #: every basin to the end to count it (bounding: set by :meth:`plan`)
        self.best, self.bounded, self.bounding = math.inf, 0, True
        self.hopeless = 0   # coarse optima not followed (HOPELESS), or put off
        self.put_off = 0    # ... of those, followed after the others (HOPELESS_LATER)
        self.crawled = 0    # follows ended crawling (CRAWLED)
        self._crawling = False   # whether the last barrier solve stopped at its iterations
        # At most CHECK_POINTS of them: a long motion is slow, and a margin's curvature falls
        # with the square of a time scaling while the spacing's square grows with it.
        self.spacing = spacing = max(min(self.CHECK_SPACING, self.T / self.CHECK_PER_DURATION),
                                     self.T / self.CHECK_POINTS)
        t = np.arange(0.0, self.T, spacing)
        self.check_times = np.unique(np.concatenate([t, [self.T], sample_times]))

    # --- checks -----------------------------------------------------------------------------

    def motion(self, d: DirectSolution, t: np.ndarray):
        """q, v, a and the effort limits' torque at the times t."""
        q, v, a, _ = d.motion(t)
        return q, v, a, self.prob.torques(q.T, v.T, a.T).T

    def widening(self, times) -> np.ndarray:
        """(len(times), constraints): how much each margin is widened at these times: the
        clearances' exact correction (:meth:`correct`), interpolated between the barrier
        points it was computed at, or before any the boundary allowance :attr:`relax`."""
        times = np.atleast_1d(np.asarray(times, dtype=float))
        out = np.broadcast_to(self.relax[None, :len(self.constraints)],
                              (len(times), len(self.constraints))).copy()
        if self._correction is not None:
            t, corr = self._correction[:2]
            for i, c in enumerate(self.constraints):
                if c[1] == 'clearance':
                    out[:, i] = np.interp(times, t, corr[:, c[0]])
        return out

    def margins_of(self, q, v, a, tau, times, shrink=0.0) -> np.ndarray:
        """The constraints' relative margins at samples (rows) at ``times``, the clearances'
        corrected to the exact distances (:meth:`widening`)."""
        g = constraint_margins(self.limits, self.constraints, q, v, a, tau, shrink)
        return g + self.widening(times) if g.size else g

    #: the exact correction is computed where a clearance's sphere margin is below this
    #: (relative: 5 cm, the sparse barrier's reach, clearance.REACH, beyond which a term is
    #: zero); elsewhere it is zero, and the corrected margin is at most this: it is then
    #: continuous where the sphere margin crosses it, wherever the exact margin is at least
    #: the spheres' there (a link pair whose spheres were 5 cm apart and exact distance 9 cm
    #: jumped by 4 cm between solves, its barrier term zero on both sides; the jump, taken for
    #: a moving correction, kept the re-solves going). A concave link's hull may be nearer
    #: than its spheres, and there it still jumps.
    CORRECT_NEAR = 0.5
    #: the correction is measured on the meshes where the convex hulls come within this of
    #: the margin (relative: 5 mm), on the hulls elsewhere. A hull is never farther than its
    #: mesh, and it is 46 times faster (UR5, 0.011 ms against 0.5 ms a pair), but a concave
    #: link's may be much nearer. On the hulls, a 6-joint UR5 start whose tool flange sat
    #: 13 mm from its forearm's mesh and 0.4 mm from its hull was out of its clearance,
    #: and every follow left it at once, 24 % over a wrist's velocity limit; a motion whose
    #: flange had to pass its forearm ended 3 mm short of the hull on every follow. Both were
    #: LIMITS_INFEASIBLE, and both are planned on the meshes.
    ON_MESHES = 0.05
    #: [m]: the barrier holds each exact clearance this much beyond the margin at its points
    #: (less where the start or the goal is nearer), and the follow's exact check requires
    #: half of it. Both checks are sampled, the final one (at the margin) at the output
    #: points: between a check's samples a motion that rides its margin comes nearer (a
    #: wrist passing a table, 0.14 um below the margin at the final check's times, where the
    #: follow's check had found it clear; 2 of 6 UR5 requests through a box failed so)
    ROOM = 2e-4
    #: the correction is iterated until it changes by less than this (relative: 10 um)
    CORRECT_TOL = 1e-4
    CORRECT_ROUNDS = 4
    #: after this many updates in a follow, the correction only tightens where a clearance is
    #: near its room. The fixed point is not always reached: the UR5's tool flange beside its
    #: forearm (spheres 36 mm into each other where the meshes are 10 mm apart), the
    #: correction moved by 1-2 mm at the active points after every solve, each solve then
    #: started that far out of the pair's limit at a barrier delta of 1e-7 or less and stopped
    #: at its iteration limit, and bench/collision.py's 7/7 and 41/1 reached the 30 s limit.
    #: Held this way they answer (in-process 4.1 s, 282.54, IPOPT's reference 285.28; and
    #: 10.1 s), and bench/collision.py's seeds 23, 7 and 41 plan all 30 (28 before); 9 cost
    #: 0.05-0.27 % more (the tighter limit), 23/11 2.6 % less. Paired on 7/7: 3, 4 and 6
    #: answer, 5 and 8 time out (where in the oscillation it is caught); 41/1 answers at 3-6.
    MONOTONE_AFTER = 4

    def correct(self, q: np.ndarray, t: np.ndarray) -> float:
        """The clearances' exact correction from the path q at the times t: at each time,
        the exact margin (coal, on the links' convex hulls, or where those come within
        ON_MESHES of the margin on the meshes), at most CORRECT_NEAR, minus the spheres'
        margin, for every clearance within CORRECT_NEAR. The barrier then holds the exact
        clearances at its points, with the spheres' gradients (their conservatism, 1 to 4 cm
        on the UR5's meshes, cost 4 % on a box-passing motion). Returns the largest change."""
        if self.checker is None:
            return 0.0
        from ..clearance import SCALE
        clearance = self.limits.clearance
        order = np.argsort(t, kind='stable')
        t, q = np.asarray(t)[order], np.asarray(q)[order]
        keep = np.r_[True, np.diff(t) > 1e-12]
        t, q = t[keep], q[keep]
        sphere = clearance.margins(q)
        near = sphere < self.CORRECT_NEAR
        exact = self.checker.convex.constraint_distances(q, clearance.names, near)
        room = clearance.margin + self.room()
        exact = (exact - room) / SCALE
        # Where a hull comes within ON_MESHES of the margin, the meshes' margin (the final
        # check's) up to ON_MESHES: continuous where the hull's crosses it (a mesh is never
        # nearer than its hull)
        meshes = near & (exact < self.ON_MESHES)
        if meshes.any():
            # (a pair whose hulls are ON_MESHES beyond it is not measured on its meshes:
            # its margin is clipped there all the same)
            on_meshes = (self.checker.constraint_distances(
                q, clearance.names, meshes, within=room + self.ON_MESHES * SCALE)
                - room) / SCALE
            # (fmax, fmin: a NaN mesh distance leaves the hull's)
            exact = np.where(meshes, np.fmax(exact, np.fmin(on_meshes, self.ON_MESHES)),
                             exact)
        corr = np.where(near, np.minimum(exact, self.CORRECT_NEAR) - sphere, 0.0)
        corr = np.where(near & np.isfinite(exact) & np.isfinite(corr), corr, 0.0)
        old = self._correction
        updates = 0
        if old is not None and np.array_equal(old[0], t):
            updates = old[2] + 1
            if updates > self.MONOTONE_AFTER:
                # (never looser where the clearance is within ON_MESHES of its room)
                corr = np.where(near & (exact < self.ON_MESHES), np.minimum(corr, old[1]),
                                corr)
        self._correction = (t, corr, updates)
        return self._change_from(old)

    def room(self) -> np.ndarray:
        """Per clearance constraint, the room [m] beyond the margin the barrier holds
        (ROOM, or less: what the start and the goal leave, on the meshes)."""
        if self._room is None:
            clearance = self.limits.clearance
            n = self.n
            ends = np.vstack([self.ctx.start[:n], self.ctx.goal[:n]])
            d = self.checker.constraint_distances(
                ends, clearance.names, within=clearance.margin + self.ROOM).min(axis=0)
            self._room = np.clip(d - clearance.margin, 0.0, self.ROOM)
        return self._room

    def strict(self):
        """The follow's exact checker: each pair held half its constraint's room beyond the
        margin (:meth:`room`; a pair of no constraint, at the margin)."""
        if self._strict is None:
            owners = self.checker.pair_owners(self.limits.clearance.names)
            extra = np.where(owners >= 0, 0.5 * self.room()[np.maximum(owners, 0)], 0.0)
            self._strict = self.checker.stricter(extra)
        return self._strict

    def margins(self, d: DirectSolution, times=None) -> np.ndarray:
        """The constraints' relative margins at the check samples (or ``times``),
        (samples, constraints)."""
        times = self.check_times if times is None else times
        q, v, a, tau = self.motion(d, times)
        return self.margins_of(q, v, a, tau, times)

    def violations_of(self, g: np.ndarray, times=None) -> list:
        """:func:`limits.violations` from margins at the check samples (or ``times``)."""
        return violations_from_margins(self.limits, self.constraints,
                                       self.check_times if times is None else times, g,
                                       self.TOLERANCE)

    def violations(self, d: DirectSolution, times=None) -> list:
        return self.violations_of(self.margins(d, times), times)

    def fine_times(self) -> np.ndarray:
        """FINE times denser than the check samples (the final verification of a follow)."""
        t = self.check_times
        frac = np.arange(self.FINE) / self.FINE
        return np.concatenate([(t[:-1, None] + np.diff(t)[:, None] * frac[None]).ravel(),
                               t[-1:]])

    def min_margin(self, d: DirectSolution) -> float:
        g = self.margins(d)
        return float(g.min()) if g.size else math.inf

    def active(self, t, q, v, a, tau) -> list:
        return active_from_margins(self.limits, self.constraints, t,
                                   self.margins_of(q, v, a, tau, t), self.ACTIVE)

    # --- the continuation -------------------------------------------------------------------

    def explore(self, round_: int = 0, extra=(), initial: bool = True):
        """Coarse barrier solves of every initial path (of this round: see
        :meth:`_Context.initial_paths`; without ``initial``, none) and of the (name, coarse
        control points) of ``extra``, at the first weight: distinct optima, lowest barrier
        objective first, as (name, DirectSolution, objective)."""
        ctx = self.ctx
        paths = (ctx.initial_paths(round_) if initial else []) + list(extra)
        if not paths:
            return []
        solver = self.prob.barrier_direct(ctx.coarse_points)
        barrier = (self.mu0, self.DELTA_START, -self.relax[:, None]) + self.scene
        found = solver.solve_many(ctx.start, ctx.goal, self.T, [g for _, g in paths], s=1.0,
                                  should_stop=ctx.stop, known_radius=ctx.KNOWN_RADIUS,
                                  cost_tol=ctx.DIRECT_COST_TOL, barrier=barrier)
        distinct = []
        for (name, _), d in zip(paths, found):
            ctx.state.iterations += d.iterations
            if d.status not in ('Solve_Succeeded', 'maximum iterations reached'):
                continue
            objective = solver.cost(d.control_points, self.T, 1.0, 0.0, barrier)
            if all(abs(objective - o) > 1e-6 * max(1.0, abs(objective))
                   for _, _, o in distinct):
                distinct.append((name, d, objective))
        distinct.sort(key=lambda item: item[2])
        return distinct

    def follow(self, name: str, path, points: int, early: bool = True, stage: int = 0,
               mu: Optional[float] = None) -> Optional[ConstrainedCandidate]:
        """From a path (q(t) as a function of the times), the barrier problems of decreasing
        weight on the fine transcription, from the continuation's ``stage`` (its delta) and
        weight ``mu`` (default: the stage's): a follow stopped early is resumed where it
        stopped. None when stopped before the first was solved.

        A limit exceeded between the barrier's points while the points themselves are inside
        is narrowed *at the points around the excess* by NARROWING times it (``shrink``, one
        value per constraint and point), and the same problem solved again: the rest of the
        arc keeps the whole limit."""
        steps = self._follow(name, path, points, early=early, stage=stage, mu=mu,
                             patient=False)
        crawls = 0
        while True:
            try:
                next(steps)
            except StopIteration as end:
                return end.value
            crawls = crawls + 1 if self._crawling else 0
            if early and self.ended_crawling(crawls):
                steps.close()
                return None

    def ended_crawling(self, crawls: int) -> bool:
        """Whether a follow whose last ``crawls`` barrier solves in a row stopped at their
        iteration limit ends (CRAWLED): a feasible optimum is known, and the search bounds,
        among obstacles (see CRAWL). Only a follow that may stop early (as by the bound): not
        the best candidate's own follow to its end, which another optimum does not beat."""
        if crawls >= self.CRAWLED and self.bounding and math.isfinite(self.best) and \
                self.limits.clearance is not None:
            self.crawled += 1
            return True
        return False

    def _follow(self, name: str, path, points: int, early: bool = True, stage: int = 0,
                mu: Optional[float] = None, patient: bool = False):
        """:meth:`follow`, a stage at a time: a generator that yields, after each barrier
        problem of the continuation that does not end it, ``(bound, stage)``: the follow's
        lower bound on its optimum (its effort less the duality-gap bound ``mu T m``), or
        None while it waits for a follow under way that it has met (``patient``); it returns
        the candidate (or None). Between two steps the search may advance other follows
        (:meth:`_follow_best_first`): what a follow keeps on ``self`` (its clearances'
        correction) the driver keeps for it, and its trail is among the live ones."""
        trail = {}
        self._live.append(trail)
        try:
            return (yield from self._stages(name, path, points, early, stage, mu, trail,
                                            patient))
        finally:
            self._live = [t for t in self._live if t is not trail]   # (by identity)

    def _stages(self, name: str, path, points: int, early: bool, stage: int,
                mu: Optional[float], trail_here: dict, patient: bool):
        """:meth:`_follow`'s body; ``trail_here``: its control points after each weight,
        kept (for the duplicate test) only if it ends feasible."""
        ctx = self.ctx
        solver = self.prob.barrier_direct(points)
        tt = np.linspace(0.0, self.T, 4 * points)
        C = solver.spline(self.T).fit(tt, path(tt))
        points_t = solver.t_unit * self.T
        mu = self.mu0 * self.DECREASE ** stage if mu is None else mu
        delta = max(self.DELTA_START * self.DECREASE ** (2 * stage), self.DELTA_MIN)
        m = len(self.constraints)
        narrow = np.full((max(1, m), len(points_t)), self.SAFETY)
        self._correction = None
        self.correct(path(points_t), points_t)

        def barrier_shrink():
            """The narrowing, less the clearances' widening at the barrier points."""
            out = narrow.copy()
            out[:m] -= self.widening(points_t).T
            return out
        d, found = None, []
        stopped = stalled = False
        excesses = []   # (delta, the largest excess or None) of the stages since a narrowing
        narrowings = 0
        above_since = None   # the first of the stages since which the bound is above the best

        def solve(weight=None):
            """The barrier problem of the current weight and narrowing (or of ``weight``:
            (mu, delta)), from C."""
            mu_, delta_ = (mu, delta) if weight is None else weight
            trial = solver.solve(ctx.start, ctx.goal, self.T, guess=C, s=1.0,
                                 should_stop=ctx.stop, cost_tol=1e-12,
                                 barrier=(mu_, delta_, barrier_shrink()) + self.scene)
            ctx.state.iterations += trial.iterations
            self._crawling = trial.status == 'maximum iterations reached'
            return trial

        def narrow_and_solve(times=None, at_times=None) -> bool:
            """Narrow where the limits are exceeded at ``times`` (default: the check
            samples; ``at_times``: d's margins there), solve again; False when stopped."""
            nonlocal d, C, found, margins
            narrow[:m] += self.local_narrowing(d, points_t, times, at_times)
            return solve_again()

        def solve_again() -> bool:
            """Solve again (the narrowing or the correction changed); False when stopped.

            A start out of the changed limits at the barrier points by more than the
            relaxation's delta is solved first at the weights of the continuation since
            the last stage whose delta covers its excess (:meth:`_backed_up`), then at
            this one: at the last weight's delta (1e-10 or so) the relaxed barrier beyond
            the limit is a quadratic so stiff that the solve stops at its iteration limit
            far from its start (a UR5 wrist 0.07 mm short of its room beside a random
            scene's box, the narrowing 0.25 mm past the points: the repairs' solves ended
            at 1072-1196 against 1016.59, out of velocity limits, until the time limit)."""
            nonlocal d, C, found, margins
            for weight in self._backed_up(weights, -points_margin(), delta):
                trial = solve(weight)
                if trial.status == 'User_Requested_Stop':
                    return False
                if not np.all(np.isfinite(trial.control_points)):
                    break   # (the last finite start is solved at this weight below)
                C = trial.control_points
            trial = solve()
            if trial.status == 'User_Requested_Stop':
                return False
            d, C = trial, trial.control_points
            self.correct(d.motion(points_t)[0], points_t)
            margins = self.margins(d)
            found = self.violations_of(margins)
            return True

        def points_margin() -> float:
            """d's smallest (narrowed) margin at the barrier's own points."""
            q, v, a, tau = self.motion(d, points_t)
            at_points = constraint_margins(self.limits, self.constraints, q, v, a, tau,
                                           barrier_shrink()[:m])
            return float(at_points.min()) if at_points.size else -math.inf

        def inside_at_points(at_points: Optional[float] = None) -> bool:
            """Whether d holds the (narrowed) limits at the barrier's own points, to within
            NEAR delta (``at_points``: their :func:`points_margin`, when known)."""
            at_points = points_margin() if at_points is None else at_points
            return at_points >= -self.relaxation_reach(delta)

        margins = None
        # the last two stages' ends: (control points, weight, narrowings then)
        ends = []
        weights = []   # (mu, delta) of each stage solved
        while stage < self.MAX_STAGES:
            if ctx.stop():
                stopped = True
                break
            if self.EXTRAPOLATE and self.checker is not None and len(ends) == 2 and \
                    ends[0][2] == ends[1][2] == narrowings and mu < ends[1][1] < ends[0][1]:
                C = self._extrapolated(solver, ends, mu,
                                       (mu, delta, barrier_shrink()) + self.scene)
            trial = solve()
            if trial.status == 'User_Requested_Stop' and d is not None:
                stopped = True
                break
            d, C = trial, trial.control_points
            change = self.correct(d.motion(points_t)[0], points_t)
            margins = self.margins(d)
            found = self.violations_of(margins)
            ctx.report(f'{name}+barrier', stage, trial.iterations, mu)
            if early and mu <= self.INACTIVE_WEIGHT * self.mu0 * (1 + 1e-9) and not found and \
                    (margins.min() if margins.size else math.inf) >= self.INACTIVE \
                    and d.status in ('Solve_Succeeded', 'no descent direction'):
                self._trails.append(trail_here)
                return ConstrainedCandidate(f'{name}+barrier', d, float(d.cost), [], mu,
                                            mu * self.T * self.m, self.SAFETY, True,
                                            inactive=True, name=name, path_points=points,
                                            correction=self._correction, stage=stage)
            # A follow that meets another at the same barrier weight would end where it does:
            # it stops where that one ended inside the limits (on the bench problems, 1 or 2
            # of every 3 follows did). One under way (``patient``: followed best first) it
            # waits for: if that one ends out of a limit or is stopped, this one goes on.
            while early and stage >= 1 and narrowings == 0:
                met = [trail for trail in self._trails + (self._live if patient else [])
                       if trail is not trail_here and stage in trail
                       and trail[stage].shape == C.shape
                       and np.abs(trail[stage] - C).max() < self.SAME_PATH]
                if any(trail is done for trail in met for done in self._trails):
                    return None
                if not met or ctx.stop():
                    break
                yield None
            trail_here[stage] = C.copy()
            # A follow whose optimum cannot beat the best feasible one stops: along the central
            # path the effort less the duality-gap bound mu T m is a lower bound of the
            # constrained optimum's (exact for a convex problem; the relaxed barrier's
            # lambda g is at most mu too), and narrowing only raises it. Ours is not convex:
            # the central path can pass a dearer stretch and come down again (a 6-joint UR5
            # follow, bench/global_search.py --seed 2031 ur5-6/limits/2, converged at efforts
            # 636, 782, 528, 574 and ended at 576.61, the best of that problem, while the bound
            # at its second weight, 758.6, was above the best found then, 612.20), so a
            # follow stops only when the bound stays above it at two weights in a row.
            bound = float(d.cost - mu * self.T * self.m)
            if not (early and self.bounding and stage >= 1 and
                    bound > self.best * (1 + self.BOUND_SLACK)):
                above_since = None
            elif above_since is None:
                above_since = stage
            elif stage > above_since:
                self.bounded += 1
                return None
            small_gap = mu * self.T * self.m <= self.GAP * max(abs(d.cost), 1e-12)
            if not found and small_gap:
                break
            # The limits stay exceeded as the barrier steepens: infeasible. Said by a solve
            # that converged, or at the last weight by one that stopped at its iteration limit
            # (the problem, with barrier points out, ever stiffer as delta shrinks; alone it
            # would say nothing, but its excess did not shrink either: a 6-joint follow among
            # obstacles, a self-collision pair 2 mm short at its points, ran 20 such solves,
            # 50 s and past the time limit, its excess shrinking by 1 % a stage). Not before
            # the last weight: a Panda follow (bench/global_search.py's limits/0) had such
            # solves there, then ended inside its limits.
            previous = next((e for w, e in reversed(excesses)
                             if w >= self.STEEPER * delta * (1 - 1e-9)),
                            None)
            stiff = small_gap and trial.status == 'maximum iterations reached'
            if found and mu <= self.STALL_WEIGHT * self.mu0 * (1 + 1e-9) \
                    and (found[0].excess > self.SMALL_EXCESS or stiff) \
                    and previous is not None and found[0].excess > self.STALL * previous \
                    and (trial.status == 'Solve_Succeeded' or stiff):
                stalled = True
                break
            excesses.append((delta, found[0].excess) if found else (delta, None))
            if found:
                at_points = points_margin()
                if inside_at_points(at_points) and found[0].excess < self.SMALL_EXCESS \
                        and narrowings < self.MAX_NARROWINGS:
                    narrow[:m] += self.local_narrowing(d, points_t, margins=margins)
                    narrowings += 1
                    excesses.clear()
                    yield bound, stage
                    continue  # the same weight again, with the narrowed limits
                if small_gap and trial.status == 'Solve_Succeeded' and at_points >= delta:
                    # The weight is final and every barrier point is inside the relaxation's
                    # delta (a smaller one changes nothing there): the next stage would solve
                    # the same problem again (the bench's plans among obstacles did, 14 times
                    # in one follow, each in one iteration). The repairs below take it on.
                    break
            # (not before a break: a follow that ends goes on to its verification at once)
            yield bound, stage
            ends = ends[-1:] + [(C.copy(), mu, narrowings)]
            weights.append((mu, delta))
            if not small_gap:
                mu *= self.DECREASE
            delta = max(delta * self.DECREASE ** 2, self.DELTA_MIN)
            stage += 1
        if d is None:
            return None
        # The clearances' exact correction to its fixed point: solved again while it moves.
        rounds = 0
        while self.checker is not None and not stopped and not stalled \
                and change > self.CORRECT_TOL \
                and rounds < self.CORRECT_ROUNDS and not ctx.stop():
            rounds += 1
            old = self._correction
            if not solve_again():
                stopped = True
                break
            change = self._change_from(old)
        repairs, last = 0, math.inf
        # (A stalled follow gets one repair: the narrowing may still bring it inside.)
        while found and not stopped and found[0].excess < self.SMALL_EXCESS \
                and (repairs < (1 if stalled else self.REPAIRS) or
                     (not stalled and repairs < self.MORE_REPAIRS and
                      found[0].excess < self.REPAIRING * last)) and not ctx.stop():
            # Nearly inside at the last weight (the points themselves may still be a little
            # out: a stiff solve that stopped at its iteration limit): narrow where the limits
            # are exceeded and solve again.
            repairs, last = repairs + 1, found[0].excess
            if not narrow_and_solve(None, margins):
                stopped = True
                break
        # The final verification, FINE times denser than the check samples: a margin that
        # bends more between them than SAFETY covers (a wrist joint's velocity: 2.6e-6 beyond
        # its limit between 0.25 ms samples, measured; a quarter of the spacing leaves 1/16 of
        # that) is narrowed there and solved again.
        fine = self.fine_times()
        rounds, contact_rounds, grid_rounds = 0, 0, 0
        verify = not found   # a follow that ends out of a limit is not verified further
        if verify and ctx.stop():
            stopped = True   # (not verified: not feasible)
        while verify and not stopped and not ctx.stop():
            if found:
                # A re-solve below left a limit a little out at the check samples: repaired
                # as above.
                if grid_rounds == self.REPAIRS or found[0].excess >= self.SMALL_EXCESS:
                    break
                grid_rounds += 1
                if not narrow_and_solve(None, margins):
                    stopped = True
                continue
            at_fine = self.margins(d, fine)
            fine_found = self.violations_of(at_fine, fine)
            if fine_found:
                if rounds == self.REPAIRS:
                    found = fine_found
                    break
                rounds += 1
                if not narrow_and_solve(fine, at_fine):
                    stopped = True
                continue
            # The exact check (coal, no point moving more than 5 mm between checks): a
            # clearance short between the corrected points is narrowed around there.
            contact = self.exact_contact(d, points_t)
            if contact is None:
                break
            row, deficit = contact
            if contact_rounds == self.REPAIRS:
                # Out of repairs: short of the room, but clear of the margin itself, it is
                # feasible (the final check holds the margin)
                contact = self.exact_contact(d, points_t, strict=False)
                if contact is not None:
                    row, deficit = contact
                    found = [Violation(self.limits.label(self.constraints[row][0],
                                                         'clearance'),
                                       'clearance', deficit, self._contact.time)]
                break
            contact_rounds += 1
            reach = float(np.max(np.diff(np.unique(points_t))))
            near = np.abs(points_t - self._contact.time) <= 2 * reach
            narrow[row, near] += self.NARROWING * deficit + self.CORRECT_TOL
            if not solve_again():
                stopped = True
        converged = not stopped and d.status in ('Solve_Succeeded', 'no descent direction',
                                                 'maximum iterations reached')
        if found and not stopped and not ctx.stop() and found[0].excess < self.REFINE_EXCESS \
                and 2 * points <= self.REFINED_POINTS:
            # Inside the limits at the barrier's own points, out between them: the spline is
            # too coarse for this motion (a Panda's last joint, 12 Nm on a small inertia,
            # runs at its velocity limit up to the last knot interval and stops within it:
            # 18 % over at 60 control points, inside at 127). Followed again on twice as many
            # control points (mesh refinement). With the limits alone, from where it
            # started: from its end path, at its first weight or its last, two Panda
            # requests ended out of other limits, slower. With clearances (self-collision or
            # obstacles), from its end path at the REFINE_STAGE's weight: a 6-joint UR5
            # follow, 0.6 % over three wrists' velocity limits at 60 points, took 28.8 s
            # followed again from its start on 120, and 7.9 s this way, to the same optimum
            # (994.341 against 994.349; bench/collision.py --seed 41, request 0).
            if inside_at_points():
                own = self._correction   # (the refinement's follow computes its own)
                again = self.follow(name, path, 2 * points, early) if self.checker is None \
                    else self.follow(name, d.positions, 2 * points, early,
                                     stage=self.REFINE_STAGE)
                if again is not None and (again.feasible or not again.violations or
                                          again.violations[0].excess < found[0].excess):
                    return again
                self._correction = own
        if converged and not found:
            self._trails.append(trail_here)
        return ConstrainedCandidate(f'{name}+barrier', d, float(d.cost), found, mu,
                                    mu * self.T * self.m, float(narrow.max()), converged,
                                    name=name, path_points=points,
                                    correction=self._correction, stage=stage)

    def relaxation_reach(self, delta: float) -> float:
        """How far out of a limit a barrier point may be and still count as inside the
        relaxation of ``delta``: NEAR delta (at least NEAR 1e-6)."""
        return self.NEAR * max(delta, 1e-6)

    def _backed_up(self, weights: list, excess: float, delta: float) -> list:
        """The (mu, delta) of the stages solved (``weights``) from the last whose delta is
        at least ``excess`` (a start's largest excess at the barrier points; all of them when
        none is), when that is beyond the relaxation's reach (:meth:`relaxation_reach`);
        else (or a NaN excess) none."""
        if not excess > self.relaxation_reach(delta):
            return []
        covers = [k for k, (_, dk) in enumerate(weights) if dk >= excess]
        first = covers[-1] if covers else 0
        return [w for w in weights[first:] if w[1] > delta * (1 + 1e-9)]

    def _extrapolated(self, solver, ends, mu: float, barrier) -> np.ndarray:
        """The next barrier problem's start: the central path extrapolated, linear in the
        weight, from the last two stages' ends to ``mu`` (the classical barrier method's
        extrapolation), if its cost at the new weight is below the last end's; else that
        end."""
        (C0, mu0, _), (C1, mu1, _) = ends
        guess = C1 + (C1 - C0) * ((mu - mu1) / (mu1 - mu0))
        T = self.T
        if solver.cost(guess, T, 1.0, 0.0, barrier) < solver.cost(C1, T, 1.0, 0.0, barrier):
            return guess
        return C1

    def _change_from(self, old) -> float:
        if old is None or self._correction is None:
            return np.inf
        t, corr = self._correction[:2]
        prev = np.stack([np.interp(t, old[0], old[1][:, k]) for k in range(corr.shape[1])],
                        axis=1)
        return float(np.abs(corr - prev).max()) if corr.size else 0.0

    def exact_contact(self, d: DirectSolution, points_t: np.ndarray, strict: bool = True):
        """The exact check of a solution's motion: None, or (constraint row, deficit
        relative) of the first contact nearer than the margin and half the room (``strict``:
        :meth:`strict`), or than the margin alone, kept in ``_contact``; with ``strict`` the
        deficit is to the whole room."""
        if self.checker is None:
            return None
        from ..clearance import SCALE
        t = np.unique(np.concatenate([points_t, [0.0, self.T]]))
        checker = self.strict() if strict else self.checker
        contact = checker.check(t, d.motion(t)[0], lambda tt: d.motion(tt)[0])
        if contact is None:
            return None
        self._contact = contact
        scene = self.limits.clearance.scene.obstacles
        names = [f'{contact.body_a}/scene' if contact.body_b in scene else
                 f'{contact.body_a}/{contact.body_b}', f'{contact.body_b}/{contact.body_a}']
        # (short of the whole room: the narrowing moves it there)
        deficit = (contact.required - contact.distance) / SCALE
        for i, c in enumerate(self.constraints):
            if c[1] == 'clearance' and self.limits.clearance.names[c[0]] in names:
                k = self.constraints[i][0]
                return i, deficit + (0.5 * float(self.room()[k]) / SCALE if strict else 0.0)
        # a pair the optimiser does not hold (its spheres never come near): the first row
        # of its link
        for i, c in enumerate(self.constraints):
            if c[1] == 'clearance' and self.limits.clearance.names[c[0]].startswith(
                    contact.body_a + '/'):
                return i, deficit
        return None

    def local_narrowing(self, d: DirectSolution, points_t: np.ndarray,
                        times=None, margins=None) -> np.ndarray:
        """(constraints, points): NARROWING times the excess of each constraint at the check
        samples (or ``times``), at least MIN_NARROWING, at the barrier points around each
        sample that exceeds it
        (within one point spacing). ``margins``: d's at those samples, if computed."""
        g = self.margins(d, times) if margins is None else margins
        times = self.check_times if times is None else times
        out = np.zeros((g.shape[1], len(points_t)))
        order = np.argsort(points_t, kind='stable')
        sorted_t = points_t[order]
        reach = float(np.max(np.diff(np.unique(sorted_t)))) if len(sorted_t) > 1 else self.T
        for i in range(g.shape[1]):
            over = np.flatnonzero(g[:, i] < -self.TOLERANCE)
            for k in over:
                t, excess = times[k], -g[k, i] + self.TOLERANCE
                lo = np.searchsorted(sorted_t, t - reach, side='left')
                hi = np.searchsorted(sorted_t, t + reach, side='right')
                near = order[lo:hi]
                out[i, near] = np.maximum(out[i, near],
                                          max(self.NARROWING * excess, self.MIN_NARROWING))
        return out

    def candidates(self, search: str) -> list:
        """Global: the explored optima followed, cheapest first; local: the cubic's."""
        ctx = self.ctx
        points = ctx.fine_points
        out = []
        if search == 'local':
            self._follow_into(out, 'cubic', self._cubic, points)
            return out
        if search == 'exhaustive':
            # Rounds of exploration until EXPLORE_SHARE of the budget or a cancel: every
            # distinct optimum of each round that no earlier round found is followed (a follow
            # that meets an earlier one stops early: SAME_PATH). The state's deadline is the
            # exploration's meanwhile, so that a round or a follow under way stops there too.
            deadline, ctx.state.deadline = ctx.state.deadline, min(ctx.state.deadline,
                                                                   self.explore_until)
            try:
                self._explore_rounds(out, points)
            finally:
                ctx.state.deadline = deadline
                if time.monotonic() <= deadline:
                    ctx.state.timed_out = False
            return out
        clear = self.limits.clearance is not None
        rounds = self.CLEARANCE_ROUNDS if clear else self.ROUNDS
        refinements = self.CLEARANCE_REFINEMENTS if clear else self.refinements
        extra = self.clear_optima_without_clearances() if clear else []
        explored = []
        for round_ in range(rounds):
            if ctx.stop():
                break
            for e in self.explore(round_, extra if round_ == 0 else ()):
                if ctx.state.distinct(e[2], [o for _, _, o in explored]):
                    explored.append(e)
        explored.sort(key=lambda item: item[2])
        chosen = explored[:refinements]
        # The interpolation's optimum too (the local search's answer, which the global one
        # must not miss): on a 6-joint benchmark problem it was the cheapest with the limits
        # held (610.9), and the three lowest coarse objectives led to 812.7.
        cubic = [e for e in explored if e[0] == 'cubic']
        if self.abandon is not None and explored and \
                self.abandon([d for _, d, _ in chosen + cubic]):
            raise Abandoned()
        follows = []
        if clear:
            chosen += [e for e in cubic if e not in chosen]
        else:
            # Without clearances it is started first (then best first with the others): it
            # usually ends inside the limits, and its effort bounds the other follows (a
            # Panda request's two lowest coarse objectives took 13 s each to end out of the
            # limits at 1.5 and 2.9 times the interpolation's 825.5, followed one after the
            # other). When the interpolation's coarse optimum is another start's, the
            # interpolation itself is followed, as by the local search (a follow that meets
            # it stops: SAME_PATH). Not among obstacles, where the interpolation goes through
            # them: on the UR5 past a box its follow took 52 s, and ended out.
            chosen = [e for e in chosen if e[0] != 'cubic']
            follows = [(f'direct[{name}]', d.positions, d.cost, -math.inf)
                       for name, d, _ in cubic] or [('cubic', self._cubic, None, -math.inf)]
        follows += [(f'direct[{name}]', d.positions, d.cost, objective)
                    for name, d, objective in chosen]
        self._follow_best_first(out, follows, points)
        if clear and not any(c.feasible for c in out) and not ctx.stop():
            self._follow_staged(out, chosen, refinements, points)
        return out

    #: the share of the time left that the staged starts may take (:meth:`_follow_staged`)
    STAGED_SHARE = 0.5

    def _follow_staged(self, out: list, followed: list, refinements, points: int):
        """Every follow ended out of a limit: the staged starts, in other homotopy classes
        (:meth:`_Context.staged_paths`), explored and their cheapest distinct optima (none
        followed already: ``followed``) followed, before the request is called infeasible.
        Within STAGED_SHARE of the time left: a request they cannot solve is still answered
        LIMITS_INFEASIBLE, naming its binding limit, rather than timed out.

        Not in every exploration: on 11 requests of bench/collision.py (seed 23) they gave
        the same answers but one (811.39 against 816.54), at up to 4.5 times the time, and
        one plan ran past its time limit."""
        state = self.ctx.state
        deadline = state.deadline
        now = time.monotonic()
        state.deadline = min(deadline, now + self.STAGED_SHARE * max(0.0, deadline - now))
        try:
            staged = [e for e in self.explore(0, self.ctx.staged_paths(), initial=False)
                      if state.distinct(e[2], [o for _, _, o in followed])][:refinements]
            self._follow_best_first(out, [(f'direct[{name}]', d.positions, d.cost, objective)
                                          for name, d, objective in staged], points)
        finally:
            state.deadline = deadline
            if state.timed_out and time.monotonic() <= deadline:
                # cut by its share: what it found depends on the machine's speed
                state.timed_out, state.cut_short = False, True

    #: among obstacles, the exploration also starts from at most this many of the optima
    #: found without the clearances (cheapest first) that go no deeper than UNCLEAR_DEPTH [m]
    #: into an obstacle or the robot itself (the links' convex hulls at UNCLEAR_SAMPLES times)
    UNCLEAR_STARTS = 4
    UNCLEAR_DEPTH = 0.02
    UNCLEAR_SAMPLES = 50

    def clear_optima_without_clearances(self) -> list:
        """The (name, coarse control points) of :attr:`UNCLEAR_STARTS` optima of the
        exploration without the clearances that go no deeper than UNCLEAR_DEPTH into an
        obstacle or a link: the lazy pass's, kept on the search state, when it explored; else
        (the straight path blocked, an exhaustive search, or a lazy pass stopped before its
        exploration) one round of it here.

        Why: the exploration with the clearances starts from the cubic and its bumps, and
        where the cubic goes through an obstacle the clearances push those paths (each
        through it too, its bump or not) into the basins nearest the obstacle; a basin that
        passes far from it, reached from the same bumps without the clearances, is lost. The
        two-link arm with a disc on its straight path (test_planner_collision.py): 193.66
        against 144.93, the optimum without the disc, which clears it by 0.8 m. Optima that
        go deep into an obstacle are left out: followed with the clearances they crawl out
        of it (session 20, detours from them)."""
        ctx, names = self.ctx, self.limits.clearance.names
        if self.checker is None or not names or ctx.stop():
            return []
        found = ctx.state.optima_without_clearances
        if found is None:
            view = copy.copy(ctx)
            view.prob, view._refined = self.prob.without_clearances(), {}
            search = ConstrainedSearch(view, self.limits.with_clearance(None),
                                       np.array([0.0, self.T]))
            found = [d for _, d, _ in search.explore(0)]
        out = []
        for k, d in enumerate(found):
            if len(out) == self.UNCLEAR_STARTS:
                break
            if d.control_points.shape[0] != ctx.coarse_points:
                continue
            if hull_clearance(self.checker, names, d, self.T,
                              self.UNCLEAR_SAMPLES) >= -self.UNCLEAR_DEPTH:
                out.append((f'without clearances {k}', d.control_points))
        return out

    #: a follow whose last CRAWL barrier solves in a row stopped at their iteration limit
    #: (crawling: its point is off the central path, so its effort less mu T m bounds
    #: nothing) gives way to one within FAIR_TIE (relative) of its priority that is not ...
    CRAWL = 2
    FAIR_TIE = 0.05
    #: ... and one that has crawled CRAWLED in a row ends once a feasible optimum is known.
    #: bench/collision.py's seed 23 request 11: a follow 2.4 % below the next crawled at its
    #: iteration limit through 13 barrier problems (13 s) to end out of a limit, while the
    #: next, waiting, ended inside in 2.6 s. On that bench's 18 requests (12 plain and 6
    #: blocked), 78 follows, no other follow crawled more than twice in a row, and none that
    #: crawled twice ended inside the limits. Both rules among obstacles only (clearances):
    #: with the limits alone a Panda follow that crawled ended the cheapest
    #: (bench/global_search.py panda-7/unconstrained/4: 809.15 with them, 789.98 without)
    CRAWLED = 3

    def _follow_best_first(self, out: list, follows: list, points: int):
        """The follows of (name, path, coarse effort or None, priority), best first: the one
        of the lowest priority is advanced by one barrier problem, and its priority becomes
        its lower bound (:meth:`_follow`). So the follow that is cheapest so far goes on,
        and a dearer one waits: once a cheaper one ends inside the limits, its effort stops
        the dearer (the bound) where sequential follows ran each to its end first.

        Why: among obstacles a follow can crawl for 20 s to end out of a limit while another
        of nearly the same coarse objective ends inside in 3 s (bench/collision.py, seed 23,
        request 2: the first followed ended 0.5 % over a velocity limit at 820.0 after 16
        solves, 13 of them at their iteration limit; the second, 558.23 in 14 solves; after
        three solves the first's effort was above the second's already).

        A dearer follow is stopped by the bound only after its next barrier problem, not on
        its last bound: a follow's effort may fall again (a Panda follow's went from 653.9
        at the fourth weight to 430.9 at the fifth and ended at 375.5, below the 607.9 that
        had ended first; stopped on its last bound, that basin was lost)."""
        ctx = self.ctx
        live = [_Follow(priority, k, name, path, effort)
                for k, (name, path, effort, priority) in enumerate(follows)]
        later = []   # hopeless follows put off (among obstacles)
        try:
            while live or later:
                if not live:
                    live, later = self._put_off_follows(later), []
                    continue
                # A waiting follow last: the one it waits for goes on meanwhile. Those all
                # waiting, in turn: one may wait for another that waits for one that ended (a
                # chain, never a cycle: each waits at a later weight than the one it met), and
                # the first in it ends its wait when resumed.
                f = min(live, key=_Follow.key)
                if not f.waiting and f.crawls >= self.CRAWL and \
                        self.limits.clearance is not None:
                    tie = f.priority + self.FAIR_TIE * abs(f.priority)
                    f = min((g for g in live if not g.waiting and g.crawls < self.CRAWL
                             and g.priority <= tie), key=_Follow.key, default=f)
                if f.steps is None:
                    if ctx.stop():
                        live.remove(f)
                        continue
                    if self.bounding and f.effort is not None and not f.put_off and \
                            f.effort > self.HOPELESS * self.best:
                        self.hopeless += 1
                        live.remove(f)
                        if self.limits.clearance is not None:
                            later.append(f)
                        continue
                    f.steps = self._follow(f.name, f.path, points, early=True, stage=0,
                                           mu=None, patient=True)
                else:
                    self._correction = f.correction
                try:
                    step = next(f.steps)
                except StopIteration as end:
                    live.remove(f)
                    self._add(out, end.value)
                    continue
                f.correction, f.waiting = self._correction, step is None
                f.waits = f.waits + 1 if f.waiting else 0
                if step is not None:
                    f.crawls = f.crawls + 1 if self._crawling else 0
                    if self.ended_crawling(f.crawls):
                        f.steps.close()
                        live.remove(f)
                        continue
                    # (a NaN effort: last)
                    f.priority = step[0] if not math.isnan(step[0]) else math.inf
        finally:
            for f in live:
                if f.steps is not None:
                    f.steps.close()

    def _put_off_follows(self, later: list) -> list:
        """The put-off follows to run now (HOPELESS_LATER): all of them while that share of
        the time limit is left, else none."""
        state = self.ctx.state
        limit = getattr(state, 'time_limit', None)
        deadline = getattr(state, 'deadline', math.inf)
        if limit is None or not math.isfinite(limit) or \
                deadline - time.monotonic() < self.HOPELESS_LATER * limit:
            return []
        for f in later:
            f.put_off = True
        self.put_off += len(later)
        return later

    def _cubic(self, t):
        """The cubic interpolation's positions at the times t."""
        return cubic_interpolation(self.ctx.start, self.ctx.goal, self.T, t)[0]

    def _explore_rounds(self, out: list, points: int):
        """The exhaustive search's rounds, until the state says stop."""
        ctx, seen = self.ctx, []
        extra = self.clear_optima_without_clearances() + ctx.staged_paths() \
            if self.limits.clearance else []
        while not ctx.stop():
            explored = self.explore(ctx.state.rounds, extra)
            extra = ()
            ctx.state.rounds += 1
            for name, d, objective in explored:
                if ctx.stop():
                    break
                if not ctx.state.distinct(objective, seen):
                    continue
                seen.append(objective)
                self._follow_into(out, f'direct[{name}]', d.positions, points)

    def _follow_into(self, out: list, name: str, path, points: int):
        self._add(out, self.follow(name, path, points))

    def _add(self, out: list, c: Optional[ConstrainedCandidate]):
        """A follow's candidate (if any) into ``out``; a feasible one bounds the others."""
        if c is not None:
            out.append(c)
            if c.feasible:
                self.best = min(self.best, c.cost)
                self.ctx.state.found(c.cost)
                self.ctx.report(c.strategy, 0, c.solution.iterations, c.gap)

    # --- the answer -------------------------------------------------------------------------

    #: the PMP solution replaces the direct one where every margin of the direct optimum is
    #: at least this (no limit active: the barrier did nothing there)
    INACTIVE = 1e-2
    #: a constrained optimum's output points are at most this far apart [s] (up to MAX_POINTS)
    POINT_SPACING = 4e-3
    MAX_POINTS = 20_001
    POLISH_TOLERANCE = 1e-4

    #: a motion whose interpolation uses less than these shares of every velocity (and
    #: acceleration) limit and of every effort limit is tried without limits first
    SLOW_VELOCITY = 0.25
    SLOW_EFFORT = 0.5

    def slow_motion(self) -> bool:
        """Whether the cubic interpolation stays far inside every velocity, acceleration and
        effort limit (``SLOW_VELOCITY``, ``SLOW_EFFORT``) and the position limits."""
        t = np.linspace(0.0, self.T, 201)
        q, v, a, _ = cubic_interpolation(self.ctx.start, self.ctx.goal, self.T, t)
        tau = self.prob.mapped(self.prob.system.motion_cost, len(t))(q.T, v.T, a.T, 1.0)[2].T
        lim = self.limits
        with np.errstate(divide='ignore', invalid='ignore'):
            ratios = [np.max(np.abs(v) / lim.velocity), np.max(np.abs(a) / lim.acceleration)]
            effort = np.max(np.abs(tau) / lim.effort) if self.prob.system.cost != 'euclidean' \
                else 0.0
        g = constraint_margins(self.limits, [c for c in self.constraints
                                             if c[1] == 'position'], q, v, a, tau)
        return bool(max(ratios) < self.SLOW_VELOCITY and effort < self.SLOW_EFFORT
                    and (g.size == 0 or g.min() > self.INACTIVE))

    def accept_unconstrained(self, result: PlanResult, sol) -> Optional[PlanResult]:
        """The unconstrained search's result, marked as holding every limit, when its PMP
        solution holds every limit with room (margins above INACTIVE at the check spacing and
        at its output points); else None."""
        if result.trajectory is None or not result.certified:
            return None
        count = max(len(self.check_times), 2)
        dense = self.ctx.sample(sol, count)
        for tr in (dense, result.trajectory):
            g = self.margins_of(tr.q, tr.v, tr.a, tr.tau, tr.t)
            if g.size and g.min() < self.INACTIVE:
                return None
        result.limits_enforced = True
        result.active_constraints = []
        result.barrier_gap = 0.0
        result.limits = self.limits.to_dict()
        result.message += '; every limit held, none active'
        return result

    def pmp_polish(self, best: ConstrainedCandidate):
        """The PMP solution by multiple shooting from a constrained optimum with no active
        limit (:meth:`_Context.refine` from its path), when it converges inside every limit at
        no higher cost: the paper's optimal spline, certified by its conjugate-point test.
        None otherwise."""
        ctx = self.ctx
        if ctx.stop() or self.min_margin(best.solution) < self.INACTIVE:
            return None
        cand, _ = ctx.refine(best.solution.positions, f'{best.strategy}+newton', 0.0)
        if cand is None or not cand.solution.converged or ctx.stop():
            return None
        # As many samples as the check times, evenly spaced: 1 ms apart or closer.
        traj = ctx.sample(cand.solution, len(self.check_times))
        found = violations_from_margins(
            self.limits, self.constraints, traj.t,
            self.margins_of(traj.q, traj.v, traj.a, traj.tau, traj.t), self.TOLERANCE)
        # The transcription's quadrature can put the direct optimum's cost a little below
        # the exact PMP solution's (1e-6 relative on the two-link arm).
        if found or cand.cost > best.cost * (1 + self.POLISH_TOLERANCE):
            return None
        return cand

    def interpolation_holds(self, t, q, v, a) -> bool:
        """Whether a motion's samples (the controller's interpolation) hold every limit."""
        tau = self.prob.torques(q.T, v.T, a.T).T
        return not violations_from_margins(self.limits, self.constraints, t,
                                           self.margins_of(q, v, a, tau, t), self.TOLERANCE)

    def output_times(self, motion, samples: int, breaks=()):
        """Output times whose quintic interpolation follows the plan within the settings'
        tolerance and holds every limit (:func:`riemannian_planner.sampling.output_times`)."""
        return output_times(motion, self.T, samples,
                            self.ctx.settings.interpolation_tolerance,
                            check=self.interpolation_holds, breaks=breaks)

    def trajectory(self, d: DirectSolution, samples) -> Trajectory:
        """The dense samples of a direct solution: its B-spline's motion, the inverse-dynamics
        torque, the control and the costates of the motion (p_v = 2 K u; with an active
        limit these are the direct optimum's estimates, not a PMP solution's), and the
        cumulative effort."""
        sysm = self.prob.system
        t = np.linspace(0.0, self.T, samples) if np.isscalar(samples) else \
            np.asarray(samples, dtype=float)
        samples = len(t)
        q, v, a, j = d.motion(t)
        L, u, tau = self.prob.mapped(sysm.motion_cost, samples)(q.T, v.T, a.T, 1.0)
        p_q, p_v = self.prob.mapped(sysm.costate, samples)(q.T, v.T, a.T, j.T, 1.0)
        cum = self._cumulative_effort(d, t)
        return Trajectory(t=t, q=q, v=v, a=a, tau=tau.T, u=u.T, p_q=p_q.T, p_v=p_v.T,
                          cost=cum)

    def _cumulative_effort(self, d: DirectSolution, t: np.ndarray) -> np.ndarray:
        """int_0^t K(u, u) at the times t (Gauss-Legendre, 8 points on every interval of t)."""
        x, w = np.polynomial.legendre.leggauss(8)
        a_, b_ = t[:-1], t[1:]
        tq = (0.5 * (b_ - a_)[:, None] * x[None] + 0.5 * (a_ + b_)[:, None]).ravel()
        wq = (0.5 * (b_ - a_)[:, None] * w[None]).ravel()
        q, v, a, _ = d.motion(tq)
        L = self.prob.mapped(self.prob.system.motion_cost, len(tq))(q.T, v.T, a.T, 1.0)[0]
        per = (L.ravel() * wq).reshape(len(a_), 8).sum(axis=1)
        return np.concatenate([[0.0], np.cumsum(per)])

    def plan(self, search: str, samples: int, t0: float, limit: float,
             seeds=(), explore: bool = True, bound: float = math.inf,
             refinements: Optional[int] = REFINEMENTS) -> PlanResult:
        """The constrained optimum of the request, as a :class:`PlanResult`; the paths of
        ``seeds`` ((name, path: q(t) of the times) pairs) are followed first, then (if
        ``explore``) those of the search's own exploration. ``bound``: the cost of an answer
        the caller has already (a follow that cannot beat it stops early). ``refinements``:
        how many of the global search's distinct explored optima are followed (None: all).

        Raises:
            LimitsInfeasible: every optimum followed still exceeds a limit (the binding one
                named); Cancelled; TimedOut.
        """
        ctx, state = self.ctx, self.ctx.state
        if search == 'exhaustive':
            # Exploration ends EXPLORE_SHARE into the budget: the rest is the best optimum's
            # PMP polish and output.
            self.explore_until = t0 + self.EXPLORE_SHARE * limit
        self.bounding = search != 'exhaustive'
        self.best = min(self.best, bound)
        self.refinements = refinements
        cands = []
        for name, path in seeds:   # first: the paths known to be near an answer
            if ctx.stop():
                break
            self._follow_into(cands, name, path, ctx.fine_points)
        if explore:
            cands += self.candidates(search)
        feasible = [c for c in cands if c.feasible]
        # A cancelled exhaustive search answers with the best it found.
        if state.cancelled and not (search == 'exhaustive' and feasible):
            raise Cancelled('planning was cancelled')
        if not feasible:
            # (an exhaustive search explores until its budget, or a cancel: what it did not
            # find there the budget cut short, even where its window, not the deadline, ended
            # it: a two-link request among obstacles a 1 s budget solves was answered
            # LIMITS_INFEASIBLE at 0.6 s)
            binding = self.binding(cands)
            if state.timed_out or search == 'exhaustive':
                out = TimedOut(limit, iterations=state.iterations, requested=state.time_limit)
                if binding is not None:
                    out.args = (f'{out.args[0]} (the follows ended so far exceed the '
                                f'{binding.kind} limit of {binding.joint})',)
                raise out
            if binding is None:
                raise SolverFailed('the barrier continuation did not converge',
                                   iterations=state.iterations)
            raise LimitsInfeasible(binding.joint, binding.kind, binding.excess, self.T,
                                   iterations=state.iterations)
        best = min(feasible, key=lambda c: c.cost)
        self._correction = best.correction
        polished = self.pmp_polish(best)
        if polished is None and best.inactive and not ctx.stop():
            # The PMP solution did not hold: follow this candidate to the end after all, from
            # the stage it stopped at (the early one stays a feasible answer, uncertified, if
            # that is cut short).
            again = self.follow(best.name, best.solution.positions, best.path_points,
                                early=False, stage=best.stage, mu=best.mu)
            if again is not None and again.feasible:
                cands.append(again)
                best = min([c for c in cands if c.feasible], key=lambda c: c.cost)
                self._correction = best.correction
                polished = self.pmp_polish(best) if best.inactive else None
        if state.cancelled and search != 'exhaustive':
            raise Cancelled('planning was cancelled')
        model = ctx.model
        if polished is not None:
            times, error, ok = self.output_times(
                lambda t: ctx.motion_at(polished.solution, t), samples)
            traj = ctx.sample(polished.solution, times)
            cost, strategy = polished.cost, polished.strategy
            certified, residual = polished.certified, polished.solution.residual
            iterations, gap = polished.solution.iterations, 0.0
            message = f'converged ({strategy}; no limit active)'
        else:
            # The B-spline's knots are output points: between them the plan is one quintic,
            # which the controller's quintic interpolation reproduces exactly.
            # At most POINT_SPACING apart, too: an active arc's torque changes within tens of
            # milliseconds, and a user (or a check) integrating the points by Simpson's rule
            # gets the effort to 1e-5 (at 18 ms spacing, 1e-2).
            dense = min(int(np.ceil(self.T / self.POINT_SPACING)) + 1, self.MAX_POINTS)
            times, error, ok = self.output_times(lambda t: best.solution.motion(t)[:3],
                                                 max(samples, dense),
                                                 np.unique(best.solution.spline.knots))
            traj = self.trajectory(best.solution, times)
            cost, strategy = best.cost, best.strategy
            residual = None  # the boundary error below: the transcription's equality residual
            certified = best.gap <= self.GAP * max(abs(best.cost), 1e-12) and \
                best.solution.status in ('Solve_Succeeded', 'no descent direction')
            iterations, gap = best.solution.iterations, best.gap
            message = (f'constrained optimum ({strategy}; barrier gap {gap:.2g}; every limit '
                       f'held, checked every {self.spacing * 1e3:.3g} ms)')
        q, v, a, tau = (self.motion(best.solution, self.check_times) if polished is None
                        else (traj.q, traj.v, traj.a, traj.tau))
        t_active = self.check_times if polished is None else traj.t
        active = [c.to_dict() for c in self.active(t_active, q, v, a, tau)]
        n = model.n
        boundary_error = float(max(np.abs(traj.q[0] - ctx.start[:n]).max(),
                                   np.abs(traj.v[0] - ctx.start[n:]).max(),
                                   np.abs(traj.q[-1] - ctx.goal[:n]).max(),
                                   np.abs(traj.v[-1] - ctx.goal[n:]).max()))
        if not ok:
            raise SolverFailed(f'no output points up to 100000 whose quintic interpolation '
                               f'stays within the interpolation tolerance and the limits '
                               f'(error {error:.3g})', iterations=state.iterations)
        if residual is None:
            residual = boundary_error
        message += f'; {len(traj.t)} points, interpolated within {error:.2g}' + (
            '' if ok else ' (NOT within the interpolation tolerance or the limits: at the '
            'largest sample count)')
        return PlanResult(
            converged=True, cost=float(cost), message=message,
            solve_time=time.monotonic() - t0, iterations=int(iterations),
            total_iterations=state.iterations, search=search, strategy=strategy,
            certified=bool(certified), residual=residual, joint_names=model.joint_names,
            duration=self.T, cost_kind=self.prob.system.cost,
            interpolation_cost=ctx.interpolation_cost(),
            direct_cost=float(best.cost), boundary_error=boundary_error, within_limits=True,
            candidates=[dict(strategy=c.strategy, converged=c.converged, cost=c.cost,
                             certified=False, within_limits=not c.violations,
                             residual=float('nan')) for c in cands],
            trajectory=traj, limits_enforced=True, active_constraints=active,
            barrier_gap=float(gap), limits=self.limits.to_dict()).count_basins(state.basins)

    def binding(self, candidates: list) -> Optional[Violation]:
        """The limit that keeps the least-violating candidate infeasible."""
        worst = [c.violations[0] for c in candidates if c.violations]
        return min(worst, key=lambda v: v.excess) if worst else None
