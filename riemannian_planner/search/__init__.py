"""The search over the PMP boundary-value problem: strategies (:mod:`.strategies`), the
second-order certificate (:mod:`.certification`), the duration search (:mod:`.duration`), the
per-model functions and their compiled builds (:mod:`.problem`), the settings and the request
(:mod:`.settings`), and the planner that ties them together (:mod:`.planner`)."""
from .certification import CONJUGATE_POINT_RATIO, no_conjugate_point
from .duration import exceeded_limits, plan_shortest
from .planner import Planner
from .problem import Problem
from .settings import SEARCH_MODES, PlannerSettings, PlanRequest, ValidatedRequest, wrap_angle

__all__ = ['Planner', 'PlannerSettings', 'PlanRequest', 'Problem', 'SEARCH_MODES',
           'no_conjugate_point', 'CONJUGATE_POINT_RATIO', 'plan_shortest', 'exceeded_limits',
           'wrap_angle', 'ValidatedRequest']
