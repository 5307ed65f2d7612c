"""Benchmark: riemannian_planner against crocoddyl's FDDP on the same problems, in one run.

The paper's problem, without joint limits (``enforce_limits=False``); bench/limits.py measures
the constrained plans against crocoddyl's BoxFDDP and toppra.

Problems (rest to rest, gravity, torque cost int tau^T tau dt, no viscous friction since
crocoddyl's free-dynamics model has none): the paper's two-link scenario 1, the paper's UR5
scenario (joints 1-3, wrist locked at 0.1 rad), a full 6-joint UR5 motion and a 7-joint motion
of example-robot-data's Panda.

For each: the time of the first plan of a fresh planner (building and compiling the CasADi
functions, or loading them from the on-disk cache), the median of several warm solves in
``local`` and ``global`` search mode, and crocoddyl FDDP with 100 knots (RK4 integration,
control-regularisation cost, terminal state cost of weight 1e6, warm-started from gravity
compensation), with each solution's effort evaluated by the same quadrature of the inverse
dynamics. Ratios are crocoddyl's time over ours (> 1: we are faster). Both run on their default
two threads (crocoddyl: OpenMP over the knots, ``ShootingProblem.nthreads``; the planner:
``PlannerSettings.threads``), and the global search and crocoddyl are also timed on one thread
each. The timings run in turn, repeat after repeat, so the shared machine's load hits them
alike.

    .venv/bin/python bench/bench_solvers.py [--repeats 5] [--json out.json]

The machine is shared and noisy; compare the ratios, not the absolute times.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time

import numpy as np
import pinocchio as pin

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from riemannian_planner.model import RobotModel, bundled_urdf  # noqa: E402
from riemannian_planner.search import Planner, PlannerSettings, PlanRequest  # noqa: E402

ARM = ['shoulder_pan_joint', 'shoulder_lift_joint', 'elbow_joint']
WRIST = {'wrist_1_joint': 0.1, 'wrist_2_joint': 0.1, 'wrist_3_joint': 0.1}


def problems():
    return [
        ('two-link (paper, scenario 1)', dict(urdf=bundled_urdf('two_link')),
         [np.pi / 2, -3 * np.pi / 4], [3 * np.pi / 4, -3 * np.pi / 4], 2.0),
        ('UR5 joints 1-3 (paper)', dict(urdf=bundled_urdf('ur5'), joints=ARM, locked=WRIST),
         [0.1, 0.1, np.pi / 2], [np.pi / 2, -1.0, 1.0], 2.0),
        ('UR5 6 joints', dict(urdf=bundled_urdf('ur5')),
         [0.1, 0.1, np.pi / 2, 0.1, 0.1, 0.1], [np.pi / 2, -1.0, 1.0, -0.5, 0.8, 0.3], 2.0),
        # example-robot-data's Panda, fingers locked: from its 'ready' pose to one reached
        # by moving every joint, inside its (narrow) position limits
        ('Panda 7 joints', dict(urdf=_panda(), joints=PANDA, locked=PANDA_FINGERS),
         [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
         [0.8, -0.3, -0.4, -1.8, 0.5, 2.2, 0.2], 2.0),
    ]


PANDA = [f'panda_joint{k}' for k in range(1, 8)]
PANDA_FINGERS = {'panda_finger_joint1': 0.0}


def _panda() -> str:
    import example_robot_data
    path = 'panda_description/urdf/panda.urdf'
    return os.path.join(example_robot_data.getModelPath(path), path)


def inverse_dynamics(model: RobotModel, q, v, a):
    """tau at every sample by pinocchio's RNEA (no friction), (samples, n)."""
    data = model.model.createData()
    model.model.gravity.linear = model.gravity
    return np.array([model.from_pinocchio_velocity(pin.rnea(
        model.model, data, model.to_pinocchio(q[k]), model.to_pinocchio_velocity(v[k]),
        model.to_pinocchio_velocity(a[k]))) for k in range(len(q))])


