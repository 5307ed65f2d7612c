"""The constrained search's global strategy (ConstrainedSearch): what it may skip without
changing the answer (the duality-gap bound), and the mesh refinement of a follow that the
spline is too coarse for. Cross-checked against the same search without the bound, and against
IPOPT with every limit a hard constraint."""
import dataclasses
import math

import numpy as np
import pytest

from riemannian_planner.exceptions import LimitsInfeasible
from riemannian_planner.limits import limits_of
from riemannian_planner.model import RobotModel, bundled_urdf
from riemannian_planner.reference.ipopt import DirectSolver
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest
from riemannian_planner.search.constrained import ConstrainedSearch


@pytest.fixture(scope='module')
def two_link():
    return RobotModel(bundled_urdf('two_link'))


class _Searches:
    """Every ConstrainedSearch a plan makes, and the control points of every follow (each
    starts as a ``_follow``, run whole by ``follow`` or a stage at a time by the global
    search)."""

    def __init__(self, monkeypatch):
        self.made, self.points, self.kwargs = [], [], []
        init, follow = ConstrainedSearch.__init__, ConstrainedSearch._follow
        searches = self

        def spy_init(self, *args, **kwargs):
            init(self, *args, **kwargs)
            searches.made.append(self)

        def spy_follow(self, name, path, points, *args, **kwargs):
            searches.points.append(points)
            searches.kwargs.append(kwargs)
            return follow(self, name, path, points, *args, **kwargs)
        monkeypatch.setattr(ConstrainedSearch, '__init__', spy_init)
        monkeypatch.setattr(ConstrainedSearch, '_follow', spy_follow)

    @property
    def bounded(self) -> int:
        return sum(s.bounded for s in self.made)


def test_follows_that_cannot_beat_the_best_stop_and_the_answer_is_the_same(
        two_link, monkeypatch):
    """Two of bench/global_search.py's two-link problems with every limit held: the global
    search stops some follows by the bound (effort less mu T m above the best feasible
    optimum), and answers exactly what it answers without the bound."""
    planner = Planner(two_link, PlannerSettings(compile='sync'))
    searches = _Searches(monkeypatch)
    requests = [
        PlanRequest(np.array([-1.8257923575518396, 2.3538323718659075]),
                    np.array([1.8690108503238836, 0.6704766726809441]), 2.035),
        PlanRequest(np.array([-0.04328911739260999, 0.5028336001750704]),
                    np.array([-1.9546589581318723, 1.4529279070203138]), 2.645)]
    bounded = [planner.plan(r).cost for r in requests]
    assert searches.bounded >= 2
    monkeypatch.setattr(ConstrainedSearch, 'BOUND_SLACK', math.inf)
    searches.made.clear()
    unbounded = [planner.plan(r).cost for r in requests]
    assert searches.bounded == 0
    assert np.allclose(bounded, unbounded, rtol=1e-9, atol=0.0)


def _tight(two_link, **settings):
    """The two-link arm with its velocity limits narrowed to 1 rad/s, 2 rad in 2.4 s (1.2 times
    the travel bound): the velocity limit binds for most of the motion."""
    limits = dataclasses.replace(limits_of(two_link), velocity=np.array([1.0, 1.0]))
    planner = Planner(two_link, PlannerSettings(compile='sync', **settings), limits)
    q0, qT, T = np.array([-1.0, 0.5]), np.array([1.0, -0.5]), 2.4
    request = PlanRequest(q0, qT, T, samples=int(T / 1e-3) + 1, search='local')
    ref = DirectSolver(planner.problem('torque').system, control_points=60,
                       limits=limits).solve(np.r_[q0, 0.0, 0.0], np.r_[qT, 0.0, 0.0], T)
    assert ref.success
    return planner, request, ref


def _holds(r, request):
    tr = r.trajectory
    assert r.limits_enforced and np.abs(tr.v).max() <= 1.0 + 1e-9
    assert np.allclose(tr.q[[0, -1]], [request.q0, request.qT], atol=1e-9)


