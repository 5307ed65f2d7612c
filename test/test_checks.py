"""The node's last line of defence: every check a returned trajectory must pass, forced to fail."""
import numpy as np
import pytest

from riemannian_planner.ros.conversions import check_trajectory
from riemannian_planner.ros.faults import corrupt
from riemannian_planner.search import PlanRequest

from conftest import PAPER_TWO_LINK


@pytest.fixture(scope='module')
def good(two_link_planner):
    q0, qT = PAPER_TWO_LINK
    r = two_link_planner.plan(PlanRequest(q0=q0, qT=qT, duration=2.0, search='local'))
    return r, np.r_[q0, 0.0, 0.0], np.r_[qT, 0.0, 0.0]


def test_a_converged_trajectory_passes(good, two_link):
    r, start, goal = good
    assert check_trajectory(r, two_link, start, goal) is None


@pytest.mark.parametrize('how,words', [
    ('nan', 'non-finite'), ('inf', 'non-finite'), ('times', 'strictly increasing'),
    ('boundary', 'boundary'), ('start_velocity', 'boundary'), ('residual', 'residual'),
    ('limits', 'limits'), ('missing', 'no trajectory')])
def test_each_check_fails_when_it_should(good, two_link, how, words):
    r, start, goal = good
    problem = check_trajectory(corrupt(r, how, two_link.lower), two_link, start, goal)
    assert problem is not None and words in problem
