"""Batch planning: many requests, on a process pool of this machine or on a Dask cluster.

The library behind ``riemannian-batch`` (the command line is :mod:`riemannian_planner.ros.batch`,
which also reads node logs and writes MCAP); no ROS here.

**Requests** (:func:`read_requests`): a JSONL file, one JSON object a line (blank lines and
lines starting with ``#`` are skipped). Keys, all optional but ``start`` and ``goal``; those not
given come from the batch's defaults (the command line's options), then from the planner's:

* robot (requests with the same robot options share one planner per worker process):
  ``urdf`` (file, URDF text, or 'two_link' / 'ur5'), ``joints`` (list or comma-separated),
  ``lock`` ``{joint: position}``, ``gravity`` [gx, gy, gz] (``[0, 0, 0]``: none),
  ``friction`` (number or ``{joint: d}`` [N m s/rad]), ``frame_drag`` [frame, c_lin(, c_ang)],
  ``limits`` ``{joint: [lo, hi]}``, ``joint_limits`` (a MoveIt joint_limits.yaml),
  ``clearance`` [m] (collision checking on the URDF's ``<collision>`` geometry; requests with
  ``obstacles`` get 0.01 when it is not given);
* plan: ``id`` (default: the request's index), ``start``, ``goal`` (positions in the planning
  joints' order, or ``{joint: position}``), ``start_vel``, ``goal_vel`` (default 0),
  ``duration`` [s] (0: the shortest feasible; default 2), ``cost``, ``search``,
  ``enforce_limits``, ``obstacles`` (``[{id, shapes: [{type, dimensions, position,
  orientation}]}]`` in the base frame), ``time_limit`` [s], ``time_budget`` [s] (an
  exhaustive search's), ``samples``,
  ``duration_tolerance``, ``duration_scale``, ``exact_angles``, ``interpolation_tolerance``.

Unknown keys are refused with their line number before anything is planned; a request whose
values are wrong (a joint count, a goal outside the limits) is planned and fails on its own.

**Results** (:func:`plan_request`): one dict a request, in input order: ``id``, ``index``,
``success``, ``error`` (``{type, message}`` or None), ``cost``, ``duration`` [s],
``solve_time`` [s] (the planner's), ``wall_time`` [s] (the request's, model build included),
``worker`` ('host:pid'), ``attempts`` (the tries: 1 + the deaths of the workers that held it
before the one that answered),
``strategy``, ``shortest_feasible_duration`` (limits infeasible: where known), and for a
success ``joint_names`` and the samples ``t`` [s] shape (S,), ``q``, ``v``, ``a`` shape (S, n).

**Workers** (:func:`run_batch`): ``workers`` processes of a ``dask.distributed.LocalCluster``
(one thread each; the nanny restarts a worker that dies, and the scheduler gives its requests
to another), or the cluster at ``scheduler`` (an address, or a Client/LocalCluster). Each
worker process builds a robot's planner once (:func:`planner_for`) and keeps it for every
later request of that robot. A request that kills its worker :data:`ALLOWED_FAILURES` + 1
times is reported as failed (``KilledWorker``), and the batch goes on.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import socket
import time
import traceback
from typing import Callable, Iterable, List, Optional, Sequence

__all__ = ['ROBOT_KEYS', 'PLAN_KEYS', 'BatchRequest', 'BatchFileError', 'read_requests',
           'make_requests', 'plan_request', 'planner_for', 'local_cluster', 'run_batch',
           'summary_table', 'write_jsonl', 'ALLOWED_FAILURES']

ROBOT_KEYS = ('urdf', 'joints', 'lock', 'gravity', 'friction', 'frame_drag', 'limits',
              'joint_limits', 'clearance')
PLAN_KEYS = ('id', 'start', 'goal', 'start_vel', 'goal_vel', 'duration', 'cost', 'search',
             'enforce_limits', 'obstacles', 'time_limit', 'time_budget', 'samples',
             'duration_tolerance', 'duration_scale', 'exact_angles', 'interpolation_tolerance')
#: a worker that dies while it holds a request: the request goes to another worker, up to this
#: many deaths; one more and it is reported as ``KilledWorker`` (a request that crashes every
#: worker it meets must not take the whole pool down, one restart after another)
ALLOWED_FAILURES = 3
#: fault injection for the tests: a worker process that starts the request of this id kills
#: itself (SIGKILL), as a crash in the solver would
CRASH_ENV = 'RIEMANNIAN_BATCH_CRASH_ID'
#: the default duration of a request that gives none [s] (riemannian-plan's, the node's)
DEFAULT_DURATION = 2.0
#: the clearance of a request with obstacles and a robot without one [m] (the node's default)
DEFAULT_CLEARANCE = 0.01


class BatchFileError(ValueError):
    """A requests file that cannot be read (a bad line, an unknown key): nothing is planned."""


@dataclasses.dataclass
class BatchRequest:
    """One request of a batch: its position in the input, its id, and its options (the batch's
    defaults merged in: the keys of :data:`ROBOT_KEYS` and :data:`PLAN_KEYS`)."""

    index: int
    id: str
    options: dict

    def robot(self) -> dict:
        return {k: self.options[k] for k in ROBOT_KEYS if self.options.get(k) is not None}


def make_requests(items: Iterable[dict], defaults: Optional[dict] = None,
                  where: Callable[[int], str] = lambda i: f'request {i}') -> List[BatchRequest]:
    """Requests from dicts, the ``defaults`` (same keys) under each; unknown keys refused."""
    allowed = set(ROBOT_KEYS) | set(PLAN_KEYS)
    defaults = dict(defaults or {})
    unknown = sorted(set(defaults) - allowed)
    if unknown:
        raise BatchFileError(f'defaults: unknown key(s) {", ".join(unknown)}')
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, dict):
            raise BatchFileError(f'{where(i)}: a request is a JSON object, got '
                                 f'{type(item).__name__}')
        unknown = sorted(set(item) - allowed)
        if unknown:
            raise BatchFileError(f'{where(i)}: unknown key(s) {", ".join(unknown)} (known: '
                                 f'{", ".join(ROBOT_KEYS + PLAN_KEYS)})')
        options = {**defaults, **{k: v for k, v in item.items() if v is not None}}
        out.append(BatchRequest(len(out), str(item.get('id', len(out))), options))
    return out


def read_requests(path: str, defaults: Optional[dict] = None) -> List[BatchRequest]:
    """The requests of a JSONL file (see the module docstring); ``id`` defaults to the index.

    Raises:
        BatchFileError naming the line of a line that is no JSON object or has unknown keys.
    """
    items, lines = [], []
    with open(path, encoding='utf-8') as f:
        for number, line in enumerate(f, 1):
            if not line.strip() or line.lstrip().startswith('#'):
                continue
            try:
                items.append(json.loads(line))
            except ValueError as exc:
                raise BatchFileError(f'{path}:{number}: not JSON: {exc}') from None
            lines.append(number)
    return make_requests(items, defaults, where=lambda i: f'{path}:{lines[i]}')


# --- one request, in a worker process ---------------------------------------------------------

#: this process's planners, by robot options (a worker builds a robot's functions once)
_PLANNERS: dict = {}


def _robot_key(robot: dict) -> str:
    return json.dumps(robot, sort_keys=True, default=str)


def planner_for(robot: dict):
    """This process's planner of a robot (built on first use, then kept).

    ``robot``: the options of :data:`ROBOT_KEYS`. Returns a
    :class:`~riemannian_planner.search.Planner` whose settings each request replaces.
    """
    key = _robot_key(robot)
    hit = _PLANNERS.get(key)
    if hit is not None:
        return hit
    from .cli import model_from_options
    from .limits import load_joint_limits
    from .search import Planner, PlannerSettings
    model = model_from_options(robot.get('urdf'), robot.get('joints'), robot.get('lock'),
                               robot.get('gravity'), robot.get('friction'),
                               robot.get('frame_drag'), robot.get('limits'))
    friction = robot.get('friction')
    # One evaluation thread: a worker process is one core's worth of the pool.
    settings = PlannerSettings(gravity=any(g != 0 for g in model.gravity),
                               joint_friction=friction != 0, frame_drag=model.frame_drag
                               is not None, threads=1)
    limits = load_joint_limits(model, robot.get('joint_limits') or '')
    if robot.get('clearance') is not None:
        from .clearance import Clearance
        from .collision import Scene, robot_geometry
        from .exceptions import InvalidRequest
        from .model import default_srdf
        urdf = robot.get('urdf') or ''
        urdf_dir = os.path.dirname(os.path.abspath(urdf)) if os.path.isfile(urdf) else ''
        geometry = robot_geometry(model, default_srdf(model.urdf_text), (), urdf_dir)
        if geometry is None:
            raise InvalidRequest('collision checking asked (clearance or obstacles), but the '
                                 'URDF has no <collision> geometry', 'obstacles')
        limits = limits.with_clearance(Clearance(geometry, Scene(),
                                                 float(robot['clearance'])))
    planner = Planner(model, settings, limits)
    _PLANNERS[key] = planner
    return planner


def _vector(value, model, what: str, default=None):
    """Positions or velocities in the model's joint order from a list or ``{joint: value}``."""
    from .exceptions import InvalidRequest
    if value is None:
        if default is None:
            raise InvalidRequest(f'the request has no {what}', what)
        return list(default)
    if isinstance(value, dict):
        unknown = sorted(set(value) - set(model.joint_names) - set(model.locked))
        if unknown:
            raise InvalidRequest(f'{what} names unknown joint(s) {", ".join(unknown)}', what)
        missing = [j for j in model.joint_names if j not in value]
        if missing:
            raise InvalidRequest(f'{what} lacks planning joint(s) {", ".join(missing)}', what)
        value = [value[j] for j in model.joint_names]
    try:
        out = [float(x) for x in value]
    except (TypeError, ValueError):
        raise InvalidRequest(f'{what} must be numbers, got {value!r}', what) from None
    if len(out) != model.n:
        raise InvalidRequest(f'{what} has {len(out)} values; the robot has {model.n} planning '
                             f'joints ({", ".join(model.joint_names)})', what)
    if not all(math.isfinite(x) for x in out):
        raise InvalidRequest(f'{what} contains a non-finite value', what)
    return out