def test_a_binding_arc_is_followed_without_stalling(two_link):
    """A velocity limit active for most of the motion: each barrier problem converges in tens
    of Newton iterations and the answer is IPOPT's (hard constraints, the same 60 control
    points) to 0.5 %. With the weight cut tenfold per stage, every solve from the third on
    stopped at its 100 iterations (2000 in all), and the follow ended 2.3e-4 over the limit (a
    false LIMITS_INFEASIBLE)."""
    planner, request, ref = _tight(two_link)
    r = planner.plan(request)
    _holds(r, request)
    assert abs(r.cost - ref.cost) <= 5e-3 * ref.cost
    assert r.total_iterations < 800


def test_a_follow_out_of_a_limit_between_its_points_is_refined(two_link, monkeypatch):
    """The same motion on 16 control points: the follow ends inside the limits at the
    barrier's points and out between them; followed again on twice the control points it holds
    every limit at 1 ms spacing, at IPOPT's cost (60 control points) to 0.5 %. Without the
    refinement: a false LIMITS_INFEASIBLE."""
    planner, request, ref = _tight(two_link, refine_control_points=16)
    searches = _Searches(monkeypatch)
    r = planner.plan(request)
    assert sorted(set(searches.points)) == [16, 32]
    _holds(r, request)
    assert abs(r.cost - ref.cost) <= 5e-3 * ref.cost
    monkeypatch.setattr(ConstrainedSearch, 'REFINED_POINTS', 0)
    with pytest.raises(LimitsInfeasible):
        planner.plan(request)


def test_an_answer_the_time_limit_cut_short_says_so(two_link, monkeypatch):
    """The time runs out after the first feasible follow: the answer is that optimum, and its
    message says the time limit cut the search short (replay does not hold a later run to
    it); a search that ends in time says nothing of the kind."""
    from riemannian_planner.search.planner import CUT_SHORT
    planner = Planner(two_link, PlannerSettings(compile='sync'))
    request = PlanRequest(np.array([-0.04328911739260999, 0.5028336001750704]),
                          np.array([-1.9546589581318723, 1.4529279070203138]), 2.645)
    whole = planner.plan(request)
    assert CUT_SHORT not in whole.message
    add = ConstrainedSearch._add

    def then_expire(self, out, *args, **kwargs):
        add(self, out, *args, **kwargs)
        if any(c.feasible for c in out):
            self.ctx.state.deadline = 0.0
    monkeypatch.setattr(ConstrainedSearch, '_add', then_expire)
    cut = planner.plan(request)
    assert CUT_SHORT in cut.message and cut.limits_enforced
    assert cut.cost >= whole.cost * (1 - 1e-9)


