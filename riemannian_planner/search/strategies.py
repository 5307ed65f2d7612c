r"""The search strategies over the PMP boundary-value problem, and the dense result.

Minimum-effort problems under gravity have many stationary trajectories (the arm can lift and
fold, or fall and swing through, each an extremal of the PMP system), so the planner searches:

``local``
    continuation in the homotopy parameter ``s`` from the Euclidean problem (whose solution, the
    cubic interpolation, is known in closed form with its costates) to the robot's problem: the
    optimum the paper compares with the interpolation, predictable and smooth in the request.

``global`` (default)
    direct-method solutions (:mod:`riemannian_planner.direct`) from several initial paths (the
    cubic and the cubic with a bump of +-pi/2 in each joint, then seeded random bumps), each
    refined by the indirect solver from its costates, and the local candidate when none of
    those is certified; the lowest-cost converged candidate inside the joint limits wins,
    certified ones (no conjugate point) preferred.

Joint position limits are part of the problem: a candidate that leaves them is solved again with
the limit penalty :math:`\mu B(q)` of :class:`~riemannian_planner.pmp.OptimalControlSystem`, with
:math:`\mu` raised tenfold until the trajectory stays inside (checked densely), so such requests
still get a valid trajectory close to the constrained optimum (the direct method's bounded cost is
reported beside it for comparison).
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING, Callable, Optional

import numpy as np

from ..direct import BSpline, cubic_interpolation
from ..result import Trajectory
from ..shooting import BVPSolution, ShootingSettings, dense_samples, fit_costates, solve_bvp
from .certification import no_conjugate_point

if TYPE_CHECKING:
    from ..model import RobotModel
    from .problem import Problem
    from .settings import PlannerSettings


#: what an answer's message says when the time limit (or a stage's share of it) ended its
#: search before it finished
CUT_SHORT = 'the time limit cut the search short'


@dataclasses.dataclass
class _Candidate:
    strategy: str
    solution: BVPSolution
    cost: float
    certified: bool
    within_limits: bool
    #: the direct optimum the refinement started from (None if it had none): where Newton
    #: failed or the motion left the position limits, its basin may still hold a cheaper
    #: answer inside them (Planner._plan_unconstrained follows it with the limits held)
    direct: Optional[object] = None


def _lowest(a: float, b: float) -> float:
    """min(a, b) for a running minimum a that starts as nan ('none yet'); a nan b (a solve
    that reached nothing) leaves it unchanged."""
    if math.isnan(b):
        return a
    return b if not b >= a else a


@dataclasses.dataclass
class SearchState:
    """What one request's strategies share: its stop conditions and what it has spent and found.

    Attributes:
        deadline: ``time.monotonic()`` by which the search stops.
        should_stop, feedback: the caller's cancellation poll and progress callback.
        cancelled, timed_out: why it stopped, once it has.
        time_limit: the plan's time limit [s] (the deadline may leave less of it: a caller's
            own deadline counts what came before the search).
        cut_short: a time share (see _Context.EXPLORE_SHARE) ended a stage of the search
            before it had finished: what it found depends on the machine's speed.
        iterations: Newton (and direct-method) iterations of every attempt.
        best: the lowest cost of a converged candidate inside the limits so far.
        fold: where the continuation's homotopy path folded, if it did.
        basins: the distinct optima found so far (converged, inside the limits), by cost.
        rounds: the exploration rounds an exhaustive search has run.
        optima_without_clearances: the coarse optima (DirectSolutions, cheapest first) that
            the lazy clearances' pass explored without the clearances, for the search with
            them (None: it did not explore; the search then explores them itself).
    """

    deadline: float
    should_stop: Optional[Callable[[], bool]] = None
    feedback: Optional[Callable[[dict], None]] = None
    cancelled: bool = False
    timed_out: bool = False
    cut_short: bool = False
    time_limit: Optional[float] = None
    iterations: int = 0
    best: float = math.inf
    fold: Optional[float] = None
    basins: list = dataclasses.field(default_factory=list)
    rounds: int = 0
    optima_without_clearances: Optional[list] = None

    def stop(self) -> bool:
        """Poll the caller and the clock; True once either says stop."""
        if self.should_stop is not None and self.should_stop():
            self.cancelled = True
        elif time.monotonic() > self.deadline:
            self.timed_out = True
        return self.cancelled or self.timed_out

    def report(self, strategy: str, step: int, it: int, res: float):
        if self.feedback is not None:
            self.feedback(dict(strategy=strategy, continuation_step=step, iteration=it,
                               residual=float(res), best_cost=float(self.best),
                               basins=len(self.basins)))

    #: two optima whose costs differ by less than this (relative) are one basin
    SAME_BASIN = 1e-6

    @classmethod
    def distinct(cls, value: float, known) -> bool:
        """Whether ``value`` (a cost or an objective) is another basin's than every one of
        ``known``: by more than SAME_BASIN relative to each."""
        return all(abs(value - o) > cls.SAME_BASIN * max(1.0, abs(o)) for o in known)

    def found(self, cost: float):
        """Count an optimum (converged, inside the limits): a new basin unless its cost is
        an earlier one's, and the best so far."""
        cost = float(cost)
        if self.distinct(cost, self.basins):
            self.basins.append(cost)
        self.best = min(self.best, cost)


