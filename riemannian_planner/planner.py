r"""The planner: search strategies over the PMP boundary-value problem, and the dense result.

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
import logging
import math
import os
import threading
import time
from typing import Callable, Optional, Sequence

import casadi as ca
import numpy as np
import threadpoolctl

from .banded import damped_cholesky_steps_library
from .codegen import (COMPILE_LIMIT, OPTIMISE_LIMIT, BufferedCall, CompileError, compile_groups,
                      instructions, is_large)
from .direct import BSpline, DirectNewton, cubic_interpolation, direct_point_functions
from .exceptions import (Cancelled, DurationSearchTimedOut, InvalidRequest, NotWithinLimits,
                         SingularDynamics, SolverFailed, TimedOut)
from .model import RobotModel
from .pmp import COSTS, OptimalControlSystem
from .result import PlanResult, Trajectory
from .shooting import (BVPSolution, ShootingKernels, ShootingSettings, dense_samples,
                       fit_costates, solve_bvp)
from .vectorised import compile_vectorised

__all__ = ['PlannerSettings', 'PlanRequest', 'Planner', 'SEARCH_MODES',
           'no_conjugate_point', 'plan_shortest', 'exceeded_limits', 'wrap_angle']

_log = logging.getLogger(__name__)
_log.addHandler(logging.NullHandler())

SEARCH_MODES = ('global', 'local')


class _SingleThreadedBlas:
    """One BLAS thread while any plan runs (re-entrant across threads).

    The Newton systems are small banded solves: OpenBLAS's threads only add hand-over costs,
    and they fight the planner's own evaluation threads for the cores (on the 6-joint UR5,
    splitting the direct method's Hessians over two threads gained nothing until BLAS was
    limited to one thread).
    """

    def __init__(self):
        self._lock = threading.Lock()
        self._users = 0
        self._limit = None
        self._controller = None

    def __enter__(self):
        with self._lock:
            if self._users == 0:
                if self._controller is None:
                    self._controller = threadpoolctl.ThreadpoolController()
                self._limit = self._controller.limit(limits=1, user_api='blas')
            self._users += 1

    def __exit__(self, *exc):
        with self._lock:
            self._users -= 1
            if self._users == 0 and self._limit is not None:
                self._limit.restore_original_limits()
                self._limit = None


_single_threaded_blas = _SingleThreadedBlas()


@dataclasses.dataclass(frozen=True)
class PlannerSettings:
    """Everything that configures the planner (the node builds one from its parameters).

    Attributes:
        cost: default cost functional ('torque', 'acceleration', 'euclidean').
        search: default search mode ('global' or 'local').
        cometric: actuation cometric C for the torque cost (row tuples), default identity.
        gravity, joint_friction, frame_drag: effects switched on.
        segments, substeps, tol, max_iterations: multiple shooting (see ShootingSettings).
        control_points: B-spline control points per joint of the direct method's exploration.
        refine_control_points: control points of the direct solve that refines each distinct
            optimum before the indirect solve (its costates must be accurate).
        starts: initial paths the global search tries with the direct method.
        limit_margin: width of the band inside each position limit where the penalty acts
            [rad or m].
        time_limit: wall-clock limit of one plan [s].
        compile: 'sync' (before the first plan, a quick build: large functions at -O0, a few
            seconds; the optimised -O2 -march=native build, then the vector code of
            riemannian_planner.vectorised (-O3; the 6-joint UR5's takes about 35 s), run at
            the lowest CPU priority after the first plan and are installed between plans;
            all cached on disk), 'background' (the
            first plans run interpreted while the quick build compiles: better for small
            models only; the 6-joint UR5's first global plan took 39 s this way, against
            9-10 s with 'sync') or 'off'. Default: $RIEMANNIAN_PLANNER_COMPILE, else 'sync'.
        samples: samples of the returned trajectory.
        max_duration: longest duration accepted [s].
        threads: threads a plan's large CasADi maps are split over where the work pays
            (see DirectNewton.parallel_worthwhile): the direct method's per-point Hessians
            (of all exploration starts at once), the shooting segments with their
            variational equation. Default: 2, or 1 on a single-core machine.
    """

    cost: str = 'torque'
    search: str = 'global'
    cometric: Optional[tuple] = None
    gravity: bool = True
    joint_friction: bool = True
    frame_drag: bool = True
    segments: int = 20
    substeps: int = 4
    tol: float = 1e-10
    max_iterations: int = 40
    control_points: int = 16
    refine_control_points: int = 60
    starts: int = 8
    limit_margin: float = 0.05
    time_limit: float = 60.0
    samples: int = 101
    max_duration: float = 600.0
    compile: str = dataclasses.field(
        default_factory=lambda: os.environ.get('RIEMANNIAN_PLANNER_COMPILE', 'sync'))
    threads: int = dataclasses.field(default_factory=lambda: min(2, os.cpu_count() or 1))

    def __post_init__(self):
        if self.compile not in ('background', 'sync', 'off'):
            raise InvalidRequest(f'compile must be background, sync or off, not {self.compile!r}')
        if self.cost not in COSTS:
            raise InvalidRequest(f'unknown cost {self.cost!r}; expected one of '
                                 f'{", ".join(COSTS)}', 'cost')
        if self.search not in SEARCH_MODES:
            raise InvalidRequest(f'unknown search mode {self.search!r}; expected global or local',
                                 'search')
        if self.samples < 2 or self.segments < 1 or self.substeps < 1 or self.starts < 0 \
                or self.threads < 1:
            raise InvalidRequest('samples >= 2, segments >= 1, substeps >= 1, starts >= 0, '
                                 'threads >= 1')
        if not self.time_limit > 0:
            raise InvalidRequest('the time limit must be positive', 'time_limit')

    @property
    def shooting(self) -> ShootingSettings:
        return ShootingSettings(segments=self.segments, substeps=self.substeps, tol=self.tol,
                                max_iterations=self.max_iterations)


@dataclasses.dataclass(frozen=True)
class PlanRequest:
    r"""One planning request, in the planning joints' order.

    Attributes:
        q0, qT: start and goal positions, shape (n,).
        duration: T [s] (> 0).
        v0, vT: start and goal velocities (default zero).
        cost, search: override the planner's defaults.
        samples: override the number of samples.
        shortest_rotation: continuous joints (no position limits, the angle wraps) turn the
            short way round: the goal angle is taken modulo :math:`2\pi` to within
            :math:`\pi` of the start. False plans to the goal angle as given.
    """

    q0: Sequence[float]
    qT: Sequence[float]
    duration: float
    v0: Optional[Sequence[float]] = None
    vT: Optional[Sequence[float]] = None
    cost: Optional[str] = None
    search: Optional[str] = None
    samples: Optional[int] = None
    shortest_rotation: bool = True


def wrap_angle(x):
    r"""Angle(s) in :math:`[-\pi, \pi)` [rad]."""
    return (np.asarray(x, dtype=float) + math.pi) % (2 * math.pi) - math.pi


@dataclasses.dataclass
class _Candidate:
    strategy: str
    solution: BVPSolution
    cost: float
    certified: bool
    within_limits: bool


# Below this ratio of extreme singular values, the state part of the orthonormal basis counts as
# singular: a conjugate point, or too close to one to tell.
CONJUGATE_POINT_RATIO = 1e-10


def no_conjugate_point(sol: BVPSolution, n: int) -> bool:
    r"""Second-order test: :math:`\det \partial x(t_k)/\partial p(0) \neq 0` at every node.

    For fixed end states the Jacobi (accessory) problem has a conjugate point where the map
    :math:`W(t) = \partial x(t)/\partial p(0)` from the initial costate to the state
    :math:`x = (q, v)` becomes singular. :math:`W` itself is useless numerically on stiff
    problems: with joint friction the costates grow like :math:`e^{t\,\lambda(M^{-1}D)}` (a UR5
    wrist: about :math:`e^{30 t}`), so its singular values spread over dozens of decades
    although it is far from singular. The test therefore follows the Lagrangian plane the
    columns of :math:`\partial z(t)/\partial p(0)` span, in an orthonormal basis
    :math:`Y_k = [X_k; P_k]` that is re-orthonormalised (QR, positive diagonal) after every
    segment: :math:`W(t_k) = X_k R`, with :math:`R` a product of triangular factors of positive
    determinant, so :math:`\det W(t_k)` has the sign of :math:`\det X_k`, and :math:`X_k` is
    singular exactly when :math:`W(t_k)` is, but is conditioned by the geometry, not by the
    growth rates. Required: one sign of :math:`\det X_k` on :math:`(0, T]` and
    :math:`\sigma_{min}(X_k) > 10^{-10} \sigma_{max}(X_k)`.
    """
    Phi = sol.segment_stm
    if Phi is None or not np.all(np.isfinite(Phi)):
        return False
    m = 4 * n
    Y = np.zeros((m, 2 * n))
    Y[2 * n:] = np.eye(2 * n)  # p(0) perturbed, x(0) fixed
    X = np.empty((len(Phi), 2 * n, 2 * n))
    for k, P in enumerate(Phi):
        Y = P @ Y
        X[k] = Y[:2 * n]
        Q, R = np.linalg.qr(Y)
        Y = Q * np.sign(np.diag(R))  # positive diagonal of R: det R > 0
    sv = np.linalg.svd(X, compute_uv=False)  # all nodes' at once
    if not np.all(sv[:, -1] > CONJUGATE_POINT_RATIO * sv[:, 0]):
        return False
    return len(set(np.linalg.slogdet(X)[0])) == 1


class _Problem:
    """Per-cost machinery built once per model: system, shooting kernels, direct solver."""

    def __init__(self, model: RobotModel, settings: PlannerSettings, cost: str):
        cometric = None if settings.cometric is None else np.asarray(settings.cometric, float)
        self.system = OptimalControlSystem(
            model, cost=cost, cometric=cometric, gravity=settings.gravity,
            joint_friction=settings.joint_friction, frame_drag=settings.frame_drag,
            limit_margin=settings.limit_margin)
        self.threads = settings.threads
        self.kernels = ShootingKernels(self.system, threads=self.threads)
        self.substeps = settings.substeps
        q = ca.SX.sym('q', model.n)
        self.system_drag = ca.Function('drag', [q], [self.system.drag(q)])
        self.point_functions = self._sx_point_functions = direct_point_functions(self.system)
        self._direct = {}
        self._mapped = {}
        self.coarse_points = settings.control_points
        self.fine_points = settings.refine_control_points
        self.compiled = False
        self.optimised = False
        self.compile_error = None
        self._ready = None
        self._installed = None
        self._thread = None
        self._optimiser = None
        self._optimiser_lock = threading.Lock()
        self._retired = threading.Event()  # a replaced model's optimiser stops between stages
        self._field_jac_size = self.kernels.field_jac.n_instructions()
        if settings.compile == 'sync':
            self._compile()
            self.install_compiled()
        elif settings.compile == 'background':
            self._thread = threading.Thread(target=self._compile, daemon=True,
                                            name='riemannian_planner-compile')
            self._thread.start()

    def _function_groups(self, segments: bool = True):
        point, value = self.point_functions
        k = self.kernels
        shooting = {'field': k.field, 'field_jac': k.field_jac}
        if segments:
            for sub, jac in self._segment_kinds():
                shooting[k.segment_name(sub, jac)] = k.segment(sub, jac)
        return [shooting, {'point': point, 'value': value}]

    def _segment_kinds(self):
        """The compiled segments: the request's RK4 steps and the continuation's half."""
        subs = sorted({self.substeps, max(1, self.substeps // 2)})
        return [(sub, jac) for sub in subs for jac in (False, True)]

    # Instructions of the field's Jacobian up to which the shooting segments run on vector
    # code (riemannian_planner.vectorised): the paper's UR5 (9 800) builds in about 10 s; the
    # 6-joint UR5's (59 000) would take minutes of gcc.
    VECTOR_FIELD_LIMIT = 30_000
    # The same for the direct method's per-point functions (the 6-joint UR5's: 26 000, a
    # 7-joint arm's about 38 000; a 12-joint chain's 125 000 would take minutes).
    VECTOR_POINT_LIMIT = 60_000

    def _compile(self):
        """Quick build first (large functions at -O0, seconds); then, in the background, the
        optimised build of those large functions and the vector code of the direct method's
        per-point functions and of the field's Jacobian (riemannian_planner.vectorised), each
        installed when ready (all cached)."""
        groups = self._function_groups()
        # A group built at -O0 leaves the segments to the MX virtual machine: its dense
        # 4n x 4n products run faster in CasADi's own (optimised) code than in -O0 C.
        quick = [full if not is_large(bare) else bare
                 for full, bare in zip(groups, self._function_groups(segments=False))]
        # Groups beyond the compile budget stay interpreted (bounded gcc time and memory).
        too_large = [instructions(g) > COMPILE_LIMIT for g in quick]
        if any(too_large):
            _log.warning('functions of %d instructions stay interpreted (compile limit %d)',
                         max(instructions(g) for g in quick), COMPILE_LIMIT)
        quick = [g for g, big in zip(quick, too_large) if not big]
        groups = [g for g in groups if instructions(g) <= OPTIMISE_LIMIT]
        try:
            self._ready = compile_groups(quick) if quick else {}
            damped_cholesky_steps_library()  # the direct method's C helper, before any plan
        except (CompileError, OSError, RuntimeError) as exc:
            self.compile_error = str(exc)
            _log.warning('keeping interpreted functions: %s', exc)
            return

        def optimise():
            # Each stage is installed (between plans) as soon as it is built.
            ready = dict(self._ready)
            try:
                if any(is_large(g) for g in groups) and not self._retired.is_set():
                    ready.update(compile_groups(groups, quick=False))
                    self._ready = dict(ready)
            except (CompileError, OSError, RuntimeError) as exc:
                _log.warning('keeping the quick build: %s', exc)
            point, value = self._sx_point_functions
            vector = []
            if point.n_instructions() + value.n_instructions() <= self.VECTOR_POINT_LIMIT:
                vector.append(('the direct method', {'point': point, 'value': value}))
            if self._field_jac_size <= self.VECTOR_FIELD_LIMIT and not self._retired.is_set():
                vector.append(('the shooting segments',
                               {'field_jac_dense': self.kernels.field_jac_dense()}))
            for what, functions in vector:
                if self._retired.is_set():
                    return
                try:
                    ready.update(compile_vectorised(functions))
                    self._ready = dict(ready)
                except (ValueError, CompileError, OSError, RuntimeError) as exc:
                    _log.warning('keeping CasADi\'s code for %s: %s', what, exc)
            self.optimised = True
        # Started after the first plan (start_optimiser): a minute of gcc beside the first
        # plan slowed it by up to 40 % on two cores, even at the lowest priority.
        self._optimiser = threading.Thread(target=optimise, daemon=True,
                                           name='riemannian_planner-optimise')

    def retire(self):
        """This problem will not be used again: its optimised build stops after its current
        stage (a replaced robot model's compilers must not compete with the new one's plans)."""
        self._retired.set()

    def start_optimiser(self):
        """Start the optimised build if it is waiting (the planner calls this after a plan)."""
        with self._optimiser_lock:
            t = self._optimiser
            if t is not None and t.ident is None and not self._retired.is_set():
                t.start()

    def install_compiled(self):
        """Use the newest compiled functions from now on (called between plans)."""
        c = self._ready
        if c is None or c is self._installed:
            return self.compiled
        if not c:  # everything beyond the compile budget: interpreted
            self._installed = c
            return self.compiled
        k = self.kernels
        self.kernels = ShootingKernels(
            self.system, field=c.get('field', k.field), field_jac=c.get('field_jac', k.field_jac),
            segments={kind: c[ShootingKernels.segment_name(*kind)]
                      for kind in self._segment_kinds()
                      if ShootingKernels.segment_name(*kind) in c}, threads=self.threads,
            vector_field_jac=c.get('field_jac_dense'))
        self.point_functions = (c.get('point', self.point_functions[0]),
                                c.get('value', self.point_functions[1]))
        self._direct = {}
        self._installed = c
        self.compiled = True
        return True

    def wait_compiled(self, timeout: Optional[float] = None, optimised: bool = False) -> bool:
        """Block until the (quick, or with ``optimised`` the final) build is ready; install it."""
        if self._thread is not None:
            self._thread.join(timeout)
        if optimised and self._optimiser is not None:
            self.start_optimiser()
            self._optimiser.join(timeout)
        return self.install_compiled()

    def mapped(self, function: ca.Function, count: int) -> BufferedCall:
        """``function`` mapped over ``count`` points, on NumPy arrays (built once per function
        and count: a map built and called through DMs in every plan cost milliseconds)."""
        key = (id(function), count)
        hit = self._mapped.get(key)
        if hit is None or hit[0] is not function:
            if len(self._mapped) > 64:
                self._mapped.clear()
            hit = self._mapped[key] = (function, BufferedCall(function.map(count)))
        return hit[1]

    def direct(self, control_points: int) -> DirectNewton:
        """The direct solver with this many control points (built on first use)."""
        if control_points not in self._direct:
            self._direct[control_points] = DirectNewton(
                self.system, control_points, point_functions=self.point_functions,
                threads=self.threads, compiled_steps=self.compiled)
        return self._direct[control_points]


class Planner:
    """Plans optimal trajectories for one robot model.

    The symbolic functions are built once per model and cost and reused by every request.
    Plans run one at a time: calls of :meth:`plan` from several threads wait for each other
    (the solvers evaluate into buffers of their own; use one Planner per thread to plan in
    parallel).
    """

    def __init__(self, model: RobotModel, settings: PlannerSettings = PlannerSettings()):
        self.model = model
        self.settings = settings
        self._problems = {}
        self._plan_lock = threading.Lock()

    def retire(self):
        """Stop the background builds of this planner's functions (it is being replaced)."""
        for prob in self._problems.values():
            prob.retire()

    def problem(self, cost: str) -> _Problem:
        if cost not in self._problems:
            self._problems[cost] = _Problem(self.model, self.settings, cost)
        return self._problems[cost]

    # --- request validation ----------------------------------------------------------------

    def _vector(self, x, name, default_zero=False):
        n = self.model.n
        if x is None or (default_zero and len(x) == 0):
            if default_zero:
                return np.zeros(n)
            raise InvalidRequest(f'{name} is missing', name)
        try:
            a = np.asarray(x, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise InvalidRequest(f'{name} is not a vector of numbers: {exc}', name) from None
        if a.shape != (n,):
            raise InvalidRequest(f'{name} has {a.size} entries; the model has {n} planning '
                                 f'joints ({", ".join(self.model.joint_names)})', name)
        if not np.all(np.isfinite(a)):
            bad = [self.model.joint_names[i] for i in np.flatnonzero(~np.isfinite(a))]
            raise InvalidRequest(f'{name} is not finite for {", ".join(bad)}', name)
        return a

    def validate(self, request: PlanRequest):
        """Check a request; returns (start, goal, T, cost, search, samples). Raises InvalidRequest."""
        m = self.model
        q0 = self._vector(request.q0, 'start position')
        qT = self._vector(request.qT, 'goal position')
        v0 = self._vector(request.v0, 'start velocity', default_zero=True)
        vT = self._vector(request.vT, 'goal velocity', default_zero=True)
        if request.shortest_rotation and np.any(m.continuous):
            c = m.continuous
            qT = qT.copy()
            qT[c] = q0[c] + wrap_angle(qT[c] - q0[c])
        for which, q in (('start', q0), ('goal', qT)):
            for k, name in enumerate(m.joint_names):
                if not m.lower[k] <= q[k] <= m.upper[k]:
                    raise NotWithinLimits(which, name, q[k], m.lower[k], m.upper[k])
        T = request.duration
        if not isinstance(T, (int, float)) or not math.isfinite(T) or T <= 0:
            raise InvalidRequest(f'duration must be a positive number of seconds, got {T!r}',
                                 'duration')
        if T > self.settings.max_duration:
            raise InvalidRequest(f'duration {T} s exceeds the limit of '
                                 f'{self.settings.max_duration} s', 'duration')
        if T < 1e-3:
            raise InvalidRequest(f'duration {T} s is too short (minimum 1 ms)', 'duration')
        cost = request.cost or self.settings.cost
        if cost not in COSTS:
            raise InvalidRequest(f'unknown cost {cost!r}; expected one of {", ".join(COSTS)}',
                                 'cost')
        search = request.search or self.settings.search
        if search not in SEARCH_MODES:
            raise InvalidRequest(f'unknown search mode {search!r}; expected global or local',
                                 'search')
        samples = request.samples or self.settings.samples
        if not 2 <= int(samples) <= 100000:
            raise InvalidRequest(f'samples must be between 2 and 100000, got {samples}',
                                 'samples')
        return np.concatenate([q0, v0]), np.concatenate([qT, vT]), float(T), cost, search, \
            int(samples)

    MAX_SEGMENTS = 200

    def _stiff_segments(self, prob, start, goal, T) -> int:
        """Segments that keep each RK4 step inside the drag's time scale.

        Drag makes the Hamiltonian flow stiff: its rates are the eigenvalues of
        :math:`M^{-1}D` (the state decays, the costates grow, at that rate). RK4 steps are kept
        below one time constant along the cubic interpolation (capped at MAX_SEGMENTS).
        """
        if prob.system.cost == 'euclidean':
            return 1
        n = self.model.n
        q = cubic_interpolation(start, goal, T, np.linspace(0, T, 5))[0]
        M = prob.mapped(self.model.mass_matrix, 5)(q.T)[0].reshape(n, 5, n).transpose(1, 0, 2)
        D = prob.mapped(prob.system_drag, 5)(q.T)[0].reshape(n, 5, n).transpose(1, 0, 2)
        rate = float(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, D)))))
        steps = T * rate
        return int(min(self.MAX_SEGMENTS, np.ceil(steps / self.settings.substeps)))

    # --- planning --------------------------------------------------------------------------

    def plan(self, request: PlanRequest, should_stop: Optional[Callable[[], bool]] = None,
             feedback: Optional[Callable[[dict], None]] = None,
             deadline: Optional[float] = None) -> PlanResult:
        """Plan one trajectory.

        Args:
            deadline: a ``time.monotonic()`` instant the plan must end by, if earlier than its
                time limit from now (a caller's overall limit: the node's request deadline, the
                duration search's).
        Raises:
            InvalidRequest: malformed request (NotWithinLimits for boundary states).
            SolverFailed: no candidate converged (SingularDynamics: the mass matrix was singular
                or the dynamics not finite where the search went); TimedOut: the time limit ran
                out first.
            Cancelled: ``should_stop`` returned True.
        """
        try:
            with self._plan_lock, _single_threaded_blas:
                return self._plan(request, should_stop, feedback, deadline)
        except (np.linalg.LinAlgError, ZeroDivisionError, FloatingPointError) as exc:
            raise SingularDynamics(f'{type(exc).__name__}: {exc}') from exc
        finally:
            for prob in self._problems.values():
                prob.start_optimiser()

    def _plan(self, request, should_stop, feedback, deadline=None) -> PlanResult:
        start, goal, T, cost, search, samples = self.validate(request)
        t0 = time.monotonic()
        limit = self.settings.time_limit
        if deadline is not None and deadline < t0 + limit:
            limit = max(0.0, deadline - t0)
        deadline = t0 + limit
        state = {'cancelled': False, 'timed_out': False, 'iterations': 0,
                 'best': float('inf')}

        def stop():
            if should_stop is not None and should_stop():
                state['cancelled'] = True
            elif time.monotonic() > deadline:
                state['timed_out'] = True
            return state['cancelled'] or state['timed_out']

        def report(strategy, step, it, res):
            if feedback is not None:
                feedback(dict(strategy=strategy, continuation_step=step, iteration=it,
                              residual=float(res), best_cost=float(state['best'])))

        prob = self.problem(cost)
        prob.install_compiled()
        segments = max(self.settings.shooting.segments_for(T),
                       self._stiff_segments(prob, start, goal, T))
        shooting = dataclasses.replace(self.settings.shooting, segments=segments)
        ctx = _Context(self, prob, start, goal, T, shooting, stop, report, state)
        candidates = []
        direct_cost = float('nan')
        if search == 'global' and cost != 'euclidean':
            found, direct_cost = ctx.global_candidates()
            candidates.extend(found)
        # The continuation is the local mode's answer; in global mode it is the fallback when
        # no direct-seeded candidate is certified and inside the limits (it rarely wins: on
        # the paper's UR5 it gives 1167 against 159, and it is the slowest strategy).
        if search == 'local' or cost == 'euclidean' or not any(
                c.solution.converged and c.within_limits and c.certified for c in candidates):
            local = ctx.continuation()
            if local is not None:
                candidates.append(local)
        if state['cancelled']:
            raise Cancelled('planning was cancelled')
        good = [c for c in candidates if c.solution.converged and c.within_limits]
        if not good:
            if state['timed_out']:
                raise TimedOut(limit, iterations=state['iterations'])
            best_res = min([c.solution.residual for c in candidates], default=float('inf'))
            why = 'no candidate trajectory converged inside the joint limits'
            if 'fold' in state:
                why += (f"; the homotopy from the interpolation folds at s = {state['fold']:.3f}"
                        " and the direct finish from there did not converge"
                        + (" (global search explores other starts)" if search == 'local'
                           else ''))
            raise SolverFailed(why, best_res, state['iterations'])
        good.sort(key=lambda c: (not c.certified, c.cost))
        best = good[0]
        traj = ctx.sample(best.solution, samples)
        boundary_error = float(max(np.abs(traj.q[0] - start[:self.model.n]).max(),
                                   np.abs(traj.v[0] - start[self.model.n:]).max(),
                                   np.abs(traj.q[-1] - goal[:self.model.n]).max(),
                                   np.abs(traj.v[-1] - goal[self.model.n:]).max()))
        return PlanResult(
            converged=True, cost=best.cost, message=f'converged ({best.strategy})',
            solve_time=time.monotonic() - t0, iterations=best.solution.iterations,
            total_iterations=state['iterations'], search=search, strategy=best.strategy,
            certified=best.certified, residual=best.solution.residual,
            joint_names=self.model.joint_names, duration=T, cost_kind=cost,
            interpolation_cost=ctx.interpolation_cost(), direct_cost=direct_cost,
            boundary_error=boundary_error, limit_penalty=best.solution.mu,
            within_limits=best.within_limits,
            candidates=[dict(strategy=c.strategy, converged=c.solution.converged,
                             cost=c.cost, certified=c.certified,
                             within_limits=c.within_limits, residual=c.solution.residual)
                        for c in candidates],
            trajectory=traj)