def test_coarse_optima_stuck_in_obstacles_are_followed_last_and_the_answer_is_the_same(
        monkeypatch):
    """The two-link arm past a disc and a box (the node's test scene): two coarse optima are
    stuck in an obstacle, their efforts more than HOPELESS times the first follow's optimum.
    They are put off, followed after the others while HOPELESS_LATER of the time limit is
    left (the bound stops them), and not at all with no time for them; the answer is the
    same all three ways (with HOPELESS off, every one followed in its turn)."""
    from riemannian_planner.clearance import Clearance
    from riemannian_planner.collision import Obstacle, Scene, robot_geometry
    from riemannian_planner.collision_figures import two_link_with_collisions
    model = RobotModel(two_link_with_collisions())
    scene = Scene([
        Obstacle.from_dict(dict(id='disc', type='cylinder', dimensions=[0.25, 0.4],
                                position=[0.2, 0.0, 1.45],
                                orientation=[math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)])),
        Obstacle.from_dict(dict(id='box', type='box', dimensions=[0.1, 0.4, 0.1],
                                position=[-0.38373, 0.0, 0.11270]))])
    limits = limits_of(model).with_clearance(Clearance(robot_geometry(model), scene, 0.01))
    planner = Planner(model, PlannerSettings(search='global', compile='sync'), limits)
    request = PlanRequest(np.array([math.pi / 2, -3 * math.pi / 4]),
                          np.array([3 * math.pi / 4, -3 * math.pi / 4]), 2.0)
    searches = _Searches(monkeypatch)
    later = planner.plan(request)
    put_off = sum(s.put_off for s in searches.made)
    assert put_off >= 1 and sum(s.hopeless for s in searches.made) >= put_off
    assert searches.bounded >= 1
    with_later = len(searches.points)
    monkeypatch.setattr(ConstrainedSearch, 'HOPELESS_LATER', 1.01)   # never time for them
    searches.made.clear()
    searches.points.clear()
    skipping = planner.plan(request)
    assert sum(s.hopeless for s in searches.made) >= 1
    assert sum(s.put_off for s in searches.made) == 0
    followed = len(searches.points)
    assert with_later - followed >= put_off
    assert later.cost == pytest.approx(skipping.cost, rel=1e-6)
    monkeypatch.setattr(ConstrainedSearch, 'HOPELESS', math.inf)
    searches.made.clear()
    following = planner.plan(request)
    assert sum(s.hopeless for s in searches.made) == 0
    assert len(searches.points) - followed > followed and searches.bounded >= 1
    assert skipping.cost == pytest.approx(following.cost, rel=1e-6)
    # The early candidate's PMP solution fails here (it would cross an obstacle): the follow
    # is resumed from the weight it stopped at, and ends where a follow from the first one does.
    resumed = [k for k in searches.kwargs if k.get('mu') is not None]
    assert resumed and all(k['mu'] < ConstrainedSearch.INACTIVE_WEIGHT * s.mu0 * 1.001
                           for k in resumed for s in searches.made[:1])
    follow = ConstrainedSearch._follow
    monkeypatch.setattr(ConstrainedSearch, '_follow', lambda self, *a, stage=0, mu=None, **k:
                        follow(self, *a, **k))
    restarted = planner.plan(request)
    assert restarted.cost == pytest.approx(skipping.cost, rel=1e-5)


def _scheduler(best=math.inf, clear=True):
    """A ConstrainedSearch with only what the best-first driver of follows uses (``clear``:
    among obstacles)."""
    from types import SimpleNamespace
    search = ConstrainedSearch.__new__(ConstrainedSearch)
    search.limits = SimpleNamespace(clearance=object() if clear else None)
    found = []
    search.ctx = SimpleNamespace(stop=lambda: False, report=lambda *a: None,
                                 state=SimpleNamespace(found=found.append))
    search.best, search.bounded, search.bounding, search.hopeless = best, 0, True, 0
    search.crawled, search._crawling = 0, False
    search._correction, search.T, search.m = None, 1.0, 1
    return search


def test_follows_run_best_first_and_the_first_to_end_inside_stops_the_dearer(monkeypatch):
    """Two follows of nearly the same coarse objective (the efforts of bench/collision.py's seed
    23 request 2): the first's effort rises above the second's after three barrier problems,
    and it would crawl on to end out of a limit. Best first, the second goes on then, ends
    inside the limits, and its effort stops the first by the bound at its next problem; each
    follow keeps its own clearances' correction between its steps."""
    steps = []
    efforts = {'A': [284.8, 353.5, 560.8, 638.2, 640.3, 639.3, 639.0, 820.0],
               'B': [397.4, 483.4, 555.4, 558.1, 558.2, 558.23]}

    def fake_follow(self, name, path, points, **kwargs):
        self._correction = name
        for k, effort in enumerate(efforts[name]):
            assert self._correction == name   # (its own, whatever ran in between)
            steps.append(name)
            if k >= 1 and effort > self.best * (1 + self.BOUND_SLACK):
                self.bounded += 1
                return None
            yield effort, k
        return ConstrainedCandidate(name, SimpleNamespace(iterations=0), efforts[name][-1],
                                    [] if name == 'B' else ['a velocity excess'], 0.0, 0.0,
                                    0.0, True)
    from types import SimpleNamespace
    from riemannian_planner.search.constrained import ConstrainedCandidate
    monkeypatch.setattr(ConstrainedSearch, '_follow', fake_follow)
    search, out = _scheduler(), []
    search._follow_best_first(out, [('A', None, None, 422.4), ('B', None, None, 426.0)], 60)
    assert steps == ['A'] * 3 + ['B'] * 6 + ['A']   # (its next problem: above the bound)
    assert [c.strategy for c in out] == ['B'] and search.best == 558.23
    assert search.bounded == 1