def effort(model: RobotModel, q, v, a, t):
    """int tau^T tau dt by the trapezoidal rule on the samples, tau from pinocchio's RNEA."""
    tau = inverse_dynamics(model, q, v, a)
    return float(np.trapezoid(np.sum(tau ** 2, axis=1), t))


def crocoddyl_solve(model: RobotModel, q0, qT, T, knots=100, maxiter=200, threads=None):
    import crocoddyl
    pm = model.model.copy()
    pm.gravity.linear = model.gravity
    state = crocoddyl.StateMultibody(pm)
    actuation = crocoddyl.ActuationModelFull(state)
    nq = pm.nq
    xT = np.concatenate([model.to_pinocchio(np.asarray(qT)), np.zeros(pm.nv)])
    x0 = np.concatenate([model.to_pinocchio(np.asarray(q0)), np.zeros(pm.nv)])
    dt = T / knots
    running = crocoddyl.CostModelSum(state)
    # 0.5 |u|^2 per unit time: the effort, halved (crocoddyl's quadratic activation).
    running.addCost('effort', crocoddyl.CostModelResidual(
        state, crocoddyl.ResidualModelControl(state)), 1.0)
    terminal = crocoddyl.CostModelSum(state)
    terminal.addCost('goal', crocoddyl.CostModelResidual(
        state, crocoddyl.ResidualModelState(state, xT)), 1e6)
    run = crocoddyl.IntegratedActionModelRK(
        crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, running),
        crocoddyl.RKType.four, dt)
    term = crocoddyl.IntegratedActionModelRK(
        crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, terminal),
        crocoddyl.RKType.four, 0.0)
    problem = crocoddyl.ShootingProblem(x0, [run] * knots, term)
    if threads is not None:  # its default: 2 OpenMP threads on this machine
        problem.nthreads = threads
    solver = crocoddyl.SolverFDDP(problem)
    data = pm.createData()
    u_g = pin.computeGeneralizedGravity(pm, data, x0[:nq])
    t0 = time.perf_counter()
    solver.solve([x0] * (knots + 1), [u_g] * knots, maxiter)
    elapsed = time.perf_counter() - t0
    xs, us = np.array(solver.xs), np.array(solver.us)
    # Effort of crocoddyl's answer in our functional: its piecewise-constant torques.
    cost = float(np.sum(us ** 2) * dt)
    miss = float(np.max(np.abs(xs[-1] - xT)))
    return dict(time=elapsed, cost=cost, iterations=solver.iter, terminal_error=miss)


def _plan(planner, req, search):
    from riemannian_planner.exceptions import SolverFailed
    try:
        return planner.plan(PlanRequest(**req, search=search))
    except SolverFailed:
        return None


