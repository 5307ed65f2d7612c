"""The error hierarchy: every error pickles with its message and attributes, so a plan run in
another process (a process pool) raises the same error in the caller."""
import concurrent.futures
import math
import pickle

import pytest

from riemannian_planner import exceptions as E
from riemannian_planner.collision import Contact

CONTACT = Contact('wrist_3_link', 'box', -0.004, 0.75)
ERRORS = [
    E.PlannerError('plain'),
    E.ModelError('no robot'),
    E.UnsupportedJoint('j', 'planar'),
    E.UnknownJoint('j9', ['j1', 'j2']),
    E.InvalidRequest('duration must be positive', 'duration'),
    E.NotWithinLimits('start', 'j1', 3.5, -3.0, 3.0),
    E.SolverFailed('did not converge', 1e-3, 42),
    E.Cancelled('cancelled'),
    E.TimedOut(30.0, 1e-2, 7),
    E.SingularDynamics('singular mass matrix'),
    E.DurationSearchTimedOut(30.0, best_duration=1.5, infeasible_below=0.7, iterations=3),
    E.LimitsInfeasible('elbow_joint', 'velocity', 0.25, 0.5, shortest_feasible=0.61,
                       iterations=9),
    E.StartInCollision(CONTACT, 0.01),
    E.GoalInCollision(CONTACT, 0.01),
    E.CollisionFound(CONTACT, 0.01, iterations=5),
]


def _same(a, b):
    assert type(a) is type(b) and str(a) == str(b) and a.args == b.args
    for k, v in vars(a).items():
        w = vars(b)[k]
        assert w == v or (isinstance(v, float) and math.isnan(v) and math.isnan(w)), k


@pytest.mark.parametrize('error', ERRORS, ids=lambda e: type(e).__name__)
def test_every_error_pickles_with_its_attributes(error):
    _same(error, pickle.loads(pickle.dumps(error)))


def _infeasible():
    raise ERRORS[11]


def test_an_error_raised_in_a_worker_process_reaches_the_caller():
    with concurrent.futures.ProcessPoolExecutor(1) as pool:
        with pytest.raises(E.LimitsInfeasible) as err:
            pool.submit(_infeasible).result(timeout=120)
    assert err.value.joint == 'elbow_joint' and err.value.shortest_feasible == 0.61
    assert 'elbow_joint' in str(err.value)