def exceeded_limits(result: PlanResult, model: RobotModel) -> list:
    """Names of the URDF velocity and effort limits the trajectory exceeds."""
    traj = result.trajectory
    out = []
    for k, name in enumerate(model.joint_names):
        if np.max(np.abs(traj.v[:, k])) > model.velocity_limit[k] * (1 + 1e-9):
            out.append(f'{name} velocity')
        if np.max(np.abs(traj.tau[:, k])) > model.effort_limit[k] * (1 + 1e-9):
            out.append(f'{name} effort')
    return out


def plan_shortest(planner: 'Planner', request: PlanRequest, default_duration: float,
                  tolerance: float = 0.05,
                  should_stop: Optional[Callable[[], bool]] = None,
                  feedback: Optional[Callable[[dict], None]] = None,
                  deadline: Optional[float] = None) -> PlanResult:
    """The shortest duration (to ``tolerance``, relative) whose plan respects the URDF limits.

    Feasible means: the plan converges and no sample exceeds a velocity or effort limit. The
    search brackets from ``default_duration`` (halving or doubling) and bisects. Without any
    finite velocity or effort limit the default duration is planned.

    The whole search ends by ``deadline`` (``time.monotonic()``; default: the planner's time
    limit from now): every attempt gets what is left of it.

    Raises:
        DurationSearchTimedOut: the deadline passed first; it carries the shortest feasible
            duration found so far (and the longest infeasible one).
        SolverFailed: no duration up to the planner's maximum is feasible.
    """
    t0 = time.monotonic()
    if deadline is None:
        deadline = t0 + planner.settings.time_limit
    limit = max(0.0, deadline - t0)
    m = planner.model
    if not (np.any(np.isfinite(m.velocity_limit)) or np.any(np.isfinite(m.effort_limit))):
        return planner.plan(dataclasses.replace(request, duration=default_duration),
                            should_stop, feedback, deadline=deadline)
    bracket = {'best': None, 'lo': None, 'iterations': 0}

    def attempt(T):
        best, lo = bracket['best'], bracket['lo']
        timed_out = DurationSearchTimedOut(limit, None if best is None else best.duration, lo,
                                           bracket['iterations'])
        if time.monotonic() >= deadline:
            raise timed_out
        try:
            r = planner.plan(dataclasses.replace(request, duration=T), should_stop, feedback,
                             deadline=deadline)
        except TimedOut as exc:
            bracket['iterations'] += exc.iterations
            timed_out.iterations = bracket['iterations']
            raise timed_out from None
        except InvalidRequest as exc:
            if exc.field != 'duration':
                raise
            return None
        except SolverFailed as exc:
            bracket['iterations'] += exc.iterations
            return None
        bracket['iterations'] += r.total_iterations
        return r if not exceeded_limits(r, m) else None

    def feasible(T, r):
        if r is None:
            bracket['lo'] = T if bracket['lo'] is None else max(bracket['lo'], T)
        elif bracket['best'] is None or T < bracket['best'].duration:
            bracket['best'] = r
        return r

    T = float(default_duration)
    best = feasible(T, attempt(T))
    lo, hi = (None, T) if best is not None else (T, None)
    while best is not None and lo is None:
        T /= 2
        if T < 1e-2:
            lo = T
            break
        r = feasible(T, attempt(T))
        if r is None:
            lo = T
        else:
            best, hi = r, T
    while best is None:
        T *= 2
        if T > planner.settings.max_duration:
            raise SolverFailed(f'no duration up to {planner.settings.max_duration} s respects '
                               'the velocity and effort limits')
        best = feasible(T, attempt(T))
        if best is None:
            lo = T
        else:
            hi = T
    while (hi - lo) > tolerance * hi:
        mid = 0.5 * (lo + hi)
        r = feasible(mid, attempt(mid))
        if r is None:
            lo = mid
        else:
            best, hi = r, mid
    best.message += f'; shortest duration within the URDF limits: {best.duration:.4g} s ' \
                    f'(tolerance {tolerance:.0%})'
    return best