@pytest.mark.parametrize('second_ends_inside, clear',
                         [(True, True), (False, True), (True, False)])
def test_a_crawling_follow_gives_way_and_ends_once_a_feasible_optimum_is_known(
        monkeypatch, second_ends_inside, clear):
    """Follow A has the lowest bound, but each of its barrier solves stops at its iteration
    limit (bench/collision.py's seed 23 request 11: 13 such problems, 13 s, to end out of a
    limit). After CRAWL of them it gives way to B, within FAIR_TIE of it and not crawling; once
    B ends inside the limits, A's next crawl (its CRAWLED-th in a row) ends it. If B ends out
    of a limit, nothing is known feasible: A goes on to its end. Without obstacles neither rule
    holds (a Panda follow that crawled ended the cheapest): A goes first to its end."""
    from types import SimpleNamespace
    from riemannian_planner.search.constrained import ConstrainedCandidate
    steps = []
    bounds = {'A': [1240.0] * 6, 'B': [1277.7, 1280.0, 1282.0]}

    def fake_follow(self, name, path, points, **kwargs):
        for bound in bounds[name]:
            steps.append(name)
            self._crawling = name == 'A'
            yield bound, len(steps)
        feasible = name == 'A' or second_ends_inside
        return ConstrainedCandidate(name, SimpleNamespace(iterations=0), 1282.9,
                                    [] if feasible else ['a velocity excess'], 0.0, 0.0,
                                    0.0, True)
    monkeypatch.setattr(ConstrainedSearch, '_follow', fake_follow)
    search, out = _scheduler(clear=clear), []
    search._follow_best_first(out, [('A', None, None, 990.1), ('B', None, None, 1250.0)], 60)
    if not clear:
        assert steps == ['A'] * 6 + ['B'] * 3 and [c.strategy for c in out] == ['A', 'B']
        return
    assert steps[:ConstrainedSearch.CRAWL + 3] == ['A'] * ConstrainedSearch.CRAWL + ['B'] * 3
    if second_ends_inside:
        assert steps == ['A'] * 2 + ['B'] * 3 + ['A'] and search.crawled == 1
        assert [c.strategy for c in out] == ['B']
    else:
        assert steps == ['A'] * 2 + ['B'] * 3 + ['A'] * 4 and search.crawled == 0
        assert [c.strategy for c in out] == ['B', 'A']


@pytest.mark.parametrize('early', [True, False])
def test_a_crawling_follow_alone_ends_only_where_it_may_stop_early(monkeypatch, early):
    """:meth:`ConstrainedSearch.follow` (a refinement's, or the best candidate's to its end)
    with a feasible optimum known: crawling CRAWLED solves in a row ends one that may stop
    early, not the best candidate's own follow to its end (the optimum known is its own)."""
    from types import SimpleNamespace
    from riemannian_planner.search.constrained import ConstrainedCandidate

    def fake_follow(self, name, path, points, **kwargs):
        for k in range(ConstrainedSearch.CRAWLED + 2):
            self._crawling = True
            yield 100.0, k
        return ConstrainedCandidate(name, SimpleNamespace(iterations=0), 100.0, [], 0.0, 0.0,
                                    0.0, True)
    monkeypatch.setattr(ConstrainedSearch, '_follow', fake_follow)
    search = _scheduler(best=100.0)
    c = search.follow('A', None, 60, early=early)
    assert (c is None) == early and search.crawled == int(early)