def _solve(options: dict, robot: dict):
    import dataclasses as dc
    from .collision import Obstacle
    from .search.request import solve
    planner = planner_for(robot)
    model = planner.model
    base = planner.settings
    changes = {k: options[k] for k in ('cost', 'search', 'time_limit', 'samples',
                                       'enforce_limits', 'interpolation_tolerance')
               if options.get(k) is not None}
    planner.settings = dc.replace(base, **changes)
    try:
        zero = [0.0] * model.n
        obstacles = [Obstacle.from_dict(o) for o in options.get('obstacles') or ()]
        result = solve(planner, _vector(options.get('start'), model, 'start'),
                       _vector(options.get('start_vel'), model, 'start_vel', zero),
                       _vector(options.get('goal'), model, 'goal'),
                       _vector(options.get('goal_vel'), model, 'goal_vel', zero),
                       float(options.get('duration', DEFAULT_DURATION)),
                       default_duration=DEFAULT_DURATION,
                       duration_tolerance=float(options.get('duration_tolerance', 0.05)),
                       duration_scale=float(options.get('duration_scale', 1.0)),
                       shortest_rotation=not options.get('exact_angles', False),
                       obstacles=obstacles, time_budget=options.get('time_budget'))
    finally:
        planner.settings = base
    return result