def _lowest(a: float, b: float) -> float:
    """min(a, b) for a running minimum a that starts as nan ('none yet'); a nan b (a solve
    that reached nothing) leaves it unchanged."""
    if math.isnan(b):
        return a
    return b if not b >= a else a


class _Context:
    """One request's solve: the pieces the strategies share."""

    COARSE_PER_SECOND = 2.0
    FINE_PER_SECOND = 6.0

    def __init__(self, planner, prob, start, goal, T, shooting, stop, report, state):
        self.planner, self.prob = planner, prob
        self.model = planner.model
        self.n = planner.model.n
        self.start, self.goal, self.T = start, goal, T
        self.shooting, self.stop, self.report, self.state = shooting, stop, report, state
        self.N = shooting.segments
        self.node_times = np.linspace(0.0, T, self.N + 1)[:-1]
        # The direct method's control points grow with the duration beyond the settings'
        # (chosen for motions of a few seconds): a long motion still has the arm's
        # second-scale dynamics at its ends (two-link arm: at 30 s, 16 and 60 points found
        # nothing; 60 and 180 solved it).
        self.coarse_points = max(prob.coarse_points, int(np.ceil(self.COARSE_PER_SECOND * T)))
        self.fine_points = max(prob.fine_points, int(np.ceil(self.FINE_PER_SECOND * T)))
        self._interpolation_cost = None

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
            self.state['iterations'] += 1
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
            self.state['best'] = min(self.state['best'], cost)
        return _Candidate(strategy, sol, cost, certified, within)

    def penalty_scale(self) -> float:
        """Unit of the limit-penalty weight: the interpolation's mean effort rate."""
        if not hasattr(self, '_penalty_scale'):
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
                self.state['fold'] = s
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
            d = fine.solve(self.start, self.goal, self.T,
                           guess=fine.spline(self.T).fit(tt, path(tt)), s=1.0, mu=mu,
                           should_stop=self.stop, cost_tol=self.DIRECT_COST_TOL)
            self.state['iterations'] += d.iterations
            if d.success:
                d_used = d
                best_direct = _lowest(best_direct, d.cost)
            if d_used is None or self.stop():
                break
            q, v, a, j = d_used.motion(self.node_times)
            guess_z = fit_costates(self.prob.kernels, self.guess_from_motion(q, v, a, j, 1.0),
                                   self.goal, self.T, 1.0, mu, self.shooting)
            name = strategy if level == 0 else f'{strategy} ({points} control points)'
            cand = self.candidate(name, self.newton(guess_z, 1.0, mu, name, seeded=True))
            if cand.solution.converged or not d.success:
                break
            path = d.positions
        return (self.enforce_limits(cand) if cand is not None else None), best_direct

    def initial_paths(self):
        """Initial control points for the direct method: the cubic, then bumped cubics."""
        n, T = self.n, self.T
        spline = BSpline(self.coarse_points, T)
        tt = np.linspace(0, T, 4 * self.coarse_points)
        base = cubic_interpolation(self.start, self.goal, T, tt)[0]
        bump = np.sin(np.pi * tt / T)[:, None] ** 2
        paths = [('cubic', base)]
        for j in range(n):
            for sign in (1, -1):
                d = np.zeros(n)
                d[j] = sign * np.pi / 2
                paths.append((f'bump {"+" if sign > 0 else "-"}pi/2 joint {j + 1}',
                              base + bump * d))
        rng = np.random.default_rng(12345)
        while len(paths) < self.planner.settings.starts:
            d = rng.uniform(-np.pi / 2, np.pi / 2, n)
            paths.append((f'random bump {len(paths)}', base + bump * d))
        paths = paths[:max(self.planner.settings.starts, 1)]
        # One least-squares fit of all the paths side by side.
        fitted = spline.fit(tt, np.hstack([path for _, path in paths]))
        return [(name, fitted[:, i * n:(i + 1) * n]) for i, (name, _) in enumerate(paths)]

    # The direct solves stop once a step changes the cost by less than this (relative): their
    # optima only seed the indirect solver, which converges to its own tolerance. 1e-14 took
    # 2-7 % more iterations on the bench problems for the same final costs.
    DIRECT_COST_TOL = 1e-10

    # An exploration solve that comes this close [rad, in every control point] to an optimum
    # another start converged to, with its steps as short, stops there: it would converge to
    # it.
    KNOWN_RADIUS = 1e-2

    def explore(self, mu: float):
        """The coarse direct solve of every initial path, all in lockstep
        (:meth:`DirectNewton.solve_many`). A start stops at an optimum another start has
        already converged to."""
        paths = self.initial_paths()
        solver = self.prob.direct(self.coarse_points)
        found = solver.solve_many(self.start, self.goal, self.T, [guess for _, guess in paths],
                                  s=1.0, mu=mu, should_stop=self.stop,
                                  known_radius=self.KNOWN_RADIUS, cost_tol=self.DIRECT_COST_TOL)
        return [(name, d) for (name, _), d in zip(paths, found)]

    def global_candidates(self, refinements: int = 3):
        """Direct solutions from several initial paths, refined by the indirect solver.

        The direct problems carry the same limit penalty as the indirect one (weight
        :meth:`penalty_scale`), so the costates estimated from them are consistent. Distinct
        direct optima are refined cheapest first; refinement stops after ``refinements`` of
        them, or once a certified solution is cheaper than every remaining direct optimum.
        """
        mu = self.penalty_scale()
        direct = []
        best_direct = float('nan')
        for name, d in self.explore(mu):
            self.state['iterations'] += d.iterations
            if not d.success:
                continue
            best_direct = _lowest(best_direct, d.cost)
            if all(abs(d.cost - other.cost) > 1e-6 * max(1.0, abs(d.cost))
                   for _, other in direct):
                direct.append((name, d))
        direct.sort(key=lambda item: item[1].cost)
        found = []
        for name, d in direct[:refinements]:
            if self.stop():
                break
            if any(c.certified and c.within_limits and c.cost <= d.cost * (1 - 1e-3)
                   for c in found):
                break
            cand, reached = self.refine(d.positions, f'direct[{name}]+newton',
                                        mu, fallback=d)
            best_direct = _lowest(best_direct, reached)
            if cand is not None:
                found.append(cand)
        return found, best_direct

    # --- results ---------------------------------------------------------------------------

    def sample(self, sol: BVPSolution, samples: int) -> Trajectory:
        n, sysm = self.n, self.prob.system
        t = np.linspace(0.0, self.T, samples)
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