def test_a_follow_that_meets_a_live_one_waits_and_stops_when_that_one_ends_inside(
        two_link, monkeypatch):
    """Two follows of the same path, best first: the second meets the first at the same weight
    and waits; once the first ends inside the limits it stops (it would end where the first
    does), and the first ends where a follow alone does."""
    planner, request, ref = _tight(two_link)
    searches = _Searches(monkeypatch)
    alone = planner.plan(request)
    search = searches.made[-1]
    search.ctx.state.deadline = math.inf
    search.best, search._trails = math.inf, []
    out, yielded = [], {'first': [], 'second': []}
    follow = search._follow

    def recorded(name, *args, **kwargs):
        steps = follow(name, *args, **kwargs)
        try:
            while True:
                yielded[name].append(next(steps))
                yield yielded[name][-1]
        except StopIteration as end:
            return end.value
    search._follow = recorded
    points = search.ctx.fine_points
    search._follow_best_first(out, [('first', search._cubic, None, 0.0),
                                    ('second', search._cubic, None, 0.0)], points)
    assert [c.name for c in out] == ['first'] and out[0].feasible
    assert None in yielded['second'] and None not in yielded['first']
    assert out[0].cost == pytest.approx(alone.direct_cost, rel=1e-9)
    assert not search._live


def test_a_follow_the_time_limit_stops_before_its_verification_is_not_feasible(
        two_link, monkeypatch):
    """The time runs out between a follow's last barrier problem and its final verification
    (denser samples, the exact checks): its answer was not verified, so it is not feasible
    (a follow waiting at its last weight while others go on met that more often)."""
    planner, request, ref = _tight(two_link)
    searches = _Searches(monkeypatch)
    planner.plan(request)
    search = searches.made[-1]
    search.ctx.state.deadline = math.inf
    points = search.ctx.fine_points
    whole = search.follow('cubic', search._cubic, points, early=False)
    assert whole.feasible
    fine_times = ConstrainedSearch.fine_times

    def expire(self):
        self.ctx.state.deadline = 0.0
        return fine_times(self)
    monkeypatch.setattr(ConstrainedSearch, 'fine_times', expire)
    cut = search.follow('cubic', search._cubic, points, early=False)
    assert cut is not None and not cut.feasible


def test_follows_that_wait_in_a_chain_are_resumed_in_turn(monkeypatch):
    """A waits for B, which waits for C (each met the other's path at a weight); once C ends,
    A and B both wait, A first by its bound: resumed in turn, B ends its wait, then A does.
    (Resumed by bound alone, A waited for ever: a 6-joint UR5 plan ran into its time limit.)"""
    from types import SimpleNamespace
    from riemannian_planner.search.constrained import ConstrainedCandidate
    ended, waits = set(), []

    def fake_follow(self, name, path, points, **kwargs):
        yield {'A': 100.0, 'B': 300.0, 'C': 400.0}[name], 1
        for _ in range(100):
            if name == 'C' or path in ended:
                break
            waits.append(name)
            yield None
        else:
            raise AssertionError(f'{name} waited for ever')
        ended.add(name)
        return ConstrainedCandidate(name, SimpleNamespace(iterations=0), 500.0, [], 0.0, 0.0,
                                    0.0, True)
    monkeypatch.setattr(ConstrainedSearch, '_follow', fake_follow)
    search, out = _scheduler(), []
    search._follow_best_first(out, [('A', 'B', None, 1.0), ('B', 'C', None, 3.0),
                                    ('C', None, None, 2.0)], 60)
    assert sorted(c.strategy for c in out) == ['A', 'B', 'C']
    assert len(waits) <= 6