def _in_worker() -> bool:
    """Whether this process is a Dask worker (not the caller's own process)."""
    try:
        from distributed import get_worker
        get_worker()
        return True
    except (ImportError, ValueError):
        return False


def plan_request(request: BatchRequest) -> dict:
    """Plan one request in this process; never raises: a failure is a record (its error)."""
    t0 = time.perf_counter()
    if os.environ.get(CRASH_ENV) == request.id and _in_worker():
        os.kill(os.getpid(), signal.SIGKILL)   # fault injection (the tests): as a crash would
    record = dict(id=request.id, index=request.index, success=False, error=None,
                  cost=None, duration=None, solve_time=None, wall_time=None,
                  worker=f'{socket.gethostname()}:{os.getpid()}', attempts=1, strategy=None)
    options = dict(request.options)
    robot = request.robot()
    if options.get('obstacles') and robot.get('clearance') is None:
        robot['clearance'] = DEFAULT_CLEARANCE
    try:
        result = _solve(options, robot)
    except Exception as exc:  # noqa: BLE001 - a request's failure is its record, never the batch's
        from .exceptions import PlannerError
        if isinstance(exc, PlannerError):
            message = str(exc)
        else:   # not the planner's word: where it came from, for a bug report
            where = traceback.extract_tb(exc.__traceback__)[-1]
            message = f'{exc} (at {os.path.basename(where.filename)}:{where.lineno})'
        record['error'] = dict(type=type(exc).__name__, message=message)
        shortest = getattr(exc, 'shortest_feasible', None)
        if shortest is not None:
            record['shortest_feasible_duration'] = float(shortest)
    else:
        record.update(success=bool(result.converged), cost=_finite(result.cost),
                      duration=_finite(result.duration), solve_time=_finite(result.solve_time),
                      strategy=result.strategy)
        if not result.converged:
            record['error'] = dict(type='NotConverged', message=result.message)
        if result.trajectory is not None:
            traj = result.trajectory
            record.update(joint_names=list(result.joint_names), t=traj.t.tolist(),
                          q=traj.q.tolist(), v=traj.v.tolist(), a=traj.a.tolist())
    record['wall_time'] = time.perf_counter() - t0
    return record


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def failure_record(request: BatchRequest, exc: BaseException, attempts: int = 1) -> dict:
    """The record of a request that no worker could finish (its worker died too often)."""
    return dict(id=request.id, index=request.index, success=False,
                error=dict(type=type(exc).__name__, message=str(exc) or type(exc).__name__),
                cost=None, duration=None, solve_time=None, wall_time=None, worker=None,
                attempts=attempts, strategy=None)


