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
    for (name, d), (pname, p) in zip(coarse, polished):
        assert pname == f'{name}, polished'
        assert p.control_points.shape == (points, planner.model.n)
        if p.success:
            # an optimum of the finer transcription: its cost is the transcription's effort
            # there (the penalty's weight zero), and the path still joins the request's start
            # and goal
            assert finer.cost(p.control_points, checked.duration, 1.0, 0.0) == \
                pytest.approx(p.cost, rel=1e-9)
            ends = p.positions(np.array([0.0, checked.duration]))
            n = planner.model.n
            assert np.allclose(ends, [checked.start[:n], checked.goal[:n]], atol=1e-9)
    assert sum(p.success for _, p in polished) >= 2