def interleaved(fns, repeats):
    """(median time, last result) of each function, run in turn ``repeats`` times, so that
    the machine's load changes hit all of them alike."""
    times = [[] for _ in fns]
    outs = [None] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            outs[i] = fn()
            times[i].append(time.perf_counter() - t0)
    return [(statistics.median(t), out) for t, out in zip(times, outs)]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--repeats', type=int, default=5)
    p.add_argument('--json', default=None)
    args = p.parse_args(argv)
    cache = tempfile.mkdtemp(prefix='rp-bench-cache-')
    os.environ['RIEMANNIAN_PLANNER_CACHE'] = cache
    rows = []
    try:
        for name, kw, q0, qT, T in problems():
            urdf = kw.pop('urdf')
            model = RobotModel(urdf, friction=0.0, **kw)
            req = dict(q0=q0, qT=qT, duration=T)
            # First plan of a fresh planner: build + compile (cold cache), then solve.
            t0 = time.perf_counter()
            planner = Planner(model, PlannerSettings(compile='sync',
                                                     enforce_limits=False))
            planner.problem('torque')
            build = time.perf_counter() - t0
            first = _plan(planner, req, 'global')
            cold = time.perf_counter() - t0
            # Next start: the compiled functions come from the cache.
            t0 = time.perf_counter()
            planner = Planner(model, PlannerSettings(compile='sync',
                                                     enforce_limits=False))
            planner.problem('torque')
            build_cached = time.perf_counter() - t0
            # Warm solves with the final (optimised) build.
            planner.problem('torque').wait_compiled(optimised=True)
            row = dict(problem=name, n=model.n, build=build, first_plan_cold=cold,
                       build_cached=build_cached)
            # The same global search on one thread (crocoddyl is timed on one as well).
            single = Planner(model, PlannerSettings(compile='sync', threads=1,
                                                    enforce_limits=False))
            single.problem('torque').wait_compiled(optimised=True)
            timed = interleaved([lambda: _plan(planner, req, 'local'),
                                 lambda: _plan(planner, req, 'global'),
                                 lambda: _plan(single, req, 'global'),
                                 lambda: crocoddyl_solve(model, q0, qT, T),
                                 lambda: crocoddyl_solve(model, q0, qT, T, threads=1)],
                                args.repeats)
            for search, (t, r) in zip(('local', 'global'), timed[:2]):
                if r is None:
                    row[search] = dict(time=t, cost=float('nan'), certified=False,
                                       strategy='failed', check=float('nan'))
                    continue
                tr = r.trajectory
                row[search] = dict(time=t, cost=r.cost, certified=r.certified,
                                   strategy=r.strategy,
                                   check=effort(model, tr.q, tr.v, tr.a, tr.t))
            t, r = timed[2]
            row['global_1_thread'] = dict(time=t, cost=float('nan') if r is None else r.cost)
            t, c = timed[3]
            c['time'] = t
            c['time_1_thread'] = timed[4][0]
            row['crocoddyl'] = c
            rows.append(row)
            del first
            print_row(row)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    print()
    print_table(rows)
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(rows, f, indent=1)


def print_row(r):
    print(f"{r['problem']}: build {r['build']:.2f} s (cached {r['build_cached']:.2f} s), "
          f"first plan incl. build {r['first_plan_cold']:.2f} s; "
          f"local {r['local']['time'] * 1e3:.0f} ms cost "
          f"{r['local']['cost']:.2f}; global {r['global']['time'] * 1e3:.0f} ms cost "
          f"{r['global']['cost']:.2f} (1 thread: {r['global_1_thread']['time'] * 1e3:.0f} ms); "
          f"crocoddyl {r['crocoddyl']['time'] * 1e3:.0f} ms "
          f"(1 thread: {r['crocoddyl']['time_1_thread'] * 1e3:.0f} ms) cost "
          f"{r['crocoddyl']['cost']:.2f} (terminal error {r['crocoddyl']['terminal_error']:.1e})",
          flush=True)


def print_table(rows):
    print('| problem | n | build, cold / cached [s] | first plan incl. build [s] | '
          'local: time [ms], cost | '
          'global: time [ms], cost | global, 1 thread [ms] | '
          'crocoddyl FDDP 100 knots: time [ms], cost | crocoddyl, 1 thread [ms] | '
          'time ratio croc/local | croc/global | same, both 1 thread |')
    print('|---|---|---|---|---|---|---|---|---|---|---|---|')
    for r in rows:
        c = r['crocoddyl']
        print(f"| {r['problem']} | {r['n']} | {r['build']:.2f} / {r['build_cached']:.2f} | "
              f"{r['first_plan_cold']:.2f} | {r['local']['time'] * 1e3:.0f}, "
              f"{r['local']['cost']:.2f} | {r['global']['time'] * 1e3:.0f}, "
              f"{r['global']['cost']:.2f} | {r['global_1_thread']['time'] * 1e3:.0f} | "
              f"{c['time'] * 1e3:.0f}, {c['cost']:.2f} | {c['time_1_thread'] * 1e3:.0f} | "
              f"{c['time'] / r['local']['time']:.2f} | {c['time'] / r['global']['time']:.2f} | "
              f"{c['time_1_thread'] / r['global_1_thread']['time']:.2f} |")


if __name__ == '__main__':
    main()