# --- the pool ----------------------------------------------------------------------------------

def _suspicious(keys, dask_scheduler=None):
    """On the scheduler: how many times a worker died while it held each task."""
    return {k: dask_scheduler.tasks[k].suspicious for k in keys if k in dask_scheduler.tasks}


def local_cluster(workers: int):
    """A LocalCluster of ``workers`` processes of one thread each (no dashboard).

    Its nanny starts each worker with ``OMP_NUM_THREADS=MKL_NUM_THREADS=OPENBLAS_NUM_THREADS=1``
    (dask's ``distributed.nanny.pre-spawn-environ``), and the planner holds BLAS at one thread
    while it plans.
    """
    import dask
    from distributed import LocalCluster
    # worker-saturation 1: a worker holds the one request it runs, none queued behind it, so
    # that a request which kills its worker does not take an innocent one down with it (at
    # dask's default of 1.1, a one-thread worker holds two: the second one failed as
    # KilledWorker with the first, test_batch.py).
    with dask.config.set({'distributed.scheduler.allowed-failures': ALLOWED_FAILURES,
                          'distributed.scheduler.worker-saturation': 1.0}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                            dashboard_address=None)


def run_batch(requests: Sequence[BatchRequest], workers: Optional[int] = None,
              scheduler=None, on_result: Optional[Callable[[dict], None]] = None
              ) -> List[dict]:
    """Plan every request; returns one record a request, in input order.

    Args:
        requests: what :func:`read_requests` returns.
        workers: processes of the local pool (default: every core); 0 plans in this process,
            one request after the other (no pool).
        scheduler: a Dask scheduler's address ('tcp://host:8786'), or a
            ``distributed.Client`` or cluster; then ``workers`` is not used.
        on_result: called with each record as it is ready, in input order (write it out).
    """
    emit = on_result or (lambda record: None)
    if workers == 0 and scheduler is None:
        records = []
        for request in requests:
            records.append(plan_request(request))
            emit(records[-1])
        return records
    from distributed import Client
    cluster = client = None
    own_client = True
    if scheduler is None:
        cluster = local_cluster(workers or os.cpu_count() or 1)
        client = Client(cluster)
    elif isinstance(scheduler, Client):
        client, own_client = scheduler, False
    else:   # an address, or a cluster object (LocalCluster, ...)
        client = Client(scheduler)
    try:
        return _gather(client, requests, emit)
    finally:
        if own_client:
            client.close()
        if cluster is not None:
            cluster.close()


