"""The per-cost functions of one robot model, built once and reused by every request: the optimal
control system, the shooting kernels and the direct method's per-point functions, with the
staged builds of their compiled code (quick build before the first plan, the optimised build
and the vector code after it, each installed between plans)."""
from __future__ import annotations

import copy
import dataclasses
import logging
import threading
from typing import Optional

import casadi as ca
import numpy as np

from ..compiled.banded import band_hessians_library, damped_cholesky_steps_library
from ..compiled.codegen import (COMPILE_LIMIT, OPTIMISE_LIMIT, BufferedCall, CompileError,
                                compile_groups, instructions, is_cached, is_large)
from ..compiled.vectorised import VectorFunction, compile_vectorised
from ..clearance import ClearanceBarrier
from ..direct import DirectNewton, barrier_point_functions, direct_point_functions
from ..limits import JointLimits, limits_of
from ..model import RobotModel
from ..pmp import OptimalControlSystem
from ..shooting import ShootingKernels
from .settings import PlannerSettings

__all__ = ['Problem']

_log = logging.getLogger(__name__)
_log.addHandler(logging.NullHandler())


class Problem:
    """Per-cost machinery built once per model: system, shooting kernels, direct solver."""

    def __init__(self, model: RobotModel, settings: PlannerSettings, cost: str,
                 limits: Optional[JointLimits] = None):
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
        #: the limits held by the constrained search, and their constraints (no effort limits
        #: for the Euclidean baseline: it has no dynamics)
        self.limits = limits if limits is not None else limits_of(model)
        self.constraints = self.limits.constraints(effort=cost != 'euclidean')
        self._barrier_functions = None
        self._barrier_direct = {}
        self._barrier_sx = None
        #: the clearances' sparse barriers (clearance_barrier), and whether their vector code
        #: is built (in 'background' mode: by the optimiser)
        self._clearance_barriers = {}
        self._vector_clearances = False
        #: per view of this problem (:meth:`without_clearances`, :meth:`positions_only`), its
        #: barrier functions and solvers, kept here so that every plan's view shares them
        self._views = {}
        #: per view, (its limits, its barrier SX functions), for the optimiser's vector code
        self._views_sx = {}
        self._compile_mode = settings.compile
        self._direct = {}
        self._mapped = {}
        self.coarse_points = settings.control_points
        self.fine_points = settings.refine_control_points
        self.compiled = False
        self.optimised = False
        self.compile_error = None
        #: the build the plans use now (installed between plans): one of STAGES
        self.stage = 'interpreted'
        #: the newest build, (stage, {name: function}), replaced as one pair; None: none yet
        self._ready = None
        self._installed = None
        self._thread = None
        self._optimiser = None
        #: whether the quick build came from the compile cache (this machine built these
        #: functions before): then so, most likely, does the optimised one
        self.quick_from_cache = False
        self._optimiser_lock = threading.Lock()
        self._retired = threading.Event()  # a replaced model's optimiser stops between stages
        self._field_jac_size = self.kernels.field_jac.n_instructions()
        # The torque alone (of the effort limits and the constrained search's checks at
        # thousands of samples: half of a constrained plan's time in CasADi's virtual
        # machine), vectorised by the optimised build.
        q, v, a = (ca.SX.sym(x, model.n) for x in ('q', 'v', 'a'))
        self._torque = ca.Function('check_torque', [q, v, a],
                                   [self.system.motion_cost(q, v, a, 1.0)[2]])
        self._vector_torque = None
        if settings.compile == 'sync':
            self._compile()
            self.install_compiled()
        # Built here, with the others (the node builds a robot's functions before it serves):
        # for a 20-joint chain the barrier's Hessian took about a second, and the view without
        # the clearances 2.4 s of gcc on the 3-joint UR5, which a first request paid inside
        # its time limit. Before the optimised build starts, which gives them vector code.
        self.build_barriers(settings.enforce_limits, settings.search)
        if settings.compile == 'background':
            self._thread = threading.Thread(target=self._compile, daemon=True,
                                            name='riemannian_planner-compile')
            self._thread.start()

    #: the compiled builds, in the order they are installed: CasADi's virtual machine (compile
    #: off, failed or beyond the budget), the quick build (large functions at -O0), the
    #: optimised build (everything at -O2 -march=native), the vector code
    #: (riemannian_planner.compiled.vectorised) of the direct method or the shooting segments
    STAGES = ('interpreted', 'quick build', 'optimised build', 'vector code')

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
    #: the barrier functions' instructions up to which they get the vector code
    VECTOR_BARRIER_LIMIT = 120_000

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
            self.quick_from_cache = bool(quick) and all(is_cached(g) for g in quick)
            ready = compile_groups(quick) if quick else {}
            # Small groups' quick build is the optimised one (only large ones get -O0).
            self._ready = ('optimised build' if ready and not any(map(is_large, quick))
                           else 'quick build' if ready else 'interpreted', ready)
            damped_cholesky_steps_library()  # the direct method's C helpers, before any plan
            band_hessians_library()
        except (CompileError, OSError, RuntimeError) as exc:
            self.compile_error = str(exc)
            _log.warning('keeping interpreted functions: %s', exc)
            return

        def optimise():
            # Each stage is installed (between plans) as soon as it is built.
            ready = dict(self._ready[1])
            try:
                if any(is_large(g) for g in groups) and not self._retired.is_set():
                    ready.update(compile_groups(groups, quick=False))
                    self._ready = ('optimised build', dict(ready))
            except (CompileError, OSError, RuntimeError) as exc:
                _log.warning('keeping the quick build: %s', exc)
            point, value = self._sx_point_functions
            vector = []
            if point.n_instructions() + value.n_instructions() <= self.VECTOR_POINT_LIMIT:
                vector.append(('the direct method', {'point': point, 'value': value}))
            if self._field_jac_size <= self.VECTOR_FIELD_LIMIT and not self._retired.is_set():
                vector.append(('the shooting segments',
                               {'field_jac_dense': self.kernels.field_jac_dense()}))
            if self._torque.n_instructions() <= self.VECTOR_POINT_LIMIT:
                vector.append(('the torques', {'check_torque': self._torque}))
            barrier = self._barrier_sx
            if barrier is not None and barrier[1].n_instructions() + \
                    barrier[2].n_instructions() <= self.VECTOR_BARRIER_LIMIT:
                # The barrier problems' per-point Hessians (of the limits held when the
                # optimiser started; a change of limits keeps CasADi's code until the next
                # model): 70 % of a constrained plan's time after the torques' vector code.
                ready['barrier_limits'] = barrier[0]
                vector.append(('the barrier problems',
                               {'barrier_point': barrier[1], 'barrier_value': barrier[2]}))
            for what, functions in vector:
                if self._retired.is_set():
                    return
                try:
                    ready.update(compile_vectorised(functions))
                    self._ready = ('vector code', dict(ready))
                except (ValueError, CompileError, OSError, RuntimeError) as exc:
                    _log.warning('keeping CasADi\'s code for %s: %s', what, exc)
            # The views' barrier problems (built by the plans so far: the unconstrained mode's
            # position limits, the limits without clearances), likewise: the Panda's position
            # limits' barrier iterations ran about 4 times slower on CasADi's code.
            for name, (limits, point, value) in list(self._views_sx.items()):
                if self._retired.is_set():
                    return
                if point.n_instructions() + value.n_instructions() > \
                        self.VECTOR_BARRIER_LIMIT:
                    continue
                try:
                    built = compile_vectorised({'barrier_point': point, 'barrier_value': value})
                    ready[f'view:{name}'] = (limits, built['barrier_point'],
                                             built['barrier_value'])
                    self._ready = ('vector code', dict(ready))
                except (ValueError, CompileError, OSError, RuntimeError) as exc:
                    _log.warning('keeping CasADi\'s code for the %s view: %s', name, exc)
            clearance = self.limits.clearance
            if clearance is not None and not self._retired.is_set():
                # the sparse clearance barrier's pieces (ClearanceBarrier), installed with a
                # rebuilt barrier solver between plans
                try:
                    clearance.vector_functions(quick=False)
                    ready['clearance_vector'] = clearance
                    self._ready = ('vector code', dict(ready))
                except (ValueError, CompileError, OSError, RuntimeError) as exc:
                    _log.warning('keeping CasADi\'s code for the clearances: %s', exc)
            self.optimised = True
        # Started after the first plan (start_optimiser): a minute of gcc beside the first
        # plan slowed it by up to 40 % on two cores, even at the lowest priority.
        self._optimiser = threading.Thread(target=optimise, daemon=True,
                                           name='riemannian_planner-optimise')

    def retire(self):
        """This problem will not be used again: its optimised build stops after its current
        stage (a replaced robot model's compilers must not compete with the new one's plans)."""
        self._retired.set()

    #: [s]: how long :meth:`install_cached_build` waits for the optimised build
    CACHED_WAIT = 20.0

    def install_cached_build(self) -> None:
        """Where the quick build came from the cache, the optimised build now, before any
        plan: its libraries load from the cache in seconds (waited for up to CACHED_WAIT),
        where the first plan on the quick build ran 2 to 3 times slower (a node's first plan
        among obstacles on the 6-joint UR5: 6.1 s, the next ones 2.3 s). On a cold cache
        the optimised build still starts after the first plan (its gcc would slow it). Only
        the quick build's libraries are looked up: where later stages are not cached (other
        joint limits or geometry on a robot built before), this waits CACHED_WAIT while
        they compile, and the rest goes on in the background. An optimiser already started
        (by a plan) is not waited for: between plans, that would hold the queue."""
        if (self._thread is not None and self._thread.is_alive()) or \
                not self.quick_from_cache or self.optimised or self._optimiser is None or \
                self._optimiser.ident is not None or self._retired.is_set():
            return   # (compile='background': the quick build is still running)
        self.start_optimiser()
        if self._optimiser.ident is not None:
            self._optimiser.join(self.CACHED_WAIT)
        self.install_compiled()

    def wait_retired(self, timeout: float) -> None:
        """After :meth:`retire`: wait up to ``timeout`` seconds for the background builds to
        end (a compiler already running finishes its library)."""
        for t in (self._thread, self._optimiser):
            if t is not None and t.ident is not None:
                t.join(timeout)

    def start_optimiser(self):
        """Start the optimised build if it is waiting (the planner calls this after a plan)."""
        with self._optimiser_lock:
            t = self._optimiser
            if t is not None and t.ident is None and not self._retired.is_set():
                t.start()

    @property
    def building(self) -> bool:
        """Whether a later build is still to come (being built, or waiting for the first
        plan to start it)."""
        return (self._thread is not None and self._thread.is_alive()) or (
            self._optimiser is not None and not self.optimised and not self._retired.is_set()
            and (self._optimiser.ident is None or self._optimiser.is_alive()))

    def install_compiled(self):
        """Use the newest compiled functions from now on (called between plans)."""
        if self._ready is None:
            return self.compiled
        stage, c = self._ready
        if c is self._installed:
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
        if c.get('check_torque') is not self._vector_torque:
            self._vector_torque = c.get('check_torque')
        if 'barrier_point' in c and self._same_barrier(c['barrier_limits'], self.limits) and \
                (self._barrier_functions is None or
                 self._barrier_functions[0] is not c['barrier_point']):
            self._barrier_functions = (c['barrier_point'], c['barrier_value'])
            self._barrier_direct = {}
        for key, built in c.items():
            name = key[len('view:'):] if key.startswith('view:') else None
            entry = self._views.get(name)
            if entry is None or entry[0] is None or entry[0][0] is built[1] or \
                    not built[0].same_as(self._view_limits(name)):
                continue
            self._views[name] = [(built[1], built[2]), {}]
        held = c.get('clearance_vector')
        if held is not None and held.same_structure(self.limits.clearance):
            self._vector_clearances = True
            if any(not b.compiled for b in self._clearance_barriers.values()):
                self._clearance_barriers = {}
                self._barrier_direct = {}
        self._direct = {}
        self._installed = c
        self.compiled = True
        self.stage = stage
        return True

    def wait_compiled(self, timeout: Optional[float] = None, optimised: bool = False) -> bool:
        """Block until the (quick, or with ``optimised`` the final) build is ready; install it."""
        if self._thread is not None:
            self._thread.join(timeout)
        if optimised and self._optimiser is not None:
            self.start_optimiser()
            self._optimiser.join(timeout)
        return self.install_compiled()

    #: maps over more points than this are evaluated in chunks of this many points by one
    #: map per function (a map per count, for the constrained search's check grids of every
    #: duration, grew a stormed node by 100 MB)
    CHUNK = 4096

    def torques(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """The inverse-dynamics torque (with the planned friction and drag) at points given
        as (n, count) arrays: (n, count); the vector code once the optimised build has it."""
        vf = self._vector_torque
        if vf is None:
            return self.mapped(self.system.motion_cost, q.shape[1])(q, v, a, 1.0)[2]
        return self.mapped(vf, q.shape[1])(q, v, a)[0]

    def mapped(self, function, count: int):
        """``function`` (a CasADi Function, or a :class:`VectorFunction`) mapped over ``count``
        points, on NumPy arrays (built once per function and count: a map built and called
        through DMs in every plan cost milliseconds; above CHUNK points, one map of CHUNK
        points called chunk by chunk)."""
        vector = isinstance(function, VectorFunction)
        if count > self.CHUNK:
            return _ChunkedCall(self.mapped(function, self.CHUNK),
                                function.function if vector else function, self.CHUNK, count)
        key = (id(function), count)
        hit = self._mapped.get(key)
        if hit is None or hit[0] is not function:
            if len(self._mapped) > 64:
                self._mapped.clear()
            hit = self._mapped[key] = (function, function.map(count) if vector
                                       else BufferedCall(function.map(count)))
        return hit[1]

    # Gauss-Lobatto points per knot interval of the barrier problems: the barrier holds at the
    # knots (and at t = 0 and T, where an effort limit is often active) and at 4 points
    # between them.
    BARRIER_POINTS = 6

    def use_limits(self, limits: JointLimits):
        """Hold these limits from the next plan on (the barrier functions are rebuilt, unless
        only the clearances' structure changed: :meth:`_same_barrier`)."""
        unclear = self.limits.with_clearance(None).same_as(limits.with_clearance(None))
        if limits.clearance is None or not limits.clearance.same_structure(
                self.limits.clearance):
            self._vector_clearances = False   # (a new structure's vector code: not built yet)
        keep = self._same_barrier(self.limits, limits)
        self.limits = limits
        self.constraints = limits.constraints(effort=self.system.cost != 'euclidean')
        self._barrier_direct = {}   # (their clearance barrier is of the old structure)
        if not keep:
            self._barrier_functions = None
            self._barrier_sx = None   # the optimiser builds no vector code for the old limits
        # (The positions-only view holds the model's position limits: it is kept.)
        if not unclear:
            self._views.pop('unclear', None)
            self._views_sx.pop('unclear', None)

    def _same_barrier(self, a: JointLimits, b: JointLimits) -> bool:
        """Whether the barrier point functions of limits ``a`` are those of ``b``: the same
        joint limits and the same constraints. The clearances' terms and their workcell are
        not in them (:class:`~riemannian_planner.clearance.ClearanceBarrier` adds them), so
        functions of the clearances with more obstacle slots keep them, compiled code
        and vector code alike."""
        effort = self.system.cost != 'euclidean'
        return a.with_clearance(None).same_as(b.with_clearance(None)) and \
            list(a.constraints(effort)) == list(b.constraints(effort))

    def without_clearances(self) -> 'Problem':
        """This problem with the same limits but no clearances: a view that shares the
        system, the compiled functions and the maps, with barrier functions of its own (built
        once, kept by this problem). The planner solves it first when the limits hold
        clearances (:meth:`~riemannian_planner.search.planner.Planner._plan`)."""
        return self._view('unclear', self.limits.with_clearance(None))

    def _view_limits(self, name: str) -> JointLimits:
        """The limits the view ``name`` holds now."""
        return (self.positions_only() if name == 'positions' else
                self.without_clearances()).limits

    def positions_only(self) -> 'Problem':
        """This problem with its position limits alone: the limits of the paper's problem
        (``enforce_limits`` off), held by the barrier continuation where the penalty of
        :meth:`OptimalControlSystem.penalty` fails to hold them (a view, as
        :meth:`without_clearances`)."""
        # The model's position limits (URDF, narrowed by parameters): the ones the request's
        # validation and the penalty hold in this mode.
        model, free = self.system.model, np.full(len(self.limits.joint_names), np.inf)
        return self._view('positions', dataclasses.replace(
            self.limits, lower=np.asarray(model.lower, float),
            upper=np.asarray(model.upper, float), velocity=free, acceleration=free,
            effort=free, clearance=None))

    def _view(self, name: str, limits: JointLimits) -> 'Problem':
        view = copy.copy(self)
        view.limits = limits
        view.constraints = limits.constraints(effort=self.system.cost != 'euclidean')
        view._barrier_functions, view._barrier_direct = self._views.setdefault(name, [None, {}])
        view._parent, view._view_name = self, name
        return view

    def barrier_functions(self):
        """The direct method's per-point functions with the limits' barrier (built on first
        use)."""
        if self._barrier_functions is None:
            point, value = barrier_point_functions(self.system, self.limits, self.constraints,
                                                   clearances=False)
            self._barrier_functions = (point, value)
            if getattr(self, '_parent', None) is None:
                # the SX functions, for the optimised build's vector code (and their limits)
                self._barrier_sx = (self.limits, point, value)
            # Built on first use (the limits are constants of the code; a change of limits
            # builds it again, or loads it from the cache).
            compiled = self._compile_barriers(point, value)
            if compiled is not None:
                self._barrier_functions = compiled
            parent = getattr(self, '_parent', None)
            if parent is not None:   # a view: its parent keeps them for the next view
                parent._views.setdefault(self._view_name, [None, {}])[0] = \
                    self._barrier_functions
                parent._views_sx[self._view_name] = (self.limits, point, value)
        return self._barrier_functions

    def clearance_barrier(self) -> Optional[ClearanceBarrier]:
        """The clearances' part of the barrier problems (:class:`~riemannian_planner.
        clearance.ClearanceBarrier`: the near terms alone), or None without clearances."""
        clearance = self.limits.clearance
        clear = [i for i, c in enumerate(self.constraints) if c[1] == 'clearance']
        if clearance is None or not clear:
            return None
        built = self._clearance_barriers
        key = (id(clearance._shared), tuple(clear))
        if key not in built or not clearance.same_structure(built[key].clearance):
            vector = self._compile_mode == 'sync' or self._vector_clearances
            try:
                built[key] = ClearanceBarrier(clearance, clear, vector=vector)
            except (ValueError, CompileError, OSError, RuntimeError) as exc:
                _log.warning('keeping CasADi\'s code for the clearances: %s', exc)
                built[key] = ClearanceBarrier(clearance, clear)
        return built[key]

    def _compile_barriers(self, point, value):
        """The compiled (point, value) barrier functions (from the disk cache when there),
        or None: compile mode not 'sync', beyond COMPILE_LIMIT, or the build failed."""
        group = {'barrier_point': point, 'barrier_value': value}
        if self._compile_mode != 'sync' or instructions(group) > COMPILE_LIMIT:
            return None
        try:
            # Optimised at once (6-joint UR5: 16 s of gcc, once per machine; its plans run
            # 27 % faster than on the quick build).
            c = compile_groups([group], quick=instructions(group) > OPTIMISE_LIMIT)
        except (CompileError, OSError, RuntimeError) as exc:
            _log.warning('keeping the interpreted barrier functions: %s', exc)
            return None
        return c['barrier_point'], c['barrier_value']

    def build_barriers(self, enforce_limits: bool, search: str) -> None:
        """Build the barrier functions a plan of these options uses (once; the planner calls
        this before a plan's time limit starts): with the limits held, the limits' own and,
        when they hold clearances, those of :meth:`without_clearances` (the first pass);
        without them, for a global search of an effort cost, the position limits' alone
        (:meth:`positions_only`: where the penalty fails)."""
        if enforce_limits:
            self.barrier_functions()
            if self.limits.clearance is not None:
                self.clearance_barrier()
                self.without_clearances().barrier_functions()
        elif search == 'global' and self.system.cost != 'euclidean':
            self.positions_only().barrier_functions()

    def compile_barriers_for(self, limits: JointLimits, enforce_limits: bool) -> None:
        """Compile, into the disk cache, the barrier functions that :meth:`use_limits` and
        :meth:`build_barriers` would build for these limits, so that they then load them
        instead of running the compiler: for a caller that changes the limits between plans
        (the node's joint_limits_file, compiled in its parameter call while plans go on).
        Nothing is installed; without compilation ('sync'), nothing is done."""
        if self._compile_mode != 'sync' or not enforce_limits:
            return   # (the positions-only view holds the model's position limits: unchanged)
        effort = self.system.cost != 'euclidean'
        for lim in [limits] + ([limits.with_clearance(None)] if limits.clearance else []):
            self._compile_barriers(*barrier_point_functions(self.system, lim,
                                                            lim.constraints(effort),
                                                            clearances=False))
            if lim.clearance is not None:
                lim.clearance.vector_functions()

    def barrier_direct(self, control_points: int) -> DirectNewton:
        """The direct solver of the barrier problems with this many control points."""
        if control_points not in self._barrier_direct:
            self._barrier_direct[control_points] = DirectNewton(
                self.system, control_points, quadrature_points=self.BARRIER_POINTS,
                point_functions=self.barrier_functions(), threads=self.threads,
                compiled_steps=self.compiled, rule='lobatto', scaled=True,
                clearance=self.clearance_barrier())
        return self._barrier_direct[control_points]

    def direct(self, control_points: int) -> DirectNewton:
        """The direct solver with this many control points (built on first use)."""
        if control_points not in self._direct:
            self._direct[control_points] = DirectNewton(
                self.system, control_points, point_functions=self.point_functions,
                threads=self.threads, compiled_steps=self.compiled)
        return self._direct[control_points]


class _ChunkedCall:
    """A map over ``count`` points evaluated by a map over ``chunk`` points, chunk after chunk
    (the last one padded by repeating its last point). Inputs and outputs as BufferedCall's."""

    def __init__(self, call: BufferedCall, function: ca.Function, chunk: int, count: int):
        self.call, self.chunk, self.count = call, chunk, count
        self.rows = [function.size1_in(i) for i in range(function.n_in())]
        self.cols = [function.size2_in(i) for i in range(function.n_in())]

    def __call__(self, *args):
        arrays = []
        for x, rows, cols in zip(args, self.rows, self.cols):
            x = np.asarray(x, dtype=float)
            arrays.append(x if x.size in (1, rows * cols) else
                          x.reshape(rows, cols * self.count, order='F'))
        parts = []
        for start in range(0, self.count, self.chunk):
            stop = min(start + self.chunk, self.count)
            block = []
            for x, cols in zip(arrays, self.cols):
                if x.ndim < 2 or x.shape[1] != cols * self.count:
                    block.append(x)
                    continue
                piece = x[:, start * cols:stop * cols]
                if stop - start < self.chunk:  # pad with the last point
                    pad = np.repeat(piece[:, -cols:], self.chunk - (stop - start), axis=1)
                    piece = np.hstack([piece, pad])
                block.append(piece)
            parts.append((stop - start, self.call(*block)))
        outs = []
        for k in range(len(parts[0][1])):
            cols_out = parts[0][1][k].shape[1] // self.chunk
            outs.append(np.hstack([out[k][:, :n * cols_out] for n, out in parts]))
        return outs