def test_the_clearance_correction_only_tightens_near_its_room_after_a_few_updates():
    """The exact correction (exact distance less the spheres') is iterated with the solves; on
    a pair whose spheres lie far outside its meshes it need not settle (bench/collision.py's
    7/7: the tool flange beside the forearm, the correction 1-2 mm different after every
    solve, each solve starting that far out at a tiny barrier delta, to the time limit). After
    MONOTONE_AFTER updates in a follow it only tightens where the clearance is near its room;
    farther it follows the exact distance; a new follow starts free."""
    from types import SimpleNamespace
    from riemannian_planner.clearance import SCALE
    search = ConstrainedSearch.__new__(ConstrainedSearch)
    offset = [0.0]   # the exact margin less the spheres', this update's

    def distances(q, names, near=None, within=None):   # [m]: margin + SCALE (spheres + offset)
        return 0.01 + SCALE * (q[:, :1] + offset[0])
    search.checker = SimpleNamespace(constraint_distances=distances,
                                     convex=SimpleNamespace(constraint_distances=distances))
    search.limits = SimpleNamespace(clearance=SimpleNamespace(
        names=['a/b'], margin=0.01, margins=lambda q: q[:, :1].copy()))
    search._room, search._correction = np.zeros(1), None
    t = np.array([0.0, 0.5, 1.0])
    q = np.array([[0.001], [0.2], [0.001]])   # near its room, far (20 mm), near
    seen = []
    for k in range(10):
        offset[0] = 0.01 if k % 2 else -0.01   # a correction that does not settle
        change = search.correct(q, t)
        seen.append((search._correction[1][:, 0].copy(), change))
    after = ConstrainedSearch.MONOTONE_AFTER
    for k, (corr, change) in enumerate(seen):
        expected = 0.01 if k % 2 else -0.01
        if k > after:
            assert np.allclose(corr[[0, 2]], -0.01) and corr[1] == pytest.approx(expected)
        else:
            assert np.allclose(corr, expected)
    assert seen[-1][1] == pytest.approx(0.02)   # (the far point still moves)
    search._correction = None   # a new follow: free again
    offset[0] = 0.01
    search.correct(q, t)
    assert np.allclose(search._correction[1][:, 0], 0.01)