def _gather(client, requests, emit) -> List[dict]:
    from distributed import as_completed
    token = f'{os.getpid()}-{time.time_ns()}'
    keys = [f'riemannian-batch-{token}-{request.index}' for request in requests]
    futures = dict(zip(client.map(plan_request, list(requests), key=keys, pure=False),
                       requests))
    ready, records, following = {}, [], 0
    # Results come in batches (every one finished since the last): one scheduler query for
    # their attempts and one transfer a batch, not a round trip a request.
    completed = as_completed(futures, with_results=True, raise_errors=False)
    for finished in completed.batches():
        keys = [future.key for future, _ in finished]
        try:
            deaths = client.run_on_scheduler(_suspicious, keys)
        except Exception:  # noqa: BLE001 - a scheduler that runs no code: attempts unknown
            deaths = {}
        for future, value in finished:
            request = futures.pop(future)
            if future.status == 'finished':
                record = value
                record['attempts'] = 1 + deaths.get(future.key, 0)
            else:   # its workers died every time (KilledWorker), or the task could not run
                record = failure_record(request, future.exception(),
                                        max(1, deaths.get(future.key, 0)))
            future.release()
            ready[request.index] = record
        while following in ready:   # in input order, as soon as the next one is there
            records.append(ready.pop(following))
            emit(records[-1])
            following += 1
    return records


# --- output ------------------------------------------------------------------------------------

def write_jsonl(records: Iterable[dict], path: str):
    """One record a line (NaN and inf as null)."""
    with open(path, 'w', encoding='utf-8') as f:
        for record in records:
            f.write(json.dumps(record, allow_nan=False) + '\n')


def summary_table(records: Sequence[dict], wall_time: Optional[float] = None,
                  every_row: bool = False) -> str:
    """The human-readable summary: counts, failures by error type, solve times, retries, and a
    table of the failed requests (``every_row``: of every request)."""
    n = len(records)
    ok = [r for r in records if r['success']]
    lines = [f'{n} requests: {len(ok)} succeeded, {n - len(ok)} failed'
             + (f' in {wall_time:.1f} s ({n / wall_time:.2f} requests/s)' if wall_time else '')]
    errors = {}
    for r in records:
        if not r['success']:
            errors.setdefault(r['error']['type'] if r['error'] else '?', []).append(r['id'])
    for kind, ids in sorted(errors.items()):
        shown = ', '.join(ids[:8]) + (', ...' if len(ids) > 8 else '')
        lines.append(f'  {kind:24} {len(ids):5}  ({shown})')
    times = sorted(r['solve_time'] for r in ok if r['solve_time'] is not None)
    if times:
        lines.append(f'solve time [s]: median {times[len(times) // 2]:.3f}, max {times[-1]:.3f}, '
                     f'total {sum(times):.1f}')
    retried = [r for r in records if (r.get('attempts') or 1) > 1]
    if retried:
        lines.append(f'retried after a worker died: {len(retried)} '
                     f'({", ".join(r["id"] for r in retried[:8])})')
    workers = sorted({r['worker'] for r in records if r.get('worker')})
    lines.append(f'workers: {len(workers)} processes')
    rows = [r for r in records if every_row or not r['success']]
    if rows:
        lines.append(f'{"#":>5} {"id":16} {"ok":3} {"cost":>12} {"T [s]":>7} {"solve [s]":>9} '
                     f'{"tries":>5}  error')
        for r in rows:
            err = r['error']['type'] + ': ' + r['error']['message'] if r['error'] else ''
            cost = f'{r["cost"]:12.6g}' if r['cost'] is not None else f'{"-":>12}'
            dur = f'{r["duration"]:7.3f}' if r['duration'] is not None else f'{"-":>7}'
            st = f'{r["solve_time"]:9.3f}' if r['solve_time'] is not None else f'{"-":>9}'
            lines.append(f'{r["index"]:>5} {r["id"][:16]:16} {"yes" if r["success"] else "no":3} '
                         f'{cost} {dur} {st} {r.get("attempts") or 1:>5}  {err[:100]}')
    return '\n'.join(lines)