@dataclasses.dataclass(frozen=True, eq=False)
class SearchRequest:
    """What one request's search is about, fixed while it runs.

    Attributes:
        prob: the machinery of the request's cost (system, shooting kernels, direct solvers).
        model: the robot model.
        settings: the planner's settings (the search reads ``starts`` and
            ``interpolation_tolerance``).
        start: (q, v) at t = 0, shape (2n,).
        goal: (q, v) at t = T, shape (2n,).
        T: the duration [s].
        shooting: the request's discretisation (its segments for the duration).
    """

    prob: Problem
    model: RobotModel
    settings: PlannerSettings
    start: np.ndarray
    goal: np.ndarray
    T: float
    shooting: ShootingSettings


class _Context:
    """One request's solve: the pieces the strategies share."""

    COARSE_PER_SECOND = 2.0
    FINE_PER_SECOND = 6.0

    def __init__(self, request: SearchRequest, state: SearchState):
        prob, T, shooting = request.prob, request.T, request.shooting
        self.prob, self.model, self.settings = prob, request.model, request.settings
        self.n = request.model.n
        self.start, self.goal, self.T = request.start, request.goal, T
        self.shooting, self.state = shooting, state
        self.stop, self.report = state.stop, state.report
        self._penalty_scale = None
        self.N = shooting.segments
        self.node_times = np.linspace(0.0, T, self.N + 1)[:-1]
        # The direct method's control points grow with the duration beyond the settings'
        # (chosen for motions of a few seconds): a long motion still has the arm's
        # second-scale dynamics at its ends (two-link arm: at 30 s, 16 and 60 points found
        # nothing; 60 and 180 solved it).
        self.coarse_points = max(prob.coarse_points, int(np.ceil(self.COARSE_PER_SECOND * T)))
        self.fine_points = max(prob.fine_points, int(np.ceil(self.FINE_PER_SECOND * T)))
        self._interpolation_cost = None
        self._refined = {}   # (control points, mu) -> the fine direct optima refined so far

    # --- building blocks -------------------------------------------------------------------

    def guess_from_motion(self, q, v, a, j, s):
        """Node values z_k = (q, v, p_q, p_v) from a motion sampled at the node times."""
        sysm = self.prob.system
        Z = np.empty((self.N, 4 * self.n))
        pq, pv = self.prob.mapped(sysm.costate, self.N)(q.T, v.T, a.T, j.T, s)
        Z[:, :self.n], Z[:, self.n:2 * self.n] = q, v
        Z[:, 2 * self.n:3 * self.n] = pq.T
        Z[:, 3 * self.n:] = pv.T
        return Z

    def newton(self, guess, s, mu, strategy, step=0, seeded=False, settings=None):
        """Newton from a guess; ``seeded``: the guess comes from a direct solution (it falls
        back to Levenberg-Marquardt steps rather than stopping); ``settings``: another
        discretisation than the request's (the continuation's coarse one)."""
        def on_iteration(it, res):
            self.state.iterations += 1
            self.report(strategy, step, it, res)
        return solve_bvp(self.prob.kernels, self.start, self.goal, self.T, guess, s=s, mu=mu,
                         settings=settings or self.shooting, should_stop=self.stop,
                         on_iteration=on_iteration, levenberg_marquardt=seeded)

    def within_limits(self, sol: BVPSolution) -> bool:
        m = self.model
        t = np.linspace(0.0, self.T, 8 * self.N + 1)
        z, _ = dense_samples(self.prob.kernels, sol, t)
        q = z[:, :self.n]
        return bool(np.all(q >= m.lower - 1e-9) and np.all(q <= m.upper + 1e-9))

    def candidate(self, strategy, sol) -> _Candidate:
        cost = float(np.sum(sol.segment_cost))
        ok = sol.converged
        within = self.within_limits(sol) if ok else False
        certified = no_conjugate_point(sol, self.n) if ok else False
        if ok and within:
            self.state.best = min(self.state.best, cost)
        return _Candidate(strategy, sol, cost, certified, within)

    def penalty_scale(self) -> float:
        """Unit of the limit-penalty weight: the interpolation's mean effort rate."""
        if self._penalty_scale is None:
            self._penalty_scale = max(self.interpolation_cost() / self.T, 1e-6)
        return self._penalty_scale

    def enforce_limits(self, cand: _Candidate) -> _Candidate:
        """Raise the limit penalty from a converged candidate until it stays inside."""
        if not cand.solution.converged or cand.within_limits:
            return cand
        scale = self.penalty_scale()
        sol = cand.solution
        mu = sol.mu * 10.0 if sol.mu > 0 else scale * 1e-6
        name = cand.strategy if cand.strategy.endswith('limit penalty') \
            else f'{cand.strategy}+limit penalty'
        step = 0
        while mu <= scale * 1e6 and not self.stop():
            step += 1
            trial = self.newton(sol.nodes[:-1], 1.0, float(mu), name, step=step)
            if trial.converged:
                sol = trial
                c = self.candidate(name, sol)
                if c.within_limits:
                    return c
                mu *= 10.0
            elif mu > sol.mu * 1.5:  # too big a jump: go back half way (in log scale)
                mu = math.sqrt(mu * max(sol.mu, scale * 1e-7))
                if mu < sol.mu * 1.2:
                    break
            else:
                break
        return cand

    # --- strategies ------------------------------------------------------------------------

    def continuation(self) -> Optional[_Candidate]:
        """Homotopy s: 0 -> 1 from the Euclidean problem (the cubic, costates exact).

        The path is followed on a coarse discretisation (half the RK4 steps per segment: its
        solutions only seed the next step), and its end at s = 1 is solved again on the
        request's discretisation, from the coarse solution (2 or 3 Newton iterations).
        """
        q, v, a, j = cubic_interpolation(self.start, self.goal, self.T, self.node_times)
        guess = self.guess_from_motion(q, v, a, j, 0.0)
        euclidean = self.prob.system.cost == 'euclidean'
        coarse = dataclasses.replace(self.shooting,
                                     substeps=max(1, self.shooting.substeps // 2))
        if euclidean:
            coarse = self.shooting
        # The limit penalty is on along the whole homotopy (it is zero away from the limits).
        mu = 0.0 if euclidean else self.penalty_scale()
        sol = self.newton(guess, 0.0, mu, 'continuation', settings=coarse)
        if not sol.converged:
            return None
        s, step, k = 0.0, 0.25, 0
        while s < 1.0 and not euclidean:
            if self.stop():
                return None
            if step < 1e-3:
                # The homotopy path folds before s = 1 (no continuation-connected optimum):
                # finish from the last solution's path with the direct method at s = 1.
                self.state.fold = s
                return self.finish_from_path(sol, 'continuation', mu)
            s1 = min(1.0, s + step)
            k += 1
            trial = self.newton(sol.nodes[:-1], s1, mu, 'continuation', step=k, settings=coarse)
            if trial.converged:
                s, sol = s1, trial
                step *= 2.0 if trial.iterations <= 4 else 1.0
            else:
                step *= 0.5
        if sol.substeps != self.shooting.substeps:
            fine = self.newton(sol.nodes[:-1], 1.0, mu, 'continuation', step=k + 1)
            if not fine.converged:
                return self.finish_from_path(sol, 'continuation', mu)
            sol = fine
        return self.enforce_limits(self.candidate('continuation', sol))

    def finish_from_path(self, sol: BVPSolution, name: str, mu: float) -> Optional[_Candidate]:
        """Refine a path (a solution of another homotopy stage) at s = 1 (see :meth:`refine`)."""
        def path(t):
            return dense_samples(self.prob.kernels, sol, t)[0][:, :self.n]
        cand, _ = self.refine(path, f'{name} to s={sol.s:.3f}+direct+newton', mu)
        return cand

    def refine(self, path, strategy: str, mu: float, fallback=None):
        """A path to a PMP solution: the fine direct method from ``path`` (q(t) as a function of
        the times), costates fitted to its node states, then Newton.

        When Newton does not converge, the direct solution is refined once more with twice the
        control points: on the 6-joint UR5 the wrist's small inertia makes the optimum need a
        fine spline before its costates are good enough (60 points: Newton stalls at a residual
        of 2e-2; 120 points: it converges in 3 iterations).

        Returns (candidate or None, lowest direct cost reached).
        """
        best_direct = float('nan')
        cand = None
        d_used = fallback
        for level, points in enumerate((self.fine_points, 2 * self.fine_points)):
            if self.stop():
                break
            fine = self.prob.direct(points)
            tt = np.linspace(0.0, self.T, 4 * points)
            # A fine solve that meets an earlier refinement's fine optimum stops there: from
            # it, the rest of this refinement is that one's (on bench_solvers.py's 6-joint
            # UR5, all 5 refinements ended at the same optimum, 58.73).
            known = self._refined.setdefault((points, mu), [])
            d = fine.solve(self.start, self.goal, self.T,
                           guess=fine.spline(self.T).fit(tt, path(tt)), s=1.0, mu=mu,
                           should_stop=self.stop, cost_tol=self.DIRECT_COST_TOL,
                           known=known, known_radius=self.KNOWN_RADIUS)
            self.state.iterations += d.iterations
            if d.status == 'Known_Optimum':
                return None, best_direct
            if d.success:
                known.append(d.control_points)
                d_used = d
                best_direct = _lowest(best_direct, d.cost)
            if d_used is None or self.stop() or (level and not d.success):
                break   # (a finer solve that failed: Newton from the same start again, no)
            q, v, a, j = d_used.motion(self.node_times)
            guess_z = fit_costates(self.prob.kernels, self.guess_from_motion(q, v, a, j, 1.0),
                                   self.goal, self.T, 1.0, mu, self.shooting)
            name = strategy if level == 0 else f'{strategy} ({points} control points)'
            cand = self.candidate(name, self.newton(guess_z, 1.0, mu, name, seeded=True))
            if cand.solution.converged or not d.success:
                break
            path = d.positions
        if cand is not None:
            cand = self.enforce_limits(dataclasses.replace(cand, direct=d_used))
        return cand, best_direct

    def initial_paths(self, round_: int = 0):
        """Initial control points for the direct method: the cubic, then bumped cubics.

        ``round_`` > 0 (the later rounds of the exploration): as many new paths, each the
        cubic plus a random one-hump bump (amplitudes up to pi) or two-hump wave (up to
        pi / 2) on every joint, from a random generator seeded by the round."""
        n, T = self.n, self.T
        tt = np.linspace(0, T, 4 * self.coarse_points)
        base = cubic_interpolation(self.start, self.goal, T, tt)[0]
        bump = np.sin(np.pi * tt / T)[:, None] ** 2
        if round_ > 0:
            rng = np.random.default_rng((12345, round_))
            wave = (np.sin(np.pi * tt / T) * np.sin(2 * np.pi * tt / T))[:, None]
            paths = []
            for i in range(max(self.settings.starts, 2 * n)):
                if i % 2 == 0:
                    paths.append((f'round {round_} bump {i}',
                                  base + bump * rng.uniform(-np.pi, np.pi, n)))
                else:
                    paths.append((f'round {round_} wave {i}',
                                  base + wave * rng.uniform(-np.pi / 2, np.pi / 2, n)))
        else:
            paths = [('cubic', base)]
            for j in range(n):
                for sign in (1, -1):
                    d = np.zeros(n)
                    d[j] = sign * np.pi / 2
                    paths.append((f'bump {"+" if sign > 0 else "-"}pi/2 joint {j + 1}',
                                  base + bump * d))
            rng = np.random.default_rng(12345)
            while len(paths) < self.settings.starts:
                d = rng.uniform(-np.pi / 2, np.pi / 2, n)
                paths.append((f'random bump {len(paths)}', base + bump * d))
            paths = paths[:max(self.settings.starts, 1)]
        return self._fitted(tt, paths)

    def _fitted(self, tt, paths):
        """(name, coarse control points) of (name, positions at the times tt) paths: one
        least-squares fit of all the paths side by side."""
        n = self.n
        fitted = BSpline(self.coarse_points, self.T).fit(
            tt, np.hstack([path for _, path in paths]))
        return [(name, fitted[:, i * n:(i + 1) * n]) for i, (name, _) in enumerate(paths)]

    def staged_paths(self):
        """Initial control points that move the joints one after the other: for each joint,
        that joint alone over the first half of the duration and the others over the second,
        and the reverse (each a quintic smoothstep, at rest at the middle); (name, coarse
        control points) pairs, without duplicates (for two joints, two paths).

        Among obstacles they are starts in other homotopy classes than the cubic's bumps:
        where a link sweeps through an obstacle on the cubic, the same sweep at another
        configuration of the other joints passes it. The clearances cannot make that change
        (each sphere is pushed to its nearest exit, along the sweep: the crossing is only
        made faster). The two-link arm with a disc below its base
        (test_planner_collision.py): every start of the cubic and its bumps ended through
        the disc, a false LIMITS_INFEASIBLE; joint 2 first (joint 1 last) found 29.01 (IPOPT:
        28.56)."""
        n, T = self.n, self.T
        tt = np.linspace(0, T, 4 * self.coarse_points)
        u = tt / T

        def smoothstep(x):
            x = np.clip(x, 0.0, 1.0)
            return x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x)
        q0, qT = self.start[:n], self.goal[:n]
        paths, seen = [], set()
        for j in range(n):
            for first in (True, False):
                early = tuple((i == j) == first for i in range(n))
                if early in seen or all(early) or not any(early):
                    continue
                seen.add(early)
                w = np.stack([smoothstep(2 * u) if e else smoothstep(2 * u - 1)
                              for e in early], axis=1)
                paths.append((f'joint {j + 1} {"first" if first else "last"}',
                              q0 + w * (qT - q0)))
        return self._fitted(tt, paths) if paths else []

    # The direct solves stop once a step changes the cost by less than this (relative): their
    # optima only seed the indirect solver, which converges to its own tolerance. 1e-14 took
    # 2-7 % more iterations on the bench problems for the same final costs.
    DIRECT_COST_TOL = 1e-10

    # An exploration solve that comes this close [rad, in every control point] to an optimum
    # another start converged to, with its steps as short, stops there: it would converge to
    # it.
    KNOWN_RADIUS = 1e-2

    def explore(self, mu: float, round_: int = 0, rounds: int = 1, should_stop=None):
        """The coarse direct solve of every initial path (of ``rounds`` rounds from this
        one), all in lockstep (:meth:`DirectNewton.solve_many`). A start stops at an optimum
        another start has already converged to. ``should_stop``: an earlier stop than the
        search's (the starts converged by then are kept)."""
        paths = [p for r in range(round_, round_ + rounds) for p in self.initial_paths(r)]
        solver = self.prob.direct(self.coarse_points)
        found = solver.solve_many(self.start, self.goal, self.T, [guess for _, guess in paths],
                                  s=1.0, mu=mu, should_stop=should_stop or self.stop,
                                  known_radius=self.KNOWN_RADIUS, cost_tol=self.DIRECT_COST_TOL)
        return [(name, d) for (name, _), d in zip(paths, found)]

    #: the global search without limits of an arm of MORE_ROUNDS_JOINTS joints or more:
    #: the initial paths of this many rounds are solved on the coarse transcription; each
    #: distinct coarse optimum is solved again on POLISH_RESOLUTION times its control points,
    #: and the GLOBAL_REFINEMENTS cheapest of those are refined. The coarse costs do not rank
    #: the basins (a swing-through optimum's coarse cost can be nine times its refined one,
    #: and rank 17th of 27); the polished costs do (that one ranked 2nd): docs/benchmarks.md
    FUNNEL_ROUNDS = 12
    #: ... the exploration ends at this share of the time left, the polish at the second
    #: (the starts converged by then are kept): the Panda's 12 rounds (168 starts) took the
    #: whole 30 s limit on 3 of bench/global_search.py's 5 unconstrained problems
    EXPLORE_SHARE, POLISH_SHARE = 0.25, 0.4
    POLISH_RESOLUTION = 2
    GLOBAL_REFINEMENTS = 5
    #: ... the two-link arm explores 3 rounds, unpolished: that found the reference on all 10
    #: of its problems, and more rounds took its paper request from 60 to 100 ms, slower than
    #: crocoddyl (bench/bench_solvers.py)
    GLOBAL_ROUNDS = 3
    MORE_ROUNDS_JOINTS = 3
    #: ... and a request of more shooting segments than this (a long motion: each refinement
    #: costs in proportion; the two-link arm's 300 s motion, 3000 segments, took 12 s instead
    #: of 4) explores one round, unpolished, and refines 3
    LARGE_SEGMENTS = 400

    def global_candidates(self, refinements: Optional[int] = None):
        """Direct solutions from several initial paths, refined by the indirect solver.

        The direct problems carry the same limit penalty as the indirect one (weight
        :meth:`penalty_scale`), so the costates estimated from them are consistent. The
        ``refinements`` cheapest distinct direct optima (polished: see FUNNEL_ROUNDS) are all
        refined: even a polished cost does not predict the refined one exactly (on the
        paper's UR5 request without limits, the cubic's coarse optimum, 400.4, refines to the
        swing-through optimum 70.3, and the cheapest coarse one, 327.8, to 158.9; stopping
        once a certified solution was cheaper than every remaining coarse optimum returned
        158.9).
        """
        large = self.N > self.LARGE_SEGMENTS
        if refinements is None:
            refinements = 3 if large else self.GLOBAL_REFINEMENTS
        mu = self.penalty_scale()
        funnel = not large and self.n >= self.MORE_ROUNDS_JOINTS
        rounds = 1 if large else self.FUNNEL_ROUNDS if funnel else self.GLOBAL_ROUNDS
        t0 = time.monotonic()
        left = max(0.0, self.state.deadline - t0)

        def until(share):   # the search's stop, and the clock at that share of the time left
            def stop():
                if self.stop():
                    return True
                late = time.monotonic() > t0 + share * left
                self.state.cut_short |= late
                return late
            return stop
        direct, best_direct = self._distinct(self.explore(
            mu, rounds=rounds, should_stop=until(self.EXPLORE_SHARE) if funnel else None))
        polish_stop = until(self.POLISH_SHARE)
        if funnel and direct and not polish_stop():
            solved = self.polish(mu, direct, polish_stop)
            polished, reached = self._distinct(solved)
            best_direct = _lowest(best_direct, reached)
            # (those whose polish the time share cut come after the polished ones, coarse)
            cut = [(name, d) for (name, d), (_, p) in zip(direct, solved)
                   if p.status == 'User_Requested_Stop']
            direct = polished + cut if polished else direct
        found = []
        for name, d in direct[:refinements]:
            if self.stop():
                break
            cand, reached = self.refine(d.positions, f'direct[{name}]+newton',
                                        mu, fallback=d)
            best_direct = _lowest(best_direct, reached)
            if cand is not None:
                found.append(cand)
                self._count(cand)
        return found, best_direct

    def _distinct(self, solved):
        """The converged direct solutions of (name, solution) pairs with distinct costs,
        cheapest first, and the lowest cost among them."""
        direct = []
        for name, d in solved:
            self.state.iterations += d.iterations
            if d.success and all(abs(d.cost - other.cost) >
                                 self.state.SAME_BASIN * max(1.0, abs(d.cost))
                                 for _, other in direct):
                direct.append((name, d))
        direct.sort(key=lambda item: item[1].cost)
        return direct, (direct[0][1].cost if direct else float('nan'))

    def polish(self, mu: float, direct, should_stop=None):
        """Direct optima (name, solution) solved again on POLISH_RESOLUTION times the coarse
        control points, from their paths, all in lockstep; one that meets another's optimum
        stops there. ``should_stop`` as in :meth:`explore`."""
        points = self.POLISH_RESOLUTION * self.coarse_points
        solver = self.prob.direct(points)
        tt = np.linspace(0.0, self.T, 4 * points)
        spline = solver.spline(self.T)
        found = solver.solve_many(self.start, self.goal, self.T,
                                  [spline.fit(tt, d.positions(tt)) for _, d in direct],
                                  s=1.0, mu=mu, should_stop=should_stop or self.stop,
                                  known_radius=self.KNOWN_RADIUS, cost_tol=self.DIRECT_COST_TOL)
        return [(f'{name}, polished', d) for (name, _), d in zip(direct, found)]

    def _count(self, cand: '_Candidate'):
        if cand.solution.converged and cand.within_limits:
            self.state.found(cand.cost)

    def exhaustive_candidates(self):
        """The anytime search: rounds of exploration (round 0 is the global search's initial
        paths, later rounds new random ones), every direct optimum not seen before refined,
        until the time (the request's budget) runs out or the caller stops it. Returns what
        :meth:`global_candidates` returns, over every round."""
        mu = self.penalty_scale()
        found, seen = [], []
        best_direct = float('nan')
        while not self.stop():
            new = []
            for name, d in self.explore(mu, self.state.rounds):
                self.state.iterations += d.iterations
                if not d.success:
                    continue
                best_direct = _lowest(best_direct, d.cost)
                if all(abs(d.cost - c) > self.state.SAME_BASIN * max(1.0, abs(d.cost))
                       for c in seen):
                    seen.append(d.cost)
                    new.append((name, d))
            self.state.rounds += 1
            for name, d in sorted(new, key=lambda item: item[1].cost):
                if self.stop():
                    break
                try:
                    cand, reached = self.refine(d.positions, f'direct[{name}]+newton', mu,
                                                fallback=d)
                except (np.linalg.LinAlgError, FloatingPointError, ZeroDivisionError):
                    continue   # a wild path's flow blew up: the other optima go on
                best_direct = _lowest(best_direct, reached)
                if cand is not None:
                    found.append(cand)
                    self._count(cand)
                    self.report(cand.strategy, 0, cand.solution.iterations,
                                cand.solution.residual)
        return found, best_direct

    # --- results ---------------------------------------------------------------------------

    def motion_at(self, sol: BVPSolution, t):
        """(q, v, a) of a PMP solution at the times t."""
        n = self.n
        z, _ = dense_samples(self.prob.kernels, sol, np.asarray(t, dtype=float))
        dz = self.prob.mapped(self.prob.kernels.field, len(z))(z.T, sol.s, sol.mu)[0].T
        return z[:, :n], z[:, n:2 * n], dz[:, n:2 * n]

    def sample(self, sol: BVPSolution, samples) -> Trajectory:
        """The solution at ``samples`` evenly spaced times, or at the given times."""
        n, sysm = self.n, self.prob.system
        t = np.linspace(0.0, self.T, samples) if np.isscalar(samples) else \
            np.asarray(samples, dtype=float)
        samples = len(t)
        z, cum = dense_samples(self.prob.kernels, sol, t)
        dz = self.prob.mapped(self.prob.kernels.field, samples)(z.T, sol.s, sol.mu)[0].T
        u, tau = self.prob.mapped(sysm.control, samples)(z.T, sol.s)
        q, v, a = z[:, :n], z[:, n:2 * n], dz[:, n:2 * n]
        return Trajectory(t=t, q=q, v=v, a=a, tau=tau.T, u=u.T,
                          p_q=z[:, 2 * n:3 * n], p_v=z[:, 3 * n:], cost=cum)

    def interpolation_cost(self) -> float:
        """Effort of the cubic interpolation under this system's functional (Gauss quadrature,
        8 points per interval; computed once per request)."""
        if self._interpolation_cost is None:
            spline = BSpline(6, self.T, degree=3)
            tq, wq = spline.quadrature(8)
            q, v, a, _ = cubic_interpolation(self.start, self.goal, self.T, tq)
            L = self.prob.mapped(self.prob.system.motion_cost, len(tq))(q.T, v.T, a.T, 1.0)[0]
            self._interpolation_cost = float(L.ravel() @ wq)
        return self._interpolation_cost