def test_a_limit_moved_past_the_points_after_the_last_weight_is_solved_along_the_weights(
        two_link, monkeypatch):
    """A repair after the continuation (a narrowing, a new correction) moves a limit past the
    barrier's points, far beyond the last weight's delta. Solved at that weight alone, the
    relaxed barrier there is a quadratic stiff beyond any Newton step (on the UR5 such
    solves stopped at their iteration limit, far from their start, to the time limit); solved
    first at the continuation's weights from the last whose delta covers the excess
    (:meth:`ConstrainedSearch._backed_up`), each converges and the end holds the moved limit
    at the points, at the effort of the continuation's end."""
    from riemannian_planner.limits import constraint_margins
    planner, request, _ = _tight(two_link)
    searches = _Searches(monkeypatch)
    planner.plan(request)
    s = searches.made[-1]
    points = 30
    solver = s.prob.barrier_direct(points)
    T, m = s.T, len(s.constraints)
    tt = np.linspace(0.0, T, 4 * points)
    times = solver.t_unit * T
    shrink = np.full((max(1, m), len(times)), s.SAFETY)

    def solve(C, weight, shrink):
        return solver.solve(s.ctx.start, s.ctx.goal, T, guess=C, s=1.0, cost_tol=1e-12,
                            barrier=(weight[0], weight[1], shrink) + s.scene)

    def at_points(d, shrink):
        q, v, a, tau = s.motion(d, times)
        return constraint_margins(s.limits, s.constraints, q, v, a, tau, shrink[:m]).min()
    C = solver.spline(T).fit(tt, s._cubic(tt))
    weights = [(s.mu0 * s.DECREASE ** k, s.DELTA_START * s.DECREASE ** (2 * k))
               for k in range(10)]
    for w in weights:
        d = solve(C, w, shrink)
        C = d.control_points
    final = weights[-1]
    assert d.status == 'Solve_Succeeded' and at_points(d, shrink) >= -1e-9
    moved = shrink + 2e-3   # every limit 0.2 % nearer
    excess = -at_points(d, moved)
    assert excess > 1e3 * final[1]
    backed = s._backed_up(weights[:-1], excess, final[1])
    assert backed and backed[0][1] >= excess and backed == [
        w for w in weights[:-1] if w[1] <= backed[0][1]]
    Cb, iterations = C, 0
    for w in backed + [final]:
        e = solve(Cb, w, moved)
        assert e.status == 'Solve_Succeeded', (w, e.status)
        Cb, iterations = e.control_points, iterations + e.iterations
    assert at_points(e, moved) >= -s.NEAR * max(final[1], 1e-6)
    assert abs(e.cost - d.cost) <= 1e-2 * d.cost
    assert s._backed_up(weights[:-1], 1.5 * final[1], final[1]) == []   # (within the relaxation)
    assert s._backed_up(weights[:-1], math.nan, final[1]) == []
    assert s._backed_up(weights[:-1], 1.0, final[1]) == weights[:-1]   # (none covers it: all)
    direct = solve(C, final, moved)   # (two-link: 100 iterations, its limit; 58 above)
    assert direct.iterations > iterations
    print(f'backed up: {len(backed) + 1} solves, {iterations} iterations, {e.cost:.4f}; '
          f'at the last weight alone: {direct.iterations} iterations, {direct.status}, '
          f'{direct.cost:.4f} (continuation end {d.cost:.4f})')


def test_a_repair_after_the_last_weight_goes_back_along_the_weights_in_a_plan(
        two_link, monkeypatch):
    """Through a plan (the wiring of the test above): the exact check (faked here: the
    two-link arm has no geometry) asks, once, for a repair that narrows the binding velocity
    limit by 0.3 % around mid-motion, after the continuation's last weight. The repair's
    re-solve backs up along the follow's weights, every solve after it converges, and the
    answer holds the limit at IPOPT's cost to 1 %. (On this arm the repair also converges
    without backing up: the crawl needs the UR5's stiffer problems, see the test above.)"""
    from types import SimpleNamespace
    from riemannian_planner.direct import DirectNewton
    planner, request, ref = _tight(two_link)
    asked, backed, after = [], [], []

    def exact_contact(self, d, points_t, strict=True):
        if asked:
            return None
        asked.append(True)
        self._contact = SimpleNamespace(time=0.5 * self.T)
        g = self.margins(d, np.array([0.5 * self.T]))[0]
        rows = [i for i, c in enumerate(self.constraints) if c[1] == 'velocity']
        return min(rows, key=lambda i: g[i]), 2e-3   # (the binding side)
    backed_up = ConstrainedSearch._backed_up

    def spy_backed_up(self, *args):
        out = backed_up(self, *args)
        backed.append(len(out))
        return out
    solve = DirectNewton.solve

    def spy_solve(self, *args, **kwargs):
        out = solve(self, *args, **kwargs)
        if asked:
            after.append(out.status)
        return out
    monkeypatch.setattr(ConstrainedSearch, 'exact_contact', exact_contact)
    monkeypatch.setattr(ConstrainedSearch, '_backed_up', spy_backed_up)
    monkeypatch.setattr(DirectNewton, 'solve', spy_solve)
    r = planner.plan(request)
    assert asked and backed and backed[0] > 0
    assert after and 'maximum iterations reached' not in after, after
    _holds(r, request)
    assert abs(r.cost - ref.cost) <= 1e-2 * ref.cost
