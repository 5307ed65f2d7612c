"""Planning results: the dense trajectory and the convergence record."""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

__all__ = ['Trajectory', 'PlanResult']


@dataclasses.dataclass
class Trajectory:
    """A trajectory sampled densely on the converged solution.

    Every array has one row per sample; n is the number of planning joints.

    Attributes:
        t: sample times [s], shape (S,).
        q: positions [rad or m], shape (S, n).
        v: velocities, shape (S, n).
        a: accelerations, shape (S, n).
        tau: actuator torque by inverse dynamics with the planned effects (gravity, joint
            friction, frame drag as switched on) [N m or N], shape (S, n).
        u: the control of the paper, u = nabla_v v - Y [rad/s^2], shape (S, n).
        p_q, p_v: canonical costates, shape (S, n).
        cost: cumulative effort int_0^t K(u, u) dt, shape (S,).
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    u: np.ndarray
    p_q: np.ndarray
    p_v: np.ndarray
    cost: np.ndarray

    def to_dict(self) -> dict:
        return {k: np.asarray(getattr(self, k)).tolist() for k in
                ('t', 'q', 'v', 'a', 'tau', 'u', 'p_q', 'p_v', 'cost')}


@dataclasses.dataclass
class PlanResult:
    """The outcome of a plan.

    Attributes:
        converged: the returned trajectory solves the PMP boundary-value problem to tolerance.
        cost: effort of the trajectory, int_0^T K(u, u) dt (torque cost: [N^2 m^2 s]).
        interpolation_cost: effort of the cubic interpolation under the same functional.
        direct_cost: best cost of the direct method under the same limits (for comparison),
            nan when the direct method did not run.
        message: what happened, in words.
        solve_time: wall-clock time [s].
        iterations: Newton iterations of the winning solve.
        total_iterations: Newton and IPOPT iterations of every attempt.
        search: 'global' or 'local'.
        strategy: the strategy that produced the returned solution.
        certified: passed the no-conjugate-point test.
        residual: largest shooting/boundary residual of the returned solution.
        boundary_error: largest deviation of the sampled end states from the requested ones.
        limit_penalty: weight of the joint-limit penalty in the winning solve (0: inactive).
        joint_names: order of the joint vectors.
        duration: T [s].
        cost_kind: 'torque', 'acceleration' or 'euclidean'.
        candidates: one record per candidate the search examined.
        trajectory: the dense samples (None when not converged).
        limits_enforced: the joint limits (position, velocity, acceleration, effort) were
            constraints of the problem (False: the unconstrained optimum, for research).
        active_constraints: the limits the trajectory rides on, each a dict with joint,
            kind, side and the time intervals [s] where its margin is below 1e-3 of the limit.
        barrier_gap: the barrier continuation's bound on the suboptimality, mu T m (0 for a
            PMP solution without active limits).
        limits: the limits in force, per joint (what the plan log records).
        scene: the clearances held: ``{margin, scene: [obstacles]}``, or None (no geometry).
        basins: how many distinct optima (converged, inside the limits) the search found: how
            contested the answer was. basin_costs: the lowest of their costs, ascending (at
            most BASINS_REPORTED).
    """

    converged: bool
    cost: float
    message: str
    solve_time: float
    iterations: int
    search: str
    strategy: str
    certified: bool
    residual: float
    joint_names: tuple
    duration: float
    cost_kind: str
    interpolation_cost: float = float('nan')
    direct_cost: float = float('nan')
    total_iterations: int = 0
    boundary_error: float = float('nan')
    limit_penalty: float = 0.0
    within_limits: bool = True
    candidates: list = dataclasses.field(default_factory=list)
    trajectory: Optional[Trajectory] = None
    limits_enforced: bool = False
    active_constraints: list = dataclasses.field(default_factory=list)
    barrier_gap: float = 0.0
    limits: dict = dataclasses.field(default_factory=dict)
    scene: Optional[dict] = None
    basins: int = 0
    basin_costs: list = dataclasses.field(default_factory=list)

    #: the lowest basin costs a result reports
    BASINS_REPORTED = 5

    def count_basins(self, costs):
        """Set :attr:`basins` and :attr:`basin_costs` from the costs of the distinct optima
        the search found (converged, inside the limits; one per basin)."""
        costs = sorted(float(c) for c in costs)
        self.basins = len(costs)
        self.basin_costs = costs[:self.BASINS_REPORTED]
        return self

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in (
            'converged', 'cost', 'interpolation_cost', 'direct_cost', 'message', 'solve_time',
            'iterations', 'total_iterations', 'search', 'strategy', 'certified', 'residual',
            'boundary_error', 'limit_penalty', 'within_limits', 'duration', 'cost_kind',
            'candidates', 'limits_enforced', 'active_constraints', 'barrier_gap', 'limits',
            'scene', 'basins', 'basin_costs')}
        d['solve_time_s'] = self.solve_time
        d['joint_names'] = list(self.joint_names)
        d['samples'] = self.trajectory.to_dict() if self.trajectory is not None else None
        if self.trajectory is not None:  # flat per-sample fields (lists of rows)
            d.update({k: v for k, v in self.trajectory.to_dict().items()
                      if k in ('t', 'q', 'v', 'a', 'tau')})
        return _jsonable(d)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x
