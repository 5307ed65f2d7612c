"""The global search's exploration funnel: coarse optima polished on a finer transcription,
the cheapest polished ones refined (:meth:`riemannian_planner.search.strategies._Context.
global_candidates`)."""
import dataclasses
import time

import numpy as np
import pytest

from conftest import UR5_ARM, UR5_WRIST_LOCK, example_robot_data_ur5
from riemannian_planner.model import RobotModel
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest
from riemannian_planner.search import strategies

# bench/global_search.py's ur5-3/unconstrained/2 (example-robot-data's UR5, the wrist locked):
# its reference, 56.758, is a swing-through basin whose coarse optimum (16 control points)
# costs 155 and ranks below two others; polished on 32 it ranks among the first three.
REQUEST = dict(q0=[2.5428306824229674, -0.032244780514200766, -2.2063239124220853],
               qT=[-0.890759524363387, -0.8480271392672267, -0.9288093439105864],
               duration=2.701)
REFERENCE = 56.758


@pytest.fixture(scope='module')
def planner():
    model = RobotModel(example_robot_data_ur5(), joints=UR5_ARM, locked=UR5_WRIST_LOCK)
    return Planner(model, PlannerSettings(enforce_limits=False))


def test_the_polished_costs_lead_the_search_to_the_swing_through_basin(planner, monkeypatch):
    r = planner.plan(PlanRequest(**REQUEST))
    assert r.converged and r.certified and r.within_limits
    assert r.cost == pytest.approx(REFERENCE, rel=1e-4)
    assert 'polished' in r.strategy
    # Without the polish (the coarse optima ranked by their own costs), the same rounds
    # refine other basins and miss it.
    monkeypatch.setattr(strategies._Context, 'polish',
                        lambda self, mu, direct, should_stop=None: list(direct))
    coarse = planner.plan(PlanRequest(**REQUEST))
    assert coarse.converged and coarse.cost > 1.01 * REFERENCE


def test_polish_solves_each_optimum_again_on_the_finer_transcription(planner):
    checked = planner.validate(PlanRequest(**REQUEST))
    prob = planner.problem('torque')
    shooting = dataclasses.replace(planner.settings.shooting, segments=20)
    ctx = strategies._Context(strategies.SearchRequest(
        prob=prob, model=planner.model, settings=planner.settings, start=checked.start,
        goal=checked.goal, T=checked.duration, shooting=shooting),
        strategies.SearchState(deadline=time.monotonic() + 60))
    mu = ctx.penalty_scale()
    coarse, _ = ctx._distinct(ctx.explore(mu, rounds=2))
    assert len(coarse) >= 3
    polished = ctx.polish(mu, coarse)
    assert len(polished) == len(coarse)
    points = ctx.POLISH_RESOLUTION * ctx.coarse_points
    finer = prob.direct(points)
    tt = np.linspace(0.0, checked.duration, 4 * points)
    for (name, d), (pname, p) in zip(coarse, polished):
        assert pname == f'{name}, polished'
        assert p.control_points.shape == (points, planner.model.n)
        if p.success:
            # a stationary point of the finer transcription's objective (recomputed by its
            # public cost, central differences along random moves of the free control points),
            # where the coarse optimum, fitted to it, is not; and the path still joins the
            # request's start and goal
            fitted = finer.spline(checked.duration).fit(tt, d.positions(tt))
            assert _slope(finer, p.control_points, checked.duration, mu) < \
                1e-3 * _slope(finer, fitted, checked.duration, mu)
            ends = p.positions(np.array([0.0, checked.duration]))
            n = planner.model.n
            assert np.allclose(ends, [checked.start[:n], checked.goal[:n]], atol=1e-9)
    assert sum(p.success for _, p in polished) >= 2


def _slope(direct, C, T, mu, eps=1e-5, moves=4):
    """The largest directional derivative of the direct objective at control points ``C``
    along unit random moves of the free ones (the first and last two are the boundary's)."""
    rng = np.random.default_rng(0)
    slopes = []
    for _ in range(moves):
        D = np.zeros_like(C)
        D[2:-2] = rng.standard_normal(C[2:-2].shape)
        D /= np.linalg.norm(D)
        slopes.append(abs(direct.cost(C + eps * D, T, 1.0, mu)
                          - direct.cost(C - eps * D, T, 1.0, mu)) / (2 * eps))
    return max(slopes)


def test_a_polish_the_time_share_cuts_refines_the_cut_optima_after_the_polished(
        planner, monkeypatch):
    polish, refined = strategies._Context.polish, []

    def cut_polish(self, mu, direct, should_stop=None):
        polls = iter(range(1000))
        # the first optimum solved whole, then the stop after a few lockstep iterations
        solved = polish(self, mu, direct[:1]) + polish(
            self, mu, direct[1:], lambda: next(polls) >= 3)
        return solved

    def recorded_refine(self, path, strategy, mu, fallback=None):
        refined.append(strategy)
        return None, float('nan')
    monkeypatch.setattr(strategies._Context, 'polish', cut_polish)
    monkeypatch.setattr(strategies._Context, 'refine', recorded_refine)
    checked = planner.validate(PlanRequest(**REQUEST))
    ctx = strategies._Context(strategies.SearchRequest(
        prob=planner.problem('torque'), model=planner.model, settings=planner.settings,
        start=checked.start, goal=checked.goal, T=checked.duration,
        shooting=dataclasses.replace(planner.settings.shooting, segments=20)),
        strategies.SearchState(deadline=time.monotonic() + 60))
    ctx.global_candidates(refinements=100)
    polished = [s for s in refined if 'polished' in s]
    assert polished and refined[:len(polished)] == polished
    cut = refined[len(polished):]
    assert cut, 'the stop cut no polish'
    assert all('polished' not in s for s in cut)


def test_an_answer_a_time_share_cut_says_so(planner, monkeypatch):
    from riemannian_planner.search.planner import CUT_SHORT
    whole = planner.plan(PlanRequest(**REQUEST))
    assert CUT_SHORT not in whole.message
    # the polish's share of the time already spent when the exploration ends: its optima
    # are refined unpolished, and the answer says that the time cut the search short (replay
    # does not hold a re-plan to it)
    monkeypatch.setattr(strategies._Context, 'POLISH_SHARE', 0.0)
    cut = planner.plan(PlanRequest(**REQUEST))
    assert cut.converged and CUT_SHORT in cut.message
    assert 'polished' not in cut.strategy
    # ... and so does one whose exploration its share cut (at once: no coarse optimum; the
    # continuation answers)
    monkeypatch.setattr(strategies._Context, 'EXPLORE_SHARE', 0.0)
    monkeypatch.setattr(strategies._Context, 'POLISH_SHARE', 0.4)
    cut = planner.plan(PlanRequest(**REQUEST))
    assert cut.converged and CUT_SHORT in cut.message
    assert 'direct[' not in cut.strategy
