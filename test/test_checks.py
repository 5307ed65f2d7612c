"""The node's last line of defence: every check a returned trajectory must pass, forced to fail."""
import copy

import numpy as np
import pytest

from riemannian_planner.conversions import check_trajectory
from riemannian_planner.planner import PlanRequest

from conftest import PAPER_TWO_LINK


@pytest.fixture(scope='module')
def good(two_link_planner):
    q0, qT = PAPER_TWO_LINK
    r = two_link_planner.plan(PlanRequest(q0=q0, qT=qT, duration=2.0, search='local'))
    return r, np.r_[q0, 0.0, 0.0], np.r_[qT, 0.0, 0.0]


def _broken(r, how):
    b = copy.deepcopy(r)
    tr = b.trajectory
    if how == 'nan':
        tr.tau[5, 0] = np.nan
    elif how == 'inf':
        tr.q[7, 1] = np.inf
    elif how == 'times':
        tr.t[10] = tr.t[9]
    elif how == 'boundary':
        tr.q[-1, 0] += 1e-4
    elif how == 'start velocity':
        tr.v[0, 1] = 1e-3
    elif how == 'residual':
        b.residual = 1e-5
    elif how == 'limits':
        tr.q[20, 1] = -7.0
    elif how == 'missing':
        b.trajectory = None
    return b


def test_a_converged_trajectory_passes(good, two_link):
    r, start, goal = good
    assert check_trajectory(r, two_link, start, goal) is None


@pytest.mark.parametrize('how,words', [
    ('nan', 'non-finite'), ('inf', 'non-finite'), ('times', 'strictly increasing'),
    ('boundary', 'boundary'), ('start velocity', 'boundary'), ('residual', 'residual'),
    ('limits', 'limits'), ('missing', 'no trajectory')])
def test_each_check_fails_when_it_should(good, two_link, how, words):
    r, start, goal = good
    problem = check_trajectory(_broken(r, how), two_link, start, goal)
    assert problem is not None and words in problem
